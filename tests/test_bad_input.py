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
    proc = run_cli(args + ["--quiet"], timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0]
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not out.exists() or not any(out.iterdir())


def test_many_bad_inputs_are_covered():
    assert len(CASES) >= 25
