"""The explicit step's product y = A x with a compiled loop over PETSc's own AIJ arrays.

PETSc's MatMult is the reference and stays the product of every implicit scheme (its KSP and the
Jacobian need the Mat).  The explicit step spends nearly all its time in one MatMult, and PETSc's
AIJ product gathers x eight entries at a time: on the machines measured, the gathers, not memory,
set its pace (benchmarks/results/step_bound.md).  Two loops here:

* rows by pattern (row_patterns.py): the set-up numbers a rank's rows x fastest (distribute.py),
  so most rows share one of a few patterns of runs of consecutive columns; a loop generated and
  compiled for each frequent pattern reads x with one masked vector load per run instead of
  gathers.  The other rows, and the off-diagonal block, take
* the gather loop (matmult.c): AVX-512 gathers with the value and index streams prefetched in
  software (matmult.c says why the two-stream form was reverted), or its portable scalar form.

The explicit RHS's source is added in the product's last pass (``mult(x, y, plus=q)``).

The product works on the very arrays PETSc holds (petsc_operator creates the Mat on them without a
copy), so it costs no memory but one byte per row (its pattern): the diagonal block as built, the off-diagonal block with the column
indices PETSc renumbered in place to its ghost numbering (the sorted distinct columns of other
ranks, ``Operator.ghosts``), and a scatter of those ghost values.  Like MPIAIJ's MatMult: start the
ghost scatter, multiply the diagonal block, finish the scatter, add the off-diagonal block.

Whether it is used: ``run.matmult`` ("auto": the AVX-512 loop in an explicit run when the compiler
builds it for this CPU, else PETSc's MatMult; "native": the compiled loop in an explicit run, its
portable scalar form without AVX-512; "petsc": PETSc's MatMult).  Before it is used it is checked
against PETSc's MatMult on a random vector (within 1e-12 of max |y|); a mismatch falls back to
PETSc with a warning, so an unexpected storage never changes a result.

The libraries (matmult.c; matmult.c with an operator's pattern loops) are compiled once per source,
compiler, flags (``-O3 -march=native``) and CPU into the user's cache folder, written under a
temporary name and renamed, so ranks starting at once do not race.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from . import row_patterns

SOURCE = Path(__file__).with_name("matmult.c")
FLAGS = ["-O3", "-march=native", "-fPIC", "-shared"]
AGREEMENT = 1e-12           # max |y_compiled - y_petsc| / max |y_petsc| on the check vector


class Unavailable(RuntimeError):
    """The compiled product cannot be built or used here (the message says why)."""


def compiler() -> str:
    """$CC, else the venv's mpicc (next to this Python: the compiler PETSc was built with), else cc."""
    for cc in (os.environ.get("CC"), str(Path(sys.executable).parent / "mpicc"), shutil.which("cc"),
               shutil.which("gcc")):
        if cc and (Path(cc).exists() or shutil.which(cc)):
            return cc
    raise Unavailable("no C compiler ($CC, mpicc next to python, cc or gcc)")


def cache_folder() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    folder = Path(base) / "sphpetsc"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return folder
    except OSError:
        return Path(tempfile.gettempdir())


_LIBRARY = None


