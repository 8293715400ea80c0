"""compare (SPH vs FEM vs analytic) and the accuracy-cost study, end to end at tiny sizes."""
import json

import pytest

from conftest import run_cli


def test_tiny_compare_end_to_end(tmp_path):
    out = tmp_path / "cmp"
    run_cli(["compare", "static-cuboid", "--set", "particles.per_side=11", "--set", "run.end_tau=0.4",
             "--order", "1", "--out", out, "--quiet"], check=0, timeout=600)
    c = json.loads((out / "comparison.json").read_text())
    assert c["analytic_valid"] and len(c["by_tau"]) == 2
    for row in c["by_tau"]:
        assert row["fem_vs_analytic"] < row["sph_vs_analytic"] + 50      # both finite numbers
        assert row["centre_fem"] > 0 and row["centre_sph"] > 0
    assert c["methods"]["fem"]["size"] > 0 and c["methods"]["sph"]["size"] == 11 * 11 * 6
    report = (out / "report.md").read_text()
    assert "SPH vs FEM" in report
    for fig in ("surface_profile.png", "depth_profiles.png", "centre_history.png", "error_vs_tau.png",
                "sph_minus_fem.png"):
        assert (out / fig).stat().st_size > 1000
    assert (out / "sph" / "summary.json").exists()


def test_compare_needs_a_laser(tmp_path):
    proc = run_cli(["compare", "static-cuboid", "--set", "laser.enabled=false", "--out", tmp_path / "x", "--quiet"])
    assert proc.returncode == 2 and "laser" in proc.stderr


def test_study_quick_has_a_falling_front(tmp_path):
    out = tmp_path / "study"
    run_cli(["study", "accuracy-cost", "--quick", "--out", out], check=0, timeout=900)
    st = json.loads((out / "study.json").read_text())
    front = [r for r in st["records"] if r.get("pareto")]
    assert len(front) >= 2
    front.sort(key=lambda r: r["cost_s"])
    errors = [r["error_max"] for r in front]
    assert all(b < a for a, b in zip(errors, errors[1:]))          # error falls as cost rises
    assert (out / "accuracy_cost.png").exists() and (out / "study.md").exists()
