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
# the wheel is built on the machine that runs it.  -O2, not -O3: 0.90 of the compile time (the sum
# of per-file minima over 37 of PETSc's files, alternated; 0.81 over another 33), and in A/B runs of
# the two builds MatMult (AIJ, SELL), CG, ILU, GMRES and a TS step took the same time within the
# noise; VecAYPX and VecMAXPY, whose loops only -O3 vectorises, took 1.8 and 1.7 times as long
# (0.5 % of a step; docs/install.md).
NATIVE_COPT="-O2 -march=native"
PORTABLE_COPT="-O2"
# petsc4py: the bindings are one generated C file of 35 MB: 281 s of CPU at Python's -O3 -g, 93 s at
# -O1 without debug information, whose calls cost the same (-O0: 25 s, but each call into PETSc twice
# as long).  They do no heavy work themselves.  -flto=auto: the compile step only parses, and the
# link's code generation, three quarters of the time, runs in partitions on every core (57 s against
# 87 s here, the same CPU time and the same cost per call; docs/install.md); left out where the
# compiler cannot (petsc4py_cflags below).
PETSC4PY_CFLAGS_LTO="-O1 -flto=auto -fwrapv -DNDEBUG"
PETSC4PY_CFLAGS_PLAIN="-O1 -fwrapv -DNDEBUG"
VENV=.venv
PY="$VENV/bin/python"

say() { echo "[setup] $*"; }
die() { echo "[setup] error: $*" >&2; exit 1; }
die_log() { tail -n 40 "$1" >&2; die "$2; full log in $1"; }   # $1: a build log, $2: what failed

# Work started in the background (beside a build) is stopped if setup.sh stops first.
background_pids=()
trap 'for pid in "${background_pids[@]}"; do pkill -P "$pid" 2>/dev/null; kill "$pid" 2>/dev/null; done; true' EXIT
wait_for() {   # $1: pid, $2: its log, $3: what it was
    wait "$1" || die_log "$2" "$3 failed"
}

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

