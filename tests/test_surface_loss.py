"""Surface losses (effects/surface_loss.py): Newton cooling of chosen flat faces, a term that acts at
every step with its Jacobian.  Checked against the 1-D series solution of a slab whose top exchanges
heat with the ambient (Robin) and whose other faces are insulated, by the energy audit, and with an
implicit scheme."""
import numpy as np
import pytest
from scipy.optimize import brentq

from conftest import read_run, run_cli

K, RHO_CP = 0.1, 1e6                 # the cases' material: D = 1e-7 m^2/s
BIOT = 1.0
AMBIENT = 10.0
MEASURED_15 = 0.0025      # max |T - exact| / ambient at 15 per side, tau 40 (11: 0.0037, 21: 0.0017)
MEASURED_BEULER = 0.0045  # max |T_beuler - T_euler| / ambient, 5 dt_stable, tau 20


def robin_slab(depth, t, L, h, terms=60):
    """T(depth, t) of a slab 0 < depth < L at T = 0, insulated at depth L, exchanging heat with an
    ambient at AMBIENT through the top (k dT/dz = h (T - T_amb) there)."""
    bi, D = h * L / K, K / RHO_CP
    roots = [brentq(lambda m: m * np.tan(m) - bi, n * np.pi + 1e-12, n * np.pi + np.pi / 2 - 1e-12)
             for n in range(terms)]
    theta = sum(4 * np.sin(m) / (2 * m + np.sin(2 * m)) * np.cos(m * (1 - depth / L)) * np.exp(-D * m * m * t / L ** 2)
                for m in roots)
    return AMBIENT * (1 - theta)


def _run(tmp_path, name, *extra, per_side=15, end_tau=40):
    out = tmp_path / name
    L = 5e-5 if per_side != 15 else 5.0e-5
    run_cli(["neumann-cuboid", "--set", f"particles.per_side={per_side}", "--set", "laser.enabled=false",
             "--set", f"surface_loss.h={BIOT * K / L}", "--set", f"surface_loss.temperature={AMBIENT}",
             "--set", f"run.end_tau={end_tau}", "--set", f"run.output_every_tau={end_tau}", "--no-fields",
             "--quiet", "--out", out, *extra], check=0)
    return read_run(out)


def test_top_face_cooling_matches_the_robin_slab(tmp_path):
    s, f = _run(tmp_path, "euler")
    sol = ~f["wall"]
    depth, T = -f["x"][sol, 2], f["T"][sol]
    L = s["scene"]["geometry"]["size"][2] and np.ptp(f["x"][sol, 2]) + s["dx"]     # the cells' body
    exact = robin_slab(depth, s["end_time"], L, BIOT * K / 5e-5)
    # laterally uniform (the loss is uniform over the top, mirror ghosts on the sides)
    assert np.ptp(T[np.isclose(depth, depth.min())]) < 1e-9 * AMBIENT
    # measured MEASURED_15 of the ambient at 15 per side (dx = L / 8)
    assert np.max(np.abs(T - exact)) < 1.2 * MEASURED_15 * AMBIENT
    assert s["energy"]["relative_imbalance"] < 1e-12
    assert s["energy"]["terms_J"]["surface_loss"] == pytest.approx(s["energy"]["stored_J"], rel=1e-12)


def test_loss_error_falls_with_resolution(tmp_path):
    errs = []
    for n in (11, 21):
        s, f = _run(tmp_path, f"n{n}", per_side=n, end_tau=20)
        sol = ~f["wall"]
        L = np.ptp(f["x"][sol, 2]) + s["dx"]
        exact = robin_slab(-f["x"][sol, 2], s["end_time"], L, BIOT * K / 5e-5)
        errs.append(np.max(np.abs(f["T"][sol] - exact)))
    assert errs[1] < 0.6 * errs[0]           # measured ratio 0.46 (11 -> 21 per side)


def test_implicit_step_with_the_loss_jacobian(tmp_path):
    """beuler at 5 times the explicit limit: with the term's exact Jacobian (-h A) each step of this
    linear problem is one Newton iteration; the answer is euler's up to beuler's time error."""
    se, fe = _run(tmp_path, "e", end_tau=20)
    sb, fb = _run(tmp_path, "b", "-ts_type", "beuler", "-ts_time_step", repr(5 * se["dt_stable"]), end_tau=20)
    assert sb["ts_type"] == "beuler" and sb["steps"] < se["steps"] / 4
    assert sb["solver"]["nonlinear_iterations"] == sb["steps"]
    assert np.max(np.abs(fb["T"] - fe["T"])) < MEASURED_BEULER * 1.2 * AMBIENT
    assert sb["energy"]["relative_imbalance"] < 1e-10          # the solves converge to 1e-10 (KSP rtol)


@pytest.mark.parametrize("setting,needle", [(["geometry.shape='hemisphere'", "geometry.size=[1.2e-4,1.2e-4,2e-5]"],
                                             "flat faces"),
                                            (["boundary.dirichlet=['zmax']"], "surface_loss.faces")])
def test_unsupported_loss_is_refused(tmp_path, setting, needle):
    args = ["neumann-cuboid", "--set", "laser.enabled=false", "--set", "surface_loss.h=100", "--quiet",
            "--out", tmp_path / "x"]
    for item in setting:
        args += ["--set", item]
    proc = run_cli(args)
    assert proc.returncode == 2 and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
