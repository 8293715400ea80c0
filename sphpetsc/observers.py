"""Observers: what a run measures and writes at each output time (the third of a run's four steps).

The march calls ``on_output(out)`` on every rank, in the same order, at every output time, with the
rank's own temperatures (its rows, row order; views.LocalViews gives their global ids and
positions).  An observer reduces over the ranks itself (allreduce, or a gather of a set much
smaller than N: the beam column, the surface line, the top layer near the track), so that no rank
holds the whole field; its results are those the whole field would give, on any number of ranks.
Each may return a fragment for rank 0's log line, contributes its part to the summary
(``summary()``: no communication, complete on rank 0) and writes its files at the end
(``finish(out_dir)``: rank 0 only, no communication).  The field files are the exception: every
rank writes its own piece at each output time (FieldFiles).

What an observer has measured is in plain attributes (lists, dicts, numbers, arrays), named by
``state_attrs``; ``state()`` and ``restore()`` read and set them (a checkpoint).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from . import output, process_outputs, reference
from .errors import SceneError
from .probes import Probes, surface_layer
from .views import gather_subset


@dataclass
class Output:
    """One output time, as the observers see it (every rank)."""
    index: int
    tau: float
    t: float
    T: np.ndarray         # (n_local,) temperature rise of this rank's rows, row order
    stored_J: float       # sum m c T over the body (all ranks)
    comm: object = field(default_factory=lambda: MPI.COMM_SELF)   # the run's: the observers' reductions
    source_W: np.ndarray | None = None  # (n_local,) the last step's source per row, W


class Observer:
    state_attrs: tuple = ()

    def on_output(self, out: Output) -> str | None:
        return None

    def summary(self) -> dict:
        return {}

    def finish(self, out_dir: Path | None) -> list:
        """Write this observer's files into out_dir (rank 0); return their names."""
        return []

    def state(self) -> dict:
        """What this observer has measured so far (this rank's share)."""
        return {name: getattr(self, name) for name in self.state_attrs}

    def restore(self, state: dict) -> None:
        for name in self.state_attrs:
            setattr(self, name, state[name])


class Notices(Observer):
    """Warnings known before the march (a spot leaving the body): said once, kept in the summary."""

    def __init__(self, messages, say):
        self.messages = list(messages)
        for msg in self.messages:
            say(f"[sphpetsc] warning: {msg}")

    def summary(self):
        return {"warnings": self.messages}


class MaximumPrinciple(Observer):
    """The discrete maximum principle: no temperature below the initial minimum (T = 0, walls at
    T_wall).  Checked at the output times: the lowest (min T - floor) / max T seen is reported, and the
    first violation beyond round-off (1e-9 of max T) is a warning with a hint."""

    state_attrs = ("violation", "warnings", "lowest")

    def __init__(self, t_floor, ts_type, dt, say, laplacian="standard"):
        self.floor, self.ts_type, self.dt, self.say = t_floor, ts_type, dt, say
        self.laplacian = laplacian
        self.violation, self.warnings = None, []
        self.lowest = {"min_over_max": float("inf")}

    def on_output(self, out):
        comm = out.comm
        tmax = comm.allreduce(float(out.T.max()) if out.T.size else -np.inf, op=MPI.MAX)
        tmin = comm.allreduce(float(out.T.min()) if out.T.size else np.inf, op=MPI.MIN)
        relative = (tmin - self.floor) / max(abs(tmax), 1e-300)
        if relative < self.lowest["min_over_max"]:
            self.lowest = {"min_over_max": relative, "min_T": tmin, "tau": out.tau}
        if self.violation is None and relative < -1e-9:
            self.violation = {"tau": out.tau, "min_T": tmin, "max_T": tmax}
            msg = (f"discrete maximum principle violated at tau {out.tau:g}: min T = {tmin:.4g} K below "
                   f"the initial minimum {self.floor:g} K ({self.ts_type}, dt {self.dt:.3g} s); " + (
                       "the fourth-order Laplacian's negative weights promise no maximum principle "
                       "(sph.laplacian = 'standard' does)" if self.laplacian == "fourth_order" else
                       "an L-stable scheme (beuler, bdf) or a smaller step avoids it"))
            self.warnings.append(msg)
            self.say(f"[sphpetsc] warning: {msg}")
        return f"Tmax {tmax:.5g} K"

    def summary(self):
        return {"maximum_principle": {"violated": self.violation is not None, **(self.violation or {}),
                                      "lowest": self.lowest},
                "warnings": self.warnings}


