"""Powder-bed packings (sphpetsc.powder): the generated deposit (deterministic for a seed, the
target fraction, no interpenetration, every sphere statically supported, inside the footprint and
the layer, log-normal diameters), the cluster's exact geometry, the CSV round trip, the solid
body (neck, footprint clipping) and its contacts, and one-line errors naming powder.<key> or the
file and line."""
import math
import re

import numpy as np
import pytest
from scipy.optimize import nnls

from sphpetsc.errors import SceneError
from sphpetsc.powder import (POWDER_KEYS, Packing, floating_spheres, make_packing, substrate_contacts,
                             touching_pairs, validate_powder)

SMALL = (2.5e-4, 2.5e-4, 5e-5)          # ~100 spheres of the default powder: fast
WIDE = (6e-4, 6e-4, 5e-5)               # ~500 spheres


@pytest.fixture(scope="module")
def poly():
    """The default polydisperse powder (mean 30 um, spread 0.25, layer 60 um) on a wide substrate."""
    values = {"packing_fraction": 0.38, "seed": 7}
    return values, make_packing(values, WIDE)


def pair_gaps(p):
    """(i, j, |ci - cj| / (ri + rj) - 1) of every pair."""
    c, r = p.centres, p.radii
    i, j = np.triu_indices(len(r), 1)
    d = np.sqrt(((c[i] - c[j]) ** 2).sum(axis=1))
    return i, j, d / (r[i] + r[j]) - 1.0


def one_line_error(excinfo, prefix):
    msg = str(excinfo.value)
    assert "\n" not in msg, msg
    assert msg.startswith(prefix), msg
    return msg


# --- the schema ----------------------------------------------------------------------------

def test_keys_are_in_the_scene_schema_form_and_the_defaults_are_valid():
    kinds = {"float", "int", "str", "bool", "vec3", "faces", "floats", "float_or_auto", "points"}
    assert {"packing", "file", "mean_diameter", "spread", "diameters", "layer_thickness", "packing_fraction",
            "seed", "neck", "cluster_radius"} <= set(POWDER_KEYS)
    for key, (kind, default, check) in POWDER_KEYS.items():
        assert kind in kinds, key
        if check is not None:
            pred, what = check
            assert callable(pred) and isinstance(what, str), key
            assert default == "auto" or pred(default), key
    validate_powder({})
    validate_powder({}, (1e-4, 1e-4, 5e-5))
    assert POWDER_KEYS["packing"][1] == "generate"
    # the default powder: a few beam radii (w0 = 10 um) across, a layer of two mean diameters
    assert 2e-5 <= POWDER_KEYS["mean_diameter"][1] <= 5e-5
    assert POWDER_KEYS["layer_thickness"][1] == pytest.approx(2 * POWDER_KEYS["mean_diameter"][1])


# --- the generated packing -----------------------------------------------------------------

def test_same_seed_same_packing_other_seed_other_packing():
    a = make_packing({"seed": 3}, SMALL)
    b = make_packing({"seed": 3}, SMALL)
    c = make_packing({"seed": 4}, SMALL)
    d = make_packing({"seed": 99}, SMALL, seed=4)        # the argument wins over powder.seed
    assert len(a) > 50
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radii, b.radii)
    assert np.array_equal(c.centres, d.centres) and np.array_equal(c.radii, d.radii)
    assert len(a) != len(c) or not np.array_equal(a.centres, c.centres)


def test_the_neck_does_not_move_the_spheres():
    a = make_packing({"seed": 3, "neck": 0.0}, SMALL)
    b = make_packing({"seed": 3, "neck": 0.2}, SMALL)
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radii, b.radii)
    assert b.neck == 0.2 and np.array_equal(b.solid_radii, b.radii * 1.2)


def test_polydisperse_packing_reaches_the_target_fraction(poly):
    values, p = poly
    lx, ly, _, z_top = p.substrate
    assert z_top == -POWDER_KEYS["layer_thickness"][1]
    layer = lx * ly * -z_top
    assert p.packing_fraction == pytest.approx(sum(4 / 3 * math.pi * r ** 3 for r in p.radii) / layer)
    # spheres are added until the target: the last overshoots by at most its own volume
    last = 4 / 3 * math.pi * p.radii[-1] ** 3 / layer
    assert values["packing_fraction"] <= p.packing_fraction <= values["packing_fraction"] + last
    assert abs(p.packing_fraction - values["packing_fraction"]) < 0.003          # the stated tolerance
    assert len(p) > 400 and np.std(p.radii) > 0.15 * np.mean(p.radii)


