"""Progress of a long run when nobody watches a terminal: a log line at least every interval
(the default is a minute), with the step, the time and an ETA."""
from types import SimpleNamespace

from sphpetsc.march import Progress, _duration


def test_a_line_every_interval_off_a_terminal(capsys):
    p = Progress(end_time=1.0, enabled=True, tty=False, interval_s=0.0)
    p(SimpleNamespace(step=10, t=0.25))
    p(SimpleNamespace(step=20, t=0.5))
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and lines[1].startswith("[sphpetsc] step      20  t = 5.0000e-01 s ( 50.0 %)")
    assert "ETA" in lines[1] and Progress(1.0, True, False).interval == 60.0


def test_quiet_and_the_interval_hold_lines_back(capsys):
    Progress(end_time=1.0, enabled=False, tty=False, interval_s=0.0)(SimpleNamespace(step=1, t=0.1))
    Progress(end_time=1.0, enabled=True, tty=False, interval_s=3600.0)(SimpleNamespace(step=1, t=0.1))
    assert capsys.readouterr().err == ""


def test_durations_read_like_a_person_says_them():
    assert _duration(42.0) == "42.0 s" and _duration(600.0) == "10.0 min" and _duration(3 * 86400.0) == "3.0 days"