class BeamCentre(Observer):
    """The top particle on the beam axis (which moves with the spot): the shallowest of the
    column's particles over the ranks (ties: the lowest id)."""

    state_attrs = ("history",)

    def __init__(self, probes: Probes):
        self.probes, self.history = probes, []

    def on_output(self, out):
        axis = self.probes.axis(out.t)
        mine = None
        if axis.size:
            i = axis[0]
            mine = (float(self.probes.depth[i]), int(self.probes.ids[i]), float(out.T[i]))
        tops = [c for c in out.comm.allgather(mine) if c is not None]
        T = min(tops)[2] if tops else float("nan")
        self.history.append({"tau": out.tau, "t": out.t, "T": T, "stored_J": out.stored_J})

    def summary(self):
        return {"beam_centre_history": self.history}


class AnalyticError(Observer):
    """Paper eq. 10 against the analytic solution over the top particle layer within 3 w0 of the
    spot (reference.py: where the analytic solution applies); that layer gathered to rank 0 in id
    order, the error broadcast."""

    state_attrs = ("by_tau",)

    def __init__(self, scene, views, dx):
        self.scene, self.x, self.depth, self.ids = scene, views.x, views.depth, views.ids
        self.surface = surface_layer(views.depth, dx)
        self.by_tau = {}

    def on_output(self, out):
        sel = self.surface & reference.near_spot(self.x, self.scene, out.t)
        near = gather_subset(out.comm, self.ids[sel], x=self.x[sel], depth=self.depth[sel], T=out.T[sel])
        err = None
        if near is not None:
            ref = reference.analytic_field(self.scene, near["x"], near["depth"], out.t)
            err = reference.eq10(near["T"], ref)
        err = out.comm.bcast(err, root=0)
        self.by_tau[f"{out.tau:g}"] = err
        return f"eq10 {err:.3f} %"

    def summary(self):
        worst = max(self.by_tau, key=self.by_tau.get) if self.by_tau else None
        return {"error_vs_analytic": {"metric": "eq10_surface", "by_tau": self.by_tau,
                                      "max": self.by_tau[worst] if worst else None,
                                      "tau_of_max": float(worst) if worst else None}}


class ProbeFile(Observer):
    """probes.csv: the temperatures along the beam axis and along the surface line at each output
    (each line's particles gathered to rank 0: the axis from the surface down, the surface line
    along x, ties by id)."""

    state_attrs = ("rows",)

    def __init__(self, probes: Probes, x):
        self.probes, self.x, self.rows = probes, x, []

    def on_output(self, out):
        p = self.probes
        mine = []
        for line, idx, key in (("axis", p.axis(out.t), p.depth), ("surface", p.surface, p.cell[:, 0])):
            mine.append((line, p.ids[idx], key[idx], self.x[idx], p.depth[idx], out.T[idx]))
        parts = out.comm.gather(mine, root=0)
        if parts is None:
            return
        for k, line in enumerate(("axis", "surface")):
            ids, key, x, depth, T = (np.concatenate([part[k][c] for part in parts]) for c in range(1, 6))
            for i in np.lexsort((ids, key)):
                self.rows.append((out.tau, out.t, line, x[i, 0], x[i, 1], x[i, 2], depth[i], T[i]))

    def finish(self, out_dir):
        if out_dir is None or not self.rows:
            return []
        output.write_csv(out_dir / "probes.csv", ["tau", "t_s", "line", "x_m", "y_m", "z_m", "depth_m", "T_K"],
                         self.rows)
        return ["probes.csv"]


FIELDS_DIR = "fields"        # DIR/fields/fields_<k>.pvtu and DIR/fields/fields_<k>/piece_<rank>.vtu


