"""SPH against the FEM reference on the seven-sphere cluster (powder-cluster: spheres of radius
2 w0, necks 5 %, on a 14 x 14 x 2 w0 substrate held at 0 on its sides and bottom, the paper's
material and static beam on the middle sphere, to tau = 1), through ``python -m crosscheck
compare`` at three SPH resolutions, why they differ, and what the fourth-order Laplacian's
undershoot is on the powder beds.

    python -m benchmarks.accuracy.powder_fem [--sides 42 49 56] [--level 1] [--fem-levels 0 1 2]
                                             [--ranks 1] [--lattice-check] [--layer-level 0]
                                             [--layer-sides 36 48 72] [--no-layer] [--no-steady]

1. ``crosscheck compare`` (FEM P2 at ``--level``, default 1) at each resolution with three SPH
   settings (``--set`` only; corrected surface, h 1.5 dx): the standard Laplacian with point
   deposition (the powder's default before issue 14's figure), the fourth-order Laplacian with point
   deposition and with cell deposition; the markdown names the scene's own choice.
2. The FEM against itself: the same points (every resolution's beam-centre particle, top-layer
   particles within 3 w0 and beam-axis particles down to 3 w0) at ``--fem-levels``, so the FEM's
   own error can be set against the SPH-FEM difference.
3. The FEM on the SPH lattice's own cells (reference_fem.lattice: the staircase body, the beam
   absorbed along the cells' columns, P2 on six tetrahedra per cell; ``--lattice-check`` also at
   2^3 sub-cells for the first resolution): FEM(lattice) - FEM(exact) is the staircase,
   SPH - FEM(lattice) the SPH operator on its own body.
4. The top-layer difference by where the particles are: the middle sphere, the outer spheres
   (heated by the beam's tail and through the necks), the substrate in the gaps.
5. The generated bed (powder-layer, 19 spheres, at its own 72 per side): the three settings against
   one FEM solve (P2, ``--layer-level``, default 0) at tau 1 (``--no-layer`` skips it).
6. The undershoot, min T / max T, of each setting: to tau 1 (the run's maximum principle, sampled
   every 0.01 tau) on the cluster at ``--sides`` and on the generated bed at ``--layer-sides``; and at
   the steady state (backward Euler, steps of tau 1000, to tau 8000; ``--no-steady`` skips it),
   with why: at the generated bed's steady state (48 per side, fourth order, point) the conduction
   of its coldest particle split into pairs whose segment stays in the solid and pairs across a gap
   between spheres (the fourth-order weights are negative beyond 2 h2 = 2 dx: across a gap they
   draw heat from the cold sphere into the hot one).

Resolutions that are multiples of 7 put the substrate's top (rounded to the lattice anchored at the
middle sphere's apex) 1 um above the exact one at all three; the run (tau 1) never heats it.
Writes results/powder_fem.json/.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import reference_fem
from reference_fem import bed as fbed
from reference_fem import errors as ferrors
from reference_fem.lattice import cell_depth, cell_mesh
from reference_fem.source import entry_height
from sphpetsc import reference
from sphpetsc.geometry import base_top, build_particles
from sphpetsc.merge import read_final
from sphpetsc.probes import column_at, surface_layer
from sphpetsc.scene import load_scene

from ..common import ROOT, record, run_command, run_compare

CASE = "powder-cluster"
LAYER = "powder-layer"
AXIS_DEPTH_W0 = 3.0                 # as crosscheck.compare
# every setting explicit, so the tables keep their meaning whatever the scene's default
SETTINGS = {
    "standard + point": ["sph.laplacian='standard'", "laser.deposition='point'"],
    "fourth_order + point": ["sph.laplacian='fourth_order'", "laser.deposition='point'"],
    "fourth_order + cell": ["sph.laplacian='fourth_order'", "laser.deposition='cell'"],
}
KEYS = dict(zip(SETTINGS, ("standard", "fourth", "fourth_cell")))
STEADY_TAU, STEADY_STEP_TAU = 8000.0, 1000.0     # backward Euler to the steady state


def scene_setting(case=CASE) -> str:
    """The label of SETTINGS that the scene resolves to by default."""
    s = load_scene(case)
    for label, over in SETTINGS.items():
        if over == [f"sph.laplacian='{s.sph.laplacian}'", f"laser.deposition='{s.laser.deposition}'"]:
            return label
    return "(none of these)"


def _compare(side, label, overrides, level, ranks):
    """One ``crosscheck compare``: its last row, methods and the SPH field at tau = 1."""
    over = [f"particles.per_side={side}", *overrides]

    def sph_field(out):
        f = read_final(out / "sph")
        solid = ~f["wall"]
        return {"x": f["x"][solid], "T": f["T"][solid], "depth": f["depth"][solid]}
    c, wall, field = run_compare(CASE, over, ["--level", str(level)], ranks, read=sph_field)
    last = c["by_tau"][-1]
    print(f"  {side}/side, {label}: centre {last['centre_sph']:.2f} vs {last['centre_fem']:.2f} K "
          f"({last['centre_difference_pct']:+.2f} %), surface {last['sph_vs_fem_surface']:.2f} %, "
          f"wall {wall:.0f} s", flush=True)
    return {"per_side": side, "settings": label, "overrides": over, "wall_s": wall, "tau": last["tau"],
            "particles": c["methods"]["sph"]["size"], "fem_dofs": c["methods"]["fem"]["size"],
            **{k: last[k] for k in ("centre_sph", "centre_fem", "centre_difference_pct", "sph_vs_fem_surface",
                                    "sph_vs_fem_axis", "surface_points")},
            "fem_energy": c["methods"]["fem"]["energy"]}, field


def _sets(scene, field):
    """The compare's point sets of one SPH lattice (crosscheck.compare): surface, axis, centre."""
    x, depth, dx, t = field["x"], field["depth"], scene.dx, scene.end_time
    surf = np.flatnonzero(surface_layer(depth, dx) & reference.near_spot(x, scene, t))
    xc, yc = scene.path.centre(t)
    axis = column_at(x, depth, float(xc), float(yc), dx)
    axis = axis[depth[axis] <= AXIS_DEPTH_W0 * scene.laser.w0]
    return {"surface": surf, "axis": axis, "centre": axis[:1]}


