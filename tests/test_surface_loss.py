"""Surface losses (effects/surface_loss.py): convection and radiation from flat faces or a detected
curved surface, a term that acts at every step with its Jacobian.

* convection: the 1-D series solution of a slab whose top exchanges heat with the ambient (Robin)
  and whose other faces are insulated (Carslaw & Jaeger), at early and late times, under
  refinement, and with an implicit scheme;
* radiation: the same slab heated by a hot ambient against an independent 1-D finite-volume solve
  of the nonlinear problem (the series does not apply); the energy audit of a laser-heated body
  radiating to a cold ambient; the explicit limit at high emissivity and temperature;
* area: the detected area of the hemisphere's dome and of powder-cluster's spheres against their
  exact areas at three resolutions, the flat faces exactly.
"""
import json

import numpy as np
import pytest
from mpi4py import MPI
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.sparse import diags

from conftest import read_run, run_cli
from sphpetsc.effects import BuildContext
from sphpetsc.effects.surface_detection import SurfaceDetection
from sphpetsc.effects.surface_loss import SIGMA, SurfaceExchange, SurfaceLoss
from sphpetsc.geometry import base_top, build_particles
from sphpetsc.merge import read_final
from sphpetsc.partition import local_particles, make_layout
from sphpetsc.scene import load_scene

K, RHO_CP = 0.1, 1e6                 # the cases' material: D = 1e-7 m^2/s
D = K / RHO_CP
BIOT = 1.0
AMBIENT = 10.0
H_SLAB = BIOT * K / 5e-5             # Bi = 1 on the nominal 50 um slab
MEASURED_15 = {1: 0.0034, 4: 0.0037, 40: 0.0025}   # max |T - exact| / ambient at 15 per side (dx = L / 8)
MEASURED_BEULER = 0.0045  # max |T_beuler - T_euler| / ambient, 5 dt_stable, tau 20
ALL_FACES = "surface_loss.faces=['xmin','xmax','ymin','ymax','zmin','zmax']"


# ---------------------------------------------------------------------------------------------
# References.

def robin_series(depth, t, L, h, theta, terms=200):
    """T(depth, t) of a slab 0 < depth < L initially at T = 0, insulated at depth L, exchanging heat
    through its top (depth 0, -k dT/d depth = h (T_amb - T)) with an ambient at T_amb = theta.

    Carslaw & Jaeger, Conduction of Heat in Solids (2nd ed., 1959), section 3.11: the slab
    -l < x < l at initial temperature V with heat transfer at x = +-l into a medium at zero,

        v / V = sum_n 2 L_ cos(a_n x / l) exp(-kappa a_n^2 t / l^2) / ((a_n^2 + L_^2 + L_) cos a_n),
        a_n tan a_n = L_ = l h / k,

    whose half 0 < x < l has the insulated mid-plane x = 0 (here depth L, x = L - depth, l = L).
    By linearity the slab at 0 heated by an ambient at theta is theta (1 - v / V)."""
    bi = h * L / K
    roots = np.array([brentq(lambda m: m * np.tan(m) - bi, n * np.pi + 1e-12, n * np.pi + np.pi / 2 - 1e-12)
                      for n in range(terms)])
    coef = 2.0 * bi / ((roots ** 2 + bi ** 2 + bi) * np.cos(roots))
    x = 1.0 - np.asarray(depth, dtype=float)[..., None] / L
    return theta * (1.0 - np.sum(coef * np.cos(roots * x) * np.exp(-D * roots ** 2 * t / L ** 2), axis=-1))