def test_no_two_spheres_interpenetrate(poly):
    _, p = poly
    _, _, gap = pair_gaps(p)
    assert gap.min() > -1e-12                     # contact radii touch to round-off, never overlap
    assert np.count_nonzero(gap < 1e-9) > len(p)  # and touch: a contact network, not a loose fill


def test_every_sphere_rests_on_the_substrate_or_on_spheres_that_hold_it(poly):
    _, p = poly
    c, r = p.centres, p.radii
    z_top = p.substrate[3]
    on_substrate = np.abs(c[:, 2] - r - z_top) <= 1e-12 * r
    i, j, gap = pair_gaps(p)
    touch = gap < 1e-9
    assert on_substrate.sum() > 0.3 * len(p)
    for k in np.flatnonzero(~on_substrate):
        others = np.concatenate([j[touch & (i == k)], i[touch & (j == k)]])
        normals = (c[k] - c[others]) / np.linalg.norm(c[k] - c[others], axis=1)[:, None]
        assert len(others) >= 3, k
        assert normals[:, 2].max() > 0, k             # its lowest contact is below its centre
        # statically stable: gravity is held by non-negative contact forces
        _, residual = nnls(normals.T, np.array([0.0, 0.0, 1.0]))
        assert residual < 1e-9, (k, residual)
    assert len(floating_spheres(p)) == 0
    assert substrate_contacts(p)[on_substrate].all()


def test_spheres_lie_in_the_footprint_and_the_layer(poly):
    _, p = poly
    lx, ly, _, z_top = p.substrate
    c, r = p.centres, p.radii
    tol = 1e-12 * r
    assert np.all(np.abs(c[:, 0]) + r <= 0.5 * lx + tol) and np.all(np.abs(c[:, 1]) + r <= 0.5 * ly + tol)
    assert np.all(c[:, 2] - r >= z_top - tol) and np.all(c[:, 2] + r <= tol)
    # spread over the whole footprint: every quadrant holds about a quarter
    quarters = np.histogram2d(c[:, 0], c[:, 1], bins=2, range=[[-lx / 2, lx / 2], [-ly / 2, ly / 2]])[0]
    assert quarters.min() > 0.15 * len(p)


def test_lognormal_diameters_have_the_mean_and_spread_asked_for():
    # a layer of three mean diameters: nothing is swept off, the truncation at 60 um is 3.8 sigma
    sigma, mean = 0.3, 2e-5
    p = make_packing({"mean_diameter": mean, "spread": sigma, "layer_thickness": 6e-5, "packing_fraction": 0.3,
                      "seed": 1}, (4e-4, 4e-4, 5e-5))
    d = 2 * p.radii
    n = len(d)
    assert 400 < n < 800 and p.swept == 0
    ln = np.log(d)
    assert abs(ln.mean() - (math.log(mean) - sigma ** 2 / 2)) < 4 * sigma / math.sqrt(n)
    assert abs(ln.std(ddof=1) - sigma) < 4 * sigma / math.sqrt(2 * (n - 1))
    sd = mean * math.sqrt(math.exp(sigma ** 2) - 1)
    assert abs(d.mean() - mean) < 4 * sd / math.sqrt(n)


def test_monodisperse_and_listed_diameters():
    p = make_packing({"spread": 0.0, "packing_fraction": 0.25}, SMALL)
    assert np.all(p.radii == 1.5e-5)
    q = make_packing({"diameters": [2e-5, 3e-5], "packing_fraction": 0.3}, SMALL)
    assert set(np.unique(2 * q.radii)) == {2e-5, 3e-5}
    assert make_packing({"diameters": ""}, SMALL).radii.std() > 0        # "" = the log-normal


def test_unreachable_fraction_names_the_key():
    with pytest.raises(SceneError) as e:
        make_packing({"packing_fraction": 0.7}, SMALL)
    msg = one_line_error(e, "powder.packing_fraction: 0.7 cannot be reached")
    assert re.search(r"full at 0\.[0-9]+", msg)


# --- the cluster ----------------------------------------------------------------------------