def _groups(scene, x):
    """Where each point is: 0 the middle sphere, 1 an outer sphere, 2 the substrate."""
    bed = fbed.bed_of(scene)
    d = np.linalg.norm(x[:, None, :] - bed.centres[None], axis=2) <= bed.radii[None] * (1 + 1e-12)
    g = np.where(d[:, 0], 0, np.where(d.any(axis=1), 1, 2))
    return np.where(x[:, 2] <= bed.z_top, 2, g)


def _fem_points(scene, fields):
    """Every lattice's compare points and the FEM's own (apex, surface grid at tau 1), stacked."""
    blocks, index, n = [], {}, 0
    t = scene.end_time
    xc, yc = scene.path.centre(t)
    own = np.vstack([[[float(xc), float(yc), float(entry_height(scene, xc, yc))]],
                     ferrors.surface_points(scene, t).T])
    for key, field in list(fields.items()) + [("fem", {"x": own})]:
        idx = np.arange(len(field["x"])) if key == "fem" else np.unique(np.concatenate(list(_sets(scene, field).values())))
        blocks.append(field["x"][idx])
        index[key] = (idx, np.arange(n, n + idx.size))
        n += idx.size
    return np.vstack(blocks), index


def _at(values, index, key, ids):
    """FEM values at the lattice points ``ids`` (indices into that lattice's field)."""
    idx, cols = index[key]
    return values[cols[np.searchsorted(idx, ids)]]


def _fem_levels(scene, levels, points):
    out = []
    for level in levels:
        t0 = time.perf_counter()
        r = reference_fem.solve(scene, order=2, level=level, probe_points=points)
        s = r.summary
        out.append({"level": level, "dofs": s["dofs"], "elements": s["elements"], "wall_s": time.perf_counter() - t0,
                    "cost_s": s["timings_s"]["total"], "energy": s["energy"], "probes": s["probes"],
                    "T": r.probe_values[-1]})
        print(f"  FEM level {level}: {s['dofs']} dofs, {out[-1]['wall_s']:.0f} s", flush=True)
    return out


def _lattice_fem(scene, subdivide, points):
    """FEM (P2) on the SPH lattice's cells of ``scene``; T at tau = 1 at ``points``."""
    p = build_particles(scene)
    cells, dx = p.cell[:p.n_solid], p.dx
    lx, ly, _ = scene.body_size
    zt = base_top(scene)
    zb = zt - scene.lattice_shape[2] * dx
    faces = {"xmin": (0, -lx / 2, zt), "xmax": (0, lx / 2, zt), "ymin": (1, -ly / 2, zt),
             "ymax": (1, ly / 2, zt), "zmin": (2, zb, zt)}
    t0 = time.perf_counter()
    fm = cell_mesh(cells, dx, faces, subdivide)
    r = reference_fem.solve(scene, order=2, fem_mesh=fm, depth=cell_depth(cells, dx), probe_points=points)
    return {"subdivide": subdivide, "dofs": r.summary["dofs"], "wall_s": time.perf_counter() - t0,
            "deposited_vs_exact_absorbed": r.summary["energy"]["deposited_vs_absorbed"], "T": r.probe_values[-1]}


