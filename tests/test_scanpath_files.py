"""Scan-path files of AdditiveFOAM, 3DThesis and adamantine (sphpetsc/scanpath_files.py).

The expected numbers are what the projects' OWN readers compute from their own example files
(copies in tests/data/scanpaths, sources in its README.md): taken from adamantine's
tests/test_scan_path.cc where it has them, otherwise worked out by hand from the reader's code,
with the line of code that gives each rule named in a comment.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from sphpetsc.errors import SceneError
from sphpetsc.path import ScanPath, Segment
from sphpetsc.scanpath_files import FORMATS, read_scan_path, write_scan_path

DATA = Path(__file__).resolve().parent / "data" / "scanpaths"
P = 200.0            # the scene's laser power, W, for the multiplier formats


def _check(path, expected, rel=1e-12):
    """expected: (t0, t1, x0, x1, power) per segment."""
    got = [(s.t0, s.t1, s.x0, s.x1, s.power) for s in path.segments]
    assert len(got) == len(expected), got
    for g, e in zip(got, expected):
        assert g[0] == pytest.approx(e[0], rel=rel, abs=1e-18), (g, e)
        assert g[1] == pytest.approx(e[1], rel=rel, abs=1e-18), (g, e)
        assert g[2] == pytest.approx(tuple(e[2]), rel=rel, abs=1e-18), (g, e)
        assert g[3] == pytest.approx(tuple(e[3]), rel=rel, abs=1e-18), (g, e)
        assert g[4] == pytest.approx(e[4], rel=rel, abs=1e-18), (g, e)


# --- AdditiveFOAM ---------------------------------------------------------------------------------
def test_additivefoam_tutorial_AMB2018_02_B():
    # movingBeam.C: path_(1, segment()) with segment() = mode 1 at the origin, power 0, time 0
    # (segment.C); the header line is skipped ("skip the header line"); row 1 "1 0 0 0 0 0" is a
    # spot of parameter 0: t = 0 + 0 (readPath, mode 1: path_[i-1].time() + parameter()), a
    # zero-time point findIndex() skips -> dropped.  Row 2 "0 0.002 0 0 179.2 0.8": a line,
    # t = 0 + |0.002 - 0| / 0.8 (readPath, else-branch: d_/parameter()), moving from the previous
    # point (move(): path_[i-1].position() + displacement), Power in W (power_ = path_[i].power()).
    for power in (1.0, 500.0):      # additivefoam's Power is in W: the scene power is not used
        path = read_scan_path(DATA / "additivefoam_AMB2018-02-B_scanPath", "additivefoam", power)
        _check(path, [(0.0, 0.002 / 0.8, (0, 0, 0), (0.002, 0, 0), 179.2)])
    x, y = path.centre(0.00125)
    assert (float(x), float(y)) == pytest.approx((0.001, 0.0))


def test_additivefoam_multibeam_starts_away_from_the_origin():
    # Row 1 "1 0.002 5e-5 0 0 0": zero-time spot, dropped, but its position is path_[1].position(),
    # the start of row 2's line (move(): path_[i-1].position()); 0.002 m at 0.8 m/s.
    path = read_scan_path(DATA / "additivefoam_multiBeam_scanPath_2", "additivefoam", P)
    _check(path, [(0.0, 0.0025, (0.002, 5e-5, 0), (0.0, 5e-5, 0), 195.0)])


def test_additivefoam_spot_jumps_and_line_uses_3d_distance(tmp_path):
    f = tmp_path / "scanPath"
    f.write_text("Mode X Y Z Power Param\n"
                 "0 0.003 0.004 0 100 2\n"         # 5 mm from the origin at 2 m/s: 2.5 ms
                 "\n"                              # empty lines skipped (readPath: line.empty())
                 "1.0 0.01 0 0 50 1e-3\n"          # a spot: the beam jumps (move(): position_ = ...)
                 "0 0.01 0 0.002 70 1\n")          # a line along z only: |dz| / 1 m/s
    path = read_scan_path(f, "additivefoam", P)
    _check(path, [(0.0, 0.0025, (0, 0, 0), (0.003, 0.004, 0), 100.0),
                  (0.0025, 0.0035, (0.01, 0, 0), (0.01, 0, 0), 50.0),
                  (0.0035, 0.0055, (0.01, 0, 0), (0.01, 0, 0.002), 70.0)])


# --- 3DThesis -------------------------------------------------------------------------------------
def test_3dthesis_example_snapshot():
    # src/Init.cpp, Init::FileRead_Path: an initial seg (smode 1, 0, 0, 0, sqmod 0) at seg_time 0
    # ("Set initial position as 0, 0, 0"); the first getline skips the header; coordinates times
    # convert = 1e-3 (mm -> m); spot: seg_time = prev + sparam; line: dist (in m, after the
    # conversion) / sparam, so the speed is in m/s.  Pmod multiplies Beam.txt's Power (here P).
    # Util::GetBeamLoc: a spot sits at the row's point, a line interpolates from the previous one.
    # The two trailing blank lines end the read (>> fails at EOF and the exception ends the loop).
    path = read_scan_path(DATA / "3dthesis_snapshot_Path.txt", "3dthesis", P)
    mm = 1e-3
    expected = [(0.0, 1e-4, (0, 0, 0), (0, 0, 0), 0.0),                       # 1 0 0 0 0 1.00E-04
                (1e-4, 1e-4 + 5 * mm / 1.0, (0, 0, 0), (5 * mm, 0, 0), P),     # 0 5 0 0 1 1
                (5.1e-3, 5.1e-3 + 1 * mm / 1.0, (5 * mm, 0, 0), (5 * mm, 1 * mm, 0), P)]   # 0 5 1 0 1 1
    t = 6.1e-3
    for x in (4.5, 4.0, 3.5, 3.0, 2.5, 2.0, 1.5, 1.0, 0.5):                    # 1 x 1 0 1 5.00E-04
        expected.append((t, t + 5e-4, (x * mm, mm, 0), (x * mm, mm, 0), P))
        t += 5e-4
    expected.append((t, t + 1e-4, (0, 0, 0), (0, 0, 0), 0.0))                  # 1 0 0 0 0 1.00E-04
    _check(path, expected)
    assert path.t_end == pytest.approx(0.0107)


def test_3dthesis_multibeam_path_2():
    # "1 5 0 0 0 1.00E-04": a spot at (5, 0, 0) mm, the beam jumping there from the implicit origin
    # (GetBeamLoc, spot: current_seg.xb = path[seg].sx); "0 0 1 0 1 1": sqrt(5^2 + 1^2) mm at 1 m/s.
    path = read_scan_path(DATA / "3dthesis_solidification_multibeam_Path.2.txt", "3dthesis", P)
    d = math.sqrt(26.0) * 1e-3
    _check(path, [(0.0, 1e-4, (5e-3, 0, 0), (5e-3, 0, 0), 0.0),
                  (1e-4, 1e-4 + d, (5e-3, 0, 0), (0.0, 1e-3, 0), P)])


# --- adamantine, segment format -------------------------------------------------------------------
def test_adamantine_scan_path_txt_as_in_its_test():
    # tests/test_scan_path.cc, BOOST_AUTO_TEST_CASE(scan_path): segment 0 end_time 1e-6, end_point
    # (0, 0.1), power_modifier 0; segment 1 end_time 1e-6 + 0.002 / 0.8, end_point (0.002, 0.1),
    # power_modifier 1.
    path = read_scan_path(DATA / "adamantine_scan_path.txt", "adamantine", P)
    _check(path, [(0.0, 1e-6, (0, 0.1, 0.1), (0, 0.1, 0.1), 0.0),
                  (1e-6, 1e-6 + 0.002 / 0.8, (0, 0.1, 0.1), (0.002, 0.1, 0.1), P)])
    # BOOST_AUTO_TEST_CASE(scan_path_location): value(1e-7) = (0, 0.1, 0.1),
    # value(0.001001) = (8e-4, 0.1, 0.1); get_power_modifier(100) = 0
    for t, xy in ((1e-7, (0.0, 0.1)), (0.001001, (8e-4, 0.1))):
        x, y = path.centre(t)
        assert (float(x), float(y)) == pytest.approx(xy, rel=1e-10, abs=1e-15)
    assert float(path.power(100.0)) == 0.0


def test_adamantine_L_path():
    # ScanPath.cc, load_segment_scan_path: line end_time = previous end + |length / velocity|
    path = read_scan_path(DATA / "adamantine_scan_path_L.txt", "adamantine", P)
    t1 = 1e-6 + 0.002 / 0.8
    _check(path, [(0.0, 1e-6, (0, 0, 0.1), (0, 0, 0.1), 0.0),
                  (1e-6, t1, (0, 0, 0.1), (0.002, 0, 0.1), P),
                  (t1, t1 + 0.0018 / 0.8, (0.002, 0, 0.1), (0.002, 0.0018, 0.1), P)])


def test_adamantine_point_rows_are_interpolated_from_the_previous_end():
    # scan_path_layers.txt row 3 "1 0 0 0.001 0 1e-6": a point, but ScanPath::value() interpolates
    # every segment from the previous end point, so the beam sweeps from (0.002, 0, 0) to
    # (0, 0, 0.001) over 1e-6 s with pmod 0 -- adamantine's way to move between layers.
    path = read_scan_path(DATA / "adamantine_scan_path_layers.txt", "adamantine", P)
    t1 = 1e-6 + 0.002 / 0.8
    _check(path, [(0.0, 1e-6, (0, 0, 0), (0, 0, 0), 0.0),
                  (1e-6, t1, (0, 0, 0), (0.002, 0, 0), P),
                  (t1, t1 + 1e-6, (0.002, 0, 0), (0, 0, 0.001), 0.0),
                  (t1 + 1e-6, t1 + 1e-6 + 0.002 / 0.8, (0, 0, 0.001), (0.002, 0, 0.001), P)])
    x, _ = path.centre(t1 + 0.5e-6)
    assert float(x) == pytest.approx(0.001)


def test_adamantine_first_point_is_lit_and_timed_from_zero():
    # load_segment_scan_path: the first point's end_time = param (no previous segment); its start
    # point is its own end point (update_current_segment_info, current_segment == 0).
    path = read_scan_path(DATA / "adamantine_scan_path_test_thermal_physics.txt", "adamantine", P)
    _check(path, [(0.0, 1e-15, (0, 0, 0), (0, 0, 0), P),
                  (1e-15, 1e-15 + 1.0, (0, 0, 0), (1.0, 0, 0), P)])


def test_adamantine_reads_only_the_declared_rows_and_stops_at_SCAN_PATH_END(tmp_path):
    # load_segment_scan_path: while ((data_index < n_segments) && getline(...)); a line holding
    # SCAN_PATH_END ends the path (its own HourGlass_AOP_scan_path.txt declares 7995, holds 7996)
    f = tmp_path / "extra.txt"
    f.write_text("Number of path segments\n2\nMode x y z pmod param\n"
                 "1 0 0 0 0 1e-3\n0 0.001 0 0 1 1\n0 0.002 0 0 1 1\n")
    assert len(read_scan_path(f, "adamantine", P)) == 2
    f.write_text("Number of path segments\n5\nMode x y z pmod param\n"
                 "1 0 0 0 0 1e-3\n0 0.001 0 0 1 1\nSCAN_PATH_END\n")
    assert read_scan_path(f, "adamantine", P).t_end == pytest.approx(2e-3)


# --- adamantine, event series ---------------------------------------------------------------------
def test_event_series_as_in_adamantines_test():
    # tests/test_scan_path.cc, BOOST_AUTO_TEST_CASE(scan_path), event-series part: end_time 0.1, 1, 2;
    # end_point (0, 0), (0.5, 0), (0.5, 0.5); power_modifier 0, 1.0, 0.5 (each segment takes the
    # previous line's pmod: load_event_series_scan_path, power_modifier = last_power).  The first
    # segment starts at t = 0 at its own end point (update_current_segment_info).
    path = read_scan_path(DATA / "adamantine_scan_path_event_series.inp", "event_series", P)
    _check(path, [(0.0, 0.1, (0, 0, 0), (0, 0, 0), 0.0),
                  (0.1, 1.0, (0, 0, 0), (0.5, 0, 0), 1.0 * P),
                  (1.0, 2.0, (0.5, 0, 0), (0.5, 0.5, 0), 0.5 * P)])
    # ScanPath::value() interpolates between events (cf. test five_axis: x = 0.2222 at t = 0.5
    # between (0.1, x 0) and (1.0, x 0.5)): halfway through the second segment x = 0.25
    x, y = path.centre(0.55)
    assert (float(x), float(y)) == pytest.approx((0.25, 0.0))
    assert float(path.power(0.55)) == P and float(path.power(1.5)) == 0.5 * P


def test_event_series_separators_equal_times_and_identity_rotation(tmp_path):
    # boost::is_any_of(" ,,") with token_compress_on: spaces and/or commas; two events at one time
    # are a zero-duration segment (dropped): a jump.  A nine-value row with the identity rotation
    f = tmp_path / "events.inp"
    f.write_text("0 0 0 0 1\n\n1e-3,1e-3,0,0,0\n1e-3, 5e-3, 5e-3, 0, 1.0, 0.0, 0.0, 0.0, 0.5\n"
                 "2e-3 ,5e-3 , 6e-3, 0, 0\n")
    path = read_scan_path(f, "event_series", P)
    _check(path, [(0.0, 1e-3, (0, 0, 0), (1e-3, 0, 0), P),
                  (1e-3, 2e-3, (5e-3, 5e-3, 0), (5e-3, 6e-3, 0), 0.5 * P)])


# --- round trips ---------------------------------------------------------------------------------
def _rich_path(t_shift=0.0):
    """Lines, spots, laser-off lines and jumps (position discontinuities), power changes, z."""
    segs = []
    t = t_shift

    def add(dt, a, b, p):
        nonlocal t
        segs.append(Segment(t, t + dt, a, b, p))
        t += dt

    add(1e-3, (1e-4, -2e-4, 0.0), (1.1e-3, -2e-4, 0.0), 100.0)      # a line, not from the origin
    add(5e-4, (1.1e-3, -2e-4, 0.0), (1.1e-3, -2e-4, 0.0), 50.0)     # a spot at its end
    add(5e-4, (1.1e-3, -2e-4, 0.0), (1.1e-3, 3e-4, 0.0), 0.0)       # laser-off line
    add(1e-3, (1.1e-3, 3e-4, 0.0), (1e-4, 3e-4, 0.0), 120.0)        # back
    add(2e-4, (5e-4, 5e-4, 0.0), (5e-4, 5e-4, 0.0), 0.0)            # jump to an unlit spot
    add(8e-4, (2e-4, 7e-4, 1e-5), (3e-4, 9e-4, 1e-5), 80.0)         # jump to a line, z != 0
    add(3e-4, (7e-4, 9e-4, 1e-5), (7e-4, 9e-4, 1e-5), 200.0)        # jump to a lit spot
    add(5e-4, (7e-4, 9e-4, 1e-5), (7e-4, 9e-4, 0.0), 10.0)          # along z only
    return ScanPath(segs, source="test")


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip(tmp_path, fmt):
    path = _rich_path()
    f = tmp_path / f"path.{fmt}"
    write_scan_path(path, f, fmt, P)
    back = read_scan_path(f, fmt, P)
    _check(back, [(s.t0, s.t1, s.x0, s.x1, s.power) for s in path.segments], rel=1e-11)
    assert [p.name for p in tmp_path.iterdir()] == [f.name]      # no temporary file left
    t = np.linspace(0.0, path.t_end, 1001)
    assert np.allclose(np.vstack(back.centre(t)), np.vstack(path.centre(t)), rtol=0, atol=1e-15)
    assert np.allclose(back.power(t[:-1] + 1e-9), path.power(t[:-1] + 1e-9), rtol=1e-12)


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_of_a_late_start_adds_a_laser_off_dwell(tmp_path, fmt):
    path = _rich_path(t_shift=2e-3)
    f = tmp_path / "late.txt"
    write_scan_path(path, f, fmt, P)
    back = read_scan_path(f, fmt, P)
    first = path.segments[0]
    _check(back, [(0.0, 2e-3, first.x0, first.x0, 0.0)]
           + [(s.t0, s.t1, s.x0, s.x1, s.power) for s in path.segments], rel=1e-11)


def test_written_files_look_like_the_peers(tmp_path):
    path = _rich_path()
    for fmt in FORMATS:
        write_scan_path(path, tmp_path / fmt, fmt, P)
    af = (tmp_path / "additivefoam").read_text().splitlines()
    assert af[0].split() == ["Mode", "X", "Y", "Z", "Power", "Param"]
    assert af[1].split()[:1] == ["1"] and float(af[1].split()[5]) == 0.0   # jump off the origin
    assert float(af[2].split()[4]) == 100.0                                # Power in W
    th = (tmp_path / "3dthesis").read_text().splitlines()
    assert [float(v) for v in th[2].split()[1:5]] == pytest.approx([1.1, -0.2, 0.0, 0.5])  # mm, pmod
    ad = (tmp_path / "adamantine").read_text().splitlines()
    assert int(ad[1]) == len(ad) - 3 and ad[3].split()[0] == "1"          # count; first a point
    ev = (tmp_path / "event_series").read_text().splitlines()
    assert all(len(line.split(", ")) == 5 for line in ev)


# --- errors --------------------------------------------------------------------------------------
AF_HEAD = "Mode X Y Z Power Param\n"
TH_HEAD = "Mode\tX(mm)\tY(mm)\tZ(mm)\tPmod\tTime(s)\n"
AD_HEAD = "Number of path segments\n{n}\nMode x y z pmod param\n"

BAD = [  # (format, text, line, a fragment of the message)
    ("additivefoam", AF_HEAD + "1 0 0 0 0 0\n0 0.001 0 0 100\n", 3,
     "expected 6 columns (Mode X Y Z Power Param), got 5"),
    ("additivefoam", AF_HEAD + "0 0.001 abc 0 100 0.8\n", 2, "Y 'abc' is not a number"),
    ("additivefoam", AF_HEAD + "2 0 0 0 0 1\n", 2, "unknown mode '2'"),
    ("additivefoam", AF_HEAD + "1 0 0 0 0 1\n\n0 0.001 0 0 100 -0.8\n", 4, "speed -0.8"),
    ("additivefoam", AF_HEAD + "0 0.001 0 0 100 0\n", 2, "must be > 0"),
    ("additivefoam", AF_HEAD + "1 0 0 0 0 -1e-3\n", 2, "dwell time -1e-3 must be >= 0"),
    ("additivefoam", AF_HEAD + "0 0.001 0 0 -5 0.8\n", 2, "Power -5 must be >= 0"),
    ("additivefoam", AF_HEAD + "0 0.001 0 nan 5 0.8\n", 2, "must be finite"),
    ("additivefoam", "1 0 0 0 0 1e-3\n0 0.001 0 0 100 0.8\n", 1, "header"),
    ("3dthesis", TH_HEAD + "1.0\t0\t0\t0\t0\t1e-4\n", 2, "unknown mode '1.0'"),
    ("3dthesis", TH_HEAD + "\n1 0 0 0 0 1e-4\n\n0 5 0 0 1\n", 5,
     "expected 6 columns (Mode X(mm) Y(mm) Z(mm) Pmod Param), got 5"),
    ("3dthesis", TH_HEAD + "0 5 0 0 -1 1\n", 2, "power multiplier -1 must be >= 0"),
    ("adamantine", AD_HEAD.format(n=1) + "0 0.002 0 0 1 0.8\n", 4, "must be a point (mode 1)"),
    ("adamantine", AD_HEAD.format(n="two") + "1 0 0 0 0 1e-6\n", 2, "number of segments"),
    ("adamantine", AD_HEAD.format(n=3) + "1 0 0 0 0 1e-6\n0 0.002 0 0 1 0.8\n", 2,
     "declares 3 segments but the file holds 2 rows"),
    ("adamantine", AD_HEAD.format(n=2) + "1 0 0 0 0 1e-6\n2 0.002 0 0 1 0.8\n", 5, "unknown mode '2'"),
    ("adamantine", AD_HEAD.format(n=2) + "1 0 0 0 0 1e-6\n0 0.002 0 0 1\n", 5, "got 5"),
    ("adamantine", AD_HEAD.format(n=2) + "1 0 0 0 0 1e-6\n0 0.002 0 0 1 -0.8\n", 5, "speed -0.8"),
    ("event_series", "0.1, 0, 0, 0, 1\n0.5, 1, 0, 0, 1\n0.3, 1, 1, 0, 0\n", 3,
     "time 0.3 is before the previous line's 0.5 (line 2)"),
    ("event_series", "0.1, 0, 0, 1\n", 1, "expected 5 columns (t, x, y, z, pmod), got 4"),
    ("event_series", "0.1, 0, 0, 0, 1\n\n0.2, 0, y, 0, 1\n", 3, "y 'y' is not a number"),
    ("event_series", "-0.1, 0, 0, 0, 1\n", 1, "time -0.1 must be >= 0"),
    ("event_series", "0.1, 0, 0, 0, 1\n0.2, 0, 0, 0, -1\n", 2, "power multiplier -1 must be >= 0"),
    ("event_series", "t, x, y, z, pmod\n0.1, 0, 0, 0, 1\n", 1, "time 't' is not a number"),
]


@pytest.mark.parametrize("fmt,text,line,fragment", BAD)
def test_malformed_files_name_the_file_and_the_line(tmp_path, fmt, text, line, fragment):
    f = tmp_path / "bad_path.txt"
    f.write_text(text)
    with pytest.raises(SceneError) as err:
        read_scan_path(f, fmt, P)
    msg = str(err.value)
    assert msg.startswith(f"scan path {str(f)!r}, line {line}: "), msg
    assert fragment in msg and "\n" not in msg, msg


def test_a_five_axis_event_series_is_refused_at_its_first_rotation():
    f = DATA / "adamantine_scan_path_arcs.txt"
    with pytest.raises(SceneError, match=r"adamantine_scan_path_arcs\.txt', line 3: five-axis"):
        read_scan_path(f, "event_series", P)


@pytest.mark.parametrize("text,fragment", [
    ("", "the file is empty"),
    (AF_HEAD, "no segment of positive duration"),
    (AF_HEAD + "1 0.1 0 0 0 0\n0 0.1 0 0 100 0.8\n", "no segment of positive duration"),
])
def test_file_level_errors(tmp_path, text, fragment):
    f = tmp_path / "p.txt"
    f.write_text(text)
    with pytest.raises(SceneError, match=f"^scan path '{f}': {fragment}"):
        read_scan_path(f, "additivefoam", P)


def test_missing_file_and_unknown_format(tmp_path):
    missing = tmp_path / "nope.txt"
    with pytest.raises(SceneError, match=r"nope\.txt': file not found"):
        read_scan_path(missing, "adamantine", P)
    with pytest.raises(SceneError, match="unknown format 'gcode'; one of additivefoam, 3dthesis, "
                                         "adamantine, event_series"):
        read_scan_path(missing, "gcode", P)
    with pytest.raises(SceneError, match="unknown format 'gcode'"):
        write_scan_path(_rich_path(), tmp_path / "out.txt", "gcode", P)
    with pytest.raises(SceneError, match="cannot be read"):
        read_scan_path(tmp_path, "additivefoam", P)                  # a folder


def test_write_errors(tmp_path):
    early = ScanPath([Segment(-1e-3, 1e-3, (0, 0, 0), (1e-3, 0, 0), 10.0)])
    with pytest.raises(SceneError, match="start at t = 0"):
        write_scan_path(early, tmp_path / "early.txt", "additivefoam", P)
    with pytest.raises(SceneError, match="laser power is 0 W but the path is lit"):
        write_scan_path(_rich_path(), tmp_path / "zero.txt", "3dthesis", 0.0)
    with pytest.raises(SceneError, match="cannot be written"):
        write_scan_path(_rich_path(), tmp_path / "no" / "such" / "folder.txt", "adamantine", P)
    assert list(tmp_path.iterdir()) == []
