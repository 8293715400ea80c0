"""Compiled bandwidth kernels for the explicit step's bound (issue 11): sum, dot, a 4-stream
sum, copy and triad in C (``stream_kernels.c``), built at run time with the venv's ``mpicc`` and
called through ctypes, one pass per call over a buffer of a given working-set size.

Why compiled kernels: a bound must be the most optimistic honest figure.  The numpy triad that
set the bound before moved its bytes through a Python loop of blocks and did not count the
write-allocate read, so it understated what the memory can deliver (12.7 GB/s where these
kernels read 15-16 GB/s), and the step "beat" it on 2 ranks.  Why working sets: the machine
reports a large last-level cache, so a small operator can be served from cache; each operator
is bounded by kernels run at its own working set, and the machine is described by kernels run
above the cache (> 1 GB).

Bytes per element are counted as the kernels really move them (see stream_kernels.c): stores
are ordinary stores, so each written line is first read (write-allocate) and is counted, unless
the compiler's assembly shows streaming stores (then the write-allocate is not counted).  The
PETSc Vec kernels (compiled with setup.sh's COPTFLAGS) are timed by the worker
(benchmarks.performance.worker), which holds PETSc; this module stays free of MPI and PETSc so
that the suite's parent process can import it.

    python -m benchmarks.performance.bandwidth [--ws 76e6 1.3e9] [--min-time 0.3]
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("stream_kernels.c")
# -fno-tree-loop-distribute-patterns: else gcc turns the copy loop into a call to memcpy, whose
# stores glibc makes non-temporal above a threshold; the kernel must move what it says it moves.
CFLAGS = ["-O3", "-march=native", "-fno-tree-loop-distribute-patterns", "-fPIC"]
STREAMING_STORE = re.compile(r"\bv?movnt\w*|\bcall\s+\w*mem(cpy|set|move)")

# name -> (arrays the working set is split into, bytes read, bytes written, per element)
C_KERNELS = {"c_sum": (1, 8, 0), "c_dot": (2, 16, 0), "c_sum4": (4, 32, 0), "c_sum2pf": (2, 16, 0),
             "c_sum4pf": (4, 32, 0), "c_copy": (2, 8, 8), "c_triad": (3, 16, 8)}
# Every kernel the worker times, with what it does and its bytes per element (the PETSc ones on
# sequential Vecs over the same buffer; see worker.Worker._bench_kernels).
KERNELS = {
    "c_sum": "C: s += a[i]; read 8",
    "c_dot": "C: s += a[i] b[i]; read 16",
    "c_sum4": "C: s += a[i] + b[i] + c[i] + d[i] (4 read streams); read 32",
    "c_sum2pf": "C: s += a[i] + b[i], both prefetched 256 ahead (as the solver's product); read 16",
    "c_sum4pf": "C: the 4-stream sum, each stream prefetched 256 ahead; read 32",
    "c_copy": "C: a[i] = b[i]; read 8 + write 8 + write-allocate 8",
    "c_triad": "C: a[i] = b[i] + s c[i]; read 16 + write 8 + write-allocate 8",
    "petsc_dot": "PETSc VecDot (BLAS ddot); read 16",
    "petsc_norm1": "PETSc VecNorm NORM_1 (BLAS dasum); read 8",
    "petsc_norm2": "PETSc VecNorm NORM_2; read 8",
    "petsc_norminf": "PETSc VecNorm NORM_INFINITY; read 8",
    "petsc_axpy": "PETSc VecAXPY y += a x; read 16 + write 8 (y is read first: no write-allocate)",
}


def compiler() -> str:
    """The venv's mpicc (the compiler PETSc was built with), next to this Python."""
    cc = Path(sys.executable).parent / "mpicc"
    if not cc.exists():
        raise RuntimeError(f"no mpicc next to {sys.executable}: the bandwidth kernels are built with it")
    return str(cc)


