"""Scan-path files of other laser-heating codes, read into a ScanPath and written from one.

Four dialects, each read the way its own project's reader reads it (the rules below are taken
from the code named, at the commit named in tests/data/scanpaths/README.md):

``additivefoam`` -- AdditiveFOAM (github.com/ORNL/AdditiveFOAM)
    applications/solvers/additiveFoam/movingHeatSource/movingBeam/movingBeam.C, readPath() and
    move(); .../segment/segment.C.
    * The first line is a header and is skipped (``std::getline(is, line)`` before the loop);
      empty lines are skipped (``if (line.empty()) continue``).
    * Rows ``Mode X Y Z Power Param``, whitespace separated (``lineStream >> ...``); positions in m,
      Power in W.
    * The path starts with ``segment()``: mode 1 (spot) at the origin, power 0, time 0.
    * Mode 1 (spot): the row ends at ``t_prev + Param`` (Param = dwell, s); the beam sits at the
      row's point throughout (``position_ = path_[i].position()``): the position jumps there.
    * Mode 0 (line): the row ends at ``t_prev + |p - p_prev| / Param`` (Param = speed, m/s; the 3-D
      distance); the beam moves linearly from the previous row's point to this row's.
    * The power over (t_prev, t] is the row's own Power (``power_ = path_[i].power()``).
    * Rows of zero duration are skipped by findIndex() ("skip any point sources with zero
      time"); their point still becomes the start of the next line.
    Note: segment.H's comment swaps the meaning of Param (it says mode 0 = time, mode 1 =
    velocity); readPath() does the opposite, and readPath() is what runs.

``3dthesis`` -- 3DThesis (github.com/ORNL-MDF/3DThesis)
    src/Init.cpp, Init::FileRead_Path(); src/Util.cpp, Util::GetBeamLoc(); src/DataStructs.h,
    struct path_seg.
    * The same rows and timing rules as AdditiveFOAM (``Mode X Y Z Pmod Param``), the first line
      skipped as a header, an implicit mode-1 segment at the origin with qmod 0 at t = 0
      ("Set initial position as 0, 0, 0").
    * X, Y, Z in mm (``seg.sx *= convert`` with ``convert = 1e-3``), but the line speed in m/s and
      the dwell in s (the distance is taken after the conversion: ``dt_seg = dist / sparam``).
    * Pmod multiplies the beam power (Beam.txt ``Power``; here the scene's laser power).
    * A spot sits at the row's point (GetBeamLoc, ``if (path[seg].smode)``); a line interpolates
      from the previous row's point.
    * 3DThesis reads values with ``>>``, so line breaks inside a row are not noticed and a
      malformed value silently ends the path; here each row is one line and a malformed value is
      an error.  Its mode is an ``int``, so only the tokens ``0`` and ``1`` are accepted here.

``adamantine`` -- adamantine's "segment" format (github.com/adamantine-sim/adamantine)
    source/ScanPath.cc, load_segment_scan_path(), value(), get_power_modifier(),
    update_current_segment_info(); expected values in tests/test_scan_path.cc.
    * Line 1 skipped, line 2 the number of segments (``std::stoi``), line 3 skipped; then at most
      that many rows ``Mode x y z pmod param`` (SI units: the units database is not read here).
      Rows beyond the declared number are ignored, as adamantine does (its own
      tests/data/HourGlass_AOP_scan_path.txt declares 7995 rows and holds 7996); fewer rows than
      declared is an error here (adamantine would read what is there).  A line holding
      ``SCAN_PATH_END`` ends the path.
    * Mode ``"0"`` is a line, ``"1"`` a point (spot), as in the other two; the first row must be a
      point ("Scan paths must begin with a 'point' segment").  No implicit origin: the first point
      starts at t = 0 at its own position and ends at ``param``.
    * A point ends ``param`` s after the previous end; a line ``|p - p_prev| / param`` after it
      (adamantine takes ``std::abs`` of that; a negative or zero speed is an error here).
    * Positions are interpolated from the previous segment's end point for points too
      (value()): a point row at a new position sweeps the beam there over its dwell; a point row
      with param 0 is adamantine's jump (zero duration, dropped, the position updates).
    * The power over (t_prev, t] is the row's own pmod times the beam power.

``event_series`` -- adamantine's "event_series" format (same file,
    load_event_series_scan_path()).
    * No header; empty lines skipped; values separated by spaces and/or commas
      (``boost::is_any_of(" ,,")`` with token compression): ``t, x, y, z, pmod`` (SI).  A
      nine-value (five-axis) row ``t, x, y, z, q0, q1, q2, q3, pmod`` is accepted only with the
      identity rotation (1, 0, 0, 0): this solver's beam direction is the scene's.
    * Each line is the end of a segment: segment i ends at (t_i, x_i) and takes the pmod of the
      line before it (``segment.power_modifier = last_power; last_power = ...``, starting at 0);
      the last line's pmod is never used.  The first segment runs from t = 0 to t_0 at x_0 with
      power 0 (update_current_segment_info: start time 0, start point its own end point).
    * Between two lines the beam moves linearly from x_{i-1} to x_i (value() interpolates), with
      power pmod_{i-1} times the beam power: an event series is piecewise linear in position,
      piecewise constant in power (tests/test_scan_path.cc, ``five_axis``: x = 0.2222 at t = 0.5
      between (0.1, x = 0) and (1.0, x = 0.5)).  Two lines at the same time are a jump.
    * Time going backwards is an error here (adamantine does not check).

Everywhere: a row whose segment has zero duration is dropped (its point still updates the
position); positions pass through unchanged (no change of frame).

Layout is read leniently, content strictly.  adamantine splits rows on single spaces (segment) or
spaces and commas (event series) and fails on blank lines inside the rows, leading blanks, tabs
or a trailing separator; 3DThesis reads values across line ends and silently ends the path at a
bad value; AdditiveFOAM treats any mode but 1 as a line.  Here any whitespace separates values
(and commas in event series), blank lines are skipped, and every malformed row (column count, a
value that is not a finite number, a mode other than 0/1, a negative power, dwell or time, a
speed that is not > 0, time going backwards, a header line that holds a data row, an adamantine
file with fewer rows than it declares) is a SceneError naming the file and the line.

The writers emit files the peers' readers read back to the same segments: moving segments as
lines (mode 0, speed = 3-D length / duration), still ones as spots (mode 1), a jump as a
zero-duration spot (AdditiveFOAM, 3DThesis, adamantine) or two events at one time (event series).
All four formats start at t = 0: a path starting later gets a laser-off dwell at its first point
over [0, t_start]; a path starting before t = 0 cannot be written.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from pathlib import Path

from .errors import SceneError
from .path import ScanPath, Segment

FORMATS = ("additivefoam", "3dthesis", "adamantine", "event_series")

_COLUMNS = {
    "additivefoam": "Mode X Y Z Power Param",
    "3dthesis": "Mode X(mm) Y(mm) Z(mm) Pmod Param",
    "adamantine": "Mode x y z pmod param",
    "event_series": "t, x, y, z, pmod",
}
_HEADERS = {
    "additivefoam": "Mode X Y Z Power Param",
    "3dthesis": "Mode\tX(mm)\tY(mm)\tZ(mm)\tPmod\tParam",
    "adamantine": "Mode x y z pmod param",
}
_MM = 1e-3                      # 3DThesis: Init::FileRead_Path, convert = 1e-3
_ORIGIN = (0.0, 0.0, 0.0)
_END_MARK = "SCAN_PATH_END"     # adamantine: a line holding it ends the path


# --- errors and lines ---------------------------------------------------------------------------
def _error(file, line: int | None, message: str) -> SceneError:
    where = f"scan path {str(file)!r}" + (f", line {line}" if line is not None else "")
    return SceneError(f"{where}: {message}")


def _check_format(file, fmt):
    if fmt not in FORMATS:
        raise _error(file, None, f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")


def _lines(file) -> list:
    """The file's lines, (number from 1, text without the line end)."""
    try:
        text = Path(file).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise _error(file, None, "file not found") from None
    except UnicodeDecodeError:
        raise _error(file, None, "not a text file (not UTF-8)") from None
    except OSError as e:
        raise _error(file, None, f"cannot be read ({e.strerror or e})") from None
    return list(enumerate(text.splitlines(), start=1))


