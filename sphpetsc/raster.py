"""Rasters without a file: the scene's ``[scan]`` table describes a hatch pattern of straight
tracks, and :func:`raster_path` turns it into a :class:`~sphpetsc.path.ScanPath`.

All quantities are SI (m, s, W, m/s); angles are in degrees, counter-clockwise from +x in the
scene frame (origin at the top of the body on the beam axis, z up; the path runs at z = 0).

The raster of one layer
    ``tracks`` parallel tracks, each ``track_length`` long, ``hatch`` apart.  The first track
    starts at (``x0``, ``y0``) and runs along the unit vector d = (cos a, sin a), a = ``angle_deg``
    (0: along +x).  Track i (i = 0, 1, ...) lies ``i * hatch`` to the left of the first, i.e.
    along n = (-sin a, cos a), d rotated by +90 deg (a = 0: the tracks step towards +y).  With
    ``bidirectional`` (the default) the odd tracks run backwards (a serpentine / meander: each
    track starts at the side where the previous one ended); without it every track runs along d
    and the jump goes back across the raster.
    The raster's centre is C = (x0, y0) + d * track_length / 2 + n * (tracks - 1) * hatch / 2.
    ``x0`` / ``y0`` = "auto" (the default) places it so that the corresponding coordinate of C is
    0: both "auto" centres the raster on the origin (the beam axis at t = 0 of the other paths).

Layers
    The whole raster is repeated ``layers`` times.  Layer k (k = 0, 1, ...) is layer 0 rotated
    by ``k * layer_rotation_deg`` about C (67 deg is the common LPBF choice; 0 repeats the same
    raster); each layer starts with its own first track and its bidirectional alternation
    starts afresh.  Layers do not move in z: the body does not grow.

Timing, from t = 0 at the first track's start
    * a track: laser on at ``power`` ("auto": the laser's power, laser.power), at ``speed``, so
      it lasts track_length / speed;
    * after every track except the path's last: a pause of ``dwell`` (laser off, the spot still
      at the track's end), then
    * between two layers, a further ``layer_dwell`` at the same place (pause dwell + layer_dwell),
      then
    * the jump: laser off, a straight line from the track's end to the next track's start at
      ``jump_speed`` (duration = length / jump_speed), or, with jump_speed = 0, in ``jump_time``
      whatever its length.  A jump of zero length (possible between layers) takes jump_time when
      jump_speed = 0 and jump_time > 0 (the spot waits there, laser off) and is otherwise dropped.
    The path ends at the end of the last track: no pause follows it (after its end the path's
    laser is off anyway, and the run's end time says how long the body cools).  Zero-duration
    segments are never emitted.  The lit time is tracks * layers * track_length / speed.

:func:`validate_raster` checks a table (one-line :class:`~sphpetsc.errors.SceneError` naming the
key as ``scan.<key>``); :func:`raster_path` validates too.  Keys not in :data:`RASTER_KEYS` are
ignored here (the scene checks the table's names); missing keys take their defaults.
"""

from __future__ import annotations

import math

from .errors import SceneError
from .path import ScanPath, Segment

MAX_TRACKS = 100_000     # tracks * layers in all: guards against a typo building millions of segments


# The schema form of sphpetsc.scene.SCHEMA (kind, default, check); the predicates are defined here
# because sphpetsc.scene imports this module (importing them from it would be circular).

def _positive(v):
    return v > 0


def _nonneg(v):
    return v >= 0


def _at_least_one(v):
    return 1 <= v <= MAX_TRACKS


POSITIVE = (_positive, "must be > 0")
NONNEG = (_nonneg, "must be >= 0")
COUNT = (_at_least_one, f"must lie in [1, {MAX_TRACKS}]")

RASTER_KEYS: dict[str, tuple] = {
    "x0": ("float_or_auto", "auto", None),          # first track's start, m; "auto": centred on x = 0
    "y0": ("float_or_auto", "auto", None),          # first track's start, m; "auto": centred on y = 0
    "track_length": ("float", 6.0e-5, POSITIVE),     # length of each track, m
    "hatch": ("float", 1.0e-5, NONNEG),              # spacing of neighbouring tracks, m (> 0 when tracks > 1)
    "angle_deg": ("float", 0.0, None),               # first track's direction, deg from +x; hatch at +90 deg
    "tracks": ("int", 5, COUNT),                     # tracks per layer
    "bidirectional": ("bool", True, None),           # true: odd tracks run backwards (serpentine)
    "speed": ("float", 0.1, POSITIVE),               # lit scan speed, m/s
    "power": ("float_or_auto", "auto", POSITIVE),    # W while lit; "auto": laser.power
    "jump_speed": ("float", 1.0, NONNEG),            # laser-off travel to the next track, m/s; 0: jump_time
    "jump_time": ("float", 0.0, NONNEG),             # duration of each jump when jump_speed = 0, s
    "dwell": ("float", 0.0, NONNEG),                 # laser off at a track's end before the jump, s
    "layers": ("int", 1, COUNT),                     # repeats of the whole raster
    "layer_dwell": ("float", 0.0, NONNEG),           # extra laser-off pause between layers, s
    "layer_rotation_deg": ("float", 0.0, None),      # each next layer rotated about the centre, deg (LPBF: 67)
}


def _complete(values: dict) -> dict:
    """The raster keys of ``values``, the missing ones at their defaults."""
    return {k: values.get(k, default) for k, (_, default, _) in RASTER_KEYS.items()}


def _cos_sin(deg: float):
    """cos and sin of an angle in degrees, exact at multiples of 90 deg (axis-aligned rasters
    have exactly axis-aligned tracks)."""
    quarter = deg / 90.0
    if quarter.is_integer():
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(quarter) % 4]
    a = math.radians(deg)
    return math.cos(a), math.sin(a)