def cpu_identity() -> str:
    """What -march=native depends on: the CPU's model and instruction-set flags (a home folder shared
    by the nodes of a cluster must not hand one CPU's library to another)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        keep = [ln for ln in lines if ln.startswith(("model name", "flags", "Features", "CPU part"))]
        return "\n".join(dict.fromkeys(keep))            # the first CPU's lines (all CPUs alike)
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def _compiled(text: str, stem: str) -> ctypes.CDLL:
    """The C source ``text`` built for this CPU and loaded, cached by the source, the compiler, the
    flags and the CPU (written under a temporary name and renamed: ranks may build it at once)."""
    cc = compiler()
    key = hashlib.sha256(text.encode() + " ".join([cc, *FLAGS, cpu_identity()]).encode()).hexdigest()[:16]
    lib = cache_folder() / f"{stem}-{key}.so"
    try:
        if not lib.exists():
            src = Path(f"{lib}.{os.getpid()}.c")
            src.write_text(text)
            tmp = f"{lib}.{os.getpid()}.tmp"
            try:
                proc = subprocess.run([cc, *FLAGS, "-o", tmp, str(src)], capture_output=True, text=True)
            finally:
                src.unlink(missing_ok=True)
            if proc.returncode != 0:
                raise Unavailable(f"{cc} could not build {stem}: {proc.stderr.strip().splitlines()[-1:]}")
            os.replace(tmp, lib)
        return ctypes.CDLL(str(lib))
    except OSError as exc:
        raise Unavailable(f"the compiled product could not be built or loaded: {exc}") from None


_P, _I64, _INT = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
_ARGS = [_I64, _P, _P, _P, _P, _P, _INT, _P]          # n, ia, ja, a, x, y, add, finish


class _Finish(ctypes.Structure):
    """matmult.c's sph_finish: how a row's last pass ends it (the source, the fused Euler step)."""
    _fields_ = [("q", _P), ("u", _P), ("dt", ctypes.c_double), ("wall_rows", _P), ("wall_w", _P),
                ("wall_n", _I64), ("max_abs", ctypes.c_double), ("nonfinite", ctypes.c_double),
                ("wall_sum", ctypes.c_double)]


@dataclass
class WallRows:
    """Rows and weights of a dot product w . y that the fused step sums in its own pass (the energy
    audit's wall power): split by the pass that ends each row, ascending (matmult.c's ``store``)."""
    diag_rows: np.ndarray          # int32
    diag_w: np.ndarray
    off_rows: np.ndarray
    off_w: np.ndarray


def library():
    """(ctypes library, info): matmult.c compiled for this CPU, cached (built on the first call)."""
    global _LIBRARY
    if _LIBRARY is None:
        dll = _compiled(SOURCE.read_text(), "libsphpetsc-matmult")
        dll.sph_matmult_have_avx512.restype, dll.sph_matmult_have_avx512.argtypes = _INT, []
        kernels = ["scalar"] + (["avx512"] if dll.sph_matmult_have_avx512() else [])
        for k in kernels:
            fn = getattr(dll, f"sph_matmult_{k}")
            fn.restype, fn.argtypes = None, _ARGS
        _LIBRARY = (dll, {"compiler": compiler(), "flags": FLAGS, "kernels": kernels})
    return _LIBRARY


KEEP_PATTERN_LIBRARIES = 64      # the cache keeps the most recently built ones (one per pattern set)


def _prune(stem: str, keep: int):
    """Drop all but the ``keep`` newest cached libraries named stem-*.so (a user running many sizes
    would otherwise collect one per pattern set); a library in use stays mapped if removed."""
    try:
        libs = sorted(cache_folder().glob(f"{stem}-*.so"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in libs[keep:]:
            old.unlink(missing_ok=True)
    except OSError:
        pass


def pattern_loop(patterns: tuple, x_stride: tuple = ()):
    """matmult.c with row_patterns' loops for ``patterns``: its ``sph_matmult_patterns``."""
    _prune("libsphpetsc-patterns", KEEP_PATTERN_LIBRARIES)
    dll = _compiled(SOURCE.read_text() + row_patterns.source(patterns, x_stride), "libsphpetsc-patterns")
    fn = dll.sph_matmult_patterns
    fn.restype, fn.argtypes = None, _ARGS + [_P]
    return dll, fn


@dataclass
class _Block:
    ia: np.ndarray
    ja: np.ndarray
    a: np.ndarray

    @property
    def rows(self) -> int:
        return self.ia.size - 1


