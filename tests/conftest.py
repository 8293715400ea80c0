import fcntl
import json
import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", help="run the studies marked slow")


def pytest_collection_modifyitems(config, items):
    # the tests marked alone first: under xdist each holds the whole machine, so it is cheapest at the
    # start (no long test of another worker to wait for, none of its time in the run's tail)
    items.sort(key=lambda item: item.get_closest_marker("alone") is None)        # stable
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow study: give --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


class _MachineShare:
    """Under pytest-xdist (pyproject.toml's addopts run the suite on 3 workers), a test marked
    ``alone`` (it measures timings against a bound measured in the same run) must not share the
    machine with another test: a readers-writer lock over the workers, two flock files in the
    session's shared temporary folder.  Every test holds ``share`` shared; an ``alone`` test holds it
    exclusively, so it starts once the other workers' current tests have ended, and they start none
    until it has ended.  ``gate`` is the turnstile that keeps a waiting ``alone`` test from being
    starved by the other workers' back-to-back shared holds.  The lock covers a test's whole protocol
    (set-up, call, tear-down), so also module fixtures that start runs."""

    def __init__(self, folder):
        self.gate = open(folder / "sphpetsc-machine-gate.lock", "a")
        self.share = open(folder / "sphpetsc-machine-share.lock", "a")

    @contextmanager
    def hold(self, alone):
        fcntl.flock(self.gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(self.share, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            if not alone:
                fcntl.flock(self.gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(self.share, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(self.gate, fcntl.LOCK_UN)

    def close(self):
        self.gate.close()
        self.share.close()


_MACHINE = []


def pytest_sessionfinish(session, exitstatus):
    while _MACHINE:                          # each worker's lock files (a ResourceWarning at exit otherwise)
        _MACHINE.pop().close()


# Under xdist every MPI run shares the cores with the other workers' tests: MPICH's busy polling
# throttled (as test_outputs_distributed does for its 8 ranks), so that a rank waiting for a
# descheduled one yields the core instead of spinning on it (the same results; a third less CPU time
# and wall time for the suite's multi-rank runs, measured).  Not for the tests marked alone, which
# measure the machine as a user's run finds it.
OVERSUBSCRIBED = {"MPIR_CVAR_CH4_PROGRESS_THROTTLE": "1", "MPIR_CVAR_CH4_PROGRESS_THROTTLE_NO_PROGRESS_COUNT": "16"}
_USER_ENV = {k: os.environ.get(k) for k in OVERSUBSCRIBED}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if not hasattr(item.config, "workerinput"):         # not an xdist worker: the tests run one by one
        yield
        return
    if not _MACHINE:
        # each worker's basetemp is <the run's basetemp>/<worker id>: the parent is shared
        _MACHINE.append(_MachineShare(item.config._tmp_path_factory.getbasetemp().parent))
    alone = item.get_closest_marker("alone") is not None
    for k, v in OVERSUBSCRIBED.items():
        mine = _USER_ENV[k] if _USER_ENV[k] is not None or alone else v       # the user's own setting wins
        if mine is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = mine
    with _MACHINE[0].hold(alone=alone):
        yield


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