def slab_1d(depth, t, L, *, h, emissivity, T0, ambient, cells=400):
    """The same slab with the nonlinear law q = h (T_s - T_inf) + eps sigma (T_s^4 - T_inf^4) at its
    top, by cell-centred finite volumes (second order; the top cell's surface temperature from its
    half cell in series with the law) and scipy's BDF at rtol 1e-9: an independent reference that
    shares no code with the solver.  Temperatures are rises above T0; ``ambient`` too."""
    dz = L / cells
    centres = (np.arange(cells) + 0.5) * dz
    Tinf, r, es = T0 + ambient, dz / (2 * K), emissivity * SIGMA

    def surface(T1):
        Ts = Ta = T0 + T1
        for _ in range(60):
            q, dq = h * (Ts - Tinf) + es * (Ts ** 4 - Tinf ** 4), h + 4 * es * Ts ** 3
            step = (Ts + r * q - Ta) / (1 + r * dq)
            Ts -= step
            if abs(step) < 1e-13 * Ts:
                break
        q, dq = h * (Ts - Tinf) + es * (Ts ** 4 - Tinf ** 4), h + 4 * es * Ts ** 3
        return q, dq / (1 + r * dq)

    lap = diags([np.ones(cells - 1), -2.0 * np.ones(cells), np.ones(cells - 1)], [-1, 0, 1]).tolil()
    lap[0, 0] = lap[cells - 1, cells - 1] = -1.0
    lap = (lap * (D / dz ** 2)).tocsr()

    def rhs(_, T):
        out = lap @ T
        out[0] -= surface(T[0])[0] / (RHO_CP * dz)
        return out

    def jac(_, T):
        J = lap.tolil()
        J[0, 0] -= surface(T[0])[1] / (RHO_CP * dz)
        return J.tocsr()

    sol = solve_ivp(rhs, (0.0, t), np.zeros(cells), method="BDF", jac=jac, rtol=1e-9,
                    atol=1e-9 * max(abs(ambient), 1.0), t_eval=[t])
    return np.interp(depth, centres, sol.y[:, -1])


