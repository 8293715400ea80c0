import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", help="run the studies marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow study: give --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def run_cli(args, ranks=1, module="sphpetsc", timeout=600, check=None):
    """Run the command line as a user would; returns CompletedProcess."""
    cmd = [sys.executable, "-m", module, *map(str, args)]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)
    if check is not None and proc.returncode != check:
        raise AssertionError(f"{' '.join(cmd)} -> {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    return proc


def read_run(out):
    """A run folder's summary and its final (or last good) state merged from the pieces, as final.npz
    (sphpetsc.merge.read_final)."""
    from sphpetsc.merge import read_final

    out = Path(out)
    summary = json.loads((out / "summary.json").read_text())
    return summary, read_final(out)
