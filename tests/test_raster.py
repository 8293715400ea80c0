"""The [scan] raster (sphpetsc.raster): segment times and end points computed by hand, the
conventions of the module doc (hatch to the left, bidirectional alternation, jumps, dwells,
layers and their rotation, the centred default), and one-line errors naming scan.<key>."""
import math

import pytest

from sphpetsc.errors import SceneError
from sphpetsc.path import ScanPath
from sphpetsc.raster import RASTER_KEYS, raster_path, validate_raster

APPROX = dict(rel=1e-12, abs=1e-18)
P = 0.02      # W, the laser's power given to raster_path


def rows(path):
    """[(t0, t1, (x0, y0), (x1, y1), power)] of a ScanPath."""
    return [(s.t0, s.t1, s.x0[:2], s.x1[:2], s.power) for s in path.segments]


def assert_rows(path, expected):
    got = rows(path)
    assert len(got) == len(expected), got
    for g, e in zip(got, expected):
        assert g[0] == pytest.approx(e[0], **APPROX) and g[1] == pytest.approx(e[1], **APPROX), (g, e)
        for a, b in ((g[2], e[2]), (g[3], e[3])):
            assert a[0] == pytest.approx(b[0], abs=1e-18) and a[1] == pytest.approx(b[1], abs=1e-18), (g, e)
        assert g[4] == e[4], (g, e)


def lit_time(path):
    return sum(s.duration for s in path.segments if s.power > 0)


# --- the schema ----------------------------------------------------------------------------

def test_keys_are_in_the_scene_schema_form_and_the_defaults_are_a_valid_raster():
    kinds = {"float", "int", "str", "bool", "vec3", "faces", "floats", "float_or_auto"}
    assert set(RASTER_KEYS) == {"x0", "y0", "track_length", "hatch", "angle_deg", "tracks", "bidirectional",
                                "speed", "power", "jump_speed", "jump_time", "dwell", "layers",
                                "layer_dwell", "layer_rotation_deg"}
    for key, (kind, default, check) in RASTER_KEYS.items():
        assert kind in kinds, key
        if check is not None:
            pred, what = check
            assert callable(pred) and isinstance(what, str), key
            assert default == "auto" or pred(default), key
    assert RASTER_KEYS["x0"][1] == RASTER_KEYS["y0"][1] == RASTER_KEYS["power"][1] == "auto"
    assert RASTER_KEYS["bidirectional"][:2] == ("bool", True)
    validate_raster({})
    path = raster_path({}, P)
    assert isinstance(path, ScanPath) and path.t_start == 0.0 and path.max_power == P


# --- geometry and timing by hand ------------------------------------------------------------

def test_five_track_bidirectional_raster_by_hand():
    # 40 um tracks 10 um apart at 0.1 m/s (400 us each), jumps of 10 um at 0.05 m/s (200 us)
    v = dict(x0=0.0, y0=0.0, track_length=4e-5, hatch=1e-5, tracks=5, speed=0.1, jump_speed=0.05)
    L, h = 4e-5, 1e-5
    assert_rows(raster_path(v, P), [
        (0.0, 4e-4, (0, 0), (L, 0), P),
        (4e-4, 6e-4, (L, 0), (L, h), 0.0),
        (6e-4, 10e-4, (L, h), (0, h), P),
        (10e-4, 12e-4, (0, h), (0, 2 * h), 0.0),
        (12e-4, 16e-4, (0, 2 * h), (L, 2 * h), P),
        (16e-4, 18e-4, (L, 2 * h), (L, 3 * h), 0.0),
        (18e-4, 22e-4, (L, 3 * h), (0, 3 * h), P),
        (22e-4, 24e-4, (0, 3 * h), (0, 4 * h), 0.0),
        (24e-4, 28e-4, (0, 4 * h), (L, 4 * h), P),
    ])


def test_angle_90_centred_the_hatch_steps_to_the_left():
    # tracks along +y; to their left is -x: the first track is the rightmost
    v = dict(track_length=4e-5, hatch=1e-5, tracks=3, angle_deg=90.0, speed=0.2, jump_speed=0.1)
    path = raster_path(v, P)
    assert_rows(path, [
        (0.0, 2e-4, (1e-5, -2e-5), (1e-5, 2e-5), P),
        (2e-4, 3e-4, (1e-5, 2e-5), (0, 2e-5), 0.0),
        (3e-4, 5e-4, (0, 2e-5), (0, -2e-5), P),
        (5e-4, 6e-4, (0, -2e-5), (-1e-5, -2e-5), 0.0),
        (6e-4, 8e-4, (-1e-5, -2e-5), (-1e-5, 2e-5), P),
    ])
    assert all(s.x0[0] == s.x1[0] for s in path.segments if s.power > 0)     # exactly along y