def _rel(a, b):
    return float(100.0 * (a - b) / b)


def _by_group(scene, field, sets, T_fem):
    """Mean relative SPH - FEM difference [%] over the surface set, per group."""
    ids = sets["surface"]
    g = _groups(scene, field["x"][ids])
    out = {}
    for k, name in enumerate(("middle sphere", "outer spheres", "substrate")):
        m = g == k
        if m.any():
            rel = (field["T"][ids][m] - T_fem[m]) / T_fem[m]
            out[name] = {"points": int(m.sum()), "mean_abs_pct": float(100 * np.abs(rel).mean()),
                         "mean_pct": float(100 * rel.mean()), "T_fem_min": float(T_fem[m].min()),
                         "T_fem_max": float(T_fem[m].max())}
    return out


def _scatter(field, sets, values):
    """A field-sized array holding ``values`` at the surface set (for :func:`_by_group`)."""
    out = np.full(len(field["x"]), np.nan)
    out[sets["surface"]] = values
    return out


def _cap_volume(scene):
    """The middle sphere's top layer of cells (dx under the apex) against its exact cap."""
    p = build_particles(scene)
    cells, dx = p.cell[:p.n_solid], p.dx
    bed = fbed.bed_of(scene)
    c, r = bed.centres[0], bed.radii[0]
    apex = c[2] + r
    top = (cells[:, 2] > apex - dx) & (np.linalg.norm(cells - c, axis=1) <= r)
    exact = np.pi * dx * dx * (r - dx / 3.0)
    return {"cells": int(top.sum()), "lattice_m3": float(top.sum() * dx ** 3), "exact_m3": float(exact),
            "ratio": float(top.sum() * dx ** 3 / exact)}


def _centre_spread(field, sets, scene):
    """SPH T of the particles tied for the top of the beam axis (the lattice's symmetric cells)."""
    ids = sets["axis"]
    top = ids[np.isclose(field["depth"][ids], field["depth"][ids[0]])]
    T = field["T"][top]
    return {"particles": int(top.size), "min": float(T.min()), "max": float(T.max()),
            "spread_pct": float(100 * (T.max() - T.min()) / T.mean())}


def _sph(case, overrides, ranks, petsc=(), field=False):
    """One ``python -m sphpetsc`` run: its summary and, with ``field``, its solid particles at the end."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = run_command("sphpetsc", case, tmp, overrides, ["--no-fields", *petsc], ranks)
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if proc.returncode:
            raise RuntimeError(f"{' '.join(cmd)}:\n{proc.stderr[-2000:]}")
        summary = json.loads((Path(tmp) / "summary.json").read_text())
        out = None
        if field:
            f = read_final(tmp)
            solid = ~f["wall"]
            out = {"x": f["x"][solid], "T": f["T"][solid], "depth": f["depth"][solid]}
    return summary, out


def _undershoot(case, side, label, ranks):
    """min T / max T of one setting over a run to the scene's end (tau 1), sampled every 0.01 tau."""
    s, _ = _sph(case, [f"particles.per_side={side}", "run.output_every_tau=0.01", *SETTINGS[label]], ranks)
    lo = s["maximum_principle"]["lowest"]
    row = {"case": case, "per_side": side, "settings": label, "particles": s["particles"], "to_tau": s["end_tau"],
           "min_over_max": lo["min_over_max"], "min_T": lo["min_T"], "at_tau": lo["tau"],
           "centre_K": s["beam_centre_history"][-1]["T"]}
    print(f"  undershoot {case} {side}/side, {label}: {row['min_over_max']:+.2e} at tau {row['at_tau']:g}", flush=True)
    return row


def _steady(case, side, label, ranks, field=False):
    """The steady state: backward Euler in steps of STEADY_STEP_TAU to STEADY_TAU."""
    base = load_scene(case)
    t_tau = base.laser.w0 ** 2 / (4.0 * base.material.diffusivity)
    over = [f"particles.per_side={side}", f"run.end_tau={STEADY_TAU!r}", f"run.output_every_tau={STEADY_STEP_TAU!r}",
            *SETTINGS[label]]
    petsc = ["-ts_type", "beuler", "-ts_time_step", repr(STEADY_STEP_TAU * t_tau), "-ts_adapt_type", "none"]
    t0 = time.perf_counter()
    s, f = _sph(case, over, ranks, petsc, field=True)
    h = s["beam_centre_history"]
    row = {"case": case, "per_side": side, "settings": label, "to_tau": s["end_tau"], "centre_K": h[-1]["T"],
           "centre_last_step_change": (h[-1]["T"] - h[-2]["T"]) / h[-1]["T"],
           "min_T": float(f["T"].min()), "max_T": float(f["T"].max()),
           "min_over_max": float(f["T"].min() / f["T"].max()),
           "negative_particles": int((f["T"] < 0).sum()), "particles": int(f["T"].size),
           "wall_s": time.perf_counter() - t0}
    print(f"  steady {case} {side}/side, {label}: min/max {row['min_over_max']:+.2e} ({row['min_T']:.2f} K), "
          f"centre {row['centre_K']:.2f} K", flush=True)
    return row, (f if field else None)