def _number(file, line, token: str, what: str) -> float:
    try:
        v = float(token)
    except ValueError:
        raise _error(file, line, f"{what} {token!r} is not a number") from None
    if not math.isfinite(v):
        raise _error(file, line, f"{what} {token!r} must be finite")
    return v


def _nonneg(file, line, token: str, what: str) -> float:
    v = _number(file, line, token, what)
    if v < 0:
        raise _error(file, line, f"{what} {token} must be >= 0")
    return v


def _split(fmt: str, text: str) -> list:
    sep = r"[\s,]+" if fmt == "event_series" else r"\s+"
    return [t for t in re.split(sep, text.strip()) if t]


def _looks_like_data(fmt, tokens) -> bool:
    try:
        [float(t) for t in tokens]
    except ValueError:
        return False
    return len(tokens) == len(_COLUMNS[fmt].replace(",", "").split())


# --- rows of the Mode X Y Z Power Param formats ---------------------------------------------------
def _mode(file, line, fmt, token: str) -> int:
    if token in ("0", "1"):
        return int(token)
    if fmt == "additivefoam":           # segment.C reads the mode into a scalar
        try:
            v = float(token)
        except ValueError:
            v = None
        if v in (0.0, 1.0):
            return int(v)
    raise _error(file, line, f"unknown mode {token!r} (0 = line, 1 = spot)")