def test_angle_30_unidirectional_by_hand():
    L, h, c, s = 4e-5, 1e-5, math.sqrt(3) / 2, 0.5
    v = dict(x0=1e-5, y0=-2e-5, track_length=L, hatch=h, tracks=2, angle_deg=30.0, bidirectional=False,
             speed=0.1, jump_speed=0.5)
    a0 = (1e-5, -2e-5)
    b0 = (a0[0] + L * c, a0[1] + L * s)
    a1 = (a0[0] - h * s, a0[1] + h * c)           # one hatch along d rotated +90 deg
    b1 = (a1[0] + L * c, a1[1] + L * s)
    jump = math.hypot(L, h) / 0.5                  # back across: |h n - L d|
    assert_rows(raster_path(v, P), [
        (0.0, 4e-4, a0, b0, P),
        (4e-4, 4e-4 + jump, b0, a1, 0.0),
        (4e-4 + jump, 8e-4 + jump, a1, b1, P),
    ])


def test_two_layers_rotated_90_with_dwells_by_hand():
    # layer 0: 2 tracks along x centred on the origin; layer 1: the same rotated +90 deg about it
    v = dict(track_length=4e-5, hatch=2e-5, tracks=2, speed=0.2, jump_speed=0.1, dwell=5e-5,
             layers=2, layer_dwell=1e-4, layer_rotation_deg=90.0)
    diag = math.hypot(3e-5, 3e-5) / 0.1            # (-2, 1) -> (1, -2) x 1e-5 m
    t = [0.0, 2e-4, 2.5e-4, 4.5e-4, 6.5e-4, 8e-4]
    t += [8e-4 + diag, 10e-4 + diag, 10.5e-4 + diag, 12.5e-4 + diag, 14.5e-4 + diag]
    assert_rows(raster_path(v, P), [
        (t[0], t[1], (-2e-5, -1e-5), (2e-5, -1e-5), P),
        (t[1], t[2], (2e-5, -1e-5), (2e-5, -1e-5), 0.0),          # dwell at the track's end
        (t[2], t[3], (2e-5, -1e-5), (2e-5, 1e-5), 0.0),           # jump, 20 um at 0.1 m/s
        (t[3], t[4], (2e-5, 1e-5), (-2e-5, 1e-5), P),
        (t[4], t[5], (-2e-5, 1e-5), (-2e-5, 1e-5), 0.0),          # dwell + layer_dwell
        (t[5], t[6], (-2e-5, 1e-5), (1e-5, -2e-5), 0.0),          # jump to the next layer
        (t[6], t[7], (1e-5, -2e-5), (1e-5, 2e-5), P),
        (t[7], t[8], (1e-5, 2e-5), (1e-5, 2e-5), 0.0),
        (t[8], t[9], (1e-5, 2e-5), (-1e-5, 2e-5), 0.0),
        (t[9], t[10], (-1e-5, 2e-5), (-1e-5, -2e-5), P),           # no dwell after the last track
    ])


def test_layer_67_is_layer_0_rotated_about_the_raster_centre():
    base = dict(x0=1e-5, y0=2e-5, track_length=5e-5, hatch=1e-5, tracks=4, angle_deg=20.0, speed=0.1)
    one = [s for s in raster_path(base, P).segments if s.power > 0]
    two = [s for s in raster_path(dict(base, layers=2, layer_rotation_deg=67.0), P).segments if s.power > 0]
    assert len(two) == 2 * len(one) == 8
    cx = 1e-5 + 2.5e-5 * math.cos(math.radians(20)) - 1.5e-5 * math.sin(math.radians(20))
    cy = 2e-5 + 2.5e-5 * math.sin(math.radians(20)) + 1.5e-5 * math.cos(math.radians(20))
    c, s = math.cos(math.radians(67)), math.sin(math.radians(67))
    for a, b in zip(one, two[4:]):
        for p, q in ((a.x0, b.x0), (a.x1, b.x1)):
            dx, dy = p[0] - cx, p[1] - cy
            assert q[0] == pytest.approx(cx + c * dx - s * dy, abs=1e-18)
            assert q[1] == pytest.approx(cy + s * dx + c * dy, abs=1e-18)
    for a, b in zip(one, two[:4]):
        assert (a.t0, a.t1, a.x0, a.x1) == (b.t0, b.t1, b.x0, b.x1)


