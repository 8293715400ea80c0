"""Malformed scenes and command lines: exit 2, one line on stderr naming the key, no traceback,
nothing left in --out."""
import pytest

from conftest import run_cli

BAD_TOML = "[sph\nh_ratio = 2"
UNKNOWN_KEY = '[sph]\nh_rati = 2.0\n'
UNKNOWN_TABLE = '[lazer]\npower = 1.0\n'

CASES = [
    # (id, args, scene file text or None, needle in the message)
    ("unknown-case", ["static-cubiod"], None, "did you mean 'static-cuboid'"),
    ("missing-file", ["{tmp}/nothere.toml"], None, "does not exist"),
    ("directory-as-scene", ["{tmp}/"], None, "not a file"),
    ("invalid-toml", ["{scene}"], BAD_TOML, "not valid TOML"),
    ("unknown-key-in-file", ["{scene}"], UNKNOWN_KEY, "did you mean 'h_ratio'"),
    ("unknown-table", ["{scene}"], UNKNOWN_TABLE, "did you mean 'laser'"),
    ("set-unknown-key", ["static-cuboid", "--set", "run.end_ta=1"], None, "did you mean 'end_tau'"),
    ("set-unknown-section", ["static-cuboid", "--set", "rnu.dt=1"], None, "did you mean 'run'"),
    ("set-no-equals", ["static-cuboid", "--set", "run.dt"], None, "expected key=value"),
    ("wrong-type", ["static-cuboid", "--set", "sph.h_ratio='big'"], None, "sph.h_ratio"),
    ("h-ratio-range", ["static-cuboid", "--set", "sph.h_ratio=0.5"], None, "sph.h_ratio"),
    ("per-side-small", ["static-cuboid", "--set", "particles.per_side=0"], None, "particles.per_side"),
    ("per-side-large", ["static-cuboid", "--set", "particles.per_side=1000"], None, "particles.per_side"),
    ("negative-power", ["static-cuboid", "--set", "laser.power=-0.01"], None, "laser.power"),
    ("zero-k", ["static-cuboid", "--set", "material.k=0"], None, "material.k"),
    ("zero-rho", ["static-cuboid", "--set", "material.rho=0"], None, "material.rho"),
    ("negative-cp", ["static-cuboid", "--set", "material.cp=-1"], None, "material.cp"),
    ("eta-above-one", ["static-cuboid", "--set", "laser.eta=1.5"], None, "laser.eta"),
    ("no-such-face", ["static-cuboid", "--set", "boundary.dirichlet=['xmin','bottom']"], None, "unknown face 'bottom'"),
    ("zmax-wall-under-laser", ["static-cuboid", "--set", "boundary.dirichlet=['zmax']"], None, "zmax"),
    ("size-two-values", ["static-cuboid", "--set", "geometry.size=[1e-4,1e-4]"], None, "geometry.size"),
    ("jitter-large", ["static-cuboid", "--set", "particles.jitter=0.9"], None, "particles.jitter"),
    ("radius-kind", ["static-cuboid", "--set", "laser.radius='wide'"], None, "laser.radius"),
    ("velocity-and-nu", ["moving-cuboid", "--set", "laser.velocity=0.1"], None, "laser.nu"),
    ("negative-dt", ["static-cuboid", "--set", "run.dt=-1e-7"], None, "run.dt"),
    ("negative-end", ["static-cuboid", "--set", "run.end_tau=-1"], None, "run.end_tau"),
    ("run-of-years", ["static-cuboid", "--set", "laser.w0=1"], None, "would take about"),
    ("dt-above-stable", ["static-cuboid", "--set", "run.dt=5e-4"], None,
     "exceeds the explicit stability limit"),
    ("unknown-ts-type", ["static-cuboid", "-ts_type", "eulr"], None, "-ts_type"),
    ("unknown-ksp-type", ["static-cuboid", "--set", "particles.per_side=9", "-ts_type", "beuler",
                          "-ksp_type", "nonsense"], None, "KSP type nonsense"),
    ("unknown-flag", ["static-cuboid", "--bogus"], None, "--bogus"),
    ("out-unwritable", ["static-cuboid", "--out", "/proc/sphpetsc-out"], None, "--out"),
    ("out-is-a-file", ["static-cuboid", "--out", "{scene}"], "x = 1\n", "--out"),
    # the volumetric Gaussian (laser.shape = "gaussian"): static-cuboid.toml gives w0 = 1e-5
    ("gaussian-with-w0", ["static-cuboid", "--set", "laser.shape='gaussian'", "--set",
                          "laser.dimensions=[8.5e-5, 8.5e-5, 3e-5]", "--set", "laser.dimensions_are='1/e^2'"],
     None, "laser.w0: with laser.shape = \"gaussian\""),
    ("gaussian-unknown-definition", ["neumann-cuboid", "--set", "laser.shape='gaussian'", "--set",
                                     "laser.dimensions=[8.5e-5, 8.5e-5, 3e-5]", "--set", "laser.dimensions_are='1/e2'"],
     None, "laser.dimensions_are: must be one of"),
    ("gaussian-negative-dimension", ["neumann-cuboid", "--set", "laser.shape='gaussian'", "--set",
                                     "laser.dimensions=[8.5e-5, -8.5e-5, 3e-5]", "--set", "laser.dimensions_are='1/e^2'"],
     None, "laser.dimensions: must be three lengths"),
    # real materials (sphpetsc/materials.py)
    ("material-table-not-increasing", ["neumann-cuboid", "--set",
                                       "material.k={{table = [[300, 10.0], [1200, 20.0], [1100, 25.0]]}}"],
     None, "material.k.table: temperatures must increase"),
    ("material-solidus-above-liquidus", ["neumann-cuboid", "--set", "material.name='IN625'", "--set",
                                         "material.solidus=1700"], None, "material.solidus"),
    ("material-negative-k", ["neumann-cuboid", "--set", "material.k=-1"], None, "material.k"),
    ("material-negative-cp-polynomial", ["neumann-cuboid", "--set", "material.cp={{polynomial = [500, -1.0]}}"],
     None, "material.cp"),
    ("material-unknown-name", ["neumann-cuboid", "--set", "material.name='IN718'"], None,
     "material.name: unknown material 'IN718'"),
    ("material-unknown-key", ["neumann-cuboid", "--set", "material.liquidus_K=1600"], None, "material.liquidus_K"),
    ("material-powder-phase", ["neumann-cuboid", "--set", "material.k_powder=0.2"], None, "material.k_powder"),
    ("boundary-temperatures-count", ["static-cuboid", "--set", "boundary.temperatures=[1.0]"], None,
     "boundary.temperatures"),
]


@pytest.mark.parametrize("cid,args,text,needle", CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, cid, args, text, needle):
    scene = tmp_path / "scene.toml"
    if text is not None:
        scene.write_text(text)
    out = tmp_path / "out"
    args = [a.format(tmp=tmp_path, scene=scene) for a in args]
    if "--out" not in args:
        args += ["--out", str(out)]
    proc = run_cli(args + ["--quiet"], timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0]
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not out.exists() or not any(out.iterdir())


def test_many_bad_inputs_are_covered():
    assert len(CASES) >= 25