def _operator(scene):
    """The scene's conduction matrix L on one rank (as the run builds it) and its row positions."""
    from sphpetsc.conduction import assemble_rows
    from sphpetsc.kernels import SUPPORT
    from sphpetsc.partition import local_particles, make_layout
    from sphpetsc.surface import detect
    from sphpetsc.treatments import TangentPlanes
    p = build_particles(scene)
    lay = make_layout(p, 1, 0)
    ids = local_particles(p, lay, SUPPORT * scene.h)
    r = detect(p.x[ids], p.volume[ids], ~p.wall[ids], lay.n_local, h=scene.h, dx=p.dx)
    sid = ids[:lay.n_local][r.flag]
    treatment = TangentPlanes.at_nearest(p.x[ids], p.x[sid], r.normal[r.flag], p.dx, SUPPORT * scene.h)
    L = assemble_rows(p, lay, ids, h=scene.h, laplacian=scene.sph.laplacian, treatment=treatment).matrix
    return L.tocsr(), p.x[ids[:lay.n_local]], p.dx


def _in_solid(scene, points):
    return scene.packing.inside(points) | (points[:, 2] <= base_top(scene))


def _gap_budget(case, side, field):
    """Why the fourth-order operator undershoots on a bed with gaps: the pairs of L whose midpoint
    lies outside the solid (across a gap between spheres), by the sign of their weight, for both
    Laplacians; and, in the fourth-order steady field ``field``, the coldest particle's conduction
    (sum_b L_ab (T_b - T_a), W) from the pairs whose segment stays in the solid and from the others."""
    from scipy.spatial import cKDTree
    out = {"case": case, "per_side": side}
    for lap in ("standard", "fourth_order"):
        scene = load_scene(case, [f"particles.per_side={side}", f"sph.laplacian='{lap}'"])
        L, x, dx = _operator(scene)
        c = L.tocoo()
        off = c.row != c.col
        i, j, v = c.row[off], c.col[off], c.data[off]
        gap = ~_in_solid(scene, 0.5 * (x[i] + x[j]))
        out[lap] = {"pairs": int(off.sum()), "negative_pairs": int((v < 0).sum()), "gap_pairs": int(gap.sum()),
                    "gap_pairs_negative": int((gap & (v < 0)).sum()),
                    "gap_conductance_positive": float(v[gap & (v > 0)].sum()),
                    "gap_conductance_negative": float(v[gap & (v < 0)].sum()),
                    "gap_r_over_dx": [float(np.linalg.norm(x[i[gap]] - x[j[gap]], axis=1).min() / dx),
                                      float(np.linalg.norm(x[i[gap]] - x[j[gap]], axis=1).max() / dx)]}
    d, m = cKDTree(field["x"]).query(x)
    assert d.max() < 1e-9 * dx
    T = field["T"][m]
    a = int(np.argmin(T))
    row = L.getrow(a)
    nb = row.indices[row.indices != a]
    w = row.data[row.indices != a]
    seg = np.linspace(0.1, 0.9, 9)
    through = np.array([_in_solid(scene, x[a] + seg[:, None] * (x[b] - x[a])).all() for b in nb])
    flux = w * (T[nb] - T[a])
    out["coldest"] = {"x_um": (x[a] * 1e6).tolist(), "T": float(T[a]), "neighbours": int(nb.size),
                      "through_solid_W": float(flux[through].sum()), "across_gap_W": float(flux[~through].sum()),
                      "across_gap_pairs": int((~through).sum()),
                      "across_gap_negative_pairs": int((~through & (w < 0)).sum()),
                      "across_gap_T_range": ([float(T[nb[~through]].min()), float(T[nb[~through]].max())]
                                             if (~through).any() else None)}
    return out


