"""The stability suite (pytest -m stability): hard cases stay bounded, obey the discrete maximum
principle where the scheme promises it, and keep the energy balance."""
import json

import numpy as np
import pytest
import scipy.sparse as sp

from conftest import read_run, run_cli
from sphpetsc.conduction import assemble_rows
from sphpetsc.geometry import build_particles, free_planes
from sphpetsc.partition import local_particles, make_layout
from sphpetsc.scene import load_scene
from sphpetsc.surface import detect
from sphpetsc.treatments import MirrorPlanes, NoTreatment, TangentPlanes

pytestmark = pytest.mark.stability
# The suite tests the M-matrix promise (no undershoot, monotone histories): the standard Laplacian.
# The default fourth-order one has negative weights (its undershoots: test_defaults.py).
TINY = ["--set", "particles.per_side=11", "--set", "sph.laplacian='standard'", "--no-fields", "--quiet"]


def _dt_stable(tmp_path, extra=()):
    out = tmp_path / "probe"
    run_cli(["static-cuboid", *TINY, *extra, "--set", "run.end_tau=0.02", "--set", "run.output_every_tau=0.02",
             "--out", out], check=0)
    return read_run(out)[0]["dt_stable"]


def test_euler_bounded_at_095_refused_at_105(tmp_path):
    dts = _dt_stable(tmp_path)
    end = 2000 * 0.95 * dts
    from sphpetsc.scene import load_scene as ls
    tau_end = ls("static-cuboid").tau_of_time(end)
    base = ["static-cuboid", *TINY, "--set", f"run.end_tau={tau_end!r}", "--set", f"run.output_every_tau={tau_end!r}"]
    out = tmp_path / "ok"
    run_cli([*base, "--set", f"run.dt={0.95 * dts!r}", "--out", out], check=0)
    s, f = read_run(out)
    assert s["steps"] == 2000
    T = f["T"][~f["wall"]]
    assert np.isfinite(T).all() and T.min() >= 0
    assert T.max() <= s["energy"]["deposited_J"] / (1e3 * 1e3 * s["dx"] ** 3)
    assert s["energy"]["relative_imbalance"] < 1e-10
    proc = run_cli([*base, "--set", f"run.dt={1.05 * dts!r}", "--out", tmp_path / "no"])
    assert proc.returncode == 2 and "dt_stable" in proc.stderr
    out = tmp_path / "caught"
    proc = run_cli([*base, "--set", f"run.dt={1.05 * dts!r}", "--allow-unstable", "--out", out])
    assert proc.returncode == 3
    assert json.loads((out / "summary.json").read_text())["failure"]["step"] < 2000


@pytest.mark.parametrize("ts", ["beuler", "bdf"])
def test_l_stable_schemes_at_100_dt_stable(tmp_path, ts):
    dts = _dt_stable(tmp_path)
    out = tmp_path / ts
    run_cli(["static-cuboid", *TINY, "--set", "run.end_tau=4", "--set", "run.output_every_tau=0.2",
             "-ts_type", ts, "-ts_time_step", repr(100 * dts), "-ts_adapt_type", "none", "--out", out], check=0)
    s, f = read_run(out)
    hist = [h["T"] for h in s["beam_centre_history"]]
    assert np.all(np.diff(hist) > 0)                       # monotone rise at the centre
    assert not s["maximum_principle"]["violated"]
    assert f["T"].min() >= 0
    assert s["energy"]["deposited_vs_absorbed"] < 1e-10


def test_crank_nicolson_at_100_dt_stable_reports_oscillation(tmp_path):
    dts = _dt_stable(tmp_path)
    out = tmp_path / "cn"
    run_cli(["static-cuboid", *TINY, "--set", "run.end_tau=4", "--set", "run.output_every_tau=0.2",
             "-ts_type", "cn", "-ts_time_step", repr(100 * dts), "--out", out], check=0)
    s, f = read_run(out)
    assert np.isfinite(f["T"]).all()
    # CN is A-stable but not L-stable: its stiff modes flip sign each step.  The solver promises
    # to detect that (a maximum-principle violation) and say so.
    mp = s["maximum_principle"]
    if f["T"].min() < 0 or mp["violated"]:
        assert mp["violated"] and any("maximum principle" in w for w in s["warnings"])


def test_conductivity_contrast_1e4_harmonic(tmp_path):
    out = tmp_path / "k"
    run_cli(["neumann-cuboid", *TINY, "--set", "material.k_contrast=1e-5", "--set", "material.contrast_x=0",
             "--set", "sph.conductivity_mean='harmonic'", "--set", "run.end_tau=1", "--out", out], check=0)
    s, f = read_run(out)
    assert np.isfinite(f["T"]).all() and f["T"].min() >= 0
    assert s["energy"]["relative_imbalance"] < 1e-10


@pytest.mark.parametrize("treatment,laplacian,promise", [("none", "standard", True), ("mirror", "standard", True),
                                                         ("corrected", "standard", True),
                                                         ("mirror", "fourth_order", False)])
