"""STREAM-style triad a = b + s*c with numpy, for 1 process and for several processes at once.

numpy's ``a = b + s*c`` makes a full-size temporary (s*c) and so moves 5 arrays instead of
STREAM's 3.  The triad here works in cache-sized blocks: ``tmp = s*c[blk]`` stays in L1/L2 and
``a[blk] = b[blk] + tmp`` streams, so the memory traffic is STREAM's (read b and c, write a),
and the bandwidth is counted as STREAM counts it: 24 bytes per element (the write-allocate read
of a is not counted).  The naive two-pass numpy triad is reported too, for reference.

    python -m benchmarks.performance.bandwidth [--n 2e7] [--repeats 7]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import time

import numpy as np

BLOCK = 1 << 14                 # 16 Ki doubles = 128 KiB: the temporary stays in L2


class Triad:
    def __init__(self, n: int):
        self.n = int(n)
        self.a = np.zeros(self.n)
        self.b = np.full(self.n, 1.0)
        self.c = np.full(self.n, 2.0)
        self.tmp = np.empty(BLOCK)
        self.a[:] = 0.0                       # touch every page before timing

    @property
    def bytes(self) -> int:
        return 24 * self.n

    def blocked(self, s=3.0) -> float:
        a, b, c, tmp, n = self.a, self.b, self.c, self.tmp, self.n
        t0 = time.perf_counter()
        for i in range(0, n, BLOCK):
            j = min(i + BLOCK, n)
            t = tmp[: j - i]
            np.multiply(c[i:j], s, out=t)
            np.add(b[i:j], t, out=a[i:j])
        return time.perf_counter() - t0

    def naive(self, s=3.0) -> float:
        t0 = time.perf_counter()
        np.multiply(self.c, s, out=self.a)
        np.add(self.a, self.b, out=self.a)
        return time.perf_counter() - t0


def summary(values) -> dict:
    """Median and spread of repeated measurements."""
    v = sorted(float(x) for x in values)
    return {"median": statistics.median(v), "min": v[0], "max": v[-1], "n": len(v), "values": v}


def _child(n, repeats, barrier, queue, kind):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    tr = Triad(n)
    getattr(tr, kind)()                       # warm-up
    times = []
    for _ in range(repeats):
        barrier.wait()
        times.append(getattr(tr, kind)())
    queue.put(times)


def triad_processes(n: int, repeats: int, procs: int, kind="blocked") -> dict:
    """``procs`` processes run the triad at the same moment (a barrier before each repeat).
    Bandwidth of a repeat: the bytes moved by all processes / the slowest process's time."""
    ctx = mp.get_context("fork")
    barrier, queue = ctx.Barrier(procs), ctx.Queue()
    ps = [ctx.Process(target=_child, args=(n, repeats, barrier, queue, kind)) for _ in range(procs)]
    for p in ps:
        p.start()
    results = [queue.get() for _ in ps]
    for p in ps:
        p.join()
    per_rep = [max(r[k] for r in results) for k in range(repeats)]
    bw = [procs * 24 * n / t / 1e9 for t in per_rep]
    return {"processes": procs, "n": n, "array_MB": 8 * n / 1e6, "kind": kind,
            "GBps": summary(bw)}


def measure(n: int, repeats: int) -> dict:
    """1 process (blocked and naive) and 2 processes at once, interleaved rounds so drift in the
    machine's load affects each alike."""
    one, naive, two = [], [], []
    tr = Triad(n)
    tr.blocked()
    rounds = max(1, repeats)
    for _ in range(rounds):
        one.append(24 * n / tr.blocked() / 1e9)
        naive.append(24 * n / tr.naive() / 1e9)
        two += triad_processes(n, 1, 2)["GBps"]["values"]
    del tr
    return {"n": n, "array_MB": 8 * n / 1e6, "block": BLOCK,
            "one_process_GBps": summary(one), "one_process_naive_numpy_GBps": summary(naive),
            "two_processes_GBps": summary(two)}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=float, default=2e7)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    res = measure(int(args.n), args.repeats)
    for k in ("one_process_GBps", "one_process_naive_numpy_GBps", "two_processes_GBps"):
        s = res[k]
        print(f"{k:32s} {s['median']:6.2f}  [{s['min']:.2f} .. {s['max']:.2f}]")


if __name__ == "__main__":
    main()