def _row(file, line, fmt, text: str, power: float):
    """(mode, point [m], power [W], param) of one row."""
    tokens = _split(fmt, text)
    if len(tokens) != 6:
        raise _error(file, line, f"expected 6 columns ({_COLUMNS[fmt]}), got {len(tokens)}")
    mode = _mode(file, line, fmt, tokens[0])
    scale = _MM if fmt == "3dthesis" else 1.0
    point = tuple(_number(file, line, t, name) * scale for t, name in zip(tokens[1:4], "XYZ"))
    p_name = "Power" if fmt == "additivefoam" else "power multiplier"
    watts = _nonneg(file, line, tokens[4], p_name) * (1.0 if fmt == "additivefoam" else power)
    if mode == 0:
        param = _number(file, line, tokens[5], "speed")
        if not param > 0:
            raise _error(file, line, f"speed {tokens[5]} of a line (mode 0) must be > 0")
    else:
        param = _nonneg(file, line, tokens[5], "dwell time")
    return mode, point, watts, param


def _header_rows(file, fmt, lines):
    """The data lines of a row format, after its header (and adamantine's count)."""
    n_header = 3 if fmt == "adamantine" else 1
    if len(lines) < n_header:
        raise _error(file, None, f"the file ends inside its {n_header}-line header")
    for no, text in lines[n_header - 1:n_header]:
        if _looks_like_data(fmt, _split(fmt, text)):
            layout = ("a title, the number of segments, the column names" if fmt == "adamantine"
                      else "one header line, then the rows")
            raise _error(file, no, f"a header line (the format's reader skips it) holds a data "
                                   f"row; the file's layout is {layout}")
    rows = [(no, text) for no, text in lines[n_header:] if text.strip()]
    if fmt != "adamantine":
        return rows
    no, text = lines[1]
    tokens = text.split()
    if not tokens or not re.fullmatch(r"[+]?\d+", tokens[0]):
        raise _error(file, no, f"expected the number of segments, got {text.strip()!r}")
    declared = int(tokens[0])
    end = next((i for i, (_, t) in enumerate(rows) if _END_MARK in t), None)
    if end is not None and end < declared:
        return rows[:end]
    if len(rows) < declared:
        raise _error(file, no, f"declares {declared} segments but the file holds {len(rows)} rows")
    return rows[:declared]


