"""A non-editable install works from any directory: the wheel carries the package, the built-in
scenes (the top-level cases/ folder, installed as sphpetsc.cases) and the cross-check layer."""
import os
import shutil
import subprocess
import sys

from conftest import ROOT


def test_wheel_runs_a_builtin_case_from_another_directory(tmp_path):
    wheels, site, elsewhere = tmp_path / "wheels", tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    source = tmp_path / "source"          # a copy: the build leaves build/ behind in the tree it runs in
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".venv", ".git", "runs", "build", "*.egg-info",
                                                                "__pycache__", "results"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(source)],
                   check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("sphpetsc-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True,
                   capture_output=True, timeout=300)
    env = dict(os.environ, PYTHONPATH=str(site))        # ahead of the editable install's finder

    def run(*args):
        proc = subprocess.run([sys.executable, *args], cwd=elsewhere, env=env, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout
    assert run("-c", "import sphpetsc, crosscheck; print(sphpetsc.__file__)").startswith(str(site))
    assert "static-cuboid" in run("-m", "sphpetsc", "cases") and "hemisphere" in run("-m", "sphpetsc", "cases")
    out = run("-m", "sphpetsc", "static-cuboid", "--set", "particles.per_side=9", "--set", "run.end_tau=0.2",
              "--no-fields", "--quiet", "--out", "out")
    assert (elsewhere / "out" / "summary.json").exists() and out == ""


def test_setup_keys_the_petsc_build_on_its_flags_and_this_cpu():
    """setup.sh --build-key: what a cached or installed PETSc/petsc4py build is checked against (a wheel
    cache carried to another CPU, or other flags, must not be reused): the native build names what
    -march=native means here, the portable one (SPHPETSC_PORTABLE=1) has no -march at all."""
    setup = str(ROOT / "setup.sh")
    subprocess.run(["bash", "-n", setup], check=True)

    def key(**env):
        return subprocess.run(["bash", setup, "--build-key"], env=dict(os.environ, **env), capture_output=True,
                              text=True, check=True, timeout=300).stdout.strip()
    native, portable = key(SPHPETSC_PORTABLE="0"), key(SPHPETSC_PORTABLE="1")
    assert "COPTFLAGS=-O2 -march=native native=" in native and "-march" not in portable
    assert native.split(" | ")[1] == portable.split(" | ")[1] == "petsc4py CFLAGS=-O1 -flto=auto -fwrapv -DNDEBUG"
    assert native.startswith("petsc 3.26.1 ") and "--with-debugging=0" in native