def build(source: Path = SOURCE) -> tuple[str, dict]:
    """Compile ``source`` (default stream_kernels.c) once per source + flags (cached in the temp
    folder, written atomically so that workers starting at once do not race).  Returns (library,
    build info)."""
    cc = compiler()
    key = hashlib.sha256(source.read_bytes() + " ".join([cc, *CFLAGS]).encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / f"sphpetsc-bench-kernels-{key}"
    lib, asm = folder / f"lib{source.stem}.so", folder / f"{source.stem}.s"
    if not (lib.exists() and asm.exists()):
        folder.mkdir(parents=True, exist_ok=True)
        tag = f".{os.getpid()}.tmp"
        for out, extra in ((asm, ["-S"]), (lib, ["-shared"])):
            subprocess.run([cc, *CFLAGS, *extra, "-o", str(out) + tag, str(source)], check=True,
                           capture_output=True, text=True)
            os.replace(str(out) + tag, out)
    streaming = bool(STREAMING_STORE.search(asm.read_text()))
    return str(lib), {"compiler": cc, "flags": CFLAGS, "streaming_stores_in_assembly": streaming,
                      "write_allocate_counted": not streaming}


def bytes_per_element(name: str, write_allocate: bool = True) -> int:
    _, read, written = C_KERNELS[name]
    return read + written * (2 if write_allocate else 1)


class CKernels:
    """The C kernels over one buffer of ``ws_bytes`` (first-touched before timing)."""

    def __init__(self, ws_bytes: float):
        path, self.build_info = build()
        lib = ctypes.CDLL(path)
        P, S, D = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double
        lib.bench_sum.restype, lib.bench_sum.argtypes = D, [P, S]
        lib.bench_dot.restype, lib.bench_dot.argtypes = D, [P, P, S]
        lib.bench_sum4.restype, lib.bench_sum4.argtypes = D, [P, P, P, P, S]
        lib.bench_sum2pf.restype, lib.bench_sum2pf.argtypes = D, [P, P, S]
        lib.bench_sum4pf.restype, lib.bench_sum4pf.argtypes = D, [P, P, P, P, S]
        lib.bench_copy.restype, lib.bench_copy.argtypes = None, [P, P, S]
        lib.bench_triad.restype, lib.bench_triad.argtypes = None, [P, P, P, D, S]
        self.lib = lib
        self.n = max(96, int(ws_bytes) // 8)
        self.buf = np.ones(self.n)                      # ones: the pages are touched now
        self.wa = self.build_info["write_allocate_counted"]

    @property
    def ws_bytes(self) -> int:
        return 8 * self.n

    def _parts(self, k):
        m = self.n // k
        return [self.buf.ctypes.data + 8 * m * j for j in range(k)], m

    def bytes(self, name: str) -> int:
        k = C_KERNELS[name][0]
        return bytes_per_element(name, self.wa) * (self.n // k)

    def read_bytes(self, name: str) -> int:
        """The bytes of a pass that are reads (a write-allocate is a read)."""
        k, read, written = C_KERNELS[name]
        return (read + (written if self.wa else 0)) * (self.n // k)

    def run(self, name: str) -> float:
        """One pass of kernel ``name``; seconds."""
        (p, m), lib = self._parts(C_KERNELS[name][0]), self.lib
        t0 = time.perf_counter()
        if name == "c_sum":
            lib.bench_sum(p[0], m)
        elif name == "c_dot":
            lib.bench_dot(p[0], p[1], m)
        elif name == "c_sum4":
            lib.bench_sum4(p[0], p[1], p[2], p[3], m)
        elif name == "c_sum2pf":
            lib.bench_sum2pf(p[0], p[1], m)
        elif name == "c_sum4pf":
            lib.bench_sum4pf(p[0], p[1], p[2], p[3], m)
        elif name == "c_copy":
            lib.bench_copy(p[0], p[1], m)
        else:
            lib.bench_triad(p[0], p[1], p[2], 3.0, m)
        return time.perf_counter() - t0


def last_level_cache(cpu_cache=Path("/sys/devices/system/cpu/cpu0/cache")) -> dict | None:
    """The highest-level data or unified cache that sysfs reports for cpu0 (under a hypervisor this
    is what the guest is told, not necessarily what it gets: the kernels at each working set
    measure what it gets)."""
    best = None
    for d in sorted(cpu_cache.glob("index*")):
        try:
            level, kind = int((d / "level").read_text()), (d / "type").read_text().strip()
            size = (d / "size").read_text().strip()
            shared = (d / "shared_cpu_list").read_text().strip()
        except (OSError, ValueError):
            continue
        if kind == "Instruction":
            continue
        scale = {"K": 2 ** 10, "M": 2 ** 20, "G": 2 ** 30}.get(size[-1:], 1)
        nbytes = int(size.rstrip("KMG")) * scale
        if best is None or level > best["level"]:
            best = {"level": level, "bytes": nbytes, "shared_cpu_list": shared}
    return best


def timed_calls(call, min_time: float, min_calls: int = 3) -> list:
    """Call ``call()`` (returning seconds) until min_time has passed and min_calls were made."""
    times, t_end = [], time.perf_counter() + min_time
    while len(times) < min_calls or time.perf_counter() < t_end:
        times.append(call())
    return times


def summary(values) -> dict:
    """Median and spread of repeated measurements."""
    v = sorted(float(x) for x in values)
    return {"median": statistics.median(v), "min": v[0], "max": v[-1], "n": len(v), "values": v}


def main(argv=None):
    ap = argparse.ArgumentParser(description="the C kernels on 1 process, best pass, GB/s")
    ap.add_argument("--ws", type=float, nargs="+", default=[76e6, 1.3e9], help="working sets, bytes")
    ap.add_argument("--min-time", type=float, default=0.3)
    args = ap.parse_args(argv)
    for ws in args.ws:
        k = CKernels(ws)
        k.run("c_sum")                                   # warm-up (and into cache if it fits)
        line = [f"{k.ws_bytes / 1e6:9.1f} MB"]
        for name in C_KERNELS:
            best = min(timed_calls(lambda name=name: k.run(name), args.min_time))
            line.append(f"{name} {k.bytes(name) / best / 1e9:6.1f}")
        print("  ".join(line), f"(GB/s; write-allocate counted: {k.wa})")


if __name__ == "__main__":
    main()
