"""A run's final state as per-rank pieces, and merging pieces into one array again.

A run writes its final state (after a failure: its last good state) without gathering it; every
rank writes its own rows, and rank 0 the index once every piece is on disk:

    DIR/final/piece_<rank>.npz   the rank's solid rows (row order): id (global), x (n, 3), T, q [W/m^3,
                                 the last step's source], depth, surface, normal (n, 3); and the wall
                                 particles it holds near its rows: wall_x (m, 3), wall_T (their held
                                 temperature); a wall near two ranks' rows is in both pieces
    DIR/final/index.json         {"format": "sphpetsc-pieces", "version", "state", "particles" (solid,
                                 all ranks), "ranks", "time_s", "step", "pieces": [{"file", "rank",
                                 "rows", "walls"}]}

(DIR/last_good/ after a failure; writing one removes the other and any merged file an earlier run
left in DIR).  ``python -m sphpetsc merge DIR`` (``write_merged``) writes the whole
body into one file, DIR/final.npz (DIR/last_good.npz), with the keys a one-rank run wrote before the
pieces: x (n, 3), T, id (0..n-1), wall, surface, normal, depth, q; the solid particles in id order,
then each wall particle once (ordered by position; depth NaN, q 0).  ``read_final(DIR)`` returns those
arrays without writing them, ``read_fields(DIR, k)`` the k-th output time's field pieces
(fields/fields_<k>.pvtu, observers.FieldFiles) in id order.
"""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np

from . import output
from .errors import SceneError

STATES = ("final", "last_good")
FORMAT, VERSION = "sphpetsc-pieces", 1
SOLID_KEYS = ("id", "x", "T", "q", "depth", "surface", "normal")


class MergeError(SceneError):
    """A folder that does not hold complete pieces (one line, exit 2 on the command line)."""


def write_pieces(out_dir, piece: dict, comm, state: str, meta: dict) -> Path:
    """Every rank: its piece into DIR/<state>/piece_<rank>.npz; rank 0 then the index (collective).
    Returns the folder."""
    folder = Path(out_dir) / state
    folder.mkdir(parents=True, exist_ok=True)
    name = f"piece_{comm.rank:04d}.npz"
    output.write_npz(folder / name, **piece)
    rows = comm.gather((name, int(piece["id"].size), int(piece["wall_T"].size)), root=0)   # all on disk
    if comm.rank == 0:
        # an earlier run's end state in this folder would be read instead of, or beside, this one
        for other in STATES:
            (Path(out_dir) / f"{other}.npz").unlink(missing_ok=True)
            if other != state:
                shutil.rmtree(Path(out_dir) / other, ignore_errors=True)
        index = {"format": FORMAT, "version": VERSION, "state": state, **meta, "ranks": comm.size,
                 "pieces": [{"file": f, "rank": r, "rows": n, "walls": w} for r, (f, n, w) in enumerate(rows)]}
        output.write_json(folder / "index.json", index)
    return folder


def merge_pieces(pieces, n_solid: int) -> dict:
    """One body from the pieces (dicts with SOLID_KEYS, wall_x, wall_T): solid particles in id
    order, then the wall particles, each once."""
    ids = np.concatenate([np.asarray(p["id"], dtype=np.int64) for p in pieces])
    order = np.argsort(ids, kind="stable")
    if ids.size != n_solid or not np.array_equal(ids[order], np.arange(n_solid)):
        have = np.unique(ids)
        raise MergeError(f"merge: the pieces hold {have.size} distinct of the {n_solid} particles"
                         + (f" ({ids.size - have.size} twice)" if ids.size > have.size else ""))
    solid = {k: np.concatenate([np.asarray(p[k]) for p in pieces])[order] for k in SOLID_KEYS if k != "id"}
    wall_x = np.concatenate([np.asarray(p["wall_x"], dtype=float).reshape(-1, 3) for p in pieces])
    wall_T = np.concatenate([np.asarray(p["wall_T"], dtype=float) for p in pieces])
    wall_x, first = np.unique(wall_x, axis=0, return_index=True)
    wall_T = wall_T[first]
    n_wall = wall_T.size
    return dict(x=np.concatenate([solid["x"].reshape(-1, 3), wall_x]), T=np.concatenate([solid["T"], wall_T]),
                id=np.arange(n_solid + n_wall), wall=np.concatenate([np.zeros(n_solid, bool), np.ones(n_wall, bool)]),
                depth=np.concatenate([solid["depth"], np.full(n_wall, np.nan)]),
                q=np.concatenate([solid["q"], np.zeros(n_wall)]),
                surface=np.concatenate([solid["surface"].astype(bool), np.zeros(n_wall, bool)]),
                normal=np.concatenate([solid["normal"].reshape(-1, 3), np.zeros((n_wall, 3))]))


