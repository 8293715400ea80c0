"""Outputs in proportion to the share: a run on 8 ranks writes its particle fields as ParaView pieces
(one .vtu per rank under a .pvtu index) and its final state as per-rank pieces with an index, never
gathering the field; ``python -m sphpetsc merge DIR`` gives one array again.  The 8-rank outputs must
open as ParaView's format and equal the 1-rank outputs (per global id)."""
import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from conftest import MPIEXEC, ROOT, run_cli
from sphpetsc.merge import MergeError, pvtu_sources, read_fields, read_final

# a tiny static cuboid (726 particles, 6 steps) with every observer: walls, eq. 10, the hot region,
# probes on the axis, the surface history
SCENE = ["static-cuboid", "--set", "particles.per_side=11", "--set", "run.dt=2e-5", "--set", "run.end_tau=0.4",
         "--set", "run.output_every_tau=0.2", "--set", "output.threshold=30.0",
         "--set", "output.probes=[[0.0, 0.0, 0.0], [0.0, 0.0, -1e-5]]", "--quiet"]
RANKS = 8
# 8 ranks on a 2-core machine: MPICH's busy polling throttled, so that the oversubscribed ranks share
# the cores (9 s instead of 20)
OVERSUBSCRIBED = {"MPIR_CVAR_CH4_PROGRESS_THROTTLE": "1", "MPIR_CVAR_CH4_PROGRESS_THROTTLE_NO_PROGRESS_COUNT": "16"}
VTK_TYPES = {"Float64": np.float64, "Int64": np.int64, "Int32": np.int32, "UInt8": np.uint8}
TIGHT = 1e-12           # relative, T on 1 and 8 ranks (the parallel sums' round-off)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("outputs")
    dirs = {}
    for ranks in (RANKS, 1):
        out = root / f"r{ranks}"
        cmd = [str(MPIEXEC), "-n", str(ranks), sys.executable, "-m", "sphpetsc", *SCENE, "--out", str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT,
                              env=dict(os.environ, PYTHONUNBUFFERED="1", **OVERSUBSCRIBED))
        assert proc.returncode == 0, proc.stderr
        dirs[ranks] = out
    return dirs


def _close(a, b, rel=TIGHT):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.allclose(a, b, rtol=0, atol=rel * max(np.nanmax(np.abs(b)), 1e-300),
                                              equal_nan=True)


def _outputs(run_dir):
    return sorted((run_dir / "fields").glob("fields_*.pvtu"))


def test_fields_are_paraview_pieces_one_per_rank(runs):
    run = runs[RANKS]
    pvd = ET.parse(run / "fields.pvd").getroot()
    series = [d.get("file") for d in pvd.iter("DataSet")]
    assert series == [f"fields/{p.name}" for p in _outputs(run)] and len(series) == 2
    summary = json.loads((run / "summary.json").read_text())
    assert summary["ranks"] == RANKS and not list(run.rglob("summary*.json"))[1:]      # the summary: one file
    for index in _outputs(run):
        root = ET.parse(index).getroot()
        assert root.get("type") == "PUnstructuredGrid"
        grid = root.find("PUnstructuredGrid")
        declared = {a.get("Name"): a.get("type") for a in grid.find("PPointData").findall("PDataArray")}
        assert declared == {"T": "Float64", "q": "Float64", "id": "Int64", "depth": "Float64",
                            "surface": "UInt8", "rank": "Int32"}
        points = grid.find("PPoints").find("PDataArray")
        assert points.get("type") == "Float64" and points.get("NumberOfComponents") == "3"
        sources = pvtu_sources(index)
        assert sources == [f"{index.stem}/piece_{r:04d}.vtu" for r in range(RANKS)]
        seen = []
        for r, src in enumerate(sources):
            piece = index.parent / src
            # the piece's own arrays are those the index declares (what a VTK reader checks)
            arrays = {a.get("Name"): a.get("type") for a in ET.parse(piece).getroot().iter("DataArray")
                      if a.get("Name") in declared}
            assert arrays == declared
            mesh = meshio.read(piece)
            assert mesh.points.dtype == np.float64 and mesh.points.shape[1] == 3
            for name, vtk in declared.items():
                assert mesh.point_data[name].dtype == VTK_TYPES[vtk]
            assert np.all(mesh.point_data["rank"] == r)
            seen.append(mesh.point_data["id"])
        ids = np.concatenate(seen)
        assert np.array_equal(np.sort(ids), np.arange(summary["particles"]))     # each particle once


def test_merged_fields_equal_the_one_rank_fields(runs):
    n = json.loads((runs[1] / "summary.json").read_text())["particles"]
    for k in range(len(_outputs(runs[1]))):
        many, one = read_fields(runs[RANKS], k), read_fields(runs[1], k)
        for f in (many, one):
            assert np.array_equal(f["id"], np.arange(n))
        assert np.array_equal(many["x"], one["x"])
        assert np.array_equal(many["depth"], one["depth"], equal_nan=True)
        assert np.array_equal(many["surface"], one["surface"])
        assert _close(many["T"], one["T"]) and _close(many["q"], one["q"])
        assert set(np.unique(one["rank"])) == {0} and set(np.unique(many["rank"])) == set(range(RANKS))