class CompiledProduct:
    """y = A x for the operator's PETSc Mat, by the compiled loop over its own arrays."""

    fuses_source = True          # mult(x, y, plus=q): the explicit RHS's source added in the product's pass

    def __init__(self, mat: PETSc.Mat, diag, off, ghosts: np.ndarray, kernel: str, patterns: bool = True):
        dll, self.build = library()
        if kernel not in self.build["kernels"]:
            raise Unavailable(f"{kernel} loop not built for this CPU ({', '.join(self.build['kernels'])} only)")
        if PETSc.IntType != np.int32:
            raise Unavailable(f"PETSc's indices are {np.dtype(PETSc.IntType).itemsize * 8}-bit (the loop reads int32)")
        self.kernel, self._fn = kernel, getattr(dll, f"sph_matmult_{kernel}")
        self.calls = 0
        self.mat = mat
        self.diag = _Block(*diag)
        # the diagonal block's frequent row patterns get their own loops (row_patterns.py); the
        # off-diagonal block (the halo's columns, a few percent of the entries) keeps the gather loop
        self.patterns, self._diag_fn = None, self._fn
        if kernel == "avx512" and patterns:
            found = row_patterns.detect(dll, self.diag.ia, self.diag.ja)
            if found.patterns:
                self.patterns = found
                self._diag_fn = pattern_loop(found.patterns, found.x_stride)[1]
        # several ranks: every rank takes part in the ghost scatter (collective), even one whose rows
        # have no columns of other ranks (an isolated powder sphere); its off-diagonal block is skipped
        self.off = _Block(*off) if off is not None and off[1].size else None
        # with the pattern loop, the off-diagonal pass runs over that block's non-empty rows only (the
        # rows next to another rank's), and the pattern loop leaves their source to it
        self.off_rows = None
        if self.off is not None and self.patterns is not None:
            self.off_rows = np.flatnonzero(np.diff(self.off.ia)).astype(np.int32)
            self.patterns.kind[self.off_rows] |= row_patterns.DEFER_SOURCE
            self._rows_fn = dll.sph_matmult_rows_avx512
            self._rows_fn.restype, self._rows_fn.argtypes = None, [_I64, _P, _P, _P, _P, _P, _P, _P]
        self.ghost_x = self._scatter = None
        if off is not None:
            x = mat.createVecRight()
            self.ghost_x = PETSc.Vec().createSeq(ghosts.size, comm=PETSc.COMM_SELF)
            index = PETSc.IS().createGeneral(np.asarray(ghosts, dtype=PETSc.IntType), comm=PETSc.COMM_SELF)
            self._scatter = PETSc.Scatter().create(x, index, self.ghost_x, None)
            index.destroy()
            x.destroy()

    def _run(self, block: _Block, x: np.ndarray, y: np.ndarray, add: bool, finish):
        args = (block.rows, block.ia.ctypes.data, block.ja.ctypes.data, block.a.ctypes.data,
                x.ctypes.data, y.ctypes.data, int(add), finish)
        if block is self.diag and self.patterns is not None:
            self._diag_fn(*args, self.patterns.kind.ctypes.data)
        elif block is self.off and self.off_rows is not None:
            self._rows_fn(self.off_rows.size, self.off_rows.ctypes.data, *args[1:6], finish)
        else:
            self._fn(*args)

    def _last_is_off(self) -> bool:
        """Whether every row ends in the off-diagonal pass (the gather loop on several ranks); else
        a row ends in the diagonal pass, or in the row pass where the pattern loop deferred it."""
        return self._scatter is not None and self.off is not None and self.off_rows is None

    def _passes(self, x: PETSc.Vec, y: PETSc.Vec, diag_finish, off_finish):
        """The product's passes; each row ended in its last one by that pass's finish (None: y = A x)."""
        self.calls += 1                       # PETSc's event log does not see this product
        scatter = self._scatter
        if scatter is not None:
            scatter.begin(x, self.ghost_x, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.FORWARD)
        xa = x.getArray(readonly=True)
        with y as ya:
            self._run(self.diag, xa, ya, add=False, finish=diag_finish)
            if scatter is not None:
                scatter.end(x, self.ghost_x, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.FORWARD)
                if self.off is not None:
                    self._run(self.off, self.ghost_x.getArray(readonly=True), ya, add=True, finish=off_finish)

    def mult(self, x: PETSc.Vec, y: PETSc.Vec, plus: PETSc.Vec | None = None):
        """y = A x, or y = (A x) + plus in the same pass (rounded as MatMult then VecAXPY would)."""
        finish = None
        if plus is not None:
            finish = ctypes.byref(_Finish(q=plus.getArray(readonly=True).ctypes.data))
        self._passes(x, y, None if self._last_is_off() else finish, finish)

    def wall_rows(self, rows: np.ndarray, weights: np.ndarray) -> WallRows:
        """``rows`` (ascending) and their weights, split by the pass that ends each row."""
        rows = np.asarray(rows, dtype=np.int32)
        in_off = np.zeros(rows.size, dtype=bool)
        if self._last_is_off():
            in_off[:] = True
        elif self.off is not None and self.off_rows is not None:
            in_off = (self.patterns.kind[rows] & row_patterns.DEFER_SOURCE) != 0
        w = np.asarray(weights, dtype=float)
        return WallRows(rows[~in_off].copy(), w[~in_off].copy(), rows[in_off].copy(), w[in_off].copy())

    def euler_step(self, u: PETSc.Vec, out: PETSc.Vec, dt: float, plus: PETSc.Vec | None = None,
                   wall: WallRows | None = None) -> tuple:
        """out = u + dt ((A u) + plus) in the product's own pass (rounded as the product, VecAXPY
        and VecAYPX would): the explicit Euler step.  Returns (max |out|, whether every entry is
        finite, sum of wall's weights times out) over this rank's rows.  out must not be u."""
        q = None if plus is None else plus.getArray(readonly=True).ctypes.data
        base = {"q": q, "u": u.getArray(readonly=True).ctypes.data, "dt": float(dt)}
        diag, off = _Finish(**base), _Finish(**base)
        if wall is not None:
            for f, rows, w in ((diag, wall.diag_rows, wall.diag_w), (off, wall.off_rows, wall.off_w)):
                f.wall_rows, f.wall_w, f.wall_n = rows.ctypes.data, w.ctypes.data, rows.size
        self._passes(u, out, None if self._last_is_off() else ctypes.byref(diag), ctypes.byref(off))
        # a pass that ended no row left its accumulators at zero
        return (max(diag.max_abs, off.max_abs), diag.nonfinite == 0.0 and off.nonfinite == 0.0,
                diag.wall_sum + off.wall_sum)

    def agreement(self, comm) -> float:
        """max |y - y_petsc| / max |y_petsc| for a random x (the same on any rank count: by global id)."""
        x, y, ref = self.mat.createVecRight(), self.mat.createVecLeft(), self.mat.createVecLeft()
        lo, hi = x.getOwnershipRange()
        x.setArray(np.sin(np.arange(lo, hi) * 0.7071) + 1.5)
        self.mat.mult(x, ref)
        self.mult(x, y)
        r, d = ref.getArray(readonly=True), y.getArray(readonly=True) - ref.getArray(readonly=True)
        scale = comm.allreduce(float(np.max(np.abs(r), initial=0.0)), op=MPI.MAX) or 1.0
        diff = comm.allreduce(float(np.max(np.abs(d), initial=0.0)), op=MPI.MAX)
        for v in (x, y, ref):
            v.destroy()
        return diff / scale