def test_unidirectional_against_bidirectional():
    v = dict(x0=0.0, y0=0.0, track_length=4e-5, hatch=1e-5, tracks=3, speed=0.1, jump_speed=0.1)
    bi, uni = raster_path(v, P), raster_path(dict(v, bidirectional=False), P)
    lit_bi = [s for s in bi.segments if s.power > 0]
    lit_uni = [s for s in uni.segments if s.power > 0]
    assert [s.x1[0] - s.x0[0] for s in lit_bi] == pytest.approx([4e-5, -4e-5, 4e-5], abs=1e-18)
    assert [s.x1[0] - s.x0[0] for s in lit_uni] == pytest.approx([4e-5, 4e-5, 4e-5], abs=1e-18)
    assert all(s.x0[0] == 0.0 for s in lit_uni)
    jumps_bi = [s for s in bi.segments if s.power == 0]
    jumps_uni = [s for s in uni.segments if s.power == 0]
    assert [s.duration for s in jumps_bi] == pytest.approx([1e-4, 1e-4], **APPROX)
    assert [s.duration for s in jumps_uni] == pytest.approx([math.hypot(4e-5, 1e-5) / 0.1] * 2, **APPROX)
    assert lit_time(bi) == pytest.approx(lit_time(uni), **APPROX)
    assert uni.t_end > bi.t_end


# --- jumps, dwells ---------------------------------------------------------------------------

def test_jump_by_speed_and_by_time():
    v = dict(x0=0.0, y0=0.0, track_length=4e-5, hatch=1e-5, tracks=3, speed=0.1, bidirectional=False)
    by_speed = [s for s in raster_path(dict(v, jump_speed=2.0, jump_time=1.0), P).segments if s.power == 0]
    assert [s.duration for s in by_speed] == pytest.approx([math.hypot(4e-5, 1e-5) / 2.0] * 2, **APPROX)
    by_time = [s for s in raster_path(dict(v, jump_speed=0.0, jump_time=3e-5), P).segments if s.power == 0]
    assert [s.duration for s in by_time] == pytest.approx([3e-5, 3e-5], **APPROX)
    assert all(s.moves for s in by_speed + by_time)


def test_a_zero_length_jump_takes_jump_time_or_is_dropped():
    # one track, the next layer rotated 180 deg about its centre: it starts where the first ended
    v = dict(track_length=4e-5, tracks=1, layers=2, layer_rotation_deg=180.0, speed=0.1)
    dropped = raster_path(dict(v, jump_speed=1.0), P)
    assert [s.power for s in dropped.segments] == [P, P]
    assert dropped.segments[1].x0 == dropped.segments[0].x1
    assert raster_path(dict(v, jump_speed=0.0, jump_time=0.0), P).t_end == pytest.approx(8e-4, **APPROX)
    waits = raster_path(dict(v, jump_speed=0.0, jump_time=2e-5), P)
    assert [s.power for s in waits.segments] == [P, 0.0, P]
    assert not waits.segments[1].moves and waits.segments[1].duration == pytest.approx(2e-5, **APPROX)


def test_dwell_sits_at_each_track_end_before_the_jump_and_not_after_the_last():
    v = dict(x0=0.0, y0=0.0, track_length=4e-5, hatch=1e-5, tracks=3, speed=0.1, jump_speed=0.1,
             dwell=7e-5, layers=2, layer_dwell=3e-4)
    segs = raster_path(v, P).segments
    kinds = ["lit" if s.power > 0 else "jump" if s.moves else "pause" for s in segs]
    assert kinds == ["lit", "pause", "jump"] * 5 + ["lit"]
    for i, s in enumerate(segs):
        if kinds[i] == "pause":
            assert s.x0 == s.x1 == segs[i - 1].x1 and s.power == 0.0
            assert s.duration == pytest.approx(7e-5 + (3e-4 if i == 7 else 0.0), **APPROX)
    assert segs[-1].power == P


def test_lit_time_and_energy():
    for v in (dict(tracks=5), dict(tracks=4, layers=3, layer_rotation_deg=67.0, dwell=1e-5, layer_dwell=1e-4),
              dict(tracks=2, bidirectional=False, jump_speed=0.0, jump_time=1e-5, track_length=3e-5)):
        full = {k: v.get(k, d) for k, (_, d, _) in RASTER_KEYS.items()}
        path = raster_path(v, P)
        expected = full["tracks"] * full["layers"] * full["track_length"] / full["speed"]
        assert lit_time(path) == pytest.approx(expected, rel=1e-12)
        assert path.energy(path.t_start, path.t_end) == pytest.approx(P * expected, rel=1e-12)


def test_power_auto_is_the_lasers_and_a_number_wins():
    assert {s.power for s in raster_path({}, 0.5).segments} == {0.5, 0.0}
    assert {s.power for s in raster_path({"power": 0.25}, 0.5).segments} == {0.25, 0.0}


# --- placement and contiguity -----------------------------------------------------------------

