#!/usr/bin/env bash
# Set up sphpetsc in ./.venv: system BLAS/LAPACK, the mpich and mpi4py wheels, PETSc and
# petsc4py built from source with pip (optimised for this machine's CPU, C only, no downloads),
# then the project (editable) with its test extras.  Idempotent: a second run only checks and
# returns.  SPHPETSC_PORTABLE=1 builds PETSc without -march=native (a library that runs on any
# CPU of this architecture); a native build that fails is retried that way by itself.
#     ./setup.sh               set up (or check) .venv
#     ./setup.sh --build-key   print what the PETSc build is keyed on, and exit
set -euo pipefail
cd "$(dirname "$0")"

PETSC_VERSION=3.26.1
# C only (no Fortran, no C++), no X, no CUDA, optimised, nothing downloaded.  --with-cudac=0 (and
# HIP, SYCL): configure does not probe a GPU compiler it finds on the PATH (an installed nvcc
# cost it 30 s).  make's load limit raised: PETSc's default (the core count) lets a 2-core machine
# that is busy with anything else run one compile job at a time.
PETSC_OPTIONS="--with-fc=0 --with-cxx=0 --with-x=0 --with-cuda=0 --with-cudac=0 --with-hipc=0 --with-syclc=0 --with-debugging=0 --with-make-load=64"
# -march=native: PETSc's AVX-512 (or AVX2) SeqAIJ and SELL MatMult kernels are compiled only when
# the compiler targets them (the 1e6 explicit step 1.25 times faster on 1 rank: README, Performance);
# the wheel is built on the machine that runs it.
NATIVE_COPT="-O3 -march=native"
PORTABLE_COPT="-O3"
# petsc4py: the bindings are one generated C file of 35 MB, compiled on one core: 281 s of CPU at
# Python's -O3 -g, 93 s at -O1 without debug information, whose calls cost the same (-O0: 25 s, but
# each call into PETSc twice as long).  They do no heavy work themselves.
PETSC4PY_CFLAGS="-O1 -fwrapv -DNDEBUG"
VENV=.venv
PY="$VENV/bin/python"

say() { echo "[setup] $*"; }
die() { echo "[setup] error: $*" >&2; exit 1; }
die_log() { tail -n 40 "$1" >&2; die "$2; full log in $1"; }   # $1: a build log, $2: what failed

# Run a long pip command with its output in a log, printing a heartbeat so nobody thinks it hung.
# Returns the command's status (the caller decides whether a failure is fatal).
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
        say "  $what failed after $(( (SECONDS - start) / 60 )) min $(( (SECONDS - start) % 60 )) s"
        return 1
    fi
    say "  done in $(( (SECONDS - start) / 60 )) min $(( (SECONDS - start) % 60 )) s"
}

# What -march=native means here: the CPU name gcc resolves it to and a digest of the instruction-set
# macros it turns on, so that a wheel cache carried to another CPU is not reused.
native_target() {
    local cc name isa
    cc=$("${MPICC:-cc}" -show 2>/dev/null | awk '{ print $1; exit }' || true)   # mpicc's compiler
    cc=${cc:-${MPICC:-cc}}
    name=$("$cc" -march=native -Q --help=target 2>/dev/null | awk '$1 == "-march=" { print $2; exit }' || true)
    isa=$(echo | "$cc" -march=native -dM -E - 2>/dev/null | sort | md5sum | cut -c1-12 || true)
    echo "native=${name:-?}/${isa:-?}"
}

# The key every cached or installed PETSc/petsc4py build is checked against.
build_key() {   # $1: native | portable
    if [ "$1" = native ]; then
        echo "petsc $PETSC_VERSION $PETSC_OPTIONS COPTFLAGS=$NATIVE_COPT $(native_target) | petsc4py CFLAGS=$PETSC4PY_CFLAGS"
    else
        echo "petsc $PETSC_VERSION $PETSC_OPTIONS COPTFLAGS=$PORTABLE_COPT | petsc4py CFLAGS=$PETSC4PY_CFLAGS"
    fi
}

if [ "${1:-}" = --build-key ]; then
    [ -x "$VENV/bin/mpicc" ] && export MPICC="$PWD/$VENV/bin/mpicc"
    build_key "$([ "${SPHPETSC_PORTABLE:-0}" = 1 ] && echo portable || echo native)"
    exit 0
fi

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

# 4. PETSc and petsc4py from source.  pip's wheel cache keys on name and version only, so the
#    build key (options, flags, what -march=native is here) is recorded next to the cache and in
#    the venv, and stale wheels are dropped when it changes.
CACHE_DIR=$("$PY" -m pip cache dir)
STAMP="$CACHE_DIR/sphpetsc-petsc-options"
NATIVE_FAILED="$CACHE_DIR/sphpetsc-petsc-native-failed"
VENV_STAMP="$VENV/.sphpetsc-petsc-build"
native_compiles() {   # can the compiler build and run code for -march=native here?
    local tmp; tmp=$(mktemp -d)
    echo 'int main(void) { return 0; }' >"$tmp/t.c"
    "$MPICC" -O3 -march=native "$tmp/t.c" -o "$tmp/t" >/dev/null 2>&1 && "$tmp/t"
    local ok=$?; rm -rf "$tmp"; return $ok
}
MODE=native
if [ "${SPHPETSC_PORTABLE:-0}" = 1 ]; then
    MODE=portable