class FieldFiles(Observer):
    """The particle fields at every output time as ParaView's parallel pieces: each rank writes its
    rows to fields/fields_<k>/piece_<rank>.vtu (point data T, q [W/m^3, the last step's source], id
    [global], depth, surface, rank), then rank 0 writes the index fields/fields_<k>.pvtu; at the end
    fields.pvd lists the indices as a time series (open it in ParaView; merge.read_fields gives one
    array in id order)."""

    state_attrs = ("entries",)

    def __init__(self, out_dir, views, volume, rank):
        self.out_dir, self.views, self.volume, self.rank = Path(out_dir), views, np.asarray(volume), rank
        self.entries = []

    def on_output(self, out):
        v = self.views
        name = f"fields_{out.index:04d}"
        piece = f"{name}/piece_{self.rank:04d}.vtu"
        if v.n:
            folder = self.out_dir / FIELDS_DIR / name
            folder.mkdir(parents=True, exist_ok=True)
            q = out.source_W / self.volume if out.source_W is not None else np.zeros(v.n)
            output.write_vtu(folder / f"piece_{self.rank:04d}.vtu", v.x, {
                "T": np.asarray(out.T, dtype=float), "q": q, "id": v.ids.astype(np.int64), "depth": v.depth,
                "surface": v.surface.astype(np.uint8), "rank": np.full(v.n, self.rank, dtype=np.int32)})
        pieces = out.comm.gather(piece if v.n else None, root=0)     # every piece is on disk
        if pieces is not None:
            index = f"{FIELDS_DIR}/{name}.pvtu"
            output.write_pvtu(self.out_dir / index, [p for p in pieces if p is not None], FIELD_ARRAYS)
            self.entries.append((out.t, index))

    def finish(self, out_dir):
        if not self.entries:
            return []
        output.write_pvd(self.out_dir / "fields.pvd", self.entries)
        return ["fields.pvd"] + [name for _, name in self.entries]


FIELD_ARRAYS = (("T", np.float64, 1), ("q", np.float64, 1), ("id", np.int64, 1), ("depth", np.float64, 1),
                ("surface", np.uint8, 1), ("rank", np.int32, 1))


class SurfaceHistory(Observer):
    """surface_history.npz: the thermal history of the top particle layer within ``radius_w0`` spot
    radii of the beams' lit tracks (or their start), at every output time (the particles eq. 10
    looks at, whatever the reference): tau (n_t,), t (n_t,), id (n,), x (n, 3), depth (n,), T (n_t, n),
    in id order.  The layer is gathered to rank 0 at each output time (construction is collective)."""

    state_attrs = ("taus", "times", "T")

    def __init__(self, scene, views, dx, comm, radius_w0=3.0):
        near = np.zeros(views.n, dtype=bool)
        for las, path in zip(scene.lasers, scene.paths):
            near |= path.distance_to_track(views.x[:, :2], scene.end_time) <= radius_w0 * las.w0 * (1 + 1e-12)
        self.rows = np.flatnonzero(surface_layer(views.depth, dx) & near)
        layer = comm.gather((views.ids[self.rows], views.x[self.rows], views.depth[self.rows]), root=0)
        self.order = self.ids = self.x = self.depth = None
        if layer is not None:                 # rank 0: the layer in id order
            ids = np.concatenate([p[0] for p in layer])
            self.order = np.argsort(ids, kind="stable")          # rank order -> id order
            self.ids = ids[self.order]
            self.x = np.concatenate([p[1] for p in layer])[self.order]
            self.depth = np.concatenate([p[2] for p in layer])[self.order]
        self.taus, self.times, self.T = [], [], []

    def on_output(self, out):
        parts = out.comm.gather(np.asarray(out.T)[self.rows], root=0)
        if parts is None:
            return
        self.taus.append(out.tau)
        self.times.append(out.t)
        self.T.append(np.concatenate(parts)[self.order])

    def finish(self, out_dir):
        if out_dir is None or not self.T:
            return []
        output.write_npz(out_dir / "surface_history.npz", tau=np.array(self.taus), t=np.array(self.times),
                         id=self.ids, x=self.x, depth=self.depth, T=np.array(self.T))
        return ["surface_history.npz"]


class Snapshots(Observer):
    """Keeps (tau, t, T of this rank's rows) of every output time in memory (plots, cross-checks;
    solver.RunResult.merged_snapshots gives them in id order)."""

    state_attrs = ("snapshots",)

    def __init__(self):
        self.snapshots = []

    def on_output(self, out):
        self.snapshots.append((out.tau, out.t, np.array(out.T)))


def travel_direction(scene, t) -> tuple:
    """The first beam's horizontal direction of travel at time t (its last lit motion before t;
    +x when it has not moved): the hot region's length is measured along it."""
    path = scene.path
    direction = (1.0, 0.0)
    for _, _, seg in path.pieces(path.t_start, max(t, path.t_start) + 1e-300):
        if seg.power > 0 and seg.moves:
            d = np.subtract(seg.x1[:2], seg.x0[:2])
            direction = tuple(d / np.hypot(*d))
    return direction


