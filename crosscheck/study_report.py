"""study.md and accuracy_cost.png of the accuracy-cost study (study.py), from its result dict."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

from sphpetsc import output  # noqa: E402

# Distinct colours, one per configuration family (tab10, then darker hues); black is the front's.
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf", "#000080", "#808000", "#008080", "#800000", "#ff1493", "#4b0082")
MARKER = {"sph": "o", "fem": "s"}


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None else format(v, spec)


def _header(result) -> list:
    ref, pts = result["reference"], result["points"]
    mode = "quick" if result["quick"] else "full"
    lines = [f"# Accuracy against cost: {result['case']} ({mode} study)", "",
             f"* **Reference**: {ref['what']}."]
    if ref["kind"] == "fem" and "dofs" in ref:
        t = ref["timings_s"]
        lines[-1] += (f" {ref['dofs']} dofs, {ref['elements']} elements; its solve took "
                      f"{t['setup'] + t['assemble'] + t['solve']:.1f} s.")
    lines += [f"* **Error**: {pts['definition']}; at tau = 1 (or the last output) and the maximum "
              f"over the output times tau = {', '.join(f'{t:g}' for t in result['output_taus'])}.",
              f"* **Cost**: {result['cost_definition']}. Wall = the whole configuration (SPH: its process, "
              "interpreter start-up included; FEM: the in-process solve call)." + _probe_note(result),
              "* Single runs on a shared machine: compare orders of magnitude, not percent.", ""]
    return lines


def _probe_note(result) -> str:
    """reference_fem counts building the probe matrix (the FEM's error evaluation) as assembly:
    say how much that is, measured again by the study."""
    probe = [r["probe_matrix_s"] for r in result["records"] if r.get("probe_matrix_s") is not None]
    if not probe:
        return ""
    return (f" The FEM's assembly includes building its probe matrix for the judging points: at most "
            f"{max(probe):.3f} s here.")


def _targets_table(result) -> list:
    lines = ["| to reach (max error over tau) | cheapest configuration | cost [s] | its max error [%] |",
             "|---|---|---|---|"]
    for e, best in result["targets"].items():
        if best:
            lines.append(f"| {e} % | {best['label']} | {best['cost_s']:.2f} | {best['error_max']:.3f} |")
        else:
            lines.append(f"| {e} % | not reached | - | - |")
    return lines + [""]


def _records_table(result) -> list:
    lines = ["| configuration | size | error at tau 1 [%] | max error [%] (at tau) | cost [s] | wall [s] | "
             "Pareto |", "|---|---|---|---|---|---|---|"]
    for r in result["records"]:
        if "failed" in r:
            lines.append(f"| {r['label']} | failed: {r['failed']} | | | | | |")
            continue
        lines.append(f"| {r['label']} | {r['size']} {r['size_unit']} | {_fmt(r['error_tau1'])} | "
                     f"{_fmt(r['error_max'])} ({_fmt(r['tau_of_max'], 'g')}) | {r['cost_s']:.2f} | "
                     f"{r['wall_s']:.1f} | {'yes' if r.get('pareto') else ''} |")
    return lines + [""]


def markdown(result) -> str:
    lines = _header(result) + _targets_table(result) + _records_table(result)
    lines += [f"The whole study took {result['study_wall_s']:.0f} s. The command line of every SPH configuration is in study.json (`command`); its summary.json "
              "and surface_history.npz are in `runs/`.", "", f"![accuracy against cost]({result['figure']})", ""]
    return "\n".join(lines)


def _families(records) -> dict:
    """{family: colour}, in order of appearance; no two families share a colour."""
    names = list(dict.fromkeys(r["family"] for r in records))
    if len(names) > len(PALETTE):
        raise ValueError(f"{len(names)} configuration families, only {len(PALETTE)} distinct colours")
    return dict(zip(names, PALETTE))


def _tick_label(value, _position) -> str:
    """Plain numbers (0.5, 2, 20 rather than 5x10^-1) at 1, 2 and 5 times a power of ten only, so
    the minor ticks of a short axis do not run into each other."""
    if value <= 0:
        return ""
    mantissa = value / 10 ** math.floor(math.log10(value) + 1e-9)
    return f"{value:g}" if any(abs(mantissa - m) < 1e-6 for m in (1, 2, 5)) else ""


def figure(path, result) -> str:
    """Cost against max error, log-log: SPH circles, FEM squares, a colour per family, each point
    labelled with its resolution (per side / mesh level), the Pareto front as a black line."""
    good = [r for r in result["records"] if "failed" not in r and r["error_max"] is not None]
    colours = _families(good)
    fig, ax = plt.subplots(figsize=(10.5, 5.6))
    for family, colour in colours.items():
        rs = [r for r in good if r["family"] == family]
        ax.plot([r["cost_s"] for r in rs], [r["error_max"] for r in rs], MARKER[rs[0]["method"]],
                ms=6, color=colour, mec="k", mew=0.4, label=family, zorder=3)
        for r in rs:
            ax.annotate(r["resolution"], (r["cost_s"], r["error_max"]), textcoords="offset points",
                        xytext=(4, 3), fontsize=7, color=colour)
    front = sorted((r for r in good if r.get("pareto")), key=lambda r: r["cost_s"])
    ax.plot([r["cost_s"] for r in front], [r["error_max"] for r in front], "-", color="k", lw=1.3,
            zorder=2, label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    plain = FuncFormatter(_tick_label)
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(plain)
        axis.set_minor_formatter(plain)
    ax.set_xlabel("cost: set-up + solve [s] (error evaluation excluded; FEM: + assembly)")
    ax.set_ylabel("max over tau of the eq. 10 surface error [%]")
    ax.set_title(f"{result['case']}: accuracy against cost (reference: {result['reference']['kind']}; "
                 "labels: per side / FEM mesh level)", fontsize=10)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)
    output.atomic(path, lambda p: fig.savefig(p, dpi=120, bbox_inches="tight", format="png"))
    plt.close(fig)
    return path.name
