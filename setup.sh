#!/usr/bin/env bash
# Set up sphpetsc in ./.venv: system BLAS/LAPACK, the mpich and mpi4py wheels, PETSc and
# petsc4py built from source with pip (optimised, C only, no downloads), then the project
# (editable) with its test extras.  Idempotent: a second run only checks and returns.
set -euo pipefail
cd "$(dirname "$0")"

PETSC_VERSION=3.26.1
# C only (no Fortran, no C++), no X, no CUDA probe, optimised, nothing downloaded.
PETSC_OPTIONS="--with-fc=0 --with-cxx=0 --with-x=0 --with-cuda=0 --with-debugging=0 COPTFLAGS=-O3"
VENV=.venv
PY="$VENV/bin/python"

say() { echo "[setup] $*"; }
die() { echo "[setup] error: $*" >&2; exit 1; }

# Run a long pip command with its output in a log, printing a heartbeat so nobody thinks it hung.
run_logged() {
    local what=$1 log=$2; shift 2
    say "$what (log: $log)"
    "$@" >"$log" 2>&1 &
    local pid=$! start=$SECONDS last=$SECONDS
    while kill -0 "$pid" 2>/dev/null; do
        sleep 1
        (( SECONDS - last >= 30 )) || continue
        last=$SECONDS
        kill -0 "$pid" 2>/dev/null || break
        say "  ... $what: $(( (SECONDS - start) / 60 )) min $(( (SECONDS - start) % 60 )) s, last: $(tail -c 300 "$log" | tr '\r' '\n' | grep -v '^\s*$' | tail -n 1 | cut -c1-100)"
    done
    if ! wait "$pid"; then
        tail -n 40 "$log" >&2
        die "$what failed; full log in $log"
    fi
    say "  done in $(( (SECONDS - start) / 60 )) min $(( (SECONDS - start) % 60 )) s"
}

# 1. System BLAS/LAPACK (PETSc's configure links -llapack -lblas).
if ! dpkg -s liblapack-dev libblas-dev >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        say "installing liblapack-dev libblas-dev with apt-get"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq >/dev/null
        apt-get install -y -qq liblapack-dev libblas-dev >/dev/null
    else
        die "PETSc needs BLAS/LAPACK: run 'sudo apt-get install liblapack-dev libblas-dev' and re-run $0"
    fi
fi

# 2. The virtual environment.
if [ ! -x "$PY" ]; then
    python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' || die "Python 3.11 or newer is needed as python3"
    say "creating $VENV"
    python3 -m venv "$VENV"
fi
export PATH="$PWD/$VENV/bin:$PATH"   # PETSc's configure must find the mpich wheel's mpicc
export MPICC="$PWD/$VENV/bin/mpicc"
export PIP_DISABLE_PIP_VERSION_CHECK=1

have() { "$PY" -c "$1" >/dev/null 2>&1; }

# 3. MPI and the build tools petsc4py compiles with.
if ! have 'import mpi4py.MPI, numpy, Cython, setuptools' || [ ! -x "$VENV/bin/mpicc" ]; then
    say "installing mpich, mpi4py, numpy, cython, setuptools"
    "$PY" -m pip install -q mpich mpi4py numpy 'cython>=3' setuptools wheel
fi

# 4. PETSc and petsc4py from source.  pip's wheel cache keys on name and version only, so
#    record the configure options next to it and drop stale wheels when they change.
CACHE_DIR=$("$PY" -m pip cache dir)
STAMP="$CACHE_DIR/sphpetsc-petsc-options"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" != "$PETSC_VERSION $PETSC_OPTIONS" ]; then
    say "PETSc configure options changed: removing cached petsc/petsc4py wheels"
    "$PY" -m pip cache remove petsc >/dev/null 2>&1 || true
    "$PY" -m pip cache remove petsc4py >/dev/null 2>&1 || true
    "$PY" -m pip uninstall -y -q petsc4py petsc >/dev/null 2>&1 || true
fi
if ! have "import sys, importlib.metadata as m; sys.exit(m.version('petsc') != '$PETSC_VERSION')"; then
    export PETSC_CONFIGURE_OPTIONS="$PETSC_OPTIONS"
    run_logged "building PETSc $PETSC_VERSION (about 8 min the first time)" "$VENV/petsc-build.log" \
        "$PY" -m pip install -v "petsc==$PETSC_VERSION"
    mkdir -p "$CACHE_DIR" && echo "$PETSC_VERSION $PETSC_OPTIONS" >"$STAMP"
fi
if ! have "import petsc4py, sys; sys.exit(petsc4py.__version__ != '$PETSC_VERSION'); from petsc4py import PETSc"; then
    run_logged "building petsc4py $PETSC_VERSION against it (about 5 min the first time)" "$VENV/petsc4py-build.log" \
        "$PY" -m pip install -v --no-build-isolation "petsc4py==$PETSC_VERSION"
fi

# 5. The project, editable, with its test extras.
if ! have 'import sphpetsc, reference_fem, skfem, meshio, gmsh, matplotlib, pytest' \
   || [ pyproject.toml -nt "$VENV/.sphpetsc-installed" ]; then
    say "installing sphpetsc (editable) with its test extras"
    "$PY" -m pip install -q -e '.[test]'
    touch "$VENV/.sphpetsc-installed"
fi
say "ready: $("$PY" -c 'import petsc4py, mpi4py.MPI as M; print("petsc4py", petsc4py.__version__, "|", M.Get_library_version().splitlines()[0])')"
