"""The exact-geometry absorbed power (sphpetsc.absorption), checked against closed forms,
independent brute-force quadratures written here, the FEM reference's own figure, and the SPH
deposition (the acceptance figure, issue 11 point 4)."""
import math

import numpy as np
import pytest
from mpi4py import MPI
from scipy import integrate, optimize, stats
from scipy.special import erf

from reference_fem.source import absorbed_power as fem_absorbed_power
from sphpetsc.absorption import absorbed_energy, absorbed_power, exact_geometry
from sphpetsc.geometry import base_top, build_particles
from sphpetsc.partition import make_layout
from sphpetsc.problem import build_problem
from sphpetsc.scene import load_scene

DT = 5e-7


# ---------------------------------------------------------------------------------------------
# Independent references, written from SPEC 2 and the body's definition (not from absorption.py).

def _radius(las, d):
    if las.radius != "caustic":
        return las.w0 + 0.0 * d
    return las.w0 * np.sqrt(1.0 + ((d - las.waist_depth) / las.rayleigh_length) ** 2)


def _chord(scene, x, y):
    """Material length along the -z ray through (x, y): the ball above the base top, then the base."""
    lz = scene.body_size[2]
    if scene.geometry.shape == "cuboid":
        return lz + 0.0 * x
    r, zb = scene.geometry.radius, base_top(scene)
    s2 = r * r - x * x - y * y
    sq = np.sqrt(np.maximum(s2, 0.0))
    ball = np.maximum((-r + sq) - np.maximum(zb, -r - sq), 0.0)      # [z_bottom, z_top] above zb
    return lz + np.where(s2 > 0, ball, 0.0)


