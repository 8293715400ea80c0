"""The largest run on this machine (issue 16): a 1e7-particle static cuboid (272 x 272 x 136,
h_ratio 1.5, the default operator) to tau 0.2 on 2 ranks, its set-up time, wall time and the peak
resident memory of every rank (VmHWM), through the solver's own run (run_driver.py).

    python -m benchmarks.performance.largest_run [--per-side 272] [--ranks 2] [--end-tau 0.2]

About 25 min on the 2-core machine; the acceptance is a peak below 20 GB summed over the ranks.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from ..common import MPIEXEC, ROOT, record


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-side", type=int, default=272)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--end-tau", type=float, default=0.2)
    args = ap.parse_args(argv)
    sets = [f"particles.per_side={args.per_side}", f"run.end_tau={args.end_tau}", "run.dt='auto'",
            "sph.h_ratio=1.5"]
    cmd = [str(MPIEXEC), "-n", str(args.ranks), sys.executable, "-m", "benchmarks.performance.run_driver"]
    for s in sets:
        cmd += ["--set", s]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    out = json.loads(next(l for l in proc.stdout.splitlines() if l.startswith("@@ "))[3:])
    peaks = [m["peak_kib"] for m in out["memory_per_rank"]]
    t = out["timings_s"]
    text = ("# The largest run on this machine (benchmarks/performance/largest_run.py)\n\n"
            f"`{' '.join(cmd[3:])}` ({' '.join(sets)})\n\n"
            "| particles | ranks | steps | set-up (s) | solve (s) | wall (s) | peak per rank (GiB) | peak in all (GiB) |\n"
            "|---:|---:|---:|---:|---:|---:|---|---:|\n"
            f"| {out['particles']} | {out['ranks']} | {out['steps']} | {t['setup']:.0f} | {t['solve']:.0f} "
            f"| {out['wall_s']:.0f} | {' / '.join(f'{p / 2**20:.2f}' for p in peaks)} | {sum(peaks) / 2**20:.2f} |\n\n"
            f"Set-up phases (s, max over ranks): "
            + ", ".join(f"{k} {v:.1f}" for k, v in t.items() if k not in ("solve", "observe", "total")) + "\n")
    record("largest_run", {"command": cmd, "sets": sets, **out, "peak_total_gib": sum(peaks) / 2**20}, text)


if __name__ == "__main__":
    main()