class HotRegion(Observer):
    """summary.json "hot_region": at each output time the extent of the region above
    output.threshold (process_outputs.hot_region, over the ranks): length along the first beam's
    direction of travel, width across it, depth below the top; the melt pool when the threshold is
    the liquidus."""

    key, label = "hot_region", "hot"
    state_attrs = ("rows",)

    def __init__(self, scene, views, dx, threshold=None):
        self.scene, self.x, self.dx = scene, views.x, dx
        self.threshold = scene.output.threshold if threshold is None else threshold
        self.rows = []
        self._lattice = None          # the lattice neighbours over the ranks, once a region is hot

    def _neighbours(self, comm):
        if self._lattice is None:
            self._lattice = process_outputs.LatticeNeighbours(self.x, self.dx, comm)
        return self._lattice

    def on_output(self, out):
        region = process_outputs.hot_region(self.x, out.T, self.dx, self.threshold,
                                            direction=travel_direction(self.scene, out.t), top=0.0,
                                            comm=out.comm, lattice=lambda: self._neighbours(out.comm))
        self.rows.append({"t": out.t, "tau": out.tau, **region})
        return f"{self.label} L {region['length_m'] * 1e6:.1f} um" if region["particles"] else None

    def summary(self):
        return {self.key: self.rows}

    def finish(self, out_dir):
        if out_dir is None or not self.rows:
            return []
        keys = ["t", "tau", "threshold_K", "length_m", "width_m", "depth_m", "volume_m3", "particles"]
        output.write_csv(out_dir / f"{self.key}.csv", keys, [[r[k] for k in keys] for r in self.rows])
        return [f"{self.key}.csv"]


class MeltPool(HotRegion):
    """summary.json "melt_pool": the region above the liquidus (a material with melting), at each
    output time: length, width and depth as for the hot region (threshold_K is the liquidus as a
    rise above material.T0)."""
    key, label = "melt_pool", "melt"

    def __init__(self, scene, views, dx):
        model = scene.material.model
        super().__init__(scene, views, dx, threshold=model.liquidus - model.T0)


class ProbeHistories(Observer):
    """T at the scene's probe points at every step (process_outputs.ProbeInterpolator on every rank,
    a Stepper monitor), with peak, time above output.threshold and the cooling rate at the threshold
    crossing: summary.json "probe_history" and probe_history.csv.  Rank 0 keeps the history; the
    other ranks only contribute to the interpolation."""

    state_attrs = ("history",)          # its samples: state() / restore() below

    def __init__(self, scene, sim):
        points = np.array(scene.output.probe_points, dtype=float)
        x_local = sim.particles.x[sim.layout.owned]
        try:
            self.interp = process_outputs.ProbeInterpolator(x_local, scene.h, points, comm=sim.comm)
        except ValueError as exc:
            raise SceneError(f"output.probes: {exc}") from None
        threshold = scene.output.threshold if scene.output.threshold > 0 else None
        self.history = process_outputs.ProbeHistory(points, threshold)
        self.rank0 = sim.comm.rank == 0
        weak = np.flatnonzero(self.interp.fallback)
        self.warnings = [] if not weak.size else [
            f"output.probes: probe(s) {', '.join(map(str, weak))} have too few neighbours around them (above the "
            "surface or at a thin edge) for the linear interpolation and read the Shepard mean of their "
            "neighbours instead"]
        T0 = np.zeros(sim.layout.n_local)
        self._sample(0.0, T0)

    def _sample(self, t, T_local):
        values = self.interp.values(T_local)
        if self.rank0:
            self.history.add(t, values)

    def __call__(self, t, T_local):          # the Stepper monitor
        self._sample(t, T_local)

    def state(self):
        return {"t": list(self.history.t), "T": list(self.history.T)}

    def restore(self, state):
        self.history.t, self.history.T = list(state["t"]), list(state["T"])

    def summary(self):
        return {"probe_history": self.history.summary(), "warnings": self.warnings} if self.rank0 else {}

    def finish(self, out_dir):
        if out_dir is None or not self.rank0:
            return []
        rows = self.history.rows()
        header = ["t_s"] + [f"T{i}_K" for i in range(len(self.history.points))]
        output.write_csv(out_dir / "probe_history.csv", header, rows)
        return ["probe_history.csv"]
