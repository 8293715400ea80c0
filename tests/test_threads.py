"""One BLAS thread per MPI rank (sphpetsc/__init__.py): numpy's OpenBLAS otherwise starts a thread
per core in every rank, and the ranks of `mpirun -n 2` on two cores fight over them."""
import os
import subprocess
import sys

PROBE = ("import sphpetsc, os, numpy\n"
         "from numpy.linalg import norm\n"          # numpy's BLAS is loaded, with the setting seen here
         "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])")


def probe(**env):
    base = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True,
                         check=True, timeout=300)
    return out.stdout.split()


def test_importing_the_package_sets_one_blas_thread():
    assert probe() == ["1", "1"]


def test_a_users_own_thread_setting_wins():
    assert probe(OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="3") == ["2", "3"]


def test_the_command_line_imports_the_package_before_numpy():
    """python -m sphpetsc runs sphpetsc/__init__.py before any module that imports numpy, so the
    setting reaches OpenBLAS when it starts its threads."""
    code = ("import sys, runpy\n"
            "sys.argv = ['sphpetsc', '--help']\n"
            "import builtins\n"
            "real = builtins.__import__\n"
            "seen = []\n"
            "def spy(name, *a, **k):\n"
            "    if name == 'numpy' and not seen:\n"
            "        import os; seen.append(os.environ.get('OPENBLAS_NUM_THREADS'))\n"
            "    return real(name, *a, **k)\n"
            "builtins.__import__ = spy\n"
            "try:\n"
            "    runpy.run_module('sphpetsc', run_name='__main__')\n"
            "except SystemExit:\n"
            "    pass\n"
            "print(seen)")
    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=base, capture_output=True, text=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "['1']", out.stdout + out.stderr