def _row_segments(file, fmt, rows, power):
    """Segments of the Mode X Y Z Power Param formats (see the module doc for the rules)."""
    segments = []
    t, here = 0.0, _ORIGIN              # AdditiveFOAM segment(), 3DThesis "initial position 0, 0, 0"
    for i, (no, text) in enumerate(rows):
        mode, point, watts, param = _row(file, no, fmt, text, power)
        if fmt == "adamantine" and i == 0:
            if mode == 0:
                raise _error(file, no, "the first row must be a point (mode 1): adamantine's scan "
                                       "paths begin with a 'point' segment")
            here = point                # the first point starts at its own position
        if mode == 1:
            t1 = t + param
            start = here if fmt == "adamantine" else point     # adamantine interpolates points too
        else:
            t1 = t + math.dist(point, here) / param
            start = here
        if not math.isfinite(t1):
            raise _error(file, no, f"the path's time overflows ({t1})")
        if t1 > t:
            segments.append(Segment(t, t1, start, point, watts))
        t, here = t1, point
    return segments


# --- event series -------------------------------------------------------------------------------
def _event(file, no, text):
    """(t, point, pmod) of one event-series line."""
    tokens = _split("event_series", text)
    if len(tokens) == 9:
        q = [_number(file, no, tok, "rotation component") for tok in tokens[4:8]]
        if q != [1.0, 0.0, 0.0, 0.0]:
            raise _error(file, no, f"five-axis rotation {tuple(q)} is not supported (the beam's "
                                   f"direction is the scene's laser.direction); only (1, 0, 0, 0)")
        tokens = tokens[:4] + tokens[8:]
    if len(tokens) != 5:
        raise _error(file, no, f"expected 5 columns ({_COLUMNS['event_series']}), got {len(tokens)}")
    t = _nonneg(file, no, tokens[0], "time")
    point = tuple(_number(file, no, tok, name) for tok, name in zip(tokens[1:4], "xyz"))
    return t, point, _nonneg(file, no, tokens[4], "power multiplier")


def _event_segments(file, lines, power):
    segments = []
    t, here, pmod, last_no = 0.0, None, 0.0, None   # load_event_series_scan_path: last_power = 0
    for no, text in lines:
        if not text.strip():
            continue
        if _END_MARK in text:
            break
        t1, point, next_pmod = _event(file, no, text)
        if t1 < t:
            raise _error(file, no, f"time {t1!r} is before the previous line's {t!r}"
                                   + (f" (line {last_no})" if last_no else "")
                                   + "; an event series must not go back in time")
        start = point if here is None else here     # the first segment sits at its own end point
        if t1 > t:
            segments.append(Segment(t, t1, start, point, pmod * power))
        t, here, pmod, last_no = t1, point, next_pmod, no
    return segments


# --- reading ------------------------------------------------------------------------------------
def _check_power(file, fmt, power):
    if fmt != "additivefoam" and not (math.isfinite(power) and power >= 0):
        raise _error(file, None, f"the laser power {power!r} W the multipliers scale must be "
                                 f"finite and >= 0")


def read_scan_path(file, fmt: str, power: float) -> ScanPath:
    """The ScanPath a scan-path file of dialect ``fmt`` (one of FORMATS) describes; ``power``
    [W] is the scene's laser power, which the multiplier formats (all but additivefoam) scale.
    Raises SceneError (one line: the file, the line, what is wrong)."""
    _check_format(file, fmt)
    power = float(power)
    _check_power(file, fmt, power)
    lines = _lines(file)
    if not any(text.strip() for _, text in lines):
        raise _error(file, None, "the file is empty")
    if fmt == "event_series":
        segments = _event_segments(file, lines, power)
    else:
        segments = _row_segments(file, fmt, _header_rows(file, fmt, lines), power)
    if not segments:
        raise _error(file, None, "no segment of positive duration (the path takes no time)")
    try:
        return ScanPath(segments, source=f"{fmt} file {str(file)!r}")
    except ValueError as e:             # not expected: the segments are built contiguous
        raise _error(file, None, str(e)) from None


# --- writing ------------------------------------------------------------------------------------
def _fmt_num(v: float) -> str:
    return repr(float(v))               # the shortest text that reads back to the same double


