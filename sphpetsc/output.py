"""Files a run writes: every file goes to a hidden temporary name in the output folder and is
renamed when complete, so a reader (or a killed run) never sees a half-written result."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import meshio
import numpy as np


def atomic(path: Path, write) -> None:
    """Call write(tmp_path) and rename tmp_path to path; remove the temporary on failure."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def write_json(path, data) -> None:
    atomic(path, lambda p: p.write_text(json.dumps(_jsonable(data), indent=2) + "\n"))


def write_npz(path, **arrays) -> None:
    def w(p):
        with open(p, "wb") as f:
            np.savez_compressed(f, **arrays)
    atomic(path, w)


def write_csv(path, header, rows) -> None:
    def w(p):
        with open(p, "w", newline="") as f:
            out = csv.writer(f)
            out.writerow(header)
            out.writerows(rows)
    atomic(path, w)


def write_vtu(path, x, point_data) -> None:
    cells = [("vertex", np.arange(x.shape[0]).reshape(-1, 1))]
    mesh = meshio.Mesh(x, cells, point_data=point_data)
    atomic(path, lambda p: meshio.write(str(p), mesh, file_format="vtu"))


_VTK_TYPES = {np.dtype(np.float64): "Float64", np.dtype(np.float32): "Float32", np.dtype(np.int64): "Int64",
              np.dtype(np.int32): "Int32", np.dtype(np.uint8): "UInt8"}


def write_pvtu(path, sources, point_arrays, points_type=np.float64) -> None:
    """The index of a field written as pieces (ParaView's PUnstructuredGrid): ``sources`` the piece
    files relative to the index's folder, ``point_arrays`` [(name, dtype, components)] as in every
    piece (write_vtu through meshio)."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="PUnstructuredGrid" version="0.1" byte_order="LittleEndian">',
             '  <PUnstructuredGrid GhostLevel="0">',
             f'    <PPointData Scalars="{point_arrays[0][0]}">' if point_arrays else "    <PPointData>"]
    lines += [f'      <PDataArray type="{_VTK_TYPES[np.dtype(dt)]}" Name="{name}"'
              + (f' NumberOfComponents="{nc}"' if nc > 1 else "") + "/>" for name, dt, nc in point_arrays]
    lines += ["    </PPointData>", "    <PPoints>",
              f'      <PDataArray type="{_VTK_TYPES[np.dtype(points_type)]}" Name="Points" NumberOfComponents="3"/>',
              "    </PPoints>"]
    lines += [f'    <Piece Source="{src}"/>' for src in sources]
    lines += ["  </PUnstructuredGrid>", "</VTKFile>", ""]
    atomic(path, lambda p: p.write_text("\n".join(lines)))


def write_pvd(path, entries) -> None:
    """entries: [(time, file name)]: ParaView opens the .pvd as a time series."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    lines += [f'    <DataSet timestep="{t:.9g}" group="" part="0" file="{name}"/>' for t, name in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    atomic(path, lambda p: p.write_text("\n".join(lines)))