@dataclass
class ProductChoice:
    """What the explicit step multiplies with, and why (summary.json "matmult")."""
    product: object              # CompiledProduct, or the PETSc Mat itself (both have .mult(x, y))
    kind: str                    # "compiled-avx512", "compiled-scalar" or "petsc"
    reason: str
    agreement: float | None = None
    agreement_failed: bool = False   # the compiled product was built but disagreed with PETSc's

    def to_dict(self) -> dict:
        out = {"kind": self.kind, "reason": self.reason}
        if self.agreement is not None:
            out["max_rel_diff_vs_petsc"] = self.agreement
        if isinstance(self.product, CompiledProduct):
            out["compiler"] = self.product.build["compiler"]
            out["flags"] = " ".join(self.product.build["flags"])
            found = self.product.patterns
            out["row_patterns"] = 0 if found is None else len(found.patterns)
            out["rows_by_pattern"] = 0.0 if found is None else found.specialised_share
        return out


def choose_product(mode: str, operator, comm, explicit: bool) -> ProductChoice:
    """The product of the explicit step for ``run.matmult`` = ``mode`` (collective: every rank
    decides the same)."""
    mat = operator.mat
    if mode == "petsc":
        return ProductChoice(mat, "petsc", "run.matmult = 'petsc'")
    if not explicit:
        return ProductChoice(mat, "petsc", "an implicit scheme: its KSP multiplies with PETSc's Mat")
    try:
        lib_kernels = library()[1]["kernels"]
        kernel = "avx512" if "avx512" in lib_kernels else "scalar"
        if mode == "auto" and kernel != "avx512":
            raise Unavailable("no AVX-512 on this CPU or compiler (the scalar loop is not measured faster than "
                              "PETSc's MatMult): PETSc's MatMult is used")
        product = CompiledProduct(mat, operator.diag_csr, operator.off_csr, operator.ghosts, kernel)
        error = None
    except Unavailable as exc:
        product, error = None, str(exc)
    errors = [e for e in comm.allgather(error) if e]
    if errors:
        return ProductChoice(mat, "petsc", errors[0])
    agreement = product.agreement(comm)
    if not agreement <= AGREEMENT:
        return ProductChoice(mat, "petsc", f"the compiled product differed from PETSc's MatMult by {agreement:.1e} "
                                           f"of max |y| (storage not as expected): PETSc's MatMult is used",
                             agreement, agreement_failed=True)
    return ProductChoice(product, f"compiled-{kernel}", f"run.matmult = {mode!r}", agreement)