def _multiplier(file, path, fmt, power):
    """Segment power -> the file's power column."""
    if fmt == "additivefoam":
        return lambda w: w
    if not (math.isfinite(power) and power >= 0):
        raise _error(file, None, f"the laser power {power!r} W must be finite and >= 0")
    if power == 0:
        if path.max_power > 0:
            raise _error(file, None, "the laser power is 0 W but the path is lit: a power "
                                     "multiplier cannot express it")
        return lambda w: 0.0
    return lambda w: w / power


def _row_lines(file, path, fmt, power):
    """The data rows (mode, point [m], power column, param) of a row format."""
    mult = _multiplier(file, path, fmt, power)
    rows = []
    here = None if fmt == "adamantine" else _ORIGIN
    first = path.segments[0]
    if first.t0 > 0:                    # the formats start at t = 0: a laser-off dwell until t0
        rows.append((1, first.x0, 0.0, first.t0))
        here = first.x0
    for k, s in enumerate(path.segments):
        p = mult(s.power)
        x0, x1 = tuple(map(float, s.x0)), tuple(map(float, s.x1))
        if x0 == x1:                    # a spot
            if fmt == "adamantine" and here not in (None, x1):
                rows.append((1, x1, p, 0.0))    # adamantine sweeps points from the previous end
            rows.append((1, x1, p, s.duration))
        else:                           # a line, from where the beam is
            if here != x0:              # a zero-duration spot: dropped on reading, moves the beam
                rows.append((1, x0, p, 0.0))
            speed = math.dist(x0, x1) / s.duration
            if not (math.isfinite(speed) and speed > 0):
                raise _error(file, None, f"segment {k} ({x0} -> {x1} in {s.duration!r} s) has "
                                         f"no finite positive speed to write")
            rows.append((0, x1, p, speed))
        here = x1
    return rows


def _format_rows(fmt, rows):
    scale = 1.0 / _MM if fmt == "3dthesis" else 1.0
    sep = "\t" if fmt == "3dthesis" else " "
    out = [_HEADERS[fmt]]
    if fmt == "adamantine":
        out = ["Number of path segments", str(len(rows)), _HEADERS[fmt]]
    for mode, point, p, param in rows:
        values = [str(mode), *(_fmt_num(c * scale) for c in point), _fmt_num(p), _fmt_num(param)]
        out.append(sep.join(values))
    return out


def _event_lines(file, path, power):
    mult = _multiplier(file, path, "event_series", power)
    events = []                         # [t, point, pmod of the interval after it]
    for s in path.segments:
        x0, x1 = tuple(map(float, s.x0)), tuple(map(float, s.x1))
        if events and events[-1][1] == x0:
            events[-1][2] = mult(s.power)
        else:                           # the first, or a jump: a second event at the same time
            events.append([s.t0, x0, mult(s.power)])
        events.append([s.t1, x1, 0.0])
    return [", ".join(_fmt_num(v) for v in (t, *point, pm)) for t, point, pm in events]


def write_scan_path(path: ScanPath, file, fmt: str, power: float) -> None:
    """Write ``path`` as a scan-path file of dialect ``fmt`` that read_scan_path(file, fmt, power)
    (and the peer's own reader) reads back to the same segments, to round-off.  The file is
    written atomically (a temporary file in the same folder, then os.replace)."""
    _check_format(file, fmt)
    power = float(power)
    if path.t_start < 0 or not all(math.isfinite(v) for s in path.segments for v in (s.t0, s.t1)):
        raise _error(file, None, f"the path starts at t = {path.t_start!r} s: the format's paths "
                                 f"start at t = 0 and take finite times")
    if fmt == "event_series":
        lines = _event_lines(file, path, power)
    else:
        lines = _format_rows(fmt, _row_lines(file, path, fmt, power))
    _write_atomically(file, "\n".join(lines) + "\n")


def _write_atomically(file, text: str):
    target = Path(file)
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as e:
        raise _error(file, None, f"cannot be written ({e.strerror or e})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, target)
    except OSError as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise _error(file, None, f"cannot be written ({e.strerror or e})") from None
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