def test_merge_gives_the_one_rank_final_arrays(runs):
    finals = {}
    for ranks, run in runs.items():
        assert (run / "final" / "index.json").exists() and not (run / "final.npz").exists()
        proc = run_cli(["merge", run], check=0)
        assert "final.npz" in proc.stdout
        with np.load(run / "final.npz") as f:
            finals[ranks] = dict(f)
        again = read_final(run)
        assert all(np.array_equal(again[k], finals[ranks][k], equal_nan=True) for k in again)
    many, one = finals[RANKS], finals[1]
    assert sorted(many) == sorted(one) == sorted(["x", "T", "id", "wall", "surface", "normal", "depth", "q"])
    assert np.array_equal(one["id"], np.arange(one["x"].shape[0]))
    for key in ("x", "id", "wall", "surface", "depth"):
        assert np.array_equal(many[key], one[key], equal_nan=True), key
    assert _close(many["T"], one["T"]) and _close(many["q"], one["q"]) and _close(many["normal"], one["normal"])
    walls = one["wall"]
    assert walls.any() and np.array_equal(one["T"][walls], many["T"][walls])          # held at 0
    solid = ~walls
    assert np.array_equal(np.flatnonzero(solid), np.arange(solid.sum()))             # solid first, id order


def test_summary_and_small_files_are_the_same(runs):
    many, one = (json.loads((runs[r] / "summary.json").read_text()) for r in (RANKS, 1))
    for key in ("particles", "wall_particles", "steps", "dt", "end_time"):
        assert many[key] == one[key], key
    assert many["error_vs_analytic"]["by_tau"].keys() == one["error_vs_analytic"]["by_tau"].keys()
    assert _close(list(many["error_vs_analytic"]["by_tau"].values()), list(one["error_vs_analytic"]["by_tau"].values()),
                  1e-9)
    assert _close([h["T"] for h in many["beam_centre_history"]], [h["T"] for h in one["beam_centre_history"]])
    assert [r["particles"] for r in many["hot_region"]] == [r["particles"] for r in one["hot_region"]]
    assert one["hot_region"][-1]["particles"] > 0
    for key in ("length_m", "width_m", "depth_m", "volume_m3"):
        assert _close([r[key] for r in many["hot_region"]], [r[key] for r in one["hot_region"]], 1e-9), key
    assert _close([p["peak_K"] for p in many["probe_history"]], [p["peak_K"] for p in one["probe_history"]])
    assert _close(many["maximum_principle"]["lowest"]["min_T"], one["maximum_principle"]["lowest"]["min_T"], 1e-6)
    for name in ("probes.csv", "hot_region.csv", "probe_history.csv"):
        a, b = ((runs[r] / name).read_text().splitlines() for r in (RANKS, 1))
        assert len(a) == len(b) and a[0] == b[0], name
        if name == "probes.csv":          # line and position identical, T to round-off
            assert [r.split(",")[2:7] for r in a] == [r.split(",")[2:7] for r in b]
            assert _close([float(r.split(",")[7]) for r in a[1:]], [float(r.split(",")[7]) for r in b[1:]])
    ha, hb = (np.load(runs[r] / "surface_history.npz") for r in (RANKS, 1))
    for key in ("tau", "t", "id", "x", "depth"):
        assert np.array_equal(ha[key], hb[key]), key
    assert ha["id"].size > 0 and _close(ha["T"], hb["T"])


def test_merge_bad_folders_are_one_line_and_exit_2(runs, tmp_path):
    def refused(folder, words):
        proc = run_cli(["merge", folder])
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert proc.stderr.startswith("sphpetsc: error: merge: ") and words in proc.stderr, proc.stderr
        assert not (folder / "final.npz").exists()

    refused(tmp_path / "nowhere", "is not a folder")
    short = tmp_path / "short"                  # one piece left out of the index
    shutil.copytree(runs[RANKS] / "final", short / "final")
    index = json.loads((short / "final" / "index.json").read_text())
    index["pieces"] = index["pieces"][:-1]
    (short / "final" / "index.json").write_text(json.dumps(index))
    refused(short, f"the pieces hold {sum(p['rows'] for p in index['pieces'])} distinct of the")


def test_merge_names_what_is_wrong(runs, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(MergeError, match="holds no state pieces"):
        read_final(tmp_path / "empty")
    lost = tmp_path / "lost"                     # a piece lost from disk, a broken index
    shutil.copytree(runs[RANKS] / "final", lost / "final")
    (lost / "final" / "piece_0003.npz").unlink()
    with pytest.raises(MergeError, match="piece_0003.npz', listed in"):
        read_final(lost)
    (lost / "final" / "index.json").write_text("{not json")
    with pytest.raises(MergeError, match="is not a pieces index"):
        read_final(lost)
    with pytest.raises(MergeError, match="fields_0009.pvtu' is missing"):
        read_fields(runs[RANKS], 9)