def test_the_references_agree_and_start_from_the_initial_state():
    """The series (200 terms) against the finite volumes on the linear problem, and the series at
    t -> 0 is the initial state below the top."""
    L = 8 * 1e-4 / 15
    depth = np.linspace(0.01, 0.99, 11) * L
    for t in (1e-5, 1e-3, 1e-2):
        fv = slab_1d(depth, t, L, h=H_SLAB, emissivity=0.0, T0=300.0, ambient=AMBIENT)
        assert np.max(np.abs(robin_series(depth, t, L, H_SLAB, AMBIENT) - fv)) < 3e-5 * AMBIENT   # measured 2.3e-6
    early = robin_series(np.array([0.2, 0.5, 0.9]) * L, 1e-6 * L * L / D, L, H_SLAB, AMBIENT)
    assert np.max(np.abs(early)) < 1e-3 * AMBIENT
    # the roots of a tan a = Bi: the classic Bi = 1 first eigenvalue
    assert brentq(lambda m: m * np.tan(m) - 1.0, 1e-9, np.pi / 2 - 1e-9) == pytest.approx(0.8603335890, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# Convection: the Robin slab.

def _slab(tmp_path, name, *extra, per_side=15, end_tau=40, h=H_SLAB, ambient=AMBIENT):
    """neumann-cuboid without a laser (every face insulated by its mirror ghosts, the loss on the
    top face): a slab at T = 0 exposed at t = 0 to an ambient at ``ambient``."""
    out = tmp_path / name
    run_cli(["neumann-cuboid", "--set", f"particles.per_side={per_side}", "--set", "laser.enabled=false",
             "--set", f"surface_loss.h={h}", "--set", f"surface_loss.temperature={ambient}",
             "--set", f"run.end_tau={end_tau}", "--set", f"run.output_every_tau={end_tau}", "--no-fields",
             "--quiet", "--out", out, *extra], check=0)
    s, f = read_run(out)
    sol = ~f["wall"]
    depth = -f["x"][sol, 2]
    L = np.ptp(f["x"][sol, 2]) + s["dx"]            # the cells' body (Lz rounded up to whole cells)
    return s, f, sol, depth, L


@pytest.mark.parametrize("end_tau", [1, 4, 40])
def test_top_face_cooling_matches_the_robin_slab(tmp_path, end_tau):
    """Within 1 % of the ambient step at every depth, from the steep early profile (tau 1: the
    top has risen 5 % of the way) to the late one (tau 40: 41 %)."""
    s, f, sol, depth, L = _slab(tmp_path, "euler", end_tau=end_tau)
    T = f["T"][sol]
    exact = robin_series(depth, s["end_time"], L, H_SLAB, AMBIENT)
    # laterally uniform (the loss is uniform over the top, mirror ghosts on the sides)
    assert np.ptp(T[np.isclose(depth, depth.min())]) < 1e-9 * AMBIENT
    err = np.max(np.abs(T - exact)) / AMBIENT
    assert err < 0.01 and err < 1.2 * MEASURED_15[end_tau]
    assert s["energy"]["relative_imbalance"] < 1e-12
    assert s["energy"]["terms_J"]["surface_loss"] == pytest.approx(s["energy"]["stored_J"], rel=1e-12)


@pytest.mark.slow       # a resolution study (28 s): pytest --runslow
def test_loss_error_falls_with_resolution(tmp_path):
    errs = []
    for n in (11, 21):
        s, f, sol, depth, L = _slab(tmp_path, f"n{n}", per_side=n, end_tau=20)
        errs.append(np.max(np.abs(f["T"][sol] - robin_series(depth, s["end_time"], L, H_SLAB, AMBIENT))))
    assert errs[1] < 0.6 * errs[0]           # measured ratio 0.46 (11 -> 21 per side)


def test_implicit_step_with_the_loss_jacobian(tmp_path):
    """beuler at 5 times the explicit limit: with the term's exact Jacobian (-h A) each step of this
    linear problem is one Newton iteration; the answer is euler's up to beuler's time error."""
    se, fe, *_ = _slab(tmp_path, "e", end_tau=20)
    sb, fb, *_ = _slab(tmp_path, "b", "-ts_type", "beuler", "-ts_time_step", repr(5 * se["dt_stable"]), end_tau=20)
    assert sb["ts_type"] == "beuler" and sb["steps"] < se["steps"] / 4
    assert sb["solver"]["nonlinear_iterations"] == sb["steps"]
    assert np.max(np.abs(fb["T"] - fe["T"])) < MEASURED_BEULER * 1.2 * AMBIENT
    assert sb["energy"]["relative_imbalance"] < 1e-10          # the solves converge to 1e-10 (KSP rtol)


# ---------------------------------------------------------------------------------------------
# Radiation.

T0_HOT, T_INF = 300.0, 3000.0          # the radiation slab: at 300 K, the ambient at 3000 K
MEASURED_RADIATION = {11: 0.0048, 15: 0.0036, 21: 0.0026}   # max |T - 1-D| / (T_inf - T0), tau 40
MEASURED_RADIATION_NO_HALF_CELL = 0.0095                     # the same without the half cell, 15 per side
MEASURED_RADIATION_BEULER = 0.0101     # max |T_beuler - T_euler| / (T_inf - T0), 11 per side, 5 dt_stable, tau 10


def _radiation_slab(tmp_path, name, per_side, *extra, end_tau=40):
    return _slab(tmp_path, name, "--set", "surface_loss.emissivity=1", "--set", f"material.T0={T0_HOT}", *extra,
                 per_side=per_side, end_tau=end_tau, h=0.0, ambient=T_INF - T0_HOT)


def test_radiation_slab_matches_the_1d_solution(tmp_path):
    """A slab at 300 K under an ambient at 3000 K, emissivity 1 (initial Biot number of the
    linearised radiation, 4 sigma T_inf^3 L / k: 3.1): within 0.5 % of the 2700 K step of the
    nonlinear 1-D solution at 15 per side (the top has risen to 1390 K), the error falling with
    resolution (the half cell matters: without it 0.95 %).  run.dt = "auto" (the error is the
    lattice's: the same to 1e-5 at 5e-7 s)."""
    errs = []
    for n in (11, 15, 21):
        s, f, sol, depth, L = _radiation_slab(tmp_path, f"r{n}", n, "--set", "run.dt='auto'")
        exact = slab_1d(depth, s["end_time"], L, h=0.0, emissivity=1.0, T0=T0_HOT, ambient=T_INF - T0_HOT)
        errs.append(np.max(np.abs(f["T"][sol] - exact)) / (T_INF - T0_HOT))
        assert errs[-1] < 1.2 * MEASURED_RADIATION[n]
        assert s["energy"]["relative_imbalance"] < 1e-12
        assert "surface_loss (radiation, faces)" in s["effects"]
    assert errs[2] < errs[1] < errs[0] and errs[1] < 0.005
    assert MEASURED_RADIATION[15] < 0.5 * MEASURED_RADIATION_NO_HALF_CELL


def test_radiation_jacobian_in_an_implicit_scheme(tmp_path):
    """beuler at 5 times the explicit limit on the radiation slab: Newton with the term's
    Jacobian converges (a few iterations a step: the law is nonlinear) to euler's answer up to
    beuler's time error, and the audit closes to the Newton tolerance (measured: 10 iterations in 4
    steps, imbalance 2.0e-9)."""
    se, fe, *_ = _radiation_slab(tmp_path, "e", 11, end_tau=10)
    sb, fb, *_ = _radiation_slab(tmp_path, "b", 11, "-ts_type", "beuler", "-ts_time_step",
                                 repr(5 * se["dt_stable"]), end_tau=10)
    assert sb["steps"] < se["steps"] / 4
    assert sb["steps"] < sb["solver"]["nonlinear_iterations"] <= 4 * sb["steps"]
    assert np.max(np.abs(fb["T"] - fe["T"])) < MEASURED_RADIATION_BEULER * 1.2 * (T_INF - T0_HOT)
    assert sb["energy"]["relative_imbalance"] < 1e-8



def test_radiation_audit_closes(tmp_path):
    """A laser-heated body at T0 = 2000 K radiating from every face to an ambient at 300 K
    (emissivity 0.8), euler: stored = deposited + the loss to 1e-10 (measured 9e-15), the loss
    being 2.8 times the deposited energy."""
    out = tmp_path / "audit"
    run_cli(["neumann-cuboid", "--set", "particles.per_side=11", "--set", "material.T0=2000",
             "--set", "surface_loss.temperature=-1700", "--set", "surface_loss.emissivity=0.8", "--set", ALL_FACES,
             "--set", "run.end_tau=1", "--no-fields", "--quiet", "--out", out], check=0)
    s, f = read_run(out)
    e = s["energy"]
    assert s["ts_type"] == "euler" and "surface_loss (radiation, faces)" in s["effects"]
    assert e["relative_imbalance"] < 1e-10
    assert e["stored_J"] == pytest.approx(e["deposited_J"] + e["terms_J"]["surface_loss"], rel=1e-10)
    assert e["terms_J"]["surface_loss"] < -2 * e["deposited_J"]
    # the loss is at most the body's whole surface at its hottest against the ambient, over the run
    lx, ly, lz = 1e-4, 1e-4, 6 * 1e-4 / 11
    area = 2 * (lx * ly + lx * lz + ly * lz)
    hottest = 2000.0 + f["T"].max()
    assert -e["terms_J"]["surface_loss"] < 0.8 * SIGMA * area * (hottest ** 4 - 300.0 ** 4) * s["end_time"]


# ---------------------------------------------------------------------------------------------
# The explicit limit with radiation.

STIFF = ["neumann-cuboid", "--set", "particles.per_side=11", "--set", "laser.enabled=false",
         "--set", "sph.laplacian='standard'", "--set", "material.T0=3000", "--set", "material.T_max=5000",
         "--set", "surface_loss.temperature=900",
         "--set", "surface_loss.emissivity=1", "--set", "surface_loss.max_temperature=4000", "--set", ALL_FACES,
         "--no-fields", "--quiet"]


def _stiff(tmp_path, name, *extra, check=0):
    out = tmp_path / name
    proc = run_cli([*STIFF, *extra, "--out", out], check=check)
    return proc, out


@pytest.mark.stability
def test_radiation_tightens_the_explicit_limit_by_its_rate(tmp_path):
    """A body at 3000 K under an ambient at 3900 K, emissivity 1, every face: the limit is
    2 / (2 / dt_conduction + rate), the rate the term's bound at max_temperature (corner cells: 3
    faces), here 44 % shorter than conduction's alone."""
    short = ["--set", "run.end_tau=0.01", "--set", "run.output_every_tau=0.01"]
    _, out0 = _stiff(tmp_path, "cond", *short, "--set", "surface_loss.emissivity=0", "--set", "surface_loss.h=1e-300")
    _, out1 = _stiff(tmp_path, "rad", *short)
    dt0, dt1 = read_run(out0)[0]["dt_stable"], read_run(out1)[0]["dt_stable"]
    s = load_scene("neumann-cuboid", ["particles.per_side=11", "material.T0=3000", "material.T_max=5000",
                                      "surface_loss.temperature=900",
                                      "surface_loss.emissivity=1", "surface_loss.max_temperature=4000", ALL_FACES])
    term = _term(s)
    p = build_particles(s)
    rate = term.rate_bound(p.heat_capacity[make_layout(p, 1, 0).owned])
    assert dt1 == pytest.approx(2.0 / (2.0 / dt0 + rate), rel=1e-6)
    assert dt1 < 0.6 * dt0


@pytest.mark.stability
def test_radiation_stable_at_the_limit_and_unstable_beyond_it(tmp_path):
    """At run.dt = "auto" (0.9 dt_stable: w0 = 2e-4 m makes the accuracy cap longer) and at 0.99
    dt_stable the stiff body settles on the ambient, bounded, the audit closed; at 1.5 dt_stable
    (still inside conduction's own limit: 1.78 dt_stable) it is refused, and with --allow-unstable
    it runs away and is stopped by the max_temperature guard (measured with that guard at 1e5 K:
    stable at 1.05 dt_stable, at 1.2 a persistent oscillation (the rise between -995 and +1658 K
    after 3000 steps, against 900), below absolute zero in 11 steps at 1.5: the bound is needed and near tight)."""
    _, out = _stiff(tmp_path, "auto", "--set", "laser.w0=2e-4", "--set", "run.dt='auto'",
                    "--set", "run.end_tau=1", "--set", "run.output_every_tau=1")
    s, f = read_run(out)
    assert s["dt"] == pytest.approx(0.9 * s["dt_stable"], rel=1e-12) and s["steps"] > 300
    T = f["T"][~f["wall"]]
    assert np.isfinite(T).all() and T.min() >= 0.0 and T.max() <= 900.0 + 1e-9
    assert s["energy"]["relative_imbalance"] < 1e-10
    dts = s["dt_stable"]
    tau_of = load_scene("neumann-cuboid", []).tau_of_time

    def fixed(fac, steps=3000):
        tau = tau_of(steps * fac * dts)
        return ["--set", f"run.dt={fac * dts!r}", "--set", f"run.end_tau={tau!r}",
                "--set", f"run.output_every_tau={tau!r}"]
    _, out = _stiff(tmp_path, "at099", *fixed(0.99))
    s, f = read_run(out)
    T = f["T"][~f["wall"]]
    assert s["steps"] == 3000 and np.abs(T - 900.0).max() < 1e-6      # settled on the ambient
    assert s["energy"]["relative_imbalance"] < 1e-10
    beyond = fixed(1.5)
    proc, _ = _stiff(tmp_path, "refused", *beyond, check=None)
    assert proc.returncode == 2 and "dt_stable" in proc.stderr
    proc, out = _stiff(tmp_path, "beyond", *beyond, "--allow-unstable", check=None)
    assert proc.returncode == 3 and "surface_loss.max_temperature" in proc.stderr
    assert json.loads((out / "summary.json").read_text())["failure"]["step"] < 3000


@pytest.mark.stability
def test_max_temperature_stops_the_run(tmp_path):
    """A laser heats the radiating top past surface_loss.max_temperature: the run stops (exit 3,
    "non-finite temperature", the last good state kept) and says on stderr which key bounds it."""
    out = tmp_path / "hot"
    proc = run_cli(["neumann-cuboid", "--set", "particles.per_side=11", "--set", "surface_loss.emissivity=0.5",
                    "--set", "surface_loss.max_temperature=320", "--set", "run.end_tau=1", "--no-fields", "--quiet",
                    "--out", out])
    assert proc.returncode == 3 and "surface_loss.max_temperature = 320 K" in proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["failure"]["step"] > 1
    # the term refuses the first state above the bound it is handed: the last good one, reached by a
    # step taken from below it (so with the limit holding)
    assert 320.0 < 300.0 + np.nanmax(read_final(out, "last_good")["T"]) < 321.0


# ---------------------------------------------------------------------------------------------
# Areas.

def _term(scene, comm=MPI.COMM_WORLD):
    """The surface-loss term of a scene on one rank, built as the problem builder would (with the
    detection when the loss needs it), without the conduction operator."""
    p = build_particles(scene)
    lay = make_layout(p, 1, 0)
    ids = local_particles(p, lay, 2.0 * scene.h)
    products = {}
    effect = SurfaceLoss()
    if "surface" in effect.needs(scene):
        ctx = BuildContext(scene=scene, particles=p, layout=lay, comm=comm, local_ids=ids,
                           effect="surface_detection", products=products)
        products.update(SurfaceDetection().build(ctx))
    ctx = BuildContext(scene=scene, particles=p, layout=lay, comm=comm, local_ids=ids, effect="surface_loss",
                       products=products, allowed=frozenset(effect.needs(scene)))
    return effect.build(ctx)["term:surface_loss"]


def _rows_cells(scene, term):
    p = build_particles(scene)
    return p, p.cell[make_layout(p, 1, 0).owned][term.rows]


def _flat_top_area(p, zb, lx, ly):
    """The base's top face outside the lattice footprint of what stands on it."""
    cells = p.cell[~p.wall]
    first = np.abs(cells[:, 2] - (zb + 0.5 * p.dx)) < 1e-6 * p.dx
    return lx * ly - np.count_nonzero(first) * p.dx ** 2


MEASURED_DOME = {19: -0.0377, 37: -0.0130, 55: -0.0068}       # detected / exact - 1


def test_detected_area_of_the_hemisphere():
    """The dome's area (the cap of radius R above the base's top face z_b: 2 pi R |z_b|) by the
    detected estimator at R / dx = 7.9, 15.4, 22.9; the base's faces (top ring, sides, bottom) are
    flat and exact."""
    errs = []
    for n in (19, 37, 55):
        s = load_scene("hemisphere", [f"particles.per_side={n}", "surface_loss.h=100", "laser.enabled=false"])
        term = _term(s)
        p, c = _rows_cells(s, term)
        zb, R = base_top(s), s.geometry.radius
        lx, ly, lz = s.body_size
        dome = c[:, 2] > zb
        err = term.area[dome].sum() / (2 * np.pi * R * abs(zb)) - 1
        assert err == pytest.approx(MEASURED_DOME[n], abs=0.002)
        flat = _flat_top_area(p, zb, lx, ly) + 2 * (lx + ly) * lz + lx * ly
        assert term.area[~dome].sum() == pytest.approx(flat, rel=1e-12)
        errs.append(abs(err))
    assert errs[0] < 0.04 and errs[1] < 0.015 and errs[2] < 0.008
    assert errs[2] < errs[1] < 0.5 * errs[0]


def _union_area_above(centres, radii, zb):
    """Exposed area of a union of spheres above the plane z = zb, when the caps of each sphere
    (inside its neighbours and below the plane) do not overlap (the cluster's: 17.8 degree caps at
    least 60 degrees apart)."""
    total = 0.0
    for i, (c, R) in enumerate(zip(centres, radii)):
        area = 4 * np.pi * R * R
        for j, (c2, R2) in enumerate(zip(centres, radii)):
            d = np.linalg.norm(c - c2)
            if j != i and d < R + R2:
                area -= 2 * np.pi * R * (R - (d * d + R * R - R2 * R2) / (2 * d))
        area -= 2 * np.pi * R * max(0.0, R - (c[2] - zb))
        total += area
    return total


MEASURED_CLUSTER = {28: -0.149, 42: -0.094, 63: -0.049}      # detected / exact - 1


def test_detected_area_of_the_powder_cluster():
    """powder-cluster's seven fused spheres above the substrate at r / dx = 4.2, 6.3, 9.5: the
    error is mostly the lattice's body, not the estimator (with the exact normals it is -15.1 /
    -8.7 / -4.2 %): the crevices at the necks and the substrate contacts narrower than a cell are
    filled or empty, so their surface is missing; it falls as the crevices are resolved (-2.6 % at
    105 per side).  The substrate's top is flat and exact."""
    errs = []
    for n in (28, 42, 63):
        s = load_scene("powder-cluster", [f"particles.per_side={n}", "surface_loss.h=100", "laser.enabled=false"])
        term = _term(s)
        p, c = _rows_cells(s, term)
        zb = base_top(s)
        up = c[:, 2] > zb
        exact = _union_area_above(s.packing.centres, s.packing.solid_radii, zb)
        err = term.area[up].sum() / exact - 1
        assert err == pytest.approx(MEASURED_CLUSTER[n], abs=0.005)
        lx, ly, _ = s.body_size
        assert term.area[~up].sum() == pytest.approx(_flat_top_area(p, zb, lx, ly), rel=1e-12)
        errs.append(abs(err))
    assert errs[2] < errs[1] < errs[0]


@pytest.mark.parametrize("n", [11, 23])
def test_flat_faces_exactly(n):
    """The cuboid: "faces" counts the chosen faces, "detect" every free face (a Dirichlet face is
    not free), both exactly, with no detection needed."""
    lx, ly = 1e-4, 1e-4
    s = load_scene("neumann-cuboid", [f"particles.per_side={n}", "surface_loss.h=100", ALL_FACES])
    lz = s.body_size[2]
    whole = 2 * (lx * ly + lx * lz + ly * lz)
    assert _term(s).total_area == pytest.approx(whole, rel=1e-12)
    s = load_scene("neumann-cuboid", [f"particles.per_side={n}", "surface_loss.h=100", "surface_loss.area='detect'"])
    assert "surface" not in SurfaceLoss().needs(s)
    assert _term(s).total_area == pytest.approx(whole, rel=1e-12)
    s = load_scene("neumann-cuboid", [f"particles.per_side={n}", "surface_loss.h=100"])
    assert _term(s).total_area == pytest.approx(lx * ly, rel=1e-12)                 # default: zmax
    s = load_scene("static-cuboid", [f"particles.per_side={n}", "surface_loss.h=100", "surface_loss.area='detect'"])
    assert _term(s).total_area == pytest.approx(lx * ly, rel=1e-12)                 # sides and bottom held


def test_detected_loss_on_the_hemisphere_identical_on_1_and_2_ranks(tmp_path):
    """Convection and radiation on the hemisphere's whole surface (area "auto" = detect), laser on,
    the body at 1000 K losing to an ambient at 300 K: the audit closes and the run does not depend
    on the rank count (the areas use the detected set of every rank)."""
    runs = []
    for ranks in (1, 2):
        out = tmp_path / f"r{ranks}"
        run_cli(["hemisphere", "--set", "particles.per_side=19", "--set", "surface_loss.h=2000",
                 "--set", "surface_loss.emissivity=0.9", "--set", "material.T0=1000",
                 "--set", "surface_loss.temperature=-700", "--set", "run.end_tau=0.4",
                 "--set", "run.output_every_tau=0.2",
                 "--no-fields", "--quiet", "--out", out], ranks=ranks, check=0)
        runs.append(read_run(out))
    (s1, f1), (s2, f2) = runs
    assert "surface_loss (convection + radiation, detect)" in s1["effects"] and "surface_detection" in s1["effects"]
    assert s1["energy"]["relative_imbalance"] < 1e-12
    assert s1["energy"]["terms_J"]["surface_loss"] < -5 * s1["energy"]["deposited_J"]
    assert np.abs(f1["T"] - f2["T"]).max() <= 1e-12 * np.abs(f1["T"]).max()


def test_term_law_and_jacobian():
    """The term alone: with r = 0 it is the bare law -eps sigma A ((T0 + T)^4 - T_inf^4) with
    Jacobian -4 eps sigma A (T0 + T)^3 (+ convection); with the half cell its power is the law at
    the surface temperature and its Jacobian matches a central difference."""
    T0, rise, area = 500.0, np.array([0.0, 100.0, 1500.0, -200.0]), np.full(4, 2e-10)
    bare = SurfaceExchange(np.arange(4), area, np.zeros(4), h=50.0, emissivity=0.7, T0=T0, ambient_rise=-200.0,
                           max_temperature=5000.0)
    out, jac = np.zeros(4), np.zeros(4)
    bare.add(0.0, rise, out)
    bare.add_jacobian(0.0, rise, jac)
    T, Tinf = T0 + rise, 300.0
    assert out == pytest.approx(-area * (50.0 * (T - Tinf) + 0.7 * SIGMA * (T ** 4 - Tinf ** 4)), rel=1e-13)
    assert jac == pytest.approx(-area * (50.0 + 4 * 0.7 * SIGMA * T ** 3), rel=1e-13)
    assert bare.power(0.0, rise) == pytest.approx(out.sum(), rel=1e-15)
    r = np.full(4, 2e-4)
    term = SurfaceExchange(np.arange(4), area, r, h=50.0, emissivity=0.7, T0=T0, ambient_rise=-200.0,
                           max_temperature=5000.0)
    p, dp = term._solve(rise)
    Ts = T + r * p / area                                  # T_s = T_a - r q
    assert -p / area == pytest.approx(50.0 * (Ts - Tinf) + 0.7 * SIGMA * (Ts ** 4 - Tinf ** 4), rel=1e-12)
    fd = (SurfaceExchange(np.arange(4), area, r, h=50.0, emissivity=0.7, T0=T0, ambient_rise=-200.0,
                          max_temperature=5000.0)._solve(rise + 1e-3)[0]
          - SurfaceExchange(np.arange(4), area, r, h=50.0, emissivity=0.7, T0=T0, ambient_rise=-200.0,
                            max_temperature=5000.0)._solve(rise - 1e-3)[0]) / 2e-3
    assert dp == pytest.approx(fd, rel=1e-6)
    # the rate bound: the Jacobian at max_temperature over m c, and the bound holds below it
    cap = np.full(4, 1e-9)
    q1 = 50.0 + 4 * 0.7 * SIGMA * 5000.0 ** 3
    assert term.rate_bound(cap) == pytest.approx(2e-10 * q1 / (1 + 2e-4 * q1) / 1e-9, rel=1e-13)
    assert np.all(-dp / cap <= term.rate_bound(cap))


@pytest.mark.parametrize("setting,needle", [
    (["geometry.shape='hemisphere'", "geometry.size=[1.2e-4,1.2e-4,2e-5]", "surface_loss.area='faces'"], "flat faces"),
    (["boundary.dirichlet=['zmax']"], "surface_loss.faces"),
    (["surface_loss.emissivity=1.5"], "surface_loss.emissivity"),
    (["surface_loss.emissivity=0.5", "surface_loss.temperature=-400"], "below absolute zero"),
    (["surface_loss.emissivity=0.5", "surface_loss.max_temperature=250"], "surface_loss.max_temperature"),
    (["surface_loss.area='curved'"], "surface_loss.area")])
def test_unsupported_loss_is_refused(tmp_path, setting, needle):
    args = ["neumann-cuboid", "--set", "laser.enabled=false", "--set", "surface_loss.h=100", "--quiet",
            "--out", tmp_path / "x"]
    for item in setting:
        args += ["--set", item]
    proc = run_cli(args)
    assert proc.returncode == 2 and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