elif [ -f "$NATIVE_FAILED" ] && [ "$(cat "$NATIVE_FAILED")" = "$(build_key native)" ]; then
    MODE=portable          # the -march=native build failed on this machine before (see below)
elif ! native_compiles; then
    say "$MPICC cannot build for -march=native here: PETSc is built portable"
    MODE=portable
fi
KEY=$(build_key $MODE)

drop_cached_wheels() {
    "$PY" -m pip cache remove petsc >/dev/null 2>&1 || true
    "$PY" -m pip cache remove petsc4py >/dev/null 2>&1 || true
}
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$KEY" ]; then    # also without a stamp: wheels of unknown build
    [ -f "$STAMP" ] && say "PETSc build key changed: removing cached petsc/petsc4py wheels"
    drop_cached_wheels
    rm -f "$STAMP"
fi
if have "import importlib.metadata as m; m.version('petsc')" && { [ ! -f "$VENV_STAMP" ] || [ "$(cat "$VENV_STAMP")" != "$KEY" ]; }; then
    say "the installed PETSc was built otherwise: reinstalling petsc and petsc4py"
    "$PY" -m pip uninstall -y -q petsc4py petsc >/dev/null 2>&1 || true
fi
# A PETSc wheel links the MPI library of the venv it was built in by absolute path (its RUNPATH, from
# mpicc): a wheel cached by another clone whose venv has since gone installs but cannot load.  Such
# an install, and the cached wheels it came from, are dropped and PETSc is built again here.
petsc_unloadable() {
    local lib
    lib=$("$PY" -c "import petsc, glob, os; print(' '.join(glob.glob(os.path.join(petsc.get_petsc_dir(), 'lib', 'libpetsc.so.*'))))" 2>/dev/null) || return 1
    [ -n "$lib" ] && { ldd $lib 2>/dev/null || true; } | grep -q "not found"
}
if petsc_unloadable; then
    say "the installed PETSc links a library that is gone (a wheel built by another clone's venv): rebuilding it"
    drop_cached_wheels
    "$PY" -m pip uninstall -y -q petsc4py petsc >/dev/null 2>&1 || true
fi

build_petsc() {   # $1: native | portable
    local copt=$NATIVE_COPT
    [ "$1" = portable ] && copt=$PORTABLE_COPT
    # setup.py splits this with shlex and hands it to a shell: the inner quotes keep the flags one word
    PETSC_CONFIGURE_OPTIONS="$PETSC_OPTIONS COPTFLAGS=\"'$copt'\"" run_logged \
        "building PETSc $PETSC_VERSION ($1: COPTFLAGS=$copt; about 5 min the first time)" "$VENV/petsc-build.log" \
        "$PY" -m pip install -v "petsc==$PETSC_VERSION"
}
if ! have "import sys, importlib.metadata as m; sys.exit(m.version('petsc') != '$PETSC_VERSION')"; then
    mkdir -p "$CACHE_DIR"
    [ -f "$NATIVE_FAILED" ] && [ $MODE = portable ] && [ "${SPHPETSC_PORTABLE:-0}" != 1 ] \
        && say "the -march=native build of PETSc failed here before ($NATIVE_FAILED; delete it to retry)"
    if ! build_petsc $MODE; then
        [ $MODE = native ] || die_log "$VENV/petsc-build.log" "building PETSc failed"
        mv "$VENV/petsc-build.log" "$VENV/petsc-build-native-failed.log"
        say "retrying without -march=native (the native build's log: $VENV/petsc-build-native-failed.log)"
        build_petsc portable || die_log "$VENV/petsc-build.log" "building PETSc failed natively and portably"
        build_key native >"$NATIVE_FAILED"     # only now: the portable build worked, so -march=native was the trouble
        MODE=portable
    fi
    KEY=$(build_key $MODE)
    echo "$KEY" >"$STAMP"
fi
if ! have "import petsc4py, sys; sys.exit(petsc4py.__version__ != '$PETSC_VERSION'); from petsc4py import PETSc"; then
    run_logged "building petsc4py $PETSC_VERSION against it (CFLAGS=$PETSC4PY_CFLAGS; about 2 min the first time)" \
        "$VENV/petsc4py-build.log" \
        env CFLAGS="$PETSC4PY_CFLAGS" "$PY" -m pip install -v --no-build-isolation "petsc4py==$PETSC_VERSION" \
        || die_log "$VENV/petsc4py-build.log" "building petsc4py failed"
fi
petsc_unloadable && die "the PETSc just installed cannot find the libraries it links (ldd on its libpetsc.so says what is missing)"
echo "$KEY" >"$VENV_STAMP"

# 5. The project, editable, with its test extras.
if ! have 'import sphpetsc, reference_fem, skfem, meshio, gmsh, matplotlib, pytest, xdist' \
   || [ pyproject.toml -nt "$VENV/.sphpetsc-installed" ]; then
    say "installing sphpetsc (editable) with its test extras"
    "$PY" -m pip install -q -e '.[test]'
    touch "$VENV/.sphpetsc-installed"
fi
say "ready in $(( SECONDS / 60 )) min $(( SECONDS % 60 )) s: $("$PY" -c 'import petsc4py, mpi4py.MPI as M; print("petsc4py", petsc4py.__version__, "|", M.Get_library_version().splitlines()[0])') | PETSc build: $MODE"
