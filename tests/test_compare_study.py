"""``python -m crosscheck compare`` and ``study accuracy-cost``, end to end as a user runs them, at
tiny sizes.  The bounds are measured values with a margin (measured in the comments), so a change
of either solver's accuracy or of what the cross-checks compare shows up here."""
import json

import numpy as np
import pytest

from conftest import run_cli

# An accurate SPH configuration small enough for a test: 15 per side, h 1.5, mirror + fourth order.
ACCURATE_15 = ["--set", "particles.per_side=15", "--set", "run.end_tau=0.4", "--set", "sph.method=accurate",
               "--set", "sph.h_ratio=1.5", "--set", "sph.surface_treatment=mirror",
               "--set", "sph.laplacian=fourth_order"]
FIGURES = ("surface_profile.png", "depth_profiles.png", "centre_history.png", "error_vs_tau.png",
           "sph_minus_fem.png")


def _compare(out, ranks=1):
    run_cli(["compare", "static-cuboid", *ACCURATE_15, "--order", "1", "--out", out, "--quiet"],
            ranks=ranks, module="crosscheck", check=0, timeout=300)
    return json.loads((out / "comparison.json").read_text())


@pytest.fixture(scope="module")
def one_rank(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "one"
    return out, _compare(out)


def test_compare_agrees_with_the_analytic_solution(one_rank):
    out, c = one_rank
    assert c["analytic_valid"] and [r["tau"] for r in c["by_tau"]] == [0.2, 0.4]
    assert c["methods"]["sph"]["size"] == 15 * 15 * 8 and c["methods"]["fem"]["size"] > 1000
    for row in c["by_tau"]:
        assert row["surface_points"] == 69                      # the top layer within 3 w0 at 15 per side
        assert row["fem_vs_analytic"] < 7.0                     # P1 level 0: 5.72 % (tau 0.2), 4.83 % (0.4)
        assert row["sph_vs_analytic"] < 5.5                     # 3.51 %, 4.60 %
        assert abs(row["centre_difference_pct"]) < 2.0          # SPH vs FEM at the centre: +0.76 %, +1.20 %
        assert abs(row["centre_sph"] / row["centre_analytic"] - 1) < 0.01    # 0.66 %, 0.16 %
    fem_cost = c["methods"]["fem"]
    assert fem_cost["cost_s"] == pytest.approx(fem_cost["setup_s"] + fem_cost["assemble_s"] + fem_cost["solve_s"])
    assert "SPH vs FEM vs analytic" in (out / "report.md").read_text()
    for fig in FIGURES:
        assert (out / fig).stat().st_size > 1000
    sph = json.loads((out / "sph" / "summary.json").read_text())
    assert sph["error_vs_analytic"]["by_tau"]["0.4"] == pytest.approx(c["by_tau"][1]["sph_vs_analytic"], rel=1e-12)


def test_compare_on_two_ranks_equals_one(one_rank, tmp_path):
    _, c1 = one_rank
    c2 = _compare(tmp_path / "two", ranks=2)
    assert c2["methods"]["sph"]["ranks"] == 2
    for r1, r2 in zip(c1["by_tau"], c2["by_tau"]):
        for key in ("centre_sph", "sph_vs_fem_surface", "sph_vs_fem_axis", "sph_vs_analytic"):
            assert r2[key] == pytest.approx(r1[key], rel=1e-9), key


@pytest.mark.parametrize("args, needle", [
    (["compare", "static-cuboid", "--set", "laser.enabled=false"], "needs a scene with a laser"),
    (["compare", "static-cubiod"], "did you mean 'static-cuboid'"),
    (["compare", "static-cuboid", "--set", "sph.h_rati=2"], "did you mean 'h_ratio'"),
    (["compare", "static-cuboid", "--level", "9"], "--level 9"),
    (["compare", "static-cuboid", "-ts_type", "nonsense"], "unknown TS type"),
    (["study", "accuracy-cots"], "unknown study"),
    (["study", "accuracy-cost", "static-cuboid", "-ts_type", "cn"], "no PETSc options"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle, tmp_path):
    proc = run_cli([*args, "--out", tmp_path / "out"], module="crosscheck", timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


def _quick_study(case, out):
    run_cli(["study", "accuracy-cost", case, "--quick", "--out", out], module="crosscheck", check=0, timeout=600)
    return json.loads((out / "study.json").read_text())


def _assert_falling_front(st):
    front = sorted((r for r in st["records"] if r.get("pareto")), key=lambda r: r["cost_s"])
    assert len(front) >= 2 and [r["label"] for r in front] == st["front"]
    errors = [r["error_max"] for r in front]
    assert all(b < a for a, b in zip(errors, errors[1:]))          # error falls as cost rises
    assert {r["method"] for r in st["records"]} == {"sph", "fem"}
    assert not [r for r in st["records"] if "failed" in r]


def _fem_judged_on_the_scene_resolution(st, per_side):
    """Every FEM configuration is judged on the surface particles of the SPH run at the scene's own
    resolution: the same number of points as that run at tau = 1."""
    own = next(r for r in st["records"] if r["label"] == st["points"]["fem_judged_on"])
    assert own["resolution"] == str(per_side)
    fem = [r for r in st["records"] if r["method"] == "fem"]
    assert fem and all(r["points_at_tau1"] == own["points_at_tau1"] for r in fem)


@pytest.mark.slow       # a whole (quick) study, 26 s: pytest --runslow
def test_quick_study_hemisphere_uses_a_finer_fem_reference(tmp_path):
    out = tmp_path / "study"
    st = _quick_study("hemisphere", out)
    _assert_falling_front(st)
    ref = st["reference"]
    assert ref["kind"] == "fem" and ref["order"] == 2
    assert ref["level"] > max(r["level"] for r in st["records"] if r["method"] == "fem")
    _fem_judged_on_the_scene_resolution(st, 37)
    best_fem = min(r["error_max"] for r in st["records"] if r["method"] == "fem")
    assert best_fem < 3.0                                # P2 level -2 against P2 level 0: 1.49 %
    md = (out / "study.md").read_text()
    assert "FEM P2, mesh level 0" in md and (out / "accuracy_cost.png").stat().st_size > 10000


@pytest.mark.slow       # a whole (quick) study, 22 s: pytest --runslow
def test_quick_study_moving_cuboid_against_the_analytic_solution(tmp_path):
    out = tmp_path / "study"
    st = _quick_study("moving-cuboid", out)
    _assert_falling_front(st)
    assert st["reference"]["kind"] == "analytic"
    _fem_judged_on_the_scene_resolution(st, 31)
    for r in st["records"]:
        if r["method"] == "sph":
            # judged on the same points with the same metric as the run judges itself
            assert r["error_max"] == pytest.approx(r["run_error_vs_analytic_max"], rel=1e-9)
            assert r["cost_s"] == pytest.approx(sum(r["cost_phases_s"].values()))
            assert r["wall_s"] > r["cost_s"]
    fourth = sorted((r for r in st["records"] if "4th" in r["family"]), key=lambda r: r["size"])
    assert np.all(np.diff([r["error_max"] for r in fourth]) < 0)        # 10.3 %, 3.4 %, 1.4 % at 11, 15, 21
    assert fourth[-1]["error_max"] < 2.0


def test_sphpetsc_hands_compare_and_study_to_the_cross_check_layer(tmp_path):
    """python -m sphpetsc compare|study run the cross-check layer's commands (a new process image:
    sphpetsc imports nothing of crosscheck)."""
    listed = run_cli(["study", "accuracy-cost", "hemisphere", "--quick", "--list"], check=0)
    assert "SPH" in listed.stdout and "FEM" in listed.stdout
    bad = run_cli(["compare", "static-cuboid", "--set", "lasr.power=1", "--out", tmp_path / "x"])
    assert bad.returncode == 2 and "did you mean 'laser'" in bad.stderr and not (tmp_path / "x").exists()
