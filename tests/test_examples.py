"""The examples are part of the documentation: each runs, as a user runs it, and says what it
promises (as scikit-fem tests its docs examples)."""
import re
import subprocess
import sys

from conftest import MPIEXEC, ROOT


def _run(args, ranks=1):
    cmd = [sys.executable, str(ROOT / "examples" / "paper_static_cuboid.py"), *args]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT / "examples")
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_paper_static_cuboid_example():
    out = _run(["15", "0.4"])
    errors = [float(e) for e in re.findall(r"eq\. 10 surface error\s+([\d.]+) %", out)]
    assert len(errors) == 2 and max(errors) < 5.3            # measured 3.507, 4.599 % (15 per side)
    sph, anl = map(float, re.search(r"SPH ([\d.]+) K, analytic ([\d.]+) K", out).groups())
    assert anl > 100 and abs(sph - anl) < 0.05 * anl
    assert _run(["15", "0.4"], ranks=2).splitlines()[-2:] == out.splitlines()[-2:]   # rank-count independent