def read_index(run_dir, state: str | None = None) -> tuple:
    """(folder, index) of a run folder's state pieces: ``state`` "final" or "last_good", None:
    whichever the run wrote (final first)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise MergeError(f"merge: {str(run_dir)!r} is not a folder")
    states = STATES if state is None else (state,)
    for s in states:
        path = run_dir / s / "index.json"
        if path.is_file():
            break
    else:
        raise MergeError(f"merge: {str(run_dir)!r} holds no state pieces ({' or '.join(f'{s}/index.json' for s in states)}); "
                         "is it a run's --out folder?")
    try:
        index = json.loads(path.read_text())
        if index.get("format") != FORMAT or not isinstance(index.get("pieces"), list):
            raise ValueError(f"format {index.get('format')!r}")
        int(index["particles"])
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise MergeError(f"merge: {str(path)!r} is not a pieces index ({exc})") from None
    return path.parent, index


def read_final(run_dir, state: str | None = None) -> dict:
    """The final (or last good) state of a run folder as one body (the keys of final.npz), from its
    pieces."""
    folder, index = read_index(run_dir, state)
    pieces = []
    for entry in index["pieces"]:
        path = folder / str(entry.get("file", ""))
        if not path.is_file():
            raise MergeError(f"merge: {str(path)!r}, listed in {str(folder / 'index.json')!r}, is missing")
        try:
            with np.load(path) as f:
                pieces.append({k: f[k] for k in (*SOLID_KEYS, "wall_x", "wall_T")})
        except (OSError, ValueError, KeyError) as exc:
            raise MergeError(f"merge: {str(path)!r} is not a state piece ({exc})") from None
    return merge_pieces(pieces, int(index["particles"]))


def write_merged(run_dir, state: str | None = None) -> tuple:
    """DIR/final.npz (or last_good.npz) from the pieces; returns (path, arrays)."""
    folder, index = read_index(run_dir, state)
    arrays = read_final(run_dir, index["state"])
    target = Path(run_dir) / f"{index['state']}.npz"
    output.write_npz(target, **arrays)
    return target, arrays


def pvtu_sources(path) -> list:
    """The piece files a .pvtu index lists (paths relative to its folder)."""
    root = ET.parse(path).getroot()
    grid = root.find("PUnstructuredGrid")
    if root.get("type") != "PUnstructuredGrid" or grid is None:
        raise MergeError(f"merge: {str(path)!r} is not a PUnstructuredGrid index")
    return [piece.get("Source") for piece in grid.findall("Piece")]


def read_fields(run_dir, k: int) -> dict:
    """The k-th output time's particle fields (fields/fields_<k>.pvtu and its pieces) in id order:
    x (n, 3) and every point array (T, q, id, depth, surface, rank)."""
    index = Path(run_dir) / "fields" / f"fields_{k:04d}.pvtu"
    if not index.is_file():
        raise MergeError(f"merge: {str(index)!r} is missing")
    parts, sources = [], pvtu_sources(index)
    if not sources:
        raise MergeError(f"merge: {str(index)!r} lists no pieces")
    for src in sources:
        path = index.parent / src
        if not path.is_file():
            raise MergeError(f"merge: {str(path)!r}, listed in {str(index)!r}, is missing")
        mesh = meshio.read(path)
        parts.append({"x": mesh.points, **mesh.point_data})
    order = np.argsort(np.concatenate([p["id"] for p in parts]), kind="stable")
    return {key: np.concatenate([p[key] for p in parts])[order] for key in parts[0]}