def test_jittered_matrix_is_an_m_matrix(tmp_path, treatment, laplacian, promise):
    s = load_scene("neumann-cuboid", ["particles.per_side=9", "particles.jitter=0.25", "sph.h_ratio=1.5",
                                      f"sph.surface_treatment='{treatment}'", f"sph.laplacian='{laplacian}'"])
    p = build_particles(s)
    lay = make_layout(p, 1, 0)
    ids = local_particles(p, lay, 2 * s.h)
    chosen = NoTreatment()
    if treatment == "mirror":
        chosen = MirrorPlanes(tuple(free_planes(s)))
    if treatment == "corrected":
        r = detect(p.x[ids], p.volume[ids], ~p.wall[ids], lay.n_local, h=s.h, dx=p.dx)
        sid = ids[:lay.n_local][r.flag]
        chosen = TangentPlanes.at_nearest(p.x[ids], p.x[sid], r.normal[r.flag], p.dx, 2 * s.h)
    L = assemble_rows(p, lay, ids, h=s.h, laplacian=laplacian, treatment=chosen).matrix
    A = sp.diags(1 / p.heat_capacity[lay.order]) @ L          # dT/dt = A T + q
    A = A.toarray()
    off = A - np.diag(np.diag(A))
    is_m = off.min() >= 0 and A.sum(axis=1).max() <= 1e-12 * np.abs(A).max()
    assert is_m == promise
    if not promise:                    # and the run says so
        out = tmp_path / "warn"
        run_cli(["neumann-cuboid", "--set", "particles.per_side=9", "--set", "particles.jitter=0.25",
                 "--set", f"sph.surface_treatment='{treatment}'", "--set", f"sph.laplacian='{laplacian}'",
                 "--set", "run.end_tau=0.2", "--no-fields", "--quiet", "--out", out], check=0)
        assert any("maximum principle" in w for w in read_run(out)[0]["warnings"])


@pytest.mark.parametrize("nu", [25, 100])
def test_fast_beams_deposit_exactly(tmp_path, nu):
    out = tmp_path / f"nu{nu}"
    run_cli(["moving-cuboid", "--set", "particles.per_side=11", "--set", f"laser.nu={nu}",
             "--set", "laser.x0=-1.7e-4", "--set", "run.end_tau=0.3", "--set", "run.output_every_tau=0.1",
             "--no-fields", "--quiet", "--out", out], check=0)
    e = read_run(out)[0]["energy"]
    assert e["deposited_vs_absorbed"] < 1e-9
    assert e["relative_imbalance"] < 1e-9


def test_jittered_hemisphere_surface(tmp_path):
    out = tmp_path / "hj"
    run_cli(["hemisphere", "--set", "particles.per_side=19", "--set", "particles.jitter=0.15",
             "--set", "run.end_tau=0.1", "--set", "run.output_every_tau=0.1", "--no-fields", "--quiet",
             "--out", out], check=0)
    s, f = read_run(out)
    sol = ~f["wall"]
    x, dx = f["x"][sol], s["dx"]
    R = s["scene"]["geometry"]["radius"]
    lx, ly, lz = 1.2e-4, 1.2e-4, 2e-5
    # distance to the body's surface (hemisphere, base top ring, base sides and bottom)
    r_s = np.linalg.norm(x - [0, 0, -R], axis=1)
    in_dome = x[:, 2] > -R
    d = np.where(in_dome, R - r_s, np.minimum(-R - x[:, 2], np.inf))
    d = np.minimum(d, np.minimum.reduce([lx / 2 - np.abs(x[:, 0]), ly / 2 - np.abs(x[:, 1]),
                                         x[:, 2] + R + 2 * dx * np.ceil(lz / dx) / 2]))
    assert not f["surface"][sol][d > 2.5 * dx].any()        # no interior particle flagged
    reached = np.isfinite(f["depth"][sol])
    assert reached.sum() > 0 and np.isfinite(f["depth"][sol][reached]).all()
    # against the exact body's absorption: the lattice's terraces (+2.6e-8 at 19 per side, unjittered)
    assert s["energy"]["deposited_vs_absorbed"] < 1e-7


def test_steady_state_with_dirichlet_walls(tmp_path):
    out = tmp_path / "ss"
    run_cli(["static-cuboid", *TINY, "--set", "run.end_tau=400", "--set", "run.output_every_tau=20",
             "-ts_type", "beuler", "-ts_time_step", "2e-4", "--out", out], check=0)
    s, f = read_run(out)
    T = np.array([h["T"] for h in s["beam_centre_history"]])
    E = np.array([h["stored_J"] for h in s["beam_centre_history"]])
    assert abs(T[-1] - T[-2]) <= 1e-6 * T[-1]
    assert abs(E[-1] - E[-2]) <= 1e-6 * E[-1]
    # at steady state the laser's power leaves through the walls
    assert s["energy"]["boundary_J"] > 0.9 * s["energy"]["deposited_J"]


@pytest.mark.parametrize("size,per_side", [("[1e-4,1e-4,6e-6]", 31), ("[3.2258e-6,1e-4,5e-5]", 1)])
def test_degenerate_bodies_run_or_refuse_clearly(tmp_path, size, per_side):
    out = tmp_path / "deg"
    proc = run_cli(["neumann-cuboid", "--set", f"geometry.size={size}", "--set", f"particles.per_side={per_side}",
                    "--set", "laser.depth='detect'", "--set", "run.end_tau=0.2", "--no-fields", "--quiet",
                    "--out", out])
    assert proc.returncode in (0, 2) and "Traceback" not in proc.stderr
    if proc.returncode == 0:
        s, f = read_run(out)
        assert np.isfinite(f["T"]).all()
        assert s["energy"]["relative_imbalance"] < 1e-10