def test_cluster_geometry_exactly():
    r = 1.2e-5
    p = make_packing({"packing": "cluster", "cluster_radius": r, "layer_thickness": 1.0, "neck": 0.0},
                     (1e-4, 1e-4, 5e-5))
    assert p.substrate == (1e-4, 1e-4, 5e-5, -2 * r) and p.layer_thickness == 2 * r
    assert len(p) == 7 and np.all(p.radii == r)
    assert np.all(p.centres[:, 2] == -r) and np.all(p.centres[:, 2] + p.radii == 0.0)   # tops at z = 0
    assert np.all(p.centres[:, 2] - p.radii == p.substrate[3])                         # on the substrate
    assert np.array_equal(p.centres[0], [0.0, 0.0, -r])
    ring = p.centres[1:, :2]
    angles = np.degrees(np.arctan2(ring[:, 1], ring[:, 0])) % 360
    assert np.allclose(angles, [0, 60, 120, 180, 240, 300], atol=1e-12)
    assert np.allclose(np.linalg.norm(ring, axis=1), 2 * r, rtol=1e-15, atol=0)
    assert np.allclose(np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1), 2 * r, rtol=1e-15, atol=0)
    pairs = touching_pairs(p)
    assert sorted(pairs) == sorted([(0, k) for k in range(1, 7)] + [(k, k + 1) for k in range(1, 6)] + [(1, 6)])
    assert substrate_contacts(p).all() and len(floating_spheres(p)) == 0


def test_cluster_that_does_not_fit_names_its_radius():
    with pytest.raises(SceneError) as e:
        make_packing({"packing": "cluster", "cluster_radius": 2e-5}, (1e-4, 1e-4, 5e-5))
    one_line_error(e, "powder.cluster_radius:")


# --- CSV files --------------------------------------------------------------------------------

def test_csv_round_trip(tmp_path):
    p = make_packing({"seed": 5, "neck": 0.1}, SMALL)
    path = p.to_csv(tmp_path / "bed.csv")
    assert sorted(f.name for f in tmp_path.iterdir()) == ["bed.csv"]          # no temporary left
    assert path.read_text().splitlines()[0] == "x,y,z,r"
    q = make_packing({"packing": "file", "file": path, "neck": 0.1}, SMALL)
    assert np.array_equal(p.centres, q.centres) and np.array_equal(p.radii, q.radii)
    assert q.substrate == p.substrate and q.neck == p.neck
    p.to_csv(path)                                                           # overwrites in place
    assert sorted(f.name for f in tmp_path.iterdir()) == ["bed.csv"]


def test_csv_with_comments_and_blank_lines(tmp_path):
    f = tmp_path / "s.csv"
    f.write_text("# two spheres\nx, y, z, r\n\n-2e-5, 0, -4e-5, 2e-5\n# a comment\n2e-5,0,-4e-5,2e-5\n")
    p = make_packing({"packing": "file", "file": str(f)}, (1e-4, 1e-4, 5e-5))
    assert len(p) == 2 and np.array_equal(p.radii, [2e-5, 2e-5])
    assert touching_pairs(p) == [(0, 1)] and substrate_contacts(p).all()


BAD_CSV = [
    ("x,y,z\n0,0,-4e-5\n", 1, "header"),
    ("x,y,z,r\n0,0,-4e-5,2e-5\n0,0,-4e-5\n", 3, "4 columns"),
    ("x,y,z,r\n0,0,-4e-5,2e-5,1\n", 2, "4 columns"),
    ("x,y,z,r\n0,zero,-4e-5,2e-5\n", 2, "numbers"),
    ("x,y,z,r\n\n0,0,-4e-5,nan\n", 3, "finite"),
    ("x,y,z,r\n0,0,-4e-5,0\n", 2, "r must be > 0"),
    ("x,y,z,r\n0,0,-4e-5,-1e-5\n", 2, "r must be > 0"),
    ("x,y,z,r\n3.5e-5,0,-4e-5,2e-5\n", 2, "footprint"),
    ("x,y,z,r\n0,0,-4e-5,2e-5\n0,-4e-5,-4e-5,2e-5\n", 3, "footprint"),
    ("x,y,z,r\n0,0,-5e-5,2e-5\n", 2, "below the substrate"),
    ("x,y,z,r\n", 1, "no spheres"),
    ("", 1, "empty"),
]


