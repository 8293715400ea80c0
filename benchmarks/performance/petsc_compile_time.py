"""``python -m benchmarks.performance.petsc_compile_time [--files 40] [FLAGS ...]``: what PETSc's
optimisation level costs in compile time, the figure behind setup.sh's COPTFLAGS.

PETSc's source (the sdist of the installed version, fetched with pip download) is compiled file by
file against the installed PETSc's headers with each set of flags, the sets in alternating order, 3
times each; a set's figure is the sum over files of its per-file minimum (the least disturbed run on a
shared machine), over the files every set compiled.  The files: every k-th of the library's C sources
in sorted order (no tests, tutorials or GPU back-ends).  Writes results/petsc_compile_time.json and .md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

DEFAULT_FLAGS = ["-O3 -march=native", "-O2 -march=native", "-O2 -march=native -fvect-cost-model=dynamic",
                 "-O1 -march=native"]
SKIP = ("/tests/", "/tutorials/", "/ftn-", "cuda", "hip", "kokkos", "sycl", "viennacl", "/f90")


def sources(root: Path, count: int) -> list[Path]:
    files = sorted(p for p in (root / "src").rglob("*.c") if not any(s in str(p) for s in SKIP))
    step = max(1, len(files) // count)
    return files[::step][:count]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flags", nargs="*", default=DEFAULT_FLAGS, help="flag sets, each one argument")
    ap.add_argument("--files", type=int, default=40)
    ap.add_argument("--results", type=Path, default=None)
    args = ap.parse_args(argv)
    import petsc
    import petsc4py
    version = petsc4py.__version__
    include = Path(petsc.get_petsc_dir()) / "include"
    cc = Path(sys.executable).parent / "mpicc"
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--no-binary", ":all:",
                        "--no-build-isolation", "-d", tmp, f"petsc=={version}"], check=True)
        with tarfile.open(next(Path(tmp).glob("petsc-*.tar.gz"))) as tar:
            tar.extractall(tmp, filter="data")
        root = next(p for p in Path(tmp).glob("petsc-*") if p.is_dir())
        files = sources(root, args.files)
        minima = {}
        for n, src in enumerate(files):
            best = {}
            for rep in range(3):
                for flags in (args.flags if rep % 2 == 0 else args.flags[::-1]):
                    cmd = [str(cc), "-c", "-fPIC", "-Wall", "-Wno-unknown-pragmas", "-fstack-protector",
                           "-fvisibility=hidden", *flags.split(), f"-I{include}", "-Iinclude", str(src),
                           "-o", str(Path(tmp) / "o.o")]
                    t0 = time.perf_counter()
                    if subprocess.run(cmd, cwd=root, capture_output=True).returncode:
                        best = None                      # needs a package this build lacks: left out
                        break
                    best[flags] = min(best.get(flags, 1e9), time.perf_counter() - t0)
                if best is None:
                    break
            if best is not None:
                minima[str(src.relative_to(root))] = best
            print(f"[petsc_compile_time] {n + 1}/{len(files)} {src.relative_to(root)}", file=sys.stderr)
    total = {f: sum(m[f] for m in minima.values()) for f in args.flags}
    first = args.flags[0]
    rows = [f"| `{f}` | {total[f]:.2f} | {total[f] / total[first]:.3f} |" for f in args.flags]
    table = "\n".join([
        "# PETSc's compile time by optimisation level", "",
        f"{time.strftime('%Y-%m-%d %H:%M:%S')}; `python -m benchmarks.performance.petsc_compile_time`; PETSc "
        f"{version}, {len(minima)} of its C files (every k-th, sorted; {len(files) - len(minima)} left out: they need "
        "a package this build lacks), each compiled 3 times with every flag set in alternating order; the sum "
        "over files of the per-file minimum, one core.", "",
        f"| COPTFLAGS | seconds | / `{first}` |", "|---|---|---|", *rows, ""])
    from ..common import RESULTS, record
    record("petsc_compile_time", {"version": version, "flags": args.flags, "files": minima, "total_s": total},
           table, results=args.results or RESULTS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
