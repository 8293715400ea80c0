"""The first run a user sees is the accurate one (issue 11): the defaults' figures, guarded.

sph.method = "accurate" (scene.METHOD_DEFAULTS): mirror + fourth_order at h 1.5 on the cuboids,
corrected at h 1.5 on the hemisphere, corrected + fourth_order at h 1.5 on the powder layer; the
paper's plain SPH one switch away."""
import numpy as np
import pytest

from conftest import read_run, run_cli

QUIET = ["--no-fields", "--quiet"]


def test_readme_first_command_is_accurate_and_names_the_paper(tmp_path):
    """The README's first command (2 ranks, 31 per side): eq. 10 max over tau <= 4 measured 1.148 %
    (benchmarks/results/defaults.md), printed beside the paper's 17.1 %."""
    out = tmp_path / "first"
    proc = run_cli(["static-cuboid", "--no-fields", "--out", out], ranks=2, check=0)
    s, _ = read_run(out)
    assert s["scene"]["sph"]["method"] == "accurate" and s["particles"] == 31 * 31 * 16
    assert s["error_vs_analytic"]["max"] < 1.3
    assert "17.1 %" in proc.stdout and f"{s['error_vs_analytic']['max']:.2f} %" in proc.stdout


@pytest.mark.parametrize("case,end_tau", [("static-cuboid", 4.0), ("neumann-cuboid", 1.0), ("moving-cuboid", 1.0),
                                          ("caustic-cuboid", 1.0), ("hemisphere", 1.0)])
def test_default_undershoot_is_negligible_on_every_builtin_case(tmp_path, case, end_tau):
    """fourth_order is on by default only because its undershoot (negative weights: no maximum
    principle) is negligible on the built-in cases: measured at most 1.1e-11 of max T (neumann-cuboid);
    the observer's warning threshold is 1e-9.  Not the powder beds: there it is bounded, not negligible
    (to tau 1 at most 1.2e-4 of max T; tests/test_powder.py::test_default_undershoot_to_tau_one_is_bounded)."""
    out = tmp_path / case
    run_cli([case, *QUIET, "--set", f"run.end_tau={end_tau}", "--out", out], check=0)
    s, _ = read_run(out)
    assert s["maximum_principle"]["lowest"]["min_over_max"] > -1e-10
    assert not s["maximum_principle"]["violated"] and not s["warnings"]


def test_paper_method_is_one_switch_away(tmp_path):
    """--set sph.method='paper': plain SPH at h 2.5, the paper-accuracy benchmark's mode
    (31 per side, tau 1: measured 20.65 %, benchmarks/results/paper_accuracy.md)."""
    out = tmp_path / "paper"
    run_cli(["static-cuboid", *QUIET, "--set", "sph.method='paper'", "--set", "run.end_tau=1",
             "--set", "run.output_every_tau=1", "--out", out], check=0)
    s, _ = read_run(out)
    assert s["scene"]["sph"] == {**s["scene"]["sph"], "h_ratio": 2.5, "surface_treatment": "none",
                                 "laplacian": "standard"}
    assert 19.5 < s["error_vs_analytic"]["by_tau"]["1"] < 22.0


def test_a_short_run_writes_at_its_end(tmp_path):
    """end_tau shorter than output_every_tau: one output, at end_tau (other solvers do the same)."""
    out = tmp_path / "short"
    run_cli(["static-cuboid", "--set", "run.end_tau=0.05", "--quiet", "--out", out], check=0)
    s, f = read_run(out)
    assert s["end_tau"] == pytest.approx(0.05) and s["steps"] == 25
    assert [h["tau"] for h in s["beam_centre_history"]] == [0.05]
    assert (out / "fields" / "fields_0000.pvtu").exists() and (out / "fields.pvd").exists()
    assert np.isfinite(f["T"]).all()
