"""sphpetsc.absorption_spheres: the exact ray-by-ray absorbed power of spheres on a substrate box,
checked against closed forms, one-dimensional quadratures written here, a brute-force ray grid,
its own convergence, and sphpetsc.absorption's hemisphere on its base."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import integrate
from scipy.special import erf, i0e

from sphpetsc import absorption
from sphpetsc.absorption_spheres import (DEFAULT_RAYS, Beam, absorbed_fraction, absorbed_power,
                                         chord_lengths, substrate_of, time_nodes)
from sphpetsc.geometry import base_top
from sphpetsc.path import ScanPath, Segment
from sphpetsc.scene import load_scene

INF = math.inf
QUAD = dict(epsabs=0.0, epsrel=1e-13, limit=500)


def _static(power, x=0.0, y=0.0, t_end=1e-3):
    return ScanPath.linear_pass(x, y, 0.0, t_end, power)


def _union(intervals):
    """Length of the union of intervals, by the textbook sweep (one ray)."""
    total, reach = 0.0, -math.inf
    for a, b in sorted(intervals):
        if b > reach:
            total += b - max(a, reach)
            reach = b
    return total


def _ray_union(x, y, centres, radii, box):
    iv = []
    for (cx, cy, cz), r in zip(centres, radii):
        d2 = (x - cx) ** 2 + (y - cy) ** 2
        if d2 < r * r:
            s = math.sqrt(r * r - d2)
            iv.append((cz - s, cz + s))
    if box is not None and box[0] <= x <= box[1] and box[2] <= y <= box[3]:
        iv.append((box[4], box[5]))
    return _union(iv)


def _disk_mass(w0, d, radius, weight=lambda rho: 1.0):
    """int over the disk |x - c| < radius of the unit Gaussian (radius w0) centred at distance d
    from c, times weight(rho): the angle in closed form (Bessel I0)."""
    def f(rho):
        return (2 * rho / w0 ** 2 * math.exp(-(rho - d) ** 2 / w0 ** 2) * i0e(2 * rho * d / w0 ** 2)
                * weight(rho))
    return integrate.quad(f, 0.0, radius, **QUAD)[0]


def _cluster(r=2e-5, neck=0.05, h=2e-5, half=7e-5):
    """The powder-cluster case (cases/powder-cluster.toml): seven spheres of contact radius r, one
    at the origin and six in a hexagon (centre distance 2r), resting on the substrate (top at
    z = -2r), solid radii (1 + neck) r: necks between neighbours, each sunk neck * r into the box."""
    ang = np.arange(6) * np.pi / 3
    centres = np.vstack([[0.0, 0.0, -r], np.column_stack([2 * r * np.cos(ang), 2 * r * np.sin(ang),
                                                          np.full(6, -r)])])
    return centres, np.full(7, r * (1 + neck)), (-half, half, -half, half, -2 * r - h, -2 * r)


# ---------------------------------------------------------------------------------------------
# (1) chords

def test_chord_of_one_sphere_is_exact():
    rng = np.random.default_rng(0)
    c, r = np.array([[1e-5, -2e-5, 3e-5]]), np.array([2.5e-5])
    x = rng.uniform(-3e-5, 5e-5, (40, 50))
    y = rng.uniform(-6e-5, 2e-5, (40, 50))
    rho2 = (x - c[0, 0]) ** 2 + (y - c[0, 1]) ** 2
    expect = np.where(rho2 < r[0] ** 2, 2 * np.sqrt(np.maximum(r[0] ** 2 - rho2, 0.0)), 0.0)
    got = chord_lengths(x, y, c, r)
    assert got.shape == x.shape
    assert np.array_equal(got, expect)              # an isolated interval counts its own 2 s exactly
    assert chord_lengths(c[0, 0], c[0, 1], c, r) == 2 * r[0]


@pytest.mark.parametrize("c2,r2", [
    ((1.2, 0.0, 0.0), 1.0),          # side by side at one height: a neck, the intervals nested
    ((0.5, 0.3, 1.1), 0.8),          # higher and to the side: partly overlapping intervals
    ((0.2, -0.1, 0.1), 0.3),         # inside the first: counted once, adds nothing
    ((0.3, 0.2, 2.5), 0.9)])         # above, apart: the ray crosses a gap between them
def test_chord_of_two_spheres_counts_the_overlap_once(c2, r2):
    centres, radii = np.array([(0.0, 0.0, 0.0), c2]), np.array([1.0, r2])
    x, y = np.meshgrid(np.linspace(-1.1, 2.3, 61), np.linspace(-1.2, 1.2, 47))
    s = [np.sqrt(np.maximum(r * r - ((x - c[0]) ** 2 + (y - c[1]) ** 2), 0.0))
         for c, r in zip(centres, radii)]
    (a1, b1), (a2, b2) = [(c[2] - si, c[2] + si) for c, si in zip(centres, s)]
    overlap = np.maximum(0.0, np.minimum(b1, b2) - np.maximum(a1, a2))
    expect = (b1 - a1) + (b2 - a2) - overlap          # two intervals: sum minus their overlap
    assert np.allclose(chord_lengths(x, y, centres, radii), expect, rtol=0, atol=1e-14)
    assert overlap.max() > 0 or c2[2] > 2                # the configurations do overlap (or not)


def test_chord_of_a_sphere_resting_on_and_sunk_in_the_box():
    box = (-2.0, 2.0, -1.5, 1.5, -0.7, 0.0)
    x, y = np.meshgrid(np.linspace(-2.6, 2.6, 53), np.linspace(-1.9, 1.9, 39))
    over = (np.abs(x) <= 2) & (np.abs(y) <= 1.5)
    for cz, r in ((1.0, 1.0), (0.6, 1.0), (1.4, 1.0)):    # resting, sunk 0.4, floating 0.4 above
        c = np.array([[1.5, 0.2, cz]])                    # overhangs the box's x-edge
        s = np.sqrt(np.maximum(r * r - ((x - 1.5) ** 2 + (y - 0.2) ** 2), 0.0))
        ball = np.where(s > 0, 2 * s, 0.0)
        lo = np.where(s > 0, cz - s, np.inf)
        sunk = np.maximum(0.0, np.minimum(0.0, cz + s) - np.maximum(-0.7, lo))
        expect = np.where(over, 0.7 + ball - sunk, ball)
        assert np.allclose(chord_lengths(x, y, c, [r], box), expect, rtol=0, atol=1e-14)
    # resting: no overlap at all, the chord is the box's plus the sphere's
    assert chord_lengths(1.5, 0.2, [[1.5, 0.2, 1.0]], [1.0], box) == pytest.approx(2.7, abs=1e-15)


def test_chords_of_a_random_bed_against_a_per_ray_sweep():
    rng = np.random.default_rng(4)
    centres = rng.uniform([-4, -4, -0.5], [4, 4, 2.5], (150, 3))
    radii = rng.uniform(0.2, 1.0, 150)
    box = (-3.0, 3.5, -4.0, 2.0, -1.5, 0.0)
    x, y = rng.uniform(-5, 5, 4000), rng.uniform(-5, 5, 4000)
    expect = np.array([_ray_union(a, b, centres, radii, box) for a, b in zip(x, y)])
    assert np.allclose(chord_lengths(x, y, centres, radii, box), expect, rtol=0, atol=1e-14)
    assert np.count_nonzero(expect > 0.7) > 1000       # many rays cross several solids


def test_chords_scale_to_a_thousand_spheres_and_a_million_rays():
    rng = np.random.default_rng(5)
    centres = rng.uniform([0, 0, 0], [30, 30, 2], (1000, 3))
    radii = rng.uniform(0.5, 1.0, 1000)
    x, y = rng.uniform(0, 30, 10 ** 6), rng.uniform(0, 30, 10 ** 6)
    got = chord_lengths(x, y, centres, radii, (0, 30, 0, 30, -2, 0))
    k = rng.choice(10 ** 6, 300, replace=False)
    expect = [_ray_union(x[i], y[i], centres, radii, (0, 30, 0, 30, -2, 0)) for i in k]
    assert np.allclose(got[k], expect, rtol=0, atol=1e-13)
    # its time (within 10 s) is benchmarks.performance.time_limits' chords


# ---------------------------------------------------------------------------------------------
# (2) an opaque sphere under a wide beam: its projected area

@pytest.mark.parametrize("d", [0.0, 7.0, 23.0])
def test_wide_beam_on_an_opaque_sphere_absorbs_the_intensity_times_the_projected_area(d):
    r, w0, power, eta = 1.0, 20.0, 3.0, 0.7            # the sphere at distance d from the beam axis
    centres = np.array([[d, 0.0, 5.0]])
    got = absorbed_power((centres, [r]), None, [Beam(eta, w0, INF, _static(power))], 0.0, 1e-4)
    exact = eta * power * _disk_mass(w0, d, r)
    assert got == pytest.approx(exact, rel=1e-12)
    if d == 0:
        assert got == pytest.approx(eta * power * -math.expm1(-r * r / w0 ** 2), rel=1e-13)
    intensity = eta * power / (math.pi * w0 ** 2) * math.exp(-d * d / w0 ** 2)
    area = intensity * math.pi * r * r
    # the Gaussian's curvature over the disk: mean = value (1 + r^2/8 lap G / G) + O(r^4 / w0^4)
    curvature = r * r / 8 * (4 * d * d / w0 ** 4 - 4 / w0 ** 2)
    assert abs(got / area - 1) < 2 * abs(curvature) + 1e-12
    assert got / (area * (1 + curvature)) == pytest.approx(1.0, abs=3 * (r / w0) ** 4)


# ---------------------------------------------------------------------------------------------
# (3) a narrow beam on a sphere: absorbed, or through the sphere into the substrate

def test_narrow_beam_on_a_sphere_strongly_absorbed():
    r, h = 2e-5, 2e-5
    box = (-1e-4, 1e-4, -1e-4, 1e-4, -h, 0.0)
    f = absorbed_fraction(0.0, 0.0, r / 20, 50 / r, [[0.0, 0.0, r]], [r], box)
    assert f == pytest.approx(1.0, abs=1e-13)


@pytest.mark.parametrize("gap", [0.0, 0.3])            # resting on the substrate; floating above it
@pytest.mark.parametrize("w0_over_r", [0.05, 0.3])
def test_narrow_beam_passes_through_a_weakly_absorbing_sphere_into_the_substrate(gap, w0_over_r):
    r = 2e-5
    h, alpha, w0 = 1.5 * r, 0.05 / r, w0_over_r * r     # absorption length 20 R: light gets through
    box = (-1e-4, 1e-4, -1e-4, 1e-4, -h, 0.0)
    centre = [[0.0, 0.0, r * (1 + gap)]]
    f = absorbed_fraction(0.0, 0.0, w0, alpha, centre, [r], box)
    # the direct formula: L = 2 sqrt(R^2 - rho^2) + H inside the footprint (the gap counts nothing)
    inside = _disk_mass(w0, 0.0, r, lambda rho: -math.expm1(-alpha * (2 * math.sqrt(r * r - rho * rho) + h)))
    outside = math.exp(-r * r / w0 ** 2) * -math.expm1(-alpha * h)
    assert f == pytest.approx(inside + outside, rel=1e-11)
    # on the axis 1 - exp(-alpha (2R + H)); the beam's width shortens the chord by ~ rho^2 / R
    axis = -math.expm1(-alpha * (2 * r + h))
    shift = math.exp(-alpha * (2 * r + h)) * alpha * w0 ** 2 / r
    assert abs(axis - f) < 1.2 * shift and axis - f > 0.8 * shift
    no_substrate = absorbed_fraction(0.0, 0.0, w0, alpha, centre, [r], None)
    assert f - no_substrate > 0.4 * math.exp(-alpha * 2 * r) * -math.expm1(-alpha * h)


# ---------------------------------------------------------------------------------------------
# (4) convergence on the seven-sphere cluster, and a brute-force ray grid

CLUSTER_BEAMS = [(0.0, 0.0), (2e-5, 0.0), (2.6e-5, 1.8e-5), (5.2e-5, -2.2e-5)]   # centre, neck, ..., rim


@pytest.mark.parametrize("alpha", [2e4, 2e5])
def test_cluster_converges_as_the_rays_double(alpha):
    centres, radii, box = _cluster()
    w0 = 1e-5
    for xc, yc in CLUSTER_BEAMS:
        f = {n: absorbed_fraction(xc, yc, w0, alpha, centres, radii, box, rays=n) for n in (4, 8, 16, 32)}
        diffs = [abs(f[n] - f[2 * n]) / f[2 * n] for n in (4, 8, 16)]
        # measured: 3e-7 .. 3e-9, 2e-9 .. 3e-13, 4e-10 .. 1e-13
        assert diffs[2] < 1e-8                            # the default's error, estimated by doubling
        assert diffs[1] < 1e-7
        assert diffs[0] < 1e-5
        assert diffs[2] < max(diffs[0] / 4, 1e-12)        # at least halving per doubling, to round-off
    # the default's time (within 3 s) is benchmarks.performance.time_limits' cluster_absorption


def _brute_force(xc, yc, w0, alpha, centres, radii, box, n):
    """Midpoint rule on an n x n ray grid over the spheres' bounding square: each ray's
    1 - exp(-alpha L), L from chord_lengths (checked above).  Converges like ~n^-1.5 (the
    silhouettes' square roots), erratically."""
    lo = min((centres[:, :2] - radii[:, None]).min(), xc - 6 * w0)
    hi = max((centres[:, :2] + radii[:, None]).max(), xc + 6 * w0)
    step = (hi - lo) / n
    u = lo + (np.arange(n) + 0.5) * step
    total = 0.0
    for rows in np.array_split(np.arange(n), 8):
        x, y = np.meshgrid(u[rows], u, indexing="ij")
        length = chord_lengths(x, y, centres, radii, box)
        g = np.exp(-((x - xc) ** 2 + (y - yc) ** 2) / w0 ** 2) / (math.pi * w0 ** 2)
        total += float(np.sum(g * -np.expm1(-alpha * length))) * step * step
    # the box beyond the square: its exact share
    fx = 0.5 * (erf((box[1] - xc) / w0) - erf((box[0] - xc) / w0))
    fy = 0.5 * (erf((box[3] - yc) / w0) - erf((box[2] - yc) / w0))
    inner_x = 0.5 * (erf((hi - xc) / w0) - erf((lo - xc) / w0))
    inner_y = 0.5 * (erf((hi - yc) / w0) - erf((lo - yc) / w0))
    return total + (fx * fy - inner_x * inner_y) * -math.expm1(-alpha * (box[5] - box[4]))


def test_cluster_against_a_brute_force_ray_grid():
    centres, radii, box = _cluster()
    w0, alpha = 1e-5, 2e4
    for xc, yc in CLUSTER_BEAMS[:2]:
        exact = absorbed_fraction(xc, yc, w0, alpha, centres, radii, box)
        # the grid's own error at n = 800 (spacing R/67), measured: 2e-6 .. 1e-5
        assert _brute_force(xc, yc, w0, alpha, centres, radii, box, 800) == pytest.approx(exact, rel=5e-5)


# ---------------------------------------------------------------------------------------------
# (5) a sphere half sunk in a box: absorption.py's hemisphere on its base

def _hemisphere_bed(scene):
    """The ball of radius R centred at (0, 0, -R) on the base box whose top is absorption's
    base top: above the base top the union is the hemisphere's dome, below it the box."""
    r, zb = scene.geometry.radius, base_top(scene)
    lx, ly, lz = scene.body_size
    return np.array([[0.0, 0.0, -r]]), np.array([r]), (-lx / 2, lx / 2, -ly / 2, ly / 2, zb - lz, zb)


THICK = "geometry.size=[1.2e-4, 1.2e-4, 6e-5]"          # a base deep enough to hold the whole ball
LOW = "laser.alpha=3e4"                                  # light reaches the base (absorption's tests)


@pytest.mark.parametrize("overrides", [
    [LOW, THICK], [LOW, THICK, "laser.x0=4.5e-5"],
    [LOW, THICK, "laser.x0=4.5e-5", "laser.y0=-3e-5", "laser.eta=0.4"],
    # the base top 0.3 dx below the equator (an air gap at the rim) and 0.3 dx above it
    [LOW, THICK, "laser.x0=4.5e-5", "geometry.radius=5.35e-5", "particles.per_side=24"],
    [LOW, THICK, "laser.x0=4.5e-5", "geometry.radius=5.15e-5", "particles.per_side=24"]])
def test_sphere_sunk_in_a_box_is_the_hemisphere_on_its_base(overrides):
    s = load_scene("hemisphere", overrides)
    centres, radii, box = _hemisphere_bed(s)
    assert box[4] < -2 * radii[0]                         # the ball lies within the base below zb
    exact = absorption.absorbed_power(s, 0.0, 0.0)
    got = absorbed_power((centres, radii), box, zip(s.lasers, s.paths), 0.0, 0.0)
    assert got == pytest.approx(exact, rel=1e-8)                  # 2e-9 measured


def test_the_built_in_hemisphere():
    # the built-in base (2.27e-5 thick, top 0.42 dx above the equator) does not hold the ball: its
    # lowest 2.9e-5 pokes out below the base, where only light that crossed ~alpha (R + Lz) = 14.5
    # of material arrives (e^-14.5 = 5e-7 of the beam): the union absorbs that on top
    s = load_scene("hemisphere")
    centres, radii, box = _hemisphere_bed(s)
    exact = absorption.absorbed_power(s, 0.0, 0.0)
    got = absorbed_power((centres, radii), box, zip(s.lasers, s.paths), 0.0, 0.0)
    assert 0 < got / exact - 1 < 2 * math.exp(-s.laser.alpha * (radii[0] + s.body_size[2]))
    assert got / exact - 1 == pytest.approx(7.95e-7, rel=0.01)      # measured


def test_moving_spot_over_the_hemisphere_rim():
    # nu = 25 (1 m/s) over 40 steps: the spot travels 2 w0 across the rim
    s = load_scene("hemisphere", [LOW, THICK, "laser.nu=25", "laser.x0=3.5e-5",
                                  "run.end_tau=0.2", "run.output_every_tau=0.2"])
    centres, radii, box = _hemisphere_bed(s)
    t1 = 40 * 5e-7
    exact = absorption.absorbed_power(s, 0.0, t1)
    got = absorbed_power((centres, radii), box, [(s.laser.eta, s.laser.w0, s.laser.alpha, s.path)], 0.0, t1)
    assert got == pytest.approx(exact, rel=1e-8)
    assert got < 0.98 * absorption.absorbed_power(s, 0.0, 0.0)     # the rim matters


# ---------------------------------------------------------------------------------------------
# time, the packing's substrate, the column, the inputs

def _erf_integral(u):
    return u * erf(u) + math.exp(-u * u) / math.sqrt(math.pi)


def test_time_average_of_a_spot_leaving_the_box_is_the_closed_form():
    # no spheres: a spot moving along +x over the box's edge x = 0, then off, then static
    w0, alpha, v, power = 1e-5, 2e5, 1.0, 2.0
    box = (-1e-3, 0.0, -1e-3, 1e-3, -5e-5, 0.0)
    segs = [Segment(0.0, 4e-5, (-2e-5, 0.0, 0.0), (2e-5, 0.0, 0.0), power),
            Segment(4e-5, 5e-5, (2e-5, 0.0, 0.0), (2e-5, 0.0, 0.0), 0.0),       # laser off
            Segment(5e-5, 7e-5, (-1e-5, 0.0, 0.0), (-1e-5, 0.0, 0.0), 0.5 * power)]   # static
    path = ScanPath(segs)
    depth = -math.expm1(-alpha * 5e-5)
    fy = 0.5 * (erf(1e-3 / w0) - erf(-1e-3 / w0))
    # int P (1/2) (erf((0 - x(t)) / w0) - erf((-1e-3 - x(t)) / w0)) dt, x = -2e-5 + v t: the far
    # edge's erf is -1 (100 w0 away); int erf(-x(t) / w0) dt = w0 / v (E(2) - E(-2)), E' = erf
    moving = power * 0.5 * (w0 / v * (_erf_integral(2.0) - _erf_integral(-2.0)) + 4e-5)
    static = 0.5 * power * 2e-5 * 0.5 * (erf(1.0) + 1.0)
    expect = 0.9 * fy * depth * (moving + static) / 7e-5
    got = absorbed_power((np.zeros((0, 3)), []), box, [Beam(0.9, w0, alpha, path)], 0.0, 7e-5)
    assert got == pytest.approx(expect, rel=1e-12)
    times, weights = time_nodes(path, w0, 0.0, 7e-5)
    assert len(times) == 8 * 8 + 1                      # 4 w0 travelled: 8 panels; the static piece: 1 node
    assert weights.sum() == pytest.approx(path.energy(0.0, 7e-5) / 7e-5, rel=1e-14)


def test_a_packing_like_object_brings_its_substrate_and_column():
    centres, radii, box = _cluster()
    lx, ly = box[1] - box[0], box[3] - box[2]
    packing = SimpleNamespace(centres=centres, radii=radii / 1.05, solid_radii=radii,
                              substrate=(lx, ly, box[5] - box[4], box[5]))
    assert substrate_of(packing) == (box, box[:4])
    beams = [Beam(1.0, 1e-5, 2e4, _static(0.01, 2e-5, 1e-5)), Beam(0.5, 2e-5, 2e5, _static(0.02, -3e-5))]
    got = absorbed_power(packing, "substrate", beams, 0.0, 1e-4)
    pair = absorbed_power((centres, radii), box, beams, 0.0, 1e-4, column=box[:4])
    assert got == pytest.approx(pair, rel=1e-15)
    expect = sum(b.eta * 1.0 * b.path.segments[0].power *
                 absorbed_fraction(*b.path.centre(0.0), b.w0, b.alpha, centres, radii, box)
                 for b in beams)                    # the column clips nothing here
    assert got == pytest.approx(expect, rel=1e-12)


def test_the_column_clips_the_body():
    # an opaque sphere centred on the column's edge x = 0 under a beam centred there: half of it
    c, r = [[0.0, 0.3, 1.0]], [1.0]
    whole = absorbed_fraction(0.0, 0.3, 1.5, INF, c, r)
    half = absorbed_fraction(0.0, 0.3, 1.5, INF, c, r, column=(-5.0, 0.0, -5.0, 5.0))
    assert half == pytest.approx(0.5 * whole, rel=1e-9)              # 1e-10 measured (16 rays)
    assert whole == pytest.approx(-math.expm1(-1 / 1.5 ** 2), rel=1e-10)        # 6e-12 measured
    assert absorbed_fraction(0.0, 0.3, 1.5, INF, c, r, column=(2.0, 3.0, -5.0, 5.0)) == 0.0


def test_bad_inputs():
    with pytest.raises(ValueError, match="radii"):
        chord_lengths([0.0], [0.0], [[0, 0, 0], [1, 0, 0]], [1.0])
    with pytest.raises(ValueError, match="box"):
        chord_lengths([0.0], [0.0], [[0, 0, 0]], [1.0], (0, -1, 0, 1, 0, 1))
    with pytest.raises(ValueError, match="w0"):
        absorbed_fraction(0, 0, 0.0, 1.0, [[0, 0, 0]], [1.0])
    with pytest.raises(ValueError, match="before"):
        absorbed_power(([[0, 0, 0]], [1.0]), None, [Beam(1, 1, 1, _static(1.0))], 1.0, 0.0)
    s = load_scene("hemisphere", ["laser.radius='caustic'"])
    with pytest.raises(ValueError, match="constant"):
        absorbed_power(([[0, 0, 0]], [1.0]), None, zip(s.lasers, s.paths), 0.0, 0.0)
    assert DEFAULT_RAYS == 16