@pytest.mark.parametrize("v", [dict(), dict(angle_deg=33.0, tracks=4), dict(angle_deg=-120.0, bidirectional=False),
                               dict(layers=3, layer_rotation_deg=67.0, angle_deg=10.0, tracks=6)])
def test_auto_start_centres_the_raster_on_the_origin(v):
    lit = [s for s in raster_path(v, P).segments if s.power > 0]
    mid_x = sum(s.x0[0] + s.x1[0] for s in lit) / (2 * len(lit))
    mid_y = sum(s.x0[1] + s.x1[1] for s in lit) / (2 * len(lit))
    assert abs(mid_x) < 1e-18 and abs(mid_y) < 1e-18
    if not v:
        xmin, xmax, ymin, ymax = raster_path(v, P).bbox()
        assert (xmin, xmax, ymin, ymax) == pytest.approx((-3e-5, 3e-5, -2e-5, 2e-5), abs=1e-18)


def test_one_auto_coordinate_centres_only_that_one():
    lit = [s for s in raster_path(dict(x0=1e-5, track_length=4e-5, hatch=1e-5, tracks=3), P).segments
           if s.power > 0]
    assert lit[0].x0[:2] == pytest.approx((1e-5, -1e-5), abs=1e-18)


@pytest.mark.parametrize("v", [dict(),
                               dict(layers=3, layer_rotation_deg=67.0, dwell=1e-5, layer_dwell=2e-5),
                               dict(bidirectional=False, jump_speed=0.0, jump_time=1e-5, angle_deg=45.0)])
def test_contiguous_from_t0_at_the_first_start(v):
    path = raster_path(v, P)
    segs = path.segments
    assert segs[0].t0 == 0.0 and segs[0].power > 0
    for a, b in zip(segs, segs[1:]):
        assert b.t0 == a.t1                        # exactly: no gaps, no overlaps
        assert b.x0 == a.x1                        # the spot never teleports
    assert all(s.duration > 0 for s in segs)
    assert all(s.x0[2] == s.x1[2] == 0.0 for s in segs)


# --- errors -----------------------------------------------------------------------------------

BAD = [
    ("track_length", dict(track_length=0.0)),
    ("track_length", dict(track_length=-1e-5)),
    ("hatch", dict(hatch=-1e-5)),
    ("hatch", dict(tracks=2, hatch=0.0)),
    ("tracks", dict(tracks=0)),
    ("tracks", dict(tracks=2.5)),
    ("speed", dict(speed=0.0)),
    ("power", dict(power=0.0)),
    ("power", dict(power=-1.0)),
    ("jump_speed", dict(jump_speed=-1.0)),
    ("jump_speed", dict(tracks=2, jump_speed=0.0, jump_time=0.0)),
    ("jump_speed", dict(tracks=1, layers=2, jump_speed=0.0, jump_time=0.0)),
    ("jump_time", dict(jump_time=-1e-5)),
    ("dwell", dict(dwell=-1e-5)),
    ("layers", dict(layers=0)),
    ("layers", dict(tracks=1000, layers=1000)),
    ("layer_dwell", dict(layer_dwell=-1.0)),
    ("bidirectional", dict(bidirectional="yes")),
    ("x0", dict(x0="left")),
    ("angle_deg", dict(angle_deg=math.nan)),
    ("layer_rotation_deg", dict(layer_rotation_deg=math.inf)),
]


@pytest.mark.parametrize("key, v", BAD, ids=[f"{k}-{i}" for i, (k, _) in enumerate(BAD)])
def test_every_error_names_its_key(key, v):
    for call in (lambda: validate_raster(v), lambda: raster_path(v, P)):
        with pytest.raises(SceneError) as err:
            call()
        msg = str(err.value)
        assert msg.startswith(f"scan.{key}: ") and "\n" not in msg, msg


def test_power_auto_needs_a_usable_laser_power():
    with pytest.raises(SceneError, match=r"^scan\.power: "):
        raster_path({}, math.nan)


def test_accepted_edge_cases():
    validate_raster(dict(tracks=1, hatch=0.0, jump_speed=0.0, jump_time=0.0))     # nothing to jump
    validate_raster(dict(tracks=1, layers=2, layer_rotation_deg=180.0, jump_speed=0.0, jump_time=0.0))
    # ... also when the angles are not multiples of 90 deg (the jump is round-off long)
    validate_raster(dict(tracks=1, layers=2, angle_deg=33.0, layer_rotation_deg=180.0, jump_speed=0.0,
                         jump_time=0.0))
    validate_raster(dict(tracks=2, jump_speed=0.0, jump_time=1e-5))
    validate_raster(dict(unrelated="ignored"))