def _grid_ray_sum(scene, n, t=0.0):
    """Midpoint rule on an n x n grid of rays over the top rectangle; along each ray the depth
    integral of the source (Gauss-Legendre on [0, L]).  Converges like ~h^1.5 (the chord's
    square root at the rim)."""
    las = scene.laser
    lx, ly, _ = scene.body_size
    xc, yc = scene.path.centre(t)
    x = -lx / 2 + (np.arange(n) + 0.5) * lx / n
    y = -ly / 2 + (np.arange(n) + 0.5) * ly / n
    gx, gw = np.polynomial.legendre.leggauss(16)
    total = 0.0
    for rows in np.array_split(np.arange(n), max(1, n // 200)):
        X, Y = np.meshgrid(x[rows], y, indexing="ij")
        L = _chord(scene, X, Y)
        r2 = (X - xc) ** 2 + (Y - yc) ** 2
        if las.radius != "caustic":
            f = np.exp(-r2 / las.w0 ** 2) / (math.pi * las.w0 ** 2) * -np.expm1(-las.alpha * L)
        else:
            f = 0.0
            for a, b in ((0.0, 0.2), (0.2, 1.0)):                    # fractions of the chord
                for xg, wg in zip(gx, gw):
                    d = L * (a + (b - a) * (xg + 1) / 2)
                    w = _radius(las, d)
                    q = las.alpha * np.exp(-las.alpha * d - r2 / w ** 2) / (math.pi * w * w)
                    f = f + wg * (b - a) / 2 * L * q
        total += f.sum() * (lx / n) * (ly / n)
    return las.eta * las.power * total


def _depth_form_quad(scene, t=0.0):
    """eta P int alpha e^{-alpha d} M(d) dd by adaptive QUADPACK; M from erf on the rectangle and,
    below the base's thickness, from the non-central chi-square law on the disk of rays longer
    than d (its radius found by root finding on _chord)."""
    las = scene.laser
    lx, ly, lz = scene.body_size
    xc, yc = (float(v) for v in scene.path.centre(t))

    def rect(d):
        w = float(_radius(las, d))
        return 0.25 * ((erf((lx / 2 - xc) / w) + erf((lx / 2 + xc) / w))
                       * (erf((ly / 2 - yc) / w) + erf((ly / 2 + yc) / w)))

    def disk(d):
        r = scene.geometry.radius
        if d >= _chord(scene, 0.0, 0.0):
            return 0.0
        rho = optimize.brentq(lambda q: _chord(scene, q, 0.0) - d, 0.0, r, xtol=1e-16 * r, rtol=1e-15)
        w = float(_radius(las, d))
        # under exp(-|X - c|^2 / w^2), 2 |X|^2 / w^2 is chi-square: 2 dof, non-centrality 2 |c|^2 / w^2
        return stats.ncx2.cdf(2 * rho ** 2 / w ** 2, 2, 2 * (xc ** 2 + yc ** 2) / w ** 2)

    q = dict(epsabs=0.0, epsrel=1e-13, limit=400)
    total = integrate.quad(lambda d: las.alpha * math.exp(-las.alpha * d) * rect(d), 0.0, lz, **q)[0]
    if scene.geometry.shape == "hemisphere":
        gap = -scene.geometry.radius - base_top(scene)
        kinks = [lz + 2 * gap] if gap > 0 else None                  # the air gap begins
        total += integrate.quad(lambda d: las.alpha * math.exp(-las.alpha * d) * disk(d), lz,
                                float(_chord(scene, 0.0, 0.0)), points=kinks, **q)[0]
    return las.eta * las.power * total


def _hemi(*overrides):
    return load_scene("hemisphere", ["particles.per_side=24", *overrides])


# ---------------------------------------------------------------------------------------------
# Cuboid

@pytest.mark.parametrize("overrides", [[], ["laser.eta=0.4", "laser.y0=3e-5"], ["laser.x0=4.2e-5"],
                                       ["laser.alpha=2e4", "geometry.size=[1e-4, 8e-5, 3e-5]"]])
def test_cuboid_constant_radius_is_the_closed_form(overrides):
    s = load_scene("static-cuboid", overrides)
    las, (lx, ly, lz) = s.laser, s.body_size
    fx = 0.5 * (erf((lx / 2 - las.x0) / las.w0) + erf((lx / 2 + las.x0) / las.w0))
    fy = 0.5 * (erf((ly / 2 - las.y0) / las.w0) + erf((ly / 2 + las.y0) / las.w0))
    exact = las.eta * las.power * fx * fy * -math.expm1(-las.alpha * lz)
    assert absorbed_power(s, 0.0, DT) == pytest.approx(exact, rel=1e-13)
    assert absorbed_energy(s, 3 * DT) == pytest.approx(3 * DT * exact, rel=1e-13)


def _gl(a, b, n_panels, n=12):
    x, w = np.polynomial.legendre.leggauss(n)
    e = np.linspace(a, b, n_panels + 1)
    mid, half = (e[:-1] + e[1:]) / 2, np.diff(e) / 2
    return (mid[:, None] + half[:, None] * x).ravel(), (half[:, None] * w).ravel()


def _cuboid_brute_force(scene, t0, t1, n_time):
    """Q of SPEC 2 summed on a tensor Gauss-Legendre grid in (t, d, x, y), panels of 1 w0 and
    1/alpha: the separation into erf factors is not used.  x is cut 9 w(d) from the spot's path
    (exp(-81) of the beam lies beyond)."""
    las, (lx, ly, lz) = scene.laser, scene.body_size
    tt, wt = _gl(t0, t1, 1, n_time)
    d, wd = _gl(0.0, lz, math.ceil(las.alpha * lz))
    path_x = scene.path.centre(tt)[0]
    w_max = float(np.max(_radius(las, d)))
    xa, xb = max(-lx / 2, path_x.min() - 9 * w_max), min(lx / 2, path_x.max() + 9 * w_max)
    x, wx = _gl(xa, xb, math.ceil((xb - xa) / las.w0))
    y, wy = _gl(-ly / 2, ly / 2, math.ceil(ly / las.w0))
    total = 0.0
    for t, wti in zip(tt, wt):
        xc, yc = scene.path.centre(t)
        for di, wdi in zip(d, wd):
            w = float(_radius(las, di))
            q = (las.alpha / (math.pi * w * w) * math.exp(-las.alpha * di)
                 * np.exp(-((x[:, None] - xc) ** 2 + (y[None, :] - yc) ** 2) / w ** 2))
            total += wti * wdi * (wx @ q @ wy)
    return las.eta * las.power * total / (t1 - t0)


@pytest.mark.parametrize("case,overrides,steps,n_time", [
    ("caustic-cuboid", [], 1, 1),
    ("caustic-cuboid", ["laser.waist_depth=2e-5", "laser.x0=3.5e-5", "laser.wavelength=3e-5"], 1, 1),
    ("moving-cuboid", ["laser.nu=25"], 1, 4),
    # near the end of the body (within 2 w0 of it) over 40 steps (2 w0 of travel): the average
    # over time matters
    ("moving-cuboid", ["laser.nu=25", "laser.x0=1.6e-4", "laser.radius='caustic'",
                       "run.end_tau=0.1", "run.output_every_tau=0.1"], 40, 16)])
def test_cuboid_caustic_and_moving_against_brute_force(case, overrides, steps, n_time):
    s = load_scene(case, overrides)
    brute = _cuboid_brute_force(s, 0.0, steps * DT, n_time)
    assert absorbed_power(s, 0.0, steps * DT) == pytest.approx(brute, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Hemisphere.  alpha = 3e4 (the paper's 2e5 / 6.7) lets the beam reach the base, so the chord's
# geometry matters to the absorbed power at the per cent level rather than at 1e-7.

LOW = "laser.alpha=3e4"
RIM = "laser.x0=4.5e-5"          # the spot half a w0 inside the rim: the rim's square root matters


@pytest.mark.parametrize("overrides", [[LOW], [LOW, RIM], [LOW, "laser.radius='caustic'"],
                                       [LOW, RIM, "laser.radius='caustic'", "laser.y0=-1e-5"]])
def test_hemisphere_matches_the_fem_reference_where_its_base_top_is_the_equator(overrides):
    # reference_fem.source puts the base top at the equator z = -R; base_top(scene) is -R exactly
    # when R / dx is whole: per_side 24 (R = 10 dx).  On the default alpha = 2e5 its 64-node rule
    # in u = 1 - exp(-alpha d) misses the dome's deepest rays: 2.1e-7 (w0) / 7.3e-7 (caustic) high
    # there, measured (3000 nodes: 1e-15).  At the default per_side 37 the lattice's base top is
    # 0.42 dx above the equator: the FEM's body absorbs 1.9e-7 more (5.5e-3 at alpha = 3e4).
    s = _hemi(*overrides)
    assert base_top(s) == -s.geometry.radius
    assert absorbed_power(s, 0.0, 0.0) == pytest.approx(fem_absorbed_power(s, 0.0), rel=1e-12)


# radius 10.7 dx: the base top lies 0.3 dx below the equator (an air gap at the rim);
# 10.3 dx: 0.3 dx above it (the ball's footprint above the base shrinks); 10 dx: at it.
RADII = ["geometry.radius=5.35e-5", "geometry.radius=5.15e-5", "geometry.radius=5e-5"]


@pytest.mark.parametrize("radius", RADII)
@pytest.mark.parametrize("overrides", [[LOW], [LOW, RIM], [], [RIM, "laser.y0=1e-5"],
                                       [LOW, "laser.radius='caustic'"],
                                       [LOW, RIM, "laser.radius='caustic'", "laser.waist_depth=3e-5"]])
def test_hemisphere_against_depth_form_quadpack(radius, overrides):
    s = _hemi(radius, *overrides)
    assert absorbed_power(s, 0.0, 0.0) == pytest.approx(_depth_form_quad(s), rel=1e-12)


@pytest.mark.parametrize("overrides,tol", [
    # The grid's own error at n = 600, 1200, 2400, measured: with the rim under the beam
    # -3.4e-5, +5.2e-6, +1.4e-6 (constant; caustic -3.0e-5, +4.6e-6, +1.3e-6), the ~n^-1.5 of the
    # chord's square root; on the axis (rim at 5 w0) 2e-16 and 3e-13 at n = 1200.  Tolerance: 3x.
    ([LOW], 1e-12), ([LOW, RIM], 1.5e-5), ([LOW, "laser.radius='caustic'"], 1e-12),
    ([LOW, RIM, "laser.radius='caustic'"], 1.5e-5)])
def test_hemisphere_against_a_fine_ray_grid(overrides, tol):
    # ray by ray (each ray's own depth integral), against the module's depth form for the caustic
    s = _hemi(RADII[0], *overrides)
    assert absorbed_power(s, 0.0, 0.0) == pytest.approx(_grid_ray_sum(s, 1200), rel=tol)


def test_caustic_with_an_infinite_rayleigh_length_is_the_constant_radius():
    # the depth form (caustic) and the ray form (constant radius) are separate code paths
    s_const = _hemi(RADII[0], LOW, RIM)
    s_caustic = _hemi(RADII[0], LOW, RIM, "laser.radius='caustic'", "laser.wavelength=1e-15")
    assert absorbed_power(s_caustic, 0, 0) == pytest.approx(absorbed_power(s_const, 0, 0), rel=1e-12)


@pytest.mark.parametrize("radius", ["constant", "caustic"])
def test_moving_spot_is_the_time_average(radius):
    # nu = 25 (1 m/s) over 100 steps: the spot crosses the dome's rim and ends on the base's edge,
    # 5 w0 of travel (one 8-node rule over the window would be 1e-6 off)
    s = _hemi(LOW, "laser.nu=25", "laser.x0=1e-5", f"laser.radius='{radius}'",
              "run.end_tau=0.2", "run.output_every_tau=0.2")
    t1 = 100 * DT
    inst = integrate.quad(lambda t: absorbed_power(s, t, t), 0.0, t1, epsabs=0, epsrel=1e-13,
                          limit=200)[0]
    assert absorbed_power(s, 0.0, t1) == pytest.approx(inst / t1, rel=1e-12)
    assert absorbed_energy(s, t1) == pytest.approx(inst, rel=1e-12)
    assert absorbed_power(s, t1, t1) < 0.6 * absorbed_power(s, 0.0, 0.0)   # half the beam misses


def test_only_the_known_bodies():
    tilted = load_scene("static-cuboid", ["laser.direction=[0.3, 0, -1]", "laser.depth='detect'"])
    assert exact_geometry(load_scene("hemisphere")) and exact_geometry(load_scene("static-cuboid"))
    assert not exact_geometry(tilted)
    with pytest.raises(ValueError, match="beam along -z"):
        absorbed_power(tilted, 0.0, DT)
    with pytest.raises(ValueError, match="before"):
        absorbed_power(load_scene("moving-cuboid"), DT, 0.0)


# ---------------------------------------------------------------------------------------------
# The acceptance figure: the SPH deposition against the exact body.

def _sph_deposited(scene, t1=DT):
    """Total power [W] the solver's laser term puts into the lattice over [0, t1], the problem
    built as the solver builds it (one rank)."""
    particles = build_particles(scene)
    layout = make_layout(particles, 1, 0)
    problem = build_problem(scene, particles, layout, MPI.COMM_WORLD)
    out = np.empty(layout.n_local)
    total = problem.get("term:laser").fill(0.0, t1, out)
    assert total == pytest.approx(out.sum(), rel=1e-14)
    return total, particles


@pytest.mark.parametrize("case,overrides,steps", [
    ("static-cuboid", [], 1), ("neumann-cuboid", [], 1), ("caustic-cuboid", [], 1),
    ("moving-cuboid", ["laser.nu=25", "particles.per_side=15"], 1),
    # the spot 1 w0 from the end of the body, 10 steps (0.5 w0): the time average matters
    ("moving-cuboid", ["laser.nu=25", "particles.per_side=15", "laser.x0=1.7e-4", "run.end_tau=0.1",
                       "run.output_every_tau=0.1"], 10),
    ("static-cuboid", ["particles.per_side=15", "laser.depth='detect'", "laser.alpha=2e4"], 1)])
def test_cuboid_deposition_is_exact(case, overrides, steps):
    # the cuboid's cells tile the exact body, column by column: only round-off is left
    # (measured 1e-15; 2.5e-14 for the spot near the end, where the deposition's own time rule acts)
    s = load_scene(case, overrides)
    deposited, _ = _sph_deposited(s, steps * DT)
    assert deposited == pytest.approx(absorbed_power(s, 0.0, steps * DT), rel=1e-12)


# Measured deposited / exact - 1 of the built-in hemisphere (12 w0 base, R = 5 w0), one step;
# the same to all digits at h_ratio 2.5 and 1.5 (the column totals depend only on which cells the
# beam reaches, here all of them):
#   per_side               19         25         37         61
#   alpha 2e5, w0       +2.6e-8    +8.4e-8    +2.4e-8    +2.1e-8
#   alpha 2e5, caustic  -1.1e-7    -2.6e-8    -5.7e-8
#   alpha 3e4, w0       +2.1e-3    +2.8e-3    +1.1e-3
# At alpha = 2e5 only ~1e-6 of the beam crosses the body (alpha L >= 14 on the axis), so the
# figure is bounded by that: it is the lattice's transmitted power that differs, by -8 %, -12 %,
# -3 %, -2.3 %.  Tolerances: about twice the largest measured value.
HEMI_TOL = {"w0": 2e-7, "caustic": 3e-7, "low": 6e-3}


@pytest.mark.parametrize("per_side,h_ratio", [(19, 2.5), (19, 1.5), (25, 1.5)])
def test_hemisphere_deposition_against_the_exact_body(per_side, h_ratio):
    s = load_scene("hemisphere", [f"particles.per_side={per_side}", f"sph.h_ratio={h_ratio}"])
    deposited, _ = _sph_deposited(s)
    assert deposited == pytest.approx(absorbed_power(s, 0.0, DT), rel=HEMI_TOL["w0"])


@pytest.mark.parametrize("per_side,kind,overrides", [
    (19, "caustic", ["laser.radius='caustic'"]), (19, "low", [LOW]), (25, "low", [LOW]),
    (19, "low", [LOW, "laser.radius='caustic'"])])
def test_hemisphere_deposition_caustic_and_weakly_absorbed(per_side, kind, overrides):
    # h_ratio 1.5: the cheaper pair search; the totals do not depend on h (above)
    s = load_scene("hemisphere", [f"particles.per_side={per_side}", "sph.h_ratio=1.5", *overrides])
    deposited, _ = _sph_deposited(s)
    assert deposited == pytest.approx(absorbed_power(s, 0.0, DT), rel=HEMI_TOL[kind])


def _lattice_columns(scene, particles):
    """eta P sum over the lattice's beam columns of g (1 - exp(-alpha n dx)): n the column's cells,
    g the Gaussian sampled at the column's centre, normalised per axis so that the samples over the
    lattice sum to the beam's exact share of it (the point deposition's definition, laser.py)."""
    las, dx = scene.laser, scene.dx
    lx, ly, _ = scene.body_size
    cell = particles.cell[:particles.n_solid]
    ij = np.round((cell[:, :2] + [lx / 2, ly / 2]) / dx - 0.5).astype(np.int64)
    col, n_cells = np.unique(ij, axis=0, return_counts=True)

    def samples(n, half, c):
        u = (np.arange(n) + 0.5) * dx - half
        g = np.exp(-((u - c) / las.w0) ** 2)
        return g * 0.5 * (erf((half - c) / las.w0) + erf((half + c) / las.w0)) / g.sum()

    gx = samples(round(lx / dx), lx / 2, las.x0)
    gy = samples(round(ly / dx), ly / 2, las.y0)
    g = gx[col[:, 0]] * gy[col[:, 1]]
    return las.eta * las.power * float(np.sum(g * -np.expm1(-las.alpha * n_cells * dx)))


@pytest.mark.parametrize("overrides", [[LOW], [LOW, "laser.x0=2e-5"], []])
def test_the_whole_difference_is_the_terraced_body(overrides):
    # The column normalisation makes each column's total that of its stack of cells from the top,
    # so the deposited power is the lattice body's: the terraced dome (cells whose centres lie in
    # the sphere) on the base, the Gaussian point-sampled per column.  What differs from the exact
    # body is the power each crosses through its chords, not the detected depths.
    s = load_scene("hemisphere", ["particles.per_side=25", "sph.h_ratio=1.5", *overrides])
    deposited, particles = _sph_deposited(s)
    assert deposited == pytest.approx(_lattice_columns(s, particles), rel=1e-12)
    assert abs(deposited / absorbed_power(s, 0.0, DT) - 1) > 1e-9      # not self-referential


@pytest.mark.parametrize("case,overrides", [
    ("hemisphere", ["particles.per_side=24"]),                                # measured -4.7e-4
    ("static-cuboid", ["particles.per_side=16", "laser.depth='detect'", "laser.alpha=2e4"])])   # -59 %
def test_even_lattices_with_a_detected_depth(case, overrides):
    """Column centres at half-integer multiples of dx once rounded half-to-even, merging
    neighbouring columns (361 keys for 576 columns at per_side 24): -4.7e-4 and -59 % before."""
    s = load_scene(case, ["sph.h_ratio=1.5", *overrides])
    deposited, _ = _sph_deposited(s)
    assert deposited == pytest.approx(absorbed_power(s, 0.0, DT), rel=HEMI_TOL["w0"])
