"""Accuracy against the references (issue 11): the analytic solution (paper eq. 10) and the
scikit-fem FEM solution, at small sizes, each test asserting a number a regression would break.

Every run goes through the command line and pins every sph option (and the run and deposition
options the numbers depend on) with --set, so a change of the scene defaults does not move them.
The bounds are the values measured on the code of this commit plus a margin of about 12 %; the
measured value stands next to each bound.  Runs are cached per module: one configuration is run
once, whichever test asks first.
"""
import json

import numpy as np
import pytest

from conftest import read_run, run_cli

from reference_fem import solve as fem_solve
from sphpetsc.merge import read_fields
from sphpetsc.scene import load_scene

# Everything the errors below depend on, pinned (scene defaults may change).
PINNED = ["run.end_tau=1.0", "run.output_every_tau=0.2", "run.dt=5e-7", "run.ts_type='euler'",
          "laser.deposition='point'"]
TAUS = ["0.2", "0.4", "0.6", "0.8", "1"]


def sph_options(treatment, h_ratio, laplacian):
    return [f"sph.h_ratio={h_ratio}", f"sph.surface_treatment='{treatment}'", f"sph.laplacian='{laplacian}'",
            "sph.kernel='wendland_c2'", "sph.conductivity_mean='arithmetic'"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """run(case, per_side, treatment, h_ratio, laplacian, *more sets, fields=False) -> (summary, out);
    each distinct configuration is run once per module."""
    cache = {}

    def run(case, per_side, treatment, h_ratio, laplacian, *more, fields=False):
        key = (case, per_side, treatment, h_ratio, laplacian, more, fields)
        if key not in cache:
            out = tmp_path_factory.mktemp(f"{case}-{per_side}-{treatment}-{laplacian}")
            sets = [f"particles.per_side={per_side}", *PINNED, *sph_options(treatment, h_ratio, laplacian), *more]
            args = [case, "--quiet", "--out", out, *sum((["--set", s] for s in sets), [])]
            if not fields:
                args.append("--no-fields")
            run_cli(args, check=0)
            summary = json.loads((out / "summary.json").read_text())
            cache[key] = (summary, out, sets)
        return cache[key]
    return run


def eq10(summary):
    """error_vs_analytic: {tau: eq. 10 surface error [%]} and its maximum."""
    e = summary["error_vs_analytic"]
    assert e["metric"] == "eq10_surface" and sorted(e["by_tau"]) == sorted(TAUS)
    assert e["max"] == max(e["by_tau"].values())
    return e["by_tau"], e["max"]


# ---------------------------------------------------------------------------------------------
# static cuboid against the analytic solution

PLAIN = ("none", 2.5, "standard")
PLAIN4 = ("none", 2.5, "fourth_order")
MIRROR = ("mirror", 1.5, "standard")
MIRROR4 = ("mirror", 1.5, "fourth_order")
CORRECTED = ("corrected", 1.5, "standard")
CORRECTED4 = ("corrected", 1.5, "fourth_order")

# (per_side, mode): upper bound of the max over tau 0.2..1 of the eq. 10 error [%]
STATIC_BOUNDS = [
    (15, PLAIN, 30.0),        # measured 26.91 (tau 1)
    (15, PLAIN4, 16.0),       # measured 14.14 (tau 1)
    (15, MIRROR, 17.5),       # measured 15.69 (tau 0.4)
    (15, MIRROR4, 5.4),       # measured 4.79 (tau 0.6)
    (15, CORRECTED, 17.5),    # measured 15.69 (tau 0.4)
    (15, CORRECTED4, 5.4),    # measured 4.79 (tau 0.6)
    (21, MIRROR, 6.7),        # measured 5.94 (tau 0.4)
    (21, CORRECTED4, 2.55),   # measured 2.26 (tau 0.6)
]


@pytest.mark.parametrize("per_side,mode,bound", STATIC_BOUNDS,
                         ids=[f"{n}-{m[0]}-{m[2]}" for n, m, _ in STATIC_BOUNDS])
def test_static_cuboid_error_bound(runs, per_side, mode, bound):
    summary, _, _ = runs("static-cuboid", per_side, *mode)
    _, worst = eq10(summary)
    assert worst < bound


def test_static_cuboid_mode_ordering(runs):
    """At 15 per side: plain SPH (the paper's h 2.5) is the worst by far; the fourth-order Laplacian
    beats the standard one for every treatment."""
    worst = {mode: eq10(runs("static-cuboid", 15, *mode)[0])[1]
             for mode in (PLAIN, PLAIN4, MIRROR, MIRROR4, CORRECTED, CORRECTED4)}
    others = max(v for mode, v in worst.items() if mode != PLAIN)
    assert worst[PLAIN] > 1.5 * others                     # measured 26.91 against 15.69 (x 1.72)
    assert worst[PLAIN4] < 0.6 * worst[PLAIN]              # measured 14.14 / 26.91 = 0.53
    assert worst[MIRROR4] < 0.4 * worst[MIRROR]            # measured 4.79 / 15.69 = 0.31
    assert worst[CORRECTED4] < 0.4 * worst[CORRECTED]      # measured the same


@pytest.mark.parametrize("laplacian", ["standard", "fourth_order"])
def test_corrected_equals_mirror_on_the_dirichlet_cuboid(runs, laplacian):
    """Only the top face is free and flat, and the walls complete the support at its edges, so the
    tangent-plane ghosts are the mirror ghosts: the same operator, the same errors to round-off
    (measured identical to 1e-13 relative)."""
    mirror, _ = eq10(runs("static-cuboid", 15, "mirror", 1.5, laplacian)[0])
    corrected, _ = eq10(runs("static-cuboid", 15, "corrected", 1.5, laplacian)[0])
    for tau in TAUS:
        assert corrected[tau] == pytest.approx(mirror[tau], rel=1e-9)


def observed_order(errors, sizes):
    """Least-squares slope of log(error) against log(dx), dx = 1 / per_side."""
    return -np.polyfit(np.log(sizes), np.log(errors), 1)[0]


@pytest.mark.parametrize("mode,low,high", [
    (MIRROR, 1.5, 2.05),        # measured 1.77 (tau-1 errors 15.69, 10.14, 5.02 %)
    (CORRECTED4, 2.1, 2.8),     # measured 2.43 (9.12, 4.01, 1.89 %)
], ids=["mirror", "corrected+fourth_order"])
def test_static_cuboid_observed_order(runs, mode, low, high):
    """The error at tau = 1 over 11, 15, 21 per side (a first-order surface error would show as
    an order near 1: plain SPH's is 0.6, README)."""
    sizes = (11, 15, 21)
    errors = [eq10(runs("static-cuboid", n, *mode)[0])[0]["1"] for n in sizes]
    assert errors[0] > errors[1] > errors[2]
    assert low < observed_order(errors, sizes) < high


# ---------------------------------------------------------------------------------------------
# moving spot against the analytic solution

def test_moving_spot_error_bound(runs):
    """nu = 7.5, 15 per side (54 x 15 x 8), corrected + fourth_order: the error stays at the static
    level along the track."""
    summary, _, _ = runs("moving-cuboid", 15, *CORRECTED4, "laser.nu=7.5", "laser.x0=-1.25e-4")
    by_tau, worst = eq10(summary)
    assert worst < 3.8                              # measured 3.38 (tau 1)
    # no drift along the track: a spot lagging or leading the analytic one would grow with tau
    assert by_tau["1"] < 1.15 * by_tau["0.2"]       # measured 3.38 / 3.25 = 1.04


# ---------------------------------------------------------------------------------------------
# hemisphere against the FEM reference

HEMI_SIZE = 31            # 10315 particles; the 3 w0 spot covers 185 surface particles
FEM_LEVEL = -1            # P2, 14428 dofs: centre within 0.12 % and surface layer within 0.55 %
                          # of level 1 (72113 dofs) for tau >= 0.4 (level -2: 2.6 % at the centre)
HEMI_TAUS = (0.4, 0.6, 0.8, 1.0)


@pytest.fixture(scope="module")
def hemisphere(runs):
    """SPH (corrected and none, h 1.5) and one FEM solve at the SPH particle positions; per mode
    {tau: (beam-centre difference [%], surface-layer eq. 10-form difference [%])}."""
    out = {}
    fem = x_ref = None
    for treatment in ("corrected", "none"):
        summary, run_dir, sets = runs("hemisphere", HEMI_SIZE, treatment, 1.5, "standard", fields=True)
        _, final = read_run(run_dir)
        solid = ~final["wall"]
        x, depth, dx = final["x"][solid], final["depth"][solid], summary["dx"]
        if fem is None:
            fem = fem_solve(load_scene("hemisphere", sets), order=2, level=FEM_LEVEL, probe_points=x)
            x_ref = x
        assert np.array_equal(x, x_ref)                     # the same particles in both modes
        # as report.compare: the top particle layer within 3 w0 of the spot, the top particle of the axis
        surf = np.isfinite(depth) & (depth < dx) & (np.hypot(x[:, 0], x[:, 1]) <= 3e-5 * (1 + 1e-12))
        on_axis = np.flatnonzero(np.isfinite(depth) & (np.abs(x[:, 0]) <= 0.5 * dx * (1 + 1e-9))
                                 & (np.abs(x[:, 1]) <= 0.5 * dx * (1 + 1e-9)))
        top = on_axis[np.argmin(depth[on_axis])]
        assert surf.sum() == 185        # the comparison set the bounds were measured on
        rows = {}
        for k, tau in enumerate(fem.taus):
            if round(tau, 9) not in HEMI_TAUS:
                continue
            T = read_fields(run_dir, k)["T"]            # the solid particles, id order
            T_fem = fem.probe_values[k]
            rows[round(tau, 9)] = (100 * (T[top] - T_fem[top]) / T_fem[top],
                                   100 * np.mean(np.abs(T[surf] - T_fem[surf]) / np.abs(T_fem[surf])))
        assert sorted(rows) == list(HEMI_TAUS)
        out[treatment] = rows
    return out


def test_hemisphere_corrected_close_to_fem(hemisphere):
    """Measured (tau 0.4 / 0.6 / 0.8 / 1): centre +2.15 / +3.14 / +3.73 / +4.13 %, surface layer
    9.77 / 8.04 / 7.75 / 8.13 %."""
    for tau, (centre, surf) in hemisphere["corrected"].items():
        assert abs(centre) < 4.7
        assert surf < 11.0


def test_hemisphere_plain_clearly_worse_than_corrected(hemisphere):
    """Plain SPH (same h 1.5) overheats the apex: measured centre +6.03 / +8.26 / +9.77 / +10.83 %
    (2.6-2.8 x corrected), surface layer 14.49 / 14.51 / 15.71 / 16.65 % (1.48-2.05 x)."""
    for tau in HEMI_TAUS:
        c_plain, s_plain = hemisphere["none"][tau]
        c_corr, s_corr = hemisphere["corrected"][tau]
        assert c_plain > 2.2 * abs(c_corr)
        assert s_plain > 1.3 * s_corr
        assert c_plain > 5.0