@pytest.mark.parametrize("text, line, what", BAD_CSV)
def test_every_csv_error_names_the_file_and_line(tmp_path, text, line, what):
    f = tmp_path / "bad_bed.csv"
    f.write_text(text)
    with pytest.raises(SceneError) as e:
        make_packing({"packing": "file", "file": f}, (1e-4, 1e-4, 5e-5))    # layer 60 um: top at -6e-5
    msg = one_line_error(e, "powder.file:")
    assert str(f) in msg and f"line {line}:" in msg and what in msg, msg


def test_missing_csv_and_missing_file_key(tmp_path):
    with pytest.raises(SceneError) as e:
        make_packing({"packing": "file", "file": tmp_path / "nope.csv"}, SMALL)
    assert "nope.csv" in one_line_error(e, "powder.file:")
    with pytest.raises(SceneError) as e:
        make_packing({"packing": "file"}, SMALL)
    one_line_error(e, "powder.file:")


# --- the solid body and its contacts --------------------------------------------------------------

def test_inside_the_substrate_the_solid_spheres_and_the_footprint_column():
    r, neck = 1e-5, 0.1
    # two spheres touching at (1e-5, 0, -1e-5) on a 40 x 40 x 10 um substrate; the second at the edge
    p = Packing([(0.0, 0.0, -r), (2 * r, 0.0, -r)], [r, r], (4e-5, 4e-5, 1e-5, -2 * r), neck)
    pts = np.array([
        (0.0, 0.0, -2.5e-5),         # substrate
        (0.0, 0.0, -3e-5),           # substrate's bottom face
        (0.0, 0.0, -3.01e-5),        # below it
        (0.0, 0.0, -0.01e-5),        # in sphere 0 near its top
        (0.0, 0.0, 0.05e-5),         # above the contact radius, in the solid radius (1.1 r)
        (0.0, 0.0, 0.15e-5),         # above the solid sphere
        (1e-5, 0.3e-5, -1e-5),       # in the neck: outside both contact spheres, inside both solid
        (1e-5, 0.6e-5, -1e-5),       # beside the neck
        (1.9e-5, 1.9e-5, -1.9e-5),   # in the column, between spheres
        (2.05e-5, 0.0, -1e-5),       # in solid sphere 1 but outside the footprint column
        (1.99e-5, 0.0, -1e-5),       # inside both
    ])
    expected = [True, True, False, True, True, False, True, False, False, False, True]
    assert p.inside(pts).tolist() == expected
    lo, hi = p.bounds
    assert lo[:2] == (-2e-5, -2e-5) and lo[2] == pytest.approx(-3e-5) and hi[:2] == (2e-5, 2e-5)
    assert hi[2] == pytest.approx(0.1 * r)
    assert touching_pairs(p) == [(0, 1)]


def test_contacts_of_the_solid_spheres_and_floating_spheres():
    r = 1e-5
    # 0 on the substrate; 1 beside 0, 0.08 r apart and hovering 0.1 r, and 2 hovering 0.1 r above 0
    # (each joined to 0 only by a neck >= 0.05); 3 far away in the air; 4 hovering 0.04 r above the
    # substrate (its neck sinks into it)
    centres = [(0, 0, -5 * r), (2.08 * r, 0, -4.9 * r), (0, 0, -2.9 * r), (-3e-5, 3e-5, -2 * r),
               (3e-5, -3e-5, -4.96 * r)]
    bare = Packing(centres, [r] * 5, (1e-4, 1e-4, 1e-5, -6 * r), 0.0)
    assert touching_pairs(bare) == [] and substrate_contacts(bare).tolist() == [True, False, False, False, False]
    assert floating_spheres(bare).tolist() == [1, 2, 3, 4]
    necked = Packing(centres, [r] * 5, (1e-4, 1e-4, 1e-5, -6 * r), 0.05)
    assert touching_pairs(necked) == [(0, 1), (0, 2)]
    assert substrate_contacts(necked).tolist() == [True, False, False, False, True]
    assert floating_spheres(necked).tolist() == [3]


# --- one-line errors naming the key -------------------------------------------------------------