# The petsc4py flags: with link-time optimisation where mpicc builds and links a shared object with it.
petsc4py_cflags() {
    local tmp ok=1; tmp=$(mktemp -d)
    echo 'int f(int x) { return x + 1; }' >"$tmp/t.c"
    "${MPICC:-cc}" $PETSC4PY_CFLAGS_LTO -fPIC -c "$tmp/t.c" -o "$tmp/t.o" >/dev/null 2>&1 \
        && "${MPICC:-cc}" $PETSC4PY_CFLAGS_LTO -shared "$tmp/t.o" -o "$tmp/t.so" >/dev/null 2>&1 || ok=0
    rm -rf "$tmp"
    if [ $ok = 1 ]; then echo "$PETSC4PY_CFLAGS_LTO"; else echo "$PETSC4PY_CFLAGS_PLAIN"; fi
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
    PETSC4PY_CFLAGS=$(petsc4py_cflags)
    build_key "$([ "${SPHPETSC_PORTABLE:-0}" = 1 ] && echo portable || echo native)"
    exit 0
fi

# 1. System BLAS/LAPACK (PETSc's configure links -llapack -lblas), installed beside steps 2 and 3.
apt_pid="" apt_log=""
if ! dpkg -s liblapack-dev libblas-dev >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        apt_log=$(mktemp /tmp/sphpetsc-apt-XXXXXX.log)
        say "installing liblapack-dev libblas-dev with apt-get (log: $apt_log)"
        (export DEBIAN_FRONTEND=noninteractive; apt-get update -qq && apt-get install -y -qq liblapack-dev libblas-dev) \
            >"$apt_log" 2>&1 &
        apt_pid=$!
        background_pids=("$apt_pid")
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
PETSC4PY_CFLAGS=$(petsc4py_cflags)

if [ -n "$apt_pid" ]; then
    wait_for "$apt_pid" "$apt_log" "apt-get install liblapack-dev libblas-dev"
    background_pids=()
    rm -f "$apt_log"
fi

# 4. PETSc and petsc4py from source, built once per build key into a folder of wheels in pip's cache
#    dir (sphpetsc-wheels/<digest of the key>), so another clone on this machine installs them in
#    seconds.  pip's own wheel cache keys on name and version only and would hand out a wheel built with
#    other options: the builds here bypass it (--no-cache-dir), and a folder of another key (other
#    options, flags or CPU) is removed when a new one is complete.
CACHE_DIR=$("$PY" -m pip cache dir)
WHEELS_ROOT="$CACHE_DIR/sphpetsc-wheels"
NATIVE_FAILED="$CACHE_DIR/sphpetsc-petsc-native-failed"
VENV_STAMP="$VENV/.sphpetsc-petsc-build"
wheel_dir() { echo "$WHEELS_ROOT/$(echo "$1" | md5sum | cut -c1-16)"; }   # $1: a build key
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

# A PETSc wheel links the MPI library of the venv it was built in by absolute path (its RUNPATH, from
# mpicc): a wheel kept from another clone whose venv has since gone installs but cannot load.
petsc_unloadable() {
    local lib
    lib=$("$PY" -c "import petsc, glob, os; print(' '.join(glob.glob(os.path.join(petsc.get_petsc_dir(), 'lib', 'libpetsc.so.*'))))" 2>/dev/null) || return 1
    [ -n "$lib" ] && { ldd $lib 2>/dev/null || true; } | grep -q "not found"
}
petsc_ready() {   # PETSc and petsc4py of this version and build key, importable, in the venv
    have "import sys, petsc4py; sys.exit(petsc4py.__version__ != '$PETSC_VERSION'); from petsc4py import PETSc" \
        && [ "$(cat "$VENV_STAMP" 2>/dev/null || true)" = "$KEY" ] && ! petsc_unloadable
}
uninstall_petsc() { "$PY" -m pip uninstall -y -q petsc4py petsc >/dev/null 2>&1 || true; }

# What runs beside the PETSc build, on the core its configure leaves idle: the project's other
# dependencies (from pyproject.toml, with its test extras), and petsc4py's source, downloaded and run
# through Cython (25 s of one core; its build then finds PETSc.c up to date and only compiles it).
PETSC4PY_SRC="$PWD/$VENV/petsc4py-src"
install_other_dependencies() {
    local deps
    deps=$("$PY" -c '
import re, tomllib
project = tomllib.load(open("pyproject.toml", "rb"))["project"]
for req in project["dependencies"] + project["optional-dependencies"]["test"]:
    if re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0].lower() not in ("petsc", "petsc4py"):
        print(req)')
    "$PY" -m pip install $deps
}
prepare_petsc4py_source() {
    local py="$PWD/$PY"
    rm -rf "$PETSC4PY_SRC" && mkdir -p "$PETSC4PY_SRC"
    # PETSC_DIR names a folder so that petsc4py's metadata step does not ask for PETSc, built meanwhile
    PETSC_DIR="$PETSC4PY_SRC" "$py" -m pip download --no-deps --no-binary :all: --no-build-isolation \
        -d "$PETSC4PY_SRC" "petsc4py==$PETSC_VERSION"
    tar -xzf "$PETSC4PY_SRC/petsc4py-$PETSC_VERSION.tar.gz" -C "$PETSC4PY_SRC"
    (cd "$PETSC4PY_SRC/petsc4py-$PETSC_VERSION" && "$py" conf/cythonize.py)
}
# pip writes a wheel into its -w folder at the very end, but not atomically: each build goes to a
# folder of its own and its wheel is renamed into the key's folder once complete.
keep_wheel() {   # $1: the build's folder, $2: the key's folder
    mv "$1"/*.whl "$2"/ && rm -rf "$1"
}

build_petsc() {   # $1: native | portable, $2: the folder the wheel goes to
    local copt=$NATIVE_COPT
    [ "$1" = portable ] && copt=$PORTABLE_COPT
    # setup.py splits this with shlex and hands it to a shell: the inner quotes keep the flags one word
    PETSC_CONFIGURE_OPTIONS="$PETSC_OPTIONS COPTFLAGS=\"'$copt'\"" run_logged \
        "building PETSc $PETSC_VERSION ($1: COPTFLAGS=$copt; about 5 min the first time)" "$VENV/petsc-build.log" \
        "$PY" -m pip wheel -v --no-deps --no-cache-dir -w "$2" "petsc==$PETSC_VERSION"
}
petsc_wheel() { compgen -G "$1/petsc-$PETSC_VERSION-*.whl" >/dev/null; }      # $1: a key's folder
petsc4py_wheel() { compgen -G "$1/petsc4py-$PETSC_VERSION-*.whl" >/dev/null; }
key_folder() {   # the folder of this build key's wheels, made if needed; folders of other keys go
    local dir other; dir=$(wheel_dir "$KEY")
    mkdir -p "$dir" && echo "$KEY" >"$dir/build-key"
    for other in "$WHEELS_ROOT"/* "$WHEELS_ROOT"/.building-*; do   # and builds that died half-way
        case $other in */.building-*) kill -0 "${other##*-}" 2>/dev/null && continue ;; esac
        [ "$other" = "$dir" ] || rm -rf "$other"
    done
    echo "$dir"
}
install_petsc_and_petsc4py() {   # from the key's folder, building what is not there yet
    local dir deps_pid="" source_pid="" building="$WHEELS_ROOT/.building-$$"
    dir=$(key_folder)
    petsc_wheel "$dir" && petsc4py_wheel "$dir" && say "installing PETSc and petsc4py built here before ($dir)"
    if ! have 'import scipy, matplotlib, skfem, meshio, gmsh, pytest, xdist'; then
        install_other_dependencies >"$VENV/dependencies-install.log" 2>&1 &
        deps_pid=$!
    fi
    if ! petsc4py_wheel "$dir"; then
        prepare_petsc4py_source >"$VENV/petsc4py-source.log" 2>&1 &
        source_pid=$!
    fi
    background_pids=($deps_pid $source_pid)
    [ -n "$deps_pid$source_pid" ] && ! petsc_wheel "$dir" \
        && say "beside the PETSc build: the other dependencies and petsc4py's Cython (logs: $VENV/dependencies-install.log, $VENV/petsc4py-source.log)"
    if ! petsc_wheel "$dir"; then
        [ -f "$NATIVE_FAILED" ] && [ $MODE = portable ] && [ "${SPHPETSC_PORTABLE:-0}" != 1 ] \
            && say "the -march=native build of PETSc failed here before ($NATIVE_FAILED; delete it to retry)"
        rm -rf "$building"
        if ! build_petsc $MODE "$building"; then
            [ $MODE = native ] || die_log "$VENV/petsc-build.log" "building PETSc failed"
            mv "$VENV/petsc-build.log" "$VENV/petsc-build-native-failed.log"
            say "retrying without -march=native (the native build's log: $VENV/petsc-build-native-failed.log)"
            rm -rf "$building"
            build_petsc portable "$building" || die_log "$VENV/petsc-build.log" "building PETSc failed natively and portably"
            build_key native >"$NATIVE_FAILED"     # only now: the portable build worked, so -march=native was the trouble
            MODE=portable
            KEY=$(build_key $MODE)
            dir=$(key_folder)
        fi
        keep_wheel "$building" "$dir"
    fi
    [ -z "$deps_pid" ] || wait_for "$deps_pid" "$VENV/dependencies-install.log" "installing the other dependencies"
    "$PY" -m pip install -q --no-deps --no-index "$dir"/petsc-"$PETSC_VERSION"-*.whl
    if petsc_unloadable; then
        [ -z "$source_pid" ] || wait "$source_pid" || true
        background_pids=()
        uninstall_petsc
        rm -rf "$dir"
        [ "${1:-}" != again ] || die "the PETSc just built cannot find the libraries it links (ldd on its libpetsc.so says what is missing)"
        say "the PETSc built here before links a library that is gone (built by another clone's venv, which links its MPI library by path): building it again"
        install_petsc_and_petsc4py again
        return
    fi
    if ! petsc4py_wheel "$dir"; then
        wait_for "$source_pid" "$VENV/petsc4py-source.log" "preparing petsc4py's source"
        rm -rf "$building"
        run_logged "building petsc4py $PETSC_VERSION against it (CFLAGS=$PETSC4PY_CFLAGS; about 1 min the first time)" \
            "$VENV/petsc4py-build.log" \
            env CFLAGS="$PETSC4PY_CFLAGS" "$PY" -m pip wheel -v --no-deps --no-build-isolation --no-cache-dir \
            -w "$building" "$PETSC4PY_SRC/petsc4py-$PETSC_VERSION" \
            || die_log "$VENV/petsc4py-build.log" "building petsc4py failed"
        keep_wheel "$building" "$dir"
        rm -rf "$PETSC4PY_SRC"
    fi
    background_pids=()
    "$PY" -m pip install -q --no-deps --no-index "$dir"/petsc4py-"$PETSC_VERSION"-*.whl
    # what an earlier setup.sh left: PETSc wheels in pip's own cache and the stamp it keyed them with
    "$PY" -m pip cache remove petsc >/dev/null 2>&1 || true
    "$PY" -m pip cache remove petsc4py >/dev/null 2>&1 || true
    rm -f "$CACHE_DIR/sphpetsc-petsc-options"
}

if ! petsc_ready; then
    uninstall_petsc
    install_petsc_and_petsc4py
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
