"""SPH against the FEM reference on the seven-sphere cluster (powder-cluster: spheres of radius
2 w0, necks 5 %, on a 14 x 14 x 2 w0 substrate held at 0 on its sides and bottom, the paper's
material and static beam on the middle sphere, to tau = 1), through ``python -m crosscheck
compare`` at three SPH resolutions, and why they differ.

    python -m benchmarks.accuracy.powder_fem [--sides 42 49 56] [--level 1] [--fem-levels 0 1 2]
                                             [--ranks 1] [--lattice-check]

1. ``crosscheck compare`` (FEM P2 at ``--level``, default 1) at each resolution, with the scene's SPH method
   (accurate: corrected surface, standard Laplacian, h 1.5 dx, point deposition) and with the
   fourth-order Laplacian and cell deposition (``--set`` only; no solver file changes).
2. The FEM against itself: the same points (every resolution's beam-centre particle, top-layer
   particles within 3 w0 and beam-axis particles down to 3 w0) at ``--fem-levels``, so the FEM's
   own error can be set against the SPH-FEM difference.
3. The FEM on the SPH lattice's own cells (reference_fem.lattice: the staircase body, the beam
   absorbed along the cells' columns, P2 on six tetrahedra per cell; ``--lattice-check`` also at
   2^3 sub-cells for the first resolution): FEM(lattice) - FEM(exact) is the staircase,
   SPH - FEM(lattice) the SPH operator on its own body.
4. The top-layer difference by where the particles are: the middle sphere, the outer spheres
   (heated by the beam's tail and through the necks), the substrate in the gaps.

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
from sphpetsc.probes import column_at, surface_layer
from sphpetsc.scene import load_scene

from ..common import ROOT, record, run_command

CASE = "powder-cluster"
AXIS_DEPTH_W0 = 3.0                 # as crosscheck.compare
SETTINGS = {
    "scene (corrected, standard, point)": [],
    "fourth_order + cell deposition": ["sph.laplacian='fourth_order'", "laser.deposition='cell'"],
}


def _compare(side, label, overrides, level, ranks):
    """One ``crosscheck compare``: its last row, methods and the SPH field at tau = 1."""
    over = [f"particles.per_side={side}", *overrides]
    with tempfile.TemporaryDirectory() as tmp:
        cmd = run_command("crosscheck", CASE, tmp, over, ["--level", str(level)], ranks=ranks, subcommand="compare")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        wall = time.perf_counter() - t0
        if proc.returncode:
            raise RuntimeError(proc.stderr[-2000:])
        c = json.loads((Path(tmp) / "comparison.json").read_text())
        with np.load(Path(tmp) / "sph" / "final.npz") as f:
            solid = ~f["wall"]
            field = {"x": f["x"][solid], "T": f["T"][solid], "depth": f["depth"][solid]}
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


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sides", type=int, nargs="+", default=[42, 49, 56])
    ap.add_argument("--level", type=int, default=1, help="the compare's FEM level")
    ap.add_argument("--fem-levels", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--ranks", type=int, default=1)
    ap.add_argument("--lattice-check", action="store_true", help="FEM on the lattice at 2^3 sub-cells too")
    args = ap.parse_args(argv)
    scenes = {n: load_scene(CASE, [f"particles.per_side={n}"]) for n in args.sides}
    base = scenes[args.sides[0]]
    runs, fields = [], {}
    for n in args.sides:
        for label, over in SETTINGS.items():
            row, field = _compare(n, label, over, args.level, args.ranks)
            runs.append(row)
            fields[(n, label)] = field
    default = next(iter(SETTINGS))
    lattice_fields = {n: fields[(n, default)] for n in args.sides}
    points, index = _fem_points(base, lattice_fields)
    fem = _fem_levels(base, args.fem_levels, points)
    result = analyse(args, scenes, runs, fields, lattice_fields, points, index, fem)
    record("powder_fem", result, markdown(result))


def analyse(args, scenes, runs, fields, lattice_fields, points, index, fem) -> dict:
    """Everything the tables show, from the runs and the FEM solves."""
    default, alt = list(SETTINGS)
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
        for label in SETTINGS:
            f = fields[(n, label)]
            key = "default" if label == default else "alt"
            row[f"sph_{key}_centre"] = float(f["T"][sets["centre"][0]])
            row[f"sph_{key}_vs_lattice_pct"] = _rel(row[f"sph_{key}_centre"], row["lattice_fem"][0]["T"])
            row[f"sph_{key}_vs_fem_pct"] = _rel(row[f"sph_{key}_centre"], c_ref)
            row[f"groups_{key}"] = _by_group(scene, f, sets, T[ref["level"]]["surface"])
            row[f"groups_{key}_vs_lattice"] = _by_group(scene, f, sets, T_lat)
        per_side.append(row)
    return {"case": CASE, "compare_level": args.level, "fem_levels": args.fem_levels, "settings": SETTINGS,
            "runs": runs, "fem": [{k: v for k, v in f.items() if k != "T"} for f in fem], "fem_self": fem_self,
            "per_side": per_side}


def _f(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def markdown(r) -> str:
    lv, fine = r["compare_level"], max(r["fem_levels"])
    lines = [f"# SPH vs FEM on the seven-sphere cluster ({r['case']}) at tau = 1", "",
             f"`python -m benchmarks.accuracy.powder_fem` (results/powder_fem.json): `python -m crosscheck compare "
             f"{r['case']} --set particles.per_side=N --level {lv}` (FEM P2).  Centre = the top particle on the beam "
             "axis (FEM evaluated there); surface and axis = eq. 10 with the FEM as the reference over the top "
             "particle layer within 3 w0 of the spot and the axis particles down to 3 w0.", "",
             "| per side | particles | SPH settings | centre SPH [K] | centre FEM [K] | centre diff [%] | "
             "surface diff [%] | axis diff [%] | FEM dofs | compare wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for x in r["runs"]:
        lines.append(f"| {x['per_side']} | {x['particles']} | {x['settings']} | {x['centre_sph']:.2f} | "
                     f"{x['centre_fem']:.2f} | {x['centre_difference_pct']:+.2f} | {x['sph_vs_fem_surface']:.2f} | "
                     f"{x['sph_vs_fem_axis']:.2f} | {x['fem_dofs']} | {x['wall_s']:.0f} |")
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
              f"FEM exact, level {lv} [K] | FEM lattice [K] | staircase [%] | SPH scene [K] | vs lattice [%] | "
              "SPH 4th + cell [K] | vs lattice [%] | vs exact [%] |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in r["per_side"]:
        lat = p["lattice_fem"][0]["T"]
        lines.append(f"| {p['per_side']} | {p['dx'] * 1e6:.3f} | {p['centre_sph_depth'] * 1e6:.2f} / "
                     f"{p['centre_true_depth'] * 1e6:.2f} | {p['cap']['ratio']:.3f} | {p['fem_centre'][str(lv)]:.2f} | "
                     f"{lat:.2f} | {p['staircase_pct']:+.2f} | {p['sph_default_centre']:.2f} | "
                     f"{p['sph_default_vs_lattice_pct']:+.2f} | {p['sph_alt_centre']:.2f} | "
                     f"{p['sph_alt_vs_lattice_pct']:+.2f} | {p['sph_alt_vs_fem_pct']:+.2f} |")
    checks = [(p["per_side"], la) for p in r["per_side"] for la in p["lattice_fem"][1:]]
    for n, la in checks:
        lines += ["", f"FEM on the lattice at {n}/side with 2^3 sub-cells ({la['dofs']} dofs): {la['T']:.2f} K "
                  f"(one cell: {next(p for p in r['per_side'] if p['per_side'] == n)['lattice_fem'][0]['T']:.2f} K)."]
    sp = [f"{p['per_side']}: {p['centre_spread']['spread_pct']:.2f} %" for p in r["per_side"]]
    lines += ["", "Spread of SPH T over the lattice's symmetric top cells of the beam axis (scene settings): "
              + ", ".join(sp) + ".", "", "## The top layer by place (FEM level " + str(lv) + ")", "",
              "| per side | difference | place | points | reference T range [K] | mean [%] | mean abs [%] |",
              "|---|---|---|---|---|---|---|"]
    for p in r["per_side"]:
        for key, label in (("default", "SPH scene - FEM"), ("alt", "SPH 4th + cell - FEM"),
                           ("lattice_vs_fem", "FEM lattice - FEM"), ("default_vs_lattice", "SPH scene - FEM lattice"),
                           ("alt_vs_lattice", "SPH 4th + cell - FEM lattice")):
            for place, g in p[f"groups_{key}"].items():
                lines.append(f"| {p['per_side']} | {label} | {place} | {g['points']} | {g['T_fem_min']:.2f} - "
                             f"{g['T_fem_max']:.1f} | {g['mean_pct']:+.1f} | {g['mean_abs_pct']:.1f} |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