def _layer(args):
    """The generated bed at its own resolution: the three settings against one FEM solve at tau 1."""
    scene = load_scene(LAYER)
    fields, rows = {}, []
    for label, over in SETTINGS.items():
        t0 = time.perf_counter()
        s, f = _sph(LAYER, over, args.ranks, field=True)
        fields[label] = f
        rows.append({"settings": label, "particles": s["particles"], "wall_s": time.perf_counter() - t0})
    first = fields[next(iter(SETTINGS))]
    assert all(np.array_equal(f["x"], first["x"]) for f in fields.values())
    sets = _sets(scene, first)
    pts = np.unique(np.concatenate(list(sets.values())))
    t0 = time.perf_counter()
    r = reference_fem.solve(scene, order=2, level=args.layer_level, probe_points=first["x"][pts])
    fem_wall = time.perf_counter() - t0
    T_fem = r.probe_values[-1]
    fem = {k: T_fem[np.searchsorted(pts, ids)] for k, ids in sets.items()}
    for row in rows:
        T = fields[row["settings"]]["T"]
        row.update({"centre_sph": float(T[sets["centre"][0]]), "centre_fem": float(fem["centre"][0]),
                    "centre_difference_pct": _rel(float(T[sets["centre"][0]]), float(fem["centre"][0])),
                    "sph_vs_fem_surface": reference.eq10(T[sets["surface"]], fem["surface"]),
                    "sph_vs_fem_axis": reference.eq10(T[sets["axis"]], fem["axis"]),
                    "surface_points": int(sets["surface"].size)})
        print(f"  {LAYER} {scene.particles.per_side}/side, {row['settings']}: centre {row['centre_sph']:.2f} vs "
              f"{row['centre_fem']:.2f} K ({row['centre_difference_pct']:+.2f} %)", flush=True)
    return {"case": LAYER, "per_side": scene.particles.per_side, "fem_level": args.layer_level,
            "fem_dofs": r.summary["dofs"], "fem_wall_s": fem_wall, "fem_energy": r.summary["energy"], "runs": rows}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sides", type=int, nargs="+", default=[42, 49, 56])
    ap.add_argument("--level", type=int, default=1, help="the compare's FEM level")
    ap.add_argument("--fem-levels", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--ranks", type=int, default=1)
    ap.add_argument("--lattice-check", action="store_true", help="FEM on the lattice at 2^3 sub-cells too")
    ap.add_argument("--layer-level", type=int, default=0, help="the FEM level on the generated bed")
    ap.add_argument("--layer-sides", type=int, nargs="+", default=[36, 48, 72],
                    help="the generated bed's resolutions for the undershoot")
    ap.add_argument("--no-layer", action="store_true", help="skip the generated bed against the FEM")
    ap.add_argument("--no-steady", action="store_true", help="skip the steady-state undershoot")
    args = ap.parse_args(argv)
    scenes = {n: load_scene(CASE, [f"particles.per_side={n}"]) for n in args.sides}
    base = scenes[args.sides[0]]
    runs, fields = [], {}
    for n in args.sides:
        for label, over in SETTINGS.items():
            row, field = _compare(n, label, over, args.level, args.ranks)
            runs.append(row)
            fields[(n, label)] = field
    lattice_fields = {n: fields[(n, next(iter(SETTINGS)))] for n in args.sides}
    points, index = _fem_points(base, lattice_fields)
    fem = _fem_levels(base, args.fem_levels, points)
    result = analyse(args, scenes, runs, fields, lattice_fields, points, index, fem)
    result["layer"] = None if args.no_layer else _layer(args)
    jobs = [(CASE, n) for n in args.sides] + [(LAYER, n) for n in args.layer_sides]
    result["undershoot"] = [_undershoot(c, n, label, args.ranks) for c, n in jobs for label in SETTINGS]
    result["steady"], result["gap_budget"] = [], None
    if not args.no_steady:
        keep = (LAYER, 48, "fourth_order + point")
        for c, n in jobs:
            for label in SETTINGS:
                row, field = _steady(c, n, label, args.ranks, field=(c, n, label) == keep)
                result["steady"].append(row)
                if field is not None:
                    result["gap_budget"] = _gap_budget(LAYER, 48, field)
    record("powder_fem", result, markdown(result))


def analyse(args, scenes, runs, fields, lattice_fields, points, index, fem) -> dict:
    """Everything the cluster's tables show, from the runs and the FEM solves."""
    ref = next(f for f in fem if f["level"] == args.level) if any(f["level"] == args.level for f in fem) else fem[0]
    finest = max(fem, key=lambda f: f["level"])
    n_own = index["fem"][1]
    fem_self = {"apex": {str(f["level"]): float(f["T"][n_own[0]]) for f in fem},
                "surface_grid_mean": {str(f["level"]): float(f["T"][n_own[1:]].mean()) for f in fem},
                "surface_grid_eq10_vs_finest": {str(f["level"]): reference.eq10(f["T"][n_own[1:]], finest["T"][n_own[1:]])
                                                for f in fem}}
    per_side = []
    for n in args.sides:
        scene, field = scenes[n], lattice_fields[n]
        sets = _sets(scene, field)
        T = {f["level"]: {k: _at(f["T"], index, n, ids) for k, ids in sets.items()} for f in fem}
        lat_ids = np.r_[sets["centre"], sets["surface"]]
        lat = [_lattice_fem(scene, 1, field["x"][lat_ids])]
        if args.lattice_check and n == args.sides[0]:
            lat.append(_lattice_fem(scene, 2, field["x"][lat_ids]))
        T_lat = lat[0]["T"][1:]
        c_ref = float(T[ref["level"]]["centre"][0])
        c_fine = float(T[finest["level"]]["centre"][0])
        row = {"per_side": n, "dx": scene.dx, "centre_xyz": field["x"][sets["centre"][0]].tolist(),
               "centre_true_depth": float(entry_height(scene, *field["x"][sets["centre"][0], :2])
                                          - field["x"][sets["centre"][0], 2]),
               "centre_sph_depth": float(field["depth"][sets["centre"][0]]),
               "fem_centre": {str(k): float(v["centre"][0]) for k, v in T.items()},
               "fem_level_vs_finest": {str(k): {"centre_pct": _rel(float(v["centre"][0]), c_fine),
                                               "surface_eq10": reference.eq10(v["surface"], T[finest["level"]]["surface"]),
                                               "axis_eq10": reference.eq10(v["axis"], T[finest["level"]]["axis"])}
                                       for k, v in T.items()},
               "lattice_fem": [{k: (float(v[0]) if k == "T" else v) for k, v in la.items()} for la in lat],
               "groups_lattice_vs_fem": _by_group(scene, {"x": field["x"], "T": _scatter(field, sets, T_lat)}, sets,
                                                  T[ref["level"]]["surface"]),
               "cap": _cap_volume(scene), "centre_spread": _centre_spread(field, sets, scene)}
        row["staircase_pct"] = _rel(row["lattice_fem"][0]["T"], c_ref)
        for label, key in KEYS.items():
            f = fields[(n, label)]
            row[f"sph_{key}_centre"] = float(f["T"][sets["centre"][0]])
            row[f"sph_{key}_vs_lattice_pct"] = _rel(row[f"sph_{key}_centre"], row["lattice_fem"][0]["T"])
            row[f"sph_{key}_vs_fem_pct"] = _rel(row[f"sph_{key}_centre"], c_ref)
            row[f"groups_{key}"] = _by_group(scene, f, sets, T[ref["level"]]["surface"])
            row[f"groups_{key}_vs_lattice"] = _by_group(scene, f, sets, T_lat)
        per_side.append(row)
    return {"case": CASE, "compare_level": args.level, "fem_levels": args.fem_levels, "settings": SETTINGS,
            "keys": KEYS, "scene_setting": {CASE: scene_setting(CASE), LAYER: scene_setting(LAYER)},
            "runs": runs, "fem": [{k: v for k, v in f.items() if k != "T"} for f in fem], "fem_self": fem_self,
            "per_side": per_side}


def _f(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def _mark(r, case, label):
    return f"{label} (the scene's)" if r["scene_setting"].get(case) == label else label


def markdown(r) -> str:
    lv, fine = r["compare_level"], max(r["fem_levels"])
    lines = [f"# SPH vs FEM on the seven-sphere cluster ({r['case']}) at tau = 1", "",
             f"`python -m benchmarks.accuracy.powder_fem` (results/powder_fem.json): `python -m crosscheck compare "
             f"{r['case']} --set particles.per_side=N --level {lv}` (FEM P2).  Centre = the top particle on the beam "
             "axis (FEM evaluated there); surface and axis = eq. 10 with the FEM as the reference over the top "
             "particle layer within 3 w0 of the spot and the axis particles down to 3 w0.  Every setting is corrected "
             "surface, h 1.5 dx, with the Laplacian and the deposition named; \"(the scene's)\" marks the scene's "
             "default.", "",
             "| per side | particles | SPH settings | centre SPH [K] | centre FEM [K] | centre diff [%] | "
             "surface diff [%] | axis diff [%] | FEM dofs | compare wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for x in r["runs"]:
        lines.append(f"| {x['per_side']} | {x['particles']} | {_mark(r, r['case'], x['settings'])} | "
                     f"{x['centre_sph']:.2f} | {x['centre_fem']:.2f} | {x['centre_difference_pct']:+.2f} | "
                     f"{x['sph_vs_fem_surface']:.2f} | {x['sph_vs_fem_axis']:.2f} | {x['fem_dofs']} | {x['wall_s']:.0f} |")
    lines += ["", "Beam-centre difference within 3 % (the acceptance): " + "; ".join(
        f"{label}: " + ", ".join(f"{x['per_side']}/side {x['centre_difference_pct']:+.2f} %"
                                 + ("" if abs(x["centre_difference_pct"]) <= 3 else " (no)")
                                 for x in r["runs"] if x["settings"] == label)
        for label in r["settings"]) + ".  Surface mean difference (eq. 10): " + "; ".join(
        f"{label}: " + ", ".join(f"{x['sph_vs_fem_surface']:.1f} %" for x in r["runs"] if x["settings"] == label)
        for label in r["settings"]) + "."]
    lines += ["", "## The FEM against itself", "",
              "| level | dofs | elements | apex T [K] | surface-grid mean T [K] | surface grid vs finest, eq. 10 [%] | "
              "deposited / absorbed - 1 | energy imbalance | cost [s] |", "|---|---|---|---|---|---|---|---|---|"]
    fs = r["fem_self"]
    for f in r["fem"]:
        k = str(f["level"])
        e = f["energy"]
        lines.append(f"| {f['level']} | {f['dofs']} | {f['elements']} | {fs['apex'][k]:.2f} | "
                     f"{fs['surface_grid_mean'][k]:.3f} | {fs['surface_grid_eq10_vs_finest'][k]:.3f} | "
                     f"{e['deposited_vs_absorbed']:+.2e} | {e['relative_imbalance']:.1e} | {f['cost_s']:.0f} |")
    lines += ["", f"At the compare's points, level {lv} against level {fine}:", "",
              "| per side | centre [%] | surface, eq. 10 [%] | axis, eq. 10 [%] |", "|---|---|---|---|"]
    for p in r["per_side"]:
        d = p["fem_level_vs_finest"][str(lv)]
        lines.append(f"| {p['per_side']} | {d['centre_pct']:+.3f} | {d['surface_eq10']:.3f} | {d['axis_eq10']:.3f} |")
    lines += ["", "## The beam centre: staircase and SPH operator", "",
              "FEM(lattice) = P2 on the SPH lattice's own cells with the beam absorbed along their columns "
              "(reference_fem.lattice); staircase = FEM(lattice) / FEM(exact) - 1 at the centre particle.", "",
              "| per side | dx [um] | centre depth SPH / exact [um] | top-layer cap volume lattice / exact | "
              f"FEM exact, level {lv} [K] | FEM lattice [K] | staircase [%] |", "|---|---|---|---|---|---|---|"]
    for p in r["per_side"]:
        lines.append(f"| {p['per_side']} | {p['dx'] * 1e6:.3f} | {p['centre_sph_depth'] * 1e6:.2f} / "
                     f"{p['centre_true_depth'] * 1e6:.2f} | {p['cap']['ratio']:.3f} | {p['fem_centre'][str(lv)]:.2f} | "
                     f"{p['lattice_fem'][0]['T']:.2f} | {p['staircase_pct']:+.2f} |")
    lines += ["", "| per side | SPH settings | SPH centre [K] | vs FEM lattice [%] | vs FEM exact [%] |",
              "|---|---|---|---|---|"]
    for p in r["per_side"]:
        for label, key in r["keys"].items():
            lines.append(f"| {p['per_side']} | {_mark(r, r['case'], label)} | {p[f'sph_{key}_centre']:.2f} | "
                         f"{p[f'sph_{key}_vs_lattice_pct']:+.2f} | {p[f'sph_{key}_vs_fem_pct']:+.2f} |")
    checks = [(p["per_side"], la) for p in r["per_side"] for la in p["lattice_fem"][1:]]
    for n, la in checks:
        lines += ["", f"FEM on the lattice at {n}/side with 2^3 sub-cells ({la['dofs']} dofs): {la['T']:.2f} K "
                  f"(one cell: {next(p for p in r['per_side'] if p['per_side'] == n)['lattice_fem'][0]['T']:.2f} K)."]
    sp = [f"{p['per_side']}: {p['centre_spread']['spread_pct']:.2f} %" for p in r["per_side"]]
    lines += ["", f"Spread of SPH T over the lattice's symmetric top cells of the beam axis ({next(iter(r['keys']))}): "
              + ", ".join(sp) + ".", "", "## The top layer by place (FEM level " + str(lv) + ")", "",
              "| per side | difference | place | points | reference T range [K] | mean [%] | mean abs [%] |",
              "|---|---|---|---|---|---|---|"]
    for p in r["per_side"]:
        pairs = ([(key, f"SPH {label} - FEM") for label, key in r["keys"].items()] + [("lattice_vs_fem", "FEM lattice - FEM")]
                 + [(f"{key}_vs_lattice", f"SPH {label} - FEM lattice") for label, key in r["keys"].items()])
        for key, label in pairs:
            for place, g in p[f"groups_{key}"].items():
                lines.append(f"| {p['per_side']} | {label} | {place} | {g['points']} | {g['T_fem_min']:.2f} - "
                             f"{g['T_fem_max']:.1f} | {g['mean_pct']:+.1f} | {g['mean_abs_pct']:.1f} |")
    lay = r.get("layer")
    if lay:
        lines += ["", f"## The generated bed ({lay['case']}, {lay['per_side']} per side) at tau = 1", "",
                  f"The three settings against one FEM solve (P2, level {lay['fem_level']}, {lay['fem_dofs']} dofs, "
                  f"{lay['fem_wall_s']:.0f} s; deposited / absorbed - 1 = "
                  f"{lay['fem_energy']['deposited_vs_absorbed']:+.1e}) at the same points as above.", "",
                  "| SPH settings | particles | centre SPH [K] | centre FEM [K] | centre diff [%] | surface diff [%] | "
                  "axis diff [%] |", "|---|---|---|---|---|---|---|"]
        for x in lay["runs"]:
            lines.append(f"| {_mark(r, lay['case'], x['settings'])} | {x['particles']} | {x['centre_sph']:.2f} | "
                         f"{x['centre_fem']:.2f} | {x['centre_difference_pct']:+.2f} | {x['sph_vs_fem_surface']:.2f} | "
                         f"{x['sph_vs_fem_axis']:.2f} |")
    lines += ["", "## The undershoot (min T / max T)", "",
              "To the scene's end (tau 1), the run's maximum principle sampled every 0.01 tau (the lowest "
              "(min T - 0) / max T over the output times; positive = no undershoot):", "",
              "| case | per side | particles | SPH settings | min T / max T | at tau | min T [K] | centre at tau 1 [K] |",
              "|---|---|---|---|---|---|---|---|"]
    for u in r["undershoot"]:
        lines.append(f"| {u['case']} | {u['per_side']} | {u['particles']} | {_mark(r, u['case'], u['settings'])} | "
                     f"{u['min_over_max']:+.2e} | {u['at_tau']:g} | {u['min_T']:+.3g} | {u['centre_K']:.2f} |")
    if r.get("steady"):
        lines += ["", f"At the steady state (backward Euler, steps of tau {STEADY_STEP_TAU:g} to tau {STEADY_TAU:g}; "
                  "the last step's relative change of the centre shows it converged):", "",
                  "| case | per side | SPH settings | centre [K] | last step change | min T [K] | max T [K] | "
                  "min T / max T | particles below 0 |", "|---|---|---|---|---|---|---|---|---|"]
        for u in r["steady"]:
            lines.append(f"| {u['case']} | {u['per_side']} | {_mark(r, u['case'], u['settings'])} | {u['centre_K']:.2f} | "
                         f"{u['centre_last_step_change']:+.1e} | {u['min_T']:+.2f} | {u['max_T']:.1f} | "
                         f"{u['min_over_max']:+.2e} | {u['negative_particles']} of {u['particles']} |")
    g = r.get("gap_budget")
    if g:
        c = g["coldest"]
        lines += ["", f"## Why: pairs across the gaps ({g['case']}, {g['per_side']} per side)", "",
                  "Pairs of the conduction matrix whose midpoint lies outside the solid (across a gap between "
                  "spheres, or between a sphere and the substrate), by the sign of their weight:", "",
                  "| Laplacian | pairs | negative | across a gap | of them negative | their conductance + / - [W/K] | "
                  "r / dx |", "|---|---|---|---|---|---|---|"]
        for lap in ("standard", "fourth_order"):
            o = g[lap]
            lines.append(f"| {lap} | {o['pairs']} | {o['negative_pairs']} | {o['gap_pairs']} | {o['gap_pairs_negative']} | "
                         f"{o['gap_conductance_positive']:.2e} / {o['gap_conductance_negative']:.2e} | "
                         f"{o['gap_r_over_dx'][0]:.2f} - {o['gap_r_over_dx'][1]:.2f} |")
        lines += ["", f"The coldest particle of the fourth-order steady state (at {', '.join(f'{v:.1f}' for v in c['x_um'])} um, "
                  f"T = {c['T']:+.2f} K, {c['neighbours']} neighbours): conduction from the pairs whose segment stays in "
                  f"the solid {c['through_solid_W']:+.3e} W, from the {c['across_gap_pairs']} pairs across a gap "
                  f"({c['across_gap_negative_pairs']} with negative weights, neighbours at "
                  + (f"{c['across_gap_T_range'][0]:.1f} to {c['across_gap_T_range'][1]:.1f} K" if c["across_gap_T_range"]
                     else "-") + f") {c['across_gap_W']:+.3e} W: the steady state balances a draw across the gap "
                  "(negative weights: heat from the cold particle into the hot sphere) with the inflow through the solid."]
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