def _centre(v: dict):
    """The raster's centre C (see the module doc)."""
    c, s = _cos_sin(v["angle_deg"])
    ox = 0.5 * v["track_length"] * c - 0.5 * (v["tracks"] - 1) * v["hatch"] * s
    oy = 0.5 * v["track_length"] * s + 0.5 * (v["tracks"] - 1) * v["hatch"] * c
    cx = 0.0 if v["x0"] == "auto" else v["x0"] + ox
    cy = 0.0 if v["y0"] == "auto" else v["y0"] + oy
    return cx, cy


def _layer_tracks(v: dict, centre, k: int):
    """[(start, end)] of layer k's tracks, in scan order, as (x, y) pairs."""
    c, s = _cos_sin(v["angle_deg"] + k * v["layer_rotation_deg"])
    L, h, n = v["track_length"], v["hatch"], v["tracks"]
    # the corner (first start) relative to the centre, in the layer's own frame
    u0, w0 = -0.5 * L, -0.5 * (n - 1) * h
    out = []
    for i in range(n):
        w = w0 + i * h
        ua, ub = (u0 + L, u0) if v["bidirectional"] and i % 2 else (u0, u0 + L)
        out.append(tuple((centre[0] + u * c - w * s, centre[1] + u * s + w * c) for u in (ua, ub)))
    return out


def _tracks(v: dict):
    """[(layer, start, end)] of every track in scan order."""
    centre = _centre(v)
    return [(k, a, b) for k in range(v["layers"]) for a, b in _layer_tracks(v, centre, k)]


def _jump_length(v: dict, a, b) -> float:
    """Length of the jump from a to b, m; 0 below round-off of the raster's size (a rotated
    layer starting where the last one ended)."""
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    return 0.0 if length <= 1e-12 * (v["track_length"] + v["tracks"] * v["hatch"]) else length


def _jump_duration(v: dict, length: float) -> float:
    if v["jump_speed"] > 0:
        return length / v["jump_speed"]
    return v["jump_time"]


def _check_keys(v: dict) -> None:
    """Each value on its own: kind and the schema's check."""
    for key, (kind, _, check) in RASTER_KEYS.items():
        value = v[key]
        if kind == "bool":
            ok = isinstance(value, bool)
        elif kind == "int":
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            number = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            ok = number or (kind == "float_or_auto" and value == "auto")
        if not ok:
            expected = {"bool": "true or false", "int": "an integer", "float": "a finite number",
                        "float_or_auto": 'a finite number or "auto"'}[kind]
            raise SceneError(f"scan.{key}: expected {expected}, got {value!r}")
        if check is not None and value != "auto" and not check[0](value):
            raise SceneError(f"scan.{key}: {check[1]}, got {value!r}")


def validate_raster(values: dict) -> None:
    """Raise SceneError (one line, naming ``scan.<key>``) unless ``values`` describe a raster."""
    v = _complete(values)
    _check_keys(v)
    if v["tracks"] * v["layers"] > MAX_TRACKS:
        raise SceneError(f"scan.layers: tracks * layers = {v['tracks'] * v['layers']} exceeds {MAX_TRACKS}")
    if v["tracks"] > 1 and v["hatch"] == 0:
        raise SceneError(f"scan.hatch: must be > 0 when scan.tracks > 1 (tracks = {v['tracks']}), got 0")
    if v["jump_speed"] == 0 and v["jump_time"] == 0:
        tracks = _tracks(v)
        for (k_end, _, end), (k, start, _) in zip(tracks, tracks[1:]):
            length = _jump_length(v, end, start)
            if length > 0:
                raise SceneError(f"scan.jump_speed: is 0 and scan.jump_time is 0, but the jump to the next "
                                 f"{'layer' if k != k_end else 'track'} is {length:.6g} m long: give "
                                 "jump_speed > 0 (m/s) or jump_time > 0 (s)")


def _append(segments: list, t: float, duration: float, a, b, power: float) -> float:
    """Append the segment from a at t to b at t + duration unless it lasts no time; the new time."""
    if not t + duration > t:
        return t
    segments.append(Segment(t, t + duration, (a[0], a[1], 0.0), (b[0], b[1], 0.0), power))
    return t + duration


def raster_path(values: dict, laser_power: float) -> ScanPath:
    """The ScanPath of the ``[scan]`` raster ``values`` (see the module doc for the conventions);
    ``laser_power`` [W] is the power of ``power = "auto"``."""
    validate_raster(values)
    v = _complete(values)
    power = laser_power if v["power"] == "auto" else v["power"]
    power = float(power)
    if not (math.isfinite(power) and power >= 0):
        raise SceneError(f'scan.power: "auto" takes the laser\'s power, {laser_power!r}, which must be '
                         "finite and >= 0")
    tracks = _tracks(v)
    lit = v["track_length"] / v["speed"]
    segments, t = [], 0.0
    for i, (layer, start, end) in enumerate(tracks):
        t = _append(segments, t, lit, start, end, power)
        if i + 1 == len(tracks):
            break
        next_layer, next_start, _ = tracks[i + 1]
        pause = v["dwell"] + (v["layer_dwell"] if next_layer != layer else 0.0)
        t = _append(segments, t, pause, end, end, 0.0)
        jump = _jump_duration(v, _jump_length(v, end, next_start))
        t = _append(segments, t, jump, end, next_start, 0.0)
    source = (f"[scan] raster: {v['tracks']} track{'s' * (v['tracks'] != 1)} x "
              f"{v['layers']} layer{'s' * (v['layers'] != 1)}")
    return ScanPath(segments, source=source)