BAD_KEYS = [
    ("packing", "generated"), ("packing", 3),
    ("mean_diameter", 0.0), ("mean_diameter", "big"), ("mean_diameter", 1e-4),  # > the 60 um layer
    ("spread", -0.1), ("spread", 1.5), ("spread", math.nan),
    ("diameters", [2e-5, -1e-5]), ("diameters", "2e-5"), ("diameters", [2e-5, 1e-4]),
    ("min_diameter", -1e-6), ("min_diameter", 7e-5),
    ("max_diameter", 0.0), ("max_diameter", 1e-4),
    ("layer_thickness", 0.0), ("layer_thickness", -1e-5),
    ("packing_fraction", 0.0), ("packing_fraction", 0.8), ("packing_fraction", True),
    ("seed", -1), ("seed", 1.5), ("seed", "x"),
    ("neck", -0.01), ("neck", 0.6),
    ("cluster_radius", 0.0),
    ("attempts", 0), ("attempts", 2.0),
    ("file", 3),
]


@pytest.mark.parametrize("key, value", BAD_KEYS)
def test_every_bad_key_names_itself(key, value):
    with pytest.raises(SceneError) as e:
        make_packing({key: value}, SMALL)
    one_line_error(e, f"powder.{key}:")


def test_errors_that_need_the_substrate_or_several_keys():
    cases = [
        ({"min_diameter": 3.5e-5}, "powder.min_diameter:"),                        # cuts 77 %
        ({"max_diameter": 2.5e-5}, "powder.max_diameter:"),                        # cuts 69 %
        ({"mean_diameter": 1e-7, "layer_thickness": 2e-7}, "powder.mean_diameter:"),  # 7e7 spheres
        ({"max_diameter": 3e-5, "min_diameter": 3e-5}, "powder.min_diameter:"),
    ]
    for values, prefix in cases:
        with pytest.raises(SceneError) as e:
            make_packing(values, SMALL)
        one_line_error(e, prefix)
    with pytest.raises(SceneError) as e:
        make_packing({"layer_thickness": 2e-4, "mean_diameter": 6e-5}, (5e-5, 5e-5, 5e-5))
    one_line_error(e, "powder.max_diameter:")                                    # wider than the footprint
    with pytest.raises(SceneError) as e:
        make_packing({}, (1e-4, 0.0, 5e-5))
    one_line_error(e, "geometry.size:")


# --- the deposition's mechanics, on beds built by hand --------------------------------------------

class _At:
    """A stand-in for the random generator: drops at the given (x, y)."""

    def __init__(self, x, y):
        self.values = [x, y]

    def uniform(self, lo, hi):
        return self.values.pop(0)


def _bed(spheres, r_max):
    from sphpetsc.powder import _Bed
    bed = _Bed(1e-3, 1e-3, -1e-4, 0.0, r_max)
    for p, r in spheres:
        bed._add(p, r)
    return bed


@pytest.mark.parametrize("x, y", [(0.0, 0.0), (0.3, 0.5), (-0.4, 0.1), (0.05, -0.5)])
def test_a_sphere_dropped_on_a_triangle_rolls_into_its_pocket(x, y):
    r = 1e-5
    z = -1e-4 + r
    tri = [((0.0, 2 * r / math.sqrt(3), z), r), ((r, -r / math.sqrt(3), z), r), ((-r, -r / math.sqrt(3), z), r)]
    bed = _bed(tri, r)
    assert bed.drop(r, _At(x * r, y * r))
    p = bed.centres[3]
    # the apex of the regular tetrahedron of edge 2r
    assert p[0] == pytest.approx(0.0, abs=1e-12 * r) and p[1] == pytest.approx(0.0, abs=1e-12 * r)
    assert p[2] == pytest.approx(z + 2 * r * math.sqrt(2 / 3), rel=1e-12)


def test_a_sphere_rolls_off_a_single_sphere_and_falls_to_the_substrate():
    r = 1e-5
    z = -1e-4 + r
    bed = _bed([((0.0, 0.0, z), r)], r)
    assert bed.drop(0.5 * r, _At(0.3 * r, 0.0))
    # over the top along the great circle to the equator (horizontal distance 1.5 r), then straight down
    assert bed.centres[1].tolist() == pytest.approx([1.5 * r, 0.0, -1e-4 + 0.5 * r], rel=1e-12, abs=1e-12 * r)
    # a sphere that would roll out of the footprint is discarded: the bed's edge is at x = 5e-4
    edge = _bed([((5e-4 - 2 * r, 0.0, z), r)], r)
    assert not edge.drop(r, _At(5e-4 - 1.5 * r, 0.0)) and edge.n == 1
