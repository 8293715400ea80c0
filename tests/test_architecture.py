"""The house rules (issue 12), checked on the source: the SPH package never imports the FEM
reference or the cross-check layer; no imports hidden inside functions; no function longer than
one person can hold in their head (about 80 lines); no unit test that reads a timing clock."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("sphpetsc", "reference_fem", "crosscheck")
MAX_FUNCTION_LINES = 80


def _sources(*packages):
    for pkg in packages:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path, ast.parse(path.read_text(), filename=str(path))


def _imported_modules(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


def test_sphpetsc_imports_neither_the_fem_reference_nor_the_cross_checks():
    bad = [(p.relative_to(ROOT), m) for p, tree in _sources("sphpetsc") for m in _imported_modules(tree)
           if m.split(".")[0] in ("reference_fem", "crosscheck")]
    assert not bad, bad


def test_reference_fem_does_not_import_the_cross_checks():
    bad = [(p.relative_to(ROOT), m) for p, tree in _sources("reference_fem") for m in _imported_modules(tree)
           if m.split(".")[0] == "crosscheck"]
    assert not bad, bad


@pytest.mark.parametrize("package", PACKAGES)
def test_no_function_local_imports(package):
    hidden = []
    for path, tree in _sources(package):
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                hidden += [f"{path.relative_to(ROOT)}:{n.lineno} in {fn.name}" for n in ast.walk(fn)
                           if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not hidden, hidden


@pytest.mark.parametrize("package", PACKAGES)
def test_functions_fit_in_a_head(package):
    long = [f"{path.relative_to(ROOT)}:{fn.lineno} {fn.name} ({fn.end_lineno - fn.lineno + 1} lines)"
            for path, tree in _sources(package) for fn in ast.walk(tree)
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
            and fn.end_lineno - fn.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, long


# Timings belong to benchmarks/ (a shared CI machine runs two to four times slower than this one:
# a timed unit test fails for the machine, not for the code; CI failed so on a 60 s set-up limit).
# time.monotonic stays allowed: a hang guard waits on a subprocess, it does not judge a speed.
TIMING_CLOCKS = {"perf_counter", "perf_counter_ns", "process_time", "process_time_ns", "time", "time_ns",
                 "thread_time", "thread_time_ns"}


def _clock_reads(tree):
    """Line numbers of time.<clock>() calls and of clocks imported by name from time."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in TIMING_CLOCKS and \
                isinstance(node.value, ast.Name) and node.value.id == "time":
            yield node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module == "time" and \
                any(alias.name in TIMING_CLOCKS for alias in node.names):
            yield node.lineno


def test_no_unit_test_reads_a_timing_clock():
    timed = [f"{path.relative_to(ROOT)}:{line}" for path, tree in _sources("tests") for line in _clock_reads(tree)]
    assert not timed, timed


def test_the_clock_rule_sees_a_timed_assert():
    tree = ast.parse("import time\nt0 = time.perf_counter()\nassert time.perf_counter() - t0 < 60\n"
                     "from time import process_time\n")
    assert sorted(_clock_reads(tree)) == [2, 3, 4]
