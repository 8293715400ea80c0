"""End-to-end runs through the command line, as a user would type them."""

import numpy as np
import pytest

from conftest import read_run, run_cli

SMALL = ["--set", "particles.per_side=11", "--no-fields"]


def test_neumann_energy_audit_500_steps(tmp_path):
    out = tmp_path / "n"
    run_cli(["neumann-cuboid", "--set", "particles.per_side=15", "--set", "run.end_tau=1.0",
             "--out", out], check=0)
    summary, final = read_run(out)
    assert summary["steps"] == 500
    e = summary["energy"]
    assert e["relative_imbalance"] < 1e-10
    assert e["deposited_vs_absorbed"] < 1e-10
    assert e["boundary_J"] == 0.0
    assert summary["effects"] == ["conduction+mirror+fourth_order", "depth_plane", "laser_static"]
    for name in ("fields.pvd", "probes.csv", "fields/fields_0000.pvtu", "fields/fields_0000/piece_0000.vtu"):
        assert (out / name).exists()


def test_dirichlet_run_summary_and_files(tmp_path):
    out = tmp_path / "d"
    run_cli(["run", "static-cuboid", *SMALL, "--set", "run.end_tau=0.4", "--set", "sph.laplacian='standard'",
             "--out", out], check=0)
    summary, final = read_run(out)
    for key in ("case", "ranks", "particles", "wall_particles", "steps", "dt", "dt_stable", "ts_type",
                "effects", "timings_s", "energy", "error_vs_analytic"):
        assert key in summary
    assert summary["particles"] == 11 * 11 * 6 and summary["wall_particles"] > 0
    assert "dirichlet_walls" in summary["effects"]
    e = summary["energy"]
    assert e["boundary_J"] > 0                      # heat left through the walls
    assert e["relative_imbalance"] < 1e-10          # explicit Euler: the audit is exact
    assert set(summary["error_vs_analytic"]["by_tau"]) == {"0.2", "0.4"}
    assert np.array_equal(final["id"], np.arange(final["x"].shape[0]))
    assert final["T"][final["wall"]].max() == 0.0
    assert final["T"][~final["wall"]].min() >= 0.0
    assert summary["dt"] < summary["dt_stable"]


@pytest.mark.parametrize("treatment", [[], ["--set", "sph.surface_treatment='mirror'", "--set", "sph.h_ratio=1.5"],
                                       ["--set", "sph.surface_treatment='corrected'", "--set",
                                        "sph.laplacian='fourth_order'", "--set", "sph.h_ratio=1.5"]],
                         ids=["plain", "mirror", "corrected+fourth_order"])
def test_ranks_give_identical_temperatures(tmp_path, treatment):
    Ts = []
    for ranks in (1, 2, 3):
        out = tmp_path / f"r{ranks}"
        run_cli(["static-cuboid", *SMALL, *treatment, "--set", "run.end_tau=0.2", "--out", out], ranks=ranks,
                check=0)
        summary, final = read_run(out)
        assert summary["ranks"] == ranks
        Ts.append(final["T"])
    for T in Ts[1:]:
        assert np.max(np.abs(T - Ts[0])) <= 1e-12 * np.abs(Ts[0]).max()


def test_beuler_large_step_agrees_with_euler(tmp_path):
    res = {}
    for name, extra in (("euler", []), ("beuler", ["-ts_type", "beuler", "-ts_time_step", "5e-6"])):
        out = tmp_path / name
        run_cli(["static-cuboid", "--set", "run.end_tau=1.0", "--set", "run.output_every_tau=1.0",
                 "--no-fields", "--out", out, *extra], check=0)
        res[name] = read_run(out)[0]
    assert res["beuler"]["ts_type"] == "beuler" and res["beuler"]["steps"] == 50
    te = res["euler"]["beam_centre_history"][-1]["T"]
    tb = res["beuler"]["beam_centre_history"][-1]["T"]
    assert abs(tb - te) / te < 0.01


@pytest.mark.parametrize("ts", ["cn", "bdf", "rk", "arkimex"])
def test_other_ts_types_run(tmp_path, ts):
    out = tmp_path / ts
    run_cli(["static-cuboid", *SMALL, "--set", "run.end_tau=0.2", "--out", out, "-ts_type", ts,
             "-ts_time_step", "2e-6"], check=0)
    summary, final = read_run(out)
    assert summary["ts_type"] == ts
    assert np.isfinite(final["T"]).all()
    assert summary["energy"]["deposited_vs_absorbed"] < 1e-10


def test_cases_lists_builtin(tmp_path):
    proc = run_cli(["cases"], check=0)
    assert "static-cuboid" in proc.stdout and "neumann-cuboid" in proc.stdout


@pytest.mark.parametrize("case", ["static-cuboid", "moving-cuboid", "hemisphere"])
def test_plots_are_written(tmp_path, case):
    """--plots: the three figures, as PNG files, with and without the analytic reference."""
    out = tmp_path / case
    run_cli([case, "--set", "particles.per_side=11", "--set", "run.end_tau=0.4", "--no-fields", "--plots",
             "--quiet", "--out", out], check=0)
    summary, _ = read_run(out)
    assert sorted(summary["plots"]) == ["centre_history.png", "depth_profiles.png", "surface_profile.png"]
    for name in summary["plots"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
