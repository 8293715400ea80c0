"""Deposition: energy-conserving by construction, for static, moving and caustic beams."""
import dataclasses

import numpy as np
import pytest

from sphpetsc.geometry import build_particles
from sphpetsc.absorption import absorbed_power
from sphpetsc.laser import Beam, Deposition
from sphpetsc.path import ScanPath
from sphpetsc.scene import load_scene


def _deposit(overrides, t0=0.0, t1=5e-7):
    s = load_scene("static-cuboid", ["particles.per_side=15", "geometry.size=[4e-4, 1e-4, 5e-5]",
                                     "laser.x0=-1.5e-4", "run.end_tau=0.05", "run.output_every_tau=0.05",
                                     *overrides])
    p = build_particles(s)
    cell = p.cell[:p.n_solid]
    dep = Deposition(lateral=cell[:, :2], depth=-cell[:, 2], dx=p.dx)
    beam, = Beam.all_from_scene(s)
    return s, cell, dep.power(beam, t0, t1), absorbed_power(s, t0, t1)


@pytest.mark.parametrize("overrides", [[], ["laser.radius='caustic'"], ["laser.nu=25"],
                                       ["laser.nu=100", "laser.radius='caustic'"],
                                       ["laser.eta=0.4", "laser.y0=2e-5"]])
def test_deposited_equals_absorbed(overrides):
    s, _, S, absorbed = _deposit(overrides, 1e-5, 1e-5 + 5e-7)
    assert S.sum() == pytest.approx(absorbed, rel=1e-10)
    assert np.all(S >= 0)


def test_point_samples_from_centres_over_deposit():
    # The paper sampled Q at particle centres with the depth measured from the centres (SPEC 2, 5.5):
    # that over-deposits by tens of percent at alpha dx = 1.3; the cell integral is exact.
    s, cell, S, absorbed = _deposit([])
    las = s.laser
    d_paper = -cell[:, 2] - s.dx / 2
    r2 = cell[:, 0] ** 2 + cell[:, 1] ** 2
    point = (las.alpha * las.power / (np.pi * las.w0 ** 2) * np.exp(-las.alpha * d_paper)
             * np.exp(-r2 / las.w0 ** 2) * s.dx ** 3)
    assert point.sum() > 1.2 * absorbed
    assert S.sum() == pytest.approx(absorbed, rel=1e-12)


def test_caustic_is_wider_deeper():
    s, cell, S0, _ = _deposit([])
    _, _, S1, _ = _deposit(["laser.radius='caustic'", "laser.wavelength=1e-4"])
    deep = np.isclose(-cell[:, 2], 5.5 * s.dx)
    r2 = (cell[:, 0] + 1.5e-4) ** 2 + cell[:, 1] ** 2          # the spot starts at x0 = -1.5e-4
    axis = deep & (r2 == r2[deep].min())
    assert S1[axis][0] < S0[axis][0]


@pytest.mark.parametrize("point_mode", [False, True])
@pytest.mark.parametrize("radius", ["constant", "caustic"])
def test_spot_far_off_the_body_deposits_nothing(point_mode, radius):
    """A spot far off the lattice (scenes refuse one, the library must not care): once every Gaussian
    sample underflows, the point-sample normalisation was 0/0 and the source NaN."""
    s = load_scene("moving-cuboid", ["particles.per_side=11", f"laser.radius='{radius}'"])
    p = build_particles(s)
    cell = p.cell[:p.n_solid]
    nodes = tuple(np.unique(cell[:, a]) for a in (0, 1)) if point_mode else None
    dep = Deposition(lateral=cell[:, :2], depth=-cell[:, 2], dx=p.dx, nodes=nodes)
    beam = dataclasses.replace(Beam.all_from_scene(s)[0],
                               path=ScanPath.linear_pass(-1e-2, 0.0, s.velocity, s.end_time, s.laser.power))   # 1000 w0 away
    out = np.full(cell.shape[0], np.nan)
    assert dep.fill(beam, 0.0, 5e-7, out) == 0.0
    assert np.all(out == 0.0)
    assert np.all(dep.power(beam, 1e-6, 1.5e-6) == 0.0)
