"""Powder-bed packings: one layer of spheres on a substrate (``geometry.shape = "powder_layer"``).

The scene's ``[powder]`` table (:data:`POWDER_KEYS`) describes the spheres and
:func:`make_packing` builds them as a :class:`Packing`.  All quantities are SI (m).

The frame
    x, y centred on the substrate: its top face spans [-Lx/2, Lx/2] x [-Ly/2, Ly/2]; z up, with
    z = 0 at the nominal top of the powder layer.  The substrate's top face is at
    z_top = -layer_thickness, its bottom at z_top - Lz; (Lx, Ly, Lz) is ``geometry.size``.

Contact radii and the neck
    ``Packing.radii`` are the *contact* radii: the spheres as packed, touching at points and never
    interpenetrating.  Every placement rule below refers to them: a sphere lies inside the
    footprint (|x| <= Lx/2 - r, |y| <= Ly/2 - r), not below the substrate (z - r >= z_top), and a
    generated or cluster sphere not above the layer (z + r <= 0).  The body is made of the *solid*
    spheres, ``Packing.solid_radii`` = radii * (1 + neck): every radius enlarged by the fraction
    ``neck`` so that touching spheres overlap in a neck as after light sintering (0: point
    contacts), and a sphere resting on the substrate sinks neck * r into it.  A solid sphere may
    therefore stand out neck * r beyond the footprint's sides and above z = 0;
    :meth:`Packing.inside` clips the body to the footprint's column.  ``packing_fraction`` counts
    the contact spheres: sum(4/3 pi r^3) / (Lx Ly layer_thickness).

Diameters
    ``diameters`` (a list, m) gives a discrete size distribution: each sphere's diameter is drawn
    from it with equal probability (repeat a value to weight it).  Otherwise the diameters are
    log-normal: ln d is normal with standard deviation ``spread`` (0: every diameter is
    ``mean_diameter``) and the mean of d is ``mean_diameter`` (so the median is
    mean_diameter * exp(-spread^2 / 2)), truncated to [``min_diameter``, ``max_diameter``]
    (draws outside are drawn again; "auto" = layer_thickness, the largest sphere that fits under
    the layer's top).  The truncation must keep at least half the distribution.

``packing = "generate"``: sequential deposition under gravity, rolling to a stable rest
    Spheres are dropped one by one, in the order of their drawn diameters, at a uniformly random
    (x, y) of the footprint.  Each falls vertically to its first contact, then rolls quasi-
    statically (frictionless, no bouncing) down the spheres it touches: over one sphere along a
    great circle, or in the groove of two along the circle where both touch it, until it rests on
    the substrate or on three spheres that hold it (gravity within the cone of their contact
    normals); past a sphere's equator it falls vertically again.  The set of contacts that carry
    it (the projection of gravity onto the directions that penetrate no sphere it touches) is
    re-solved at every new contact and whenever a contact force would turn negative (Visscher &
    Bolsterli, Nature 239, 504 (1972)).  Every
    event is found exactly (a quadratic in the half-angle tangent along the arc), so contact radii
    touch to round-off and never interpenetrate.  A drop is discarded and made again elsewhere
    when the sphere would roll out of the footprint (it falls off the edge of the patch) or when
    it comes to rest standing out above the layer's top (the recoater blade sweeps it away).
    Spheres are added until their volume reaches ``packing_fraction`` of the layer (the last
    sphere overshoots by at most its own volume).  A sphere that finds no place in ``attempts``
    drops is swept off too and the next diameter is drawn (``Packing.swept`` counts them: the
    largest spheres, once the substrate is covered; near saturation the layer is finer than the
    drawn distribution, as a recoated layer is finer than its feed powder); 20 swept in a row
    mean the layer is full, and a target above what was reached is an error.  A thin layer
    saturates early: about 0.45 for a layer of two mean diameters on a wide substrate, less on a
    patch only a few diameters wide (its edges pack less densely).
    Every sphere is thereby supported, by the substrate or by spheres below its centre, so heat
    can conduct from the substrate to every sphere.  The random numbers come from numpy's
    ``default_rng`` seeded with ``seed`` (independent streams for the diameters and for the
    drop points); the geometry uses only +, -, *, / and sqrt (correctly rounded everywhere, no
    BLAS, sums in a fixed order) and the drawn diameters are rounded to 12 significant digits
    (hiding a last-bit difference of exp between C libraries), so a seed gives the same packing,
    bit for bit, on every machine and rank with the same numpy release (numpy does not promise
    the same Generator streams across releases).
    Why not a Lubachevsky-Stillinger packing (e.g. ``spheropack``): it grows spheres in a closed
    box to a target density; below jamming the spheres float apart (no contacts, nothing
    conducts), and at jamming the density is the jamming density (not the target), spheres rest
    against the box's lid and side walls, rattlers touch nothing, and its random numbers come
    from its C++ core, not from numpy's default_rng.  A powder layer spread by a recoater is a
    deposit under gravity, which is what this builds.

``packing = "file"``: the spheres of a CSV file
    A header line ``x,y,z,r`` then one sphere a line: the centre (scene frame, m) and the contact
    radius (m).  Blank lines and lines starting with ``#`` are skipped.  The substrate's top is at
    -layer_thickness.  Errors name the file and line: a wrong column count, a non-number, r <= 0,
    a sphere outside the footprint or below the substrate's top (by more than 1e-6 r).  Spheres
    above the layer's top and touching pairs are accepted as given.

``packing = "cluster"``: seven spheres of ``cluster_radius`` r
    One at the origin resting on the substrate, six around it in a regular hexagon (centre
    distance 2r, the first on +x, each touching the centre sphere and its two neighbours), all
    resting on the substrate: centres at z = -r, substrate top at z_top = -2r.
    ``layer_thickness``, the diameters and packing_fraction are ignored: the layer is 2r thick.

:func:`validate_powder` checks a table (one-line :class:`~sphpetsc.errors.SceneError` naming the
key as ``powder.<key>``); :func:`make_packing` validates too.  Keys not in :data:`POWDER_KEYS` are
ignored here (the scene checks the table's names); missing keys take their defaults.
:func:`touching_pairs`, :func:`substrate_contacts` and :func:`floating_spheres` give the contacts
of the solid spheres, so a caller can report spheres that conduct nowhere.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .errors import SceneError

MAX_SPHERES = 100_000       # guards against a typo (a micron powder on a millimetre bed) running for hours
MAX_EVENTS = 200            # contact events of one drop before it is discarded (a drop takes ~5-20)
FULL_AFTER = 20             # spheres in a row that find no place: the layer is full
PACKINGS = ("generate", "file", "cluster")
CONTACT_TOL = 1e-9          # relative: |ci - cj| <= (Ri + Rj)(1 + CONTACT_TOL) is a contact
FILE_TOL = 1e-6             # relative to r: how far a file's sphere may cross the footprint or the substrate


# The schema form of sphpetsc.scene.SCHEMA (kind, default, check); the predicates are defined here
# because sphpetsc.scene imports this module.

def _positive(v):
    return v > 0


def _nonneg(v):
    return v >= 0


def _choice(*options):
    return (lambda v: v in options, "must be one of " + ", ".join(repr(o) for o in options))


def _range(lo, hi):
    return (lambda v: lo <= v <= hi, f"must lie in [{lo}, {hi}]")


def _all_positive(v):
    return isinstance(v, str) and v == "" or all(x > 0 for x in v)


POSITIVE = (_positive, "must be > 0")
NONNEG = (_nonneg, "must be >= 0")

POWDER_KEYS: dict[str, tuple] = {
    "packing": ("str", "generate", _choice(*PACKINGS)),  # how the spheres are made (module doc)
    "file": ("str", "", None),                        # "file": CSV x,y,z,r (m); resolved by the scene
    "mean_diameter": ("float", 3.0e-5, POSITIVE),      # mean of the log-normal diameter, m (3 w0)
    "spread": ("float", 0.25, _range(0.0, 1.0)),       # standard deviation of ln d; 0 = monodisperse
    "diameters": ("floats", (), (_all_positive, "must all be > 0")),  # explicit size list, m; () = log-normal
    "min_diameter": ("float", 0.0, NONNEG),            # truncation of the log-normal (not diameters), m
    "max_diameter": ("float_or_auto", "auto", POSITIVE),  # truncation, m; "auto" = layer_thickness
    "layer_thickness": ("float", 6.0e-5, POSITIVE),    # substrate top at z = -layer_thickness, m
    # the target volume fraction of the contact spheres in the layer (a wide two-diameter layer fills to ~0.45)
    "packing_fraction": ("float", 0.35, (lambda v: 0 < v <= 0.7, "must lie in (0, 0.7]")),
    "seed": ("int", 0, NONNEG),                        # of the "generate" packing
    "neck": ("float", 0.05, _range(0.0, 0.5)),         # solid radius = contact radius * (1 + neck)
    "cluster_radius": ("float", 1.5e-5, POSITIVE),     # sphere radius of the "cluster", m
    "attempts": ("int", 50, _range(1, 100_000)),       # drops of one sphere before it is swept off
}


# ---------------------------------------------------------------------------------------------
# The packing

@dataclass(frozen=True, eq=False)
class Packing:
    """Spheres on a substrate (see the module doc for the frame).

    ``centres`` (n, 3) and ``radii`` (n,), the contact radii, in m; ``substrate`` =
    (Lx, Ly, Lz, z_top): the substrate cuboid's size and the z of its top face; ``neck``: the
    solid radii are radii * (1 + neck); ``source``: how the spheres were made (for messages);
    ``swept``: the drawn spheres of a generated packing that found no place."""

    centres: np.ndarray
    radii: np.ndarray
    substrate: tuple
    neck: float = 0.0
    source: str = field(default="")
    swept: int = 0

    def __post_init__(self):
        centres = np.array(self.centres, dtype=float).reshape(-1, 3)
        radii = np.array(self.radii, dtype=float).reshape(-1)
        if len(radii) != len(centres):
            raise ValueError(f"Packing: {len(centres)} centres but {len(radii)} radii")
        centres.setflags(write=False)
        radii.setflags(write=False)
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "substrate", tuple(float(v) for v in self.substrate))
        object.__setattr__(self, "neck", float(self.neck))

    def __len__(self) -> int:
        return len(self.radii)

    @property
    def solid_radii(self) -> np.ndarray:
        """The radii of the body's spheres: radii * (1 + neck)."""
        return self.radii * (1.0 + self.neck)

    @property
    def layer_thickness(self) -> float:
        return -self.substrate[3]

    @property
    def packing_fraction(self) -> float:
        """Volume of the contact spheres over the layer's, Lx Ly layer_thickness."""
        lx, ly, _, z_top = self.substrate
        return _sphere_volume(self.radii) / (lx * ly * -z_top) if z_top < 0 else math.inf

    @property
    def bounds(self) -> tuple:
        """((xmin, ymin, zmin), (xmax, ymax, zmax)) of the body (:meth:`inside`)."""
        lx, ly, lz, z_top = self.substrate
        top = max([z_top] + (self.centres[:, 2] + self.solid_radii).tolist())
        return (-0.5 * lx, -0.5 * ly, z_top - lz), (0.5 * lx, 0.5 * ly, top)

    def inside(self, points) -> np.ndarray:
        """Whether each point (m, 3) lies in the body: the substrate cuboid or a solid sphere,
        within the footprint's column |x| <= Lx/2, |y| <= Ly/2 (boundaries included)."""

        p = np.asarray(points, dtype=float).reshape(-1, 3)
        lx, ly, lz, z_top = self.substrate
        column = (np.abs(p[:, 0]) <= 0.5 * lx) & (np.abs(p[:, 1]) <= 0.5 * ly)
        out = column & (p[:, 2] <= z_top) & (p[:, 2] >= z_top - lz)
        if len(self.radii) == 0:
            return out
        solid = self.solid_radii
        cand = np.flatnonzero(column & ~out & (p[:, 2] >= float(np.min(self.centres[:, 2] - solid))))
        if len(cand):
            tree = cKDTree(p[cand])
            for c, r in zip(self.centres, solid):
                hit = tree.query_ball_point(c, r)
                if hit:
                    sel = cand[hit]
                    d2 = ((p[sel] - c) ** 2).sum(axis=1)
                    out[sel[d2 <= r * r]] = True
        return out

    def to_csv(self, path) -> Path:
        """Write the spheres (x, y, z, r: centres and contact radii, m, at full precision) as the
        CSV that ``packing = "file"`` reads; atomically (a temporary name, then os.replace)."""
        path = Path(path)
        lines = ["x,y,z,r"] + [f"{x!r},{y!r},{z!r},{r!r}" for (x, y, z), r in
                               zip(self.centres.tolist(), self.radii.tolist())]
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
                f.write("\n".join(lines) + "\n")
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        return path


def _sphere_volume(radii) -> float:
    total = 0.0
    for r in np.asarray(radii, dtype=float).tolist():      # in order: the same sum everywhere
        total += 4.0 / 3.0 * math.pi * r * r * r
    return total


# ---------------------------------------------------------------------------------------------
# Contacts of the solid spheres

def touching_pairs(packing: Packing) -> list:
    """[(i, j), ...] (i < j, sorted) of the sphere pairs whose solid spheres overlap or touch:
    |ci - cj| <= (Ri + Rj)(1 + 1e-9), R the solid radii."""

    n = len(packing)
    if n < 2:
        return []
    solid = packing.solid_radii
    reach = 2.0 * float(solid.max()) * (1.0 + 2 * CONTACT_TOL)
    pairs = np.array(sorted(cKDTree(packing.centres).query_pairs(reach)), dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return []
    d = np.sqrt(((packing.centres[pairs[:, 0]] - packing.centres[pairs[:, 1]]) ** 2).sum(axis=1))
    keep = d <= (solid[pairs[:, 0]] + solid[pairs[:, 1]]) * (1.0 + CONTACT_TOL)
    return [(int(i), int(j)) for i, j in pairs[keep]]


def substrate_contacts(packing: Packing) -> np.ndarray:
    """Bool (n,): the solid sphere touches or enters the substrate (z - R <= z_top, to 1e-9 R)."""
    solid = packing.solid_radii
    return packing.centres[:, 2] - solid <= packing.substrate[3] + CONTACT_TOL * solid


def floating_spheres(packing: Packing) -> np.ndarray:
    """Indices of the spheres joined to the substrate by no chain of touching solid spheres."""
    n = len(packing)
    parent = list(range(n))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in touching_pairs(packing):
        a, b = root(i), root(j)
        if a != b:
            parent[max(a, b)] = min(a, b)
    grounded = {root(i) for i in np.flatnonzero(substrate_contacts(packing)).tolist()}
    return np.array([i for i in range(n) if root(i) not in grounded], dtype=np.int64)


# ---------------------------------------------------------------------------------------------
# Validation

def _complete(values: dict) -> dict:
    """The powder keys of ``values``, the missing ones at their defaults."""
    return {k: values.get(k, default) for k, (_, default, _) in POWDER_KEYS.items()}


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_keys(v: dict) -> None:
    """Each value on its own: kind and the schema's check."""
    expected = {"bool": "true or false", "int": "an integer", "float": "a finite number",
                "float_or_auto": 'a finite number or "auto"', "str": "a string",
                "floats": "a list of finite numbers"}
    for key, (kind, _, check) in POWDER_KEYS.items():
        value = v[key]
        if kind == "int":
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif kind == "str":
            ok = isinstance(value, str) or (key == "file" and isinstance(value, os.PathLike))
        elif kind == "floats":
            if value is None or isinstance(value, str) and value == "":
                value = v[key] = ()
            ok = isinstance(value, (list, tuple, np.ndarray)) and all(_is_number(x) for x in value)
        else:
            ok = _is_number(value) or (kind == "float_or_auto" and value == "auto")
        if not ok:
            raise SceneError(f"powder.{key}: expected {expected[kind]}, got {value!r}")
        if check is not None and not (isinstance(value, str) and value == "auto") and not check[0](value):
            raise SceneError(f"powder.{key}: {check[1]}, got {value!r}")


def _truncation(v: dict) -> tuple:
    """(d_min, d_max) of the drawn diameters."""
    d_max = v["layer_thickness"] if v["max_diameter"] == "auto" else v["max_diameter"]
    return v["min_diameter"], d_max


def _lognormal_mu(v: dict) -> float:
    return math.log(v["mean_diameter"]) - 0.5 * v["spread"] ** 2


def _cut_mass(v: dict) -> tuple:
    """Probabilities of the untruncated log-normal below d_min and above d_max."""
    d_min, d_max = _truncation(v)
    mu, s = _lognormal_mu(v), v["spread"]
    if s == 0:
        m = v["mean_diameter"]
        return float(m < d_min), float(m > d_max)

    def cdf(d):
        return 0.0 if d <= 0 else 0.5 * math.erfc(-(math.log(d) - mu) / (s * math.sqrt(2.0)))

    return cdf(d_min), 1.0 - cdf(d_max)


def _check_substrate(substrate_size) -> tuple:
    try:
        size = tuple(float(x) for x in substrate_size)
    except (TypeError, ValueError):
        size = ()
    if len(size) != 3 or not all(math.isfinite(x) and x > 0 for x in size):
        raise SceneError(f"geometry.size: the substrate needs three sizes > 0, got {substrate_size!r}")
    return size


def validate_powder(values: dict, substrate_size=None) -> None:
    """Raise SceneError (one line, naming ``powder.<key>``) unless ``values`` describe a packing
    (on a substrate of ``substrate_size`` = (Lx, Ly, Lz) m when given).  Whether a generated
    packing reaches its packing_fraction is known only by building it (:func:`make_packing`)."""
    v = _complete(values)
    _check_keys(v)
    size = None if substrate_size is None else _check_substrate(substrate_size)
    kind = v["packing"]
    if kind == "cluster":
        r = v["cluster_radius"]
        if size is not None and (3 * r > 0.5 * size[0] or (1 + math.sqrt(3.0)) * r > 0.5 * size[1]):
            raise SceneError(f"powder.cluster_radius: the cluster of {r:.6g} m spheres spans "
                             f"{6 * r:.6g} x {2 * (1 + math.sqrt(3.0)) * r:.6g} m, more than the substrate's "
                             f"{size[0]:.6g} x {size[1]:.6g} m")
        return
    if kind == "file":
        if not str(v["file"]):
            raise SceneError('powder.file: required with powder.packing = "file"')
        return
    t = v["layer_thickness"]
    if len(v["diameters"]):
        big = max(v["diameters"])
        if big > t:
            raise SceneError(f"powder.diameters: {big:.6g} m is larger than the layer "
                             f"(powder.layer_thickness = {t:.6g} m)")
        if size is not None and big > min(size[0], size[1]):
            raise SceneError(f"powder.diameters: {big:.6g} m is wider than the substrate's footprint "
                             f"{size[0]:.6g} x {size[1]:.6g} m (geometry.size)")
        mean_volume = sum(math.pi / 6 * d ** 3 for d in v["diameters"]) / len(v["diameters"])
    else:
        d_min, d_max = _truncation(v)
        if v["mean_diameter"] > t:
            raise SceneError(f"powder.mean_diameter: {v['mean_diameter']:.6g} m is larger than the layer "
                             f"(powder.layer_thickness = {t:.6g} m)")
        if d_max > t:
            raise SceneError(f"powder.max_diameter: {d_max:.6g} m is larger than the layer "
                             f"(powder.layer_thickness = {t:.6g} m)")
        if d_min >= d_max:
            raise SceneError(f"powder.min_diameter: {d_min:.6g} m must be below the largest diameter "
                             f"{d_max:.6g} m (powder.max_diameter)")
        if size is not None and d_max > min(size[0], size[1]):
            raise SceneError(f"powder.max_diameter: {d_max:.6g} m is wider than the substrate's footprint "
                             f"{size[0]:.6g} x {size[1]:.6g} m (geometry.size)")
        below, above = _cut_mass(v)
        if below + above > 0.5:
            key = "min_diameter" if below > above else "max_diameter" if v["max_diameter"] != "auto" else "spread"
            raise SceneError(f"powder.{key}: only {100 * (1 - below - above):.3g} % of the log-normal diameters "
                             f"lie in [{d_min:.6g}, {d_max:.6g}] m (powder.min_diameter, powder.max_diameter or "
                             "the layer's thickness): at least half must")
        mean_volume = math.pi / 6 * v["mean_diameter"] ** 3 * math.exp(3 * v["spread"] ** 2)
    if size is not None:
        need = v["packing_fraction"] * size[0] * size[1] * t / mean_volume
        if need > MAX_SPHERES:
            raise SceneError(f"powder.mean_diameter: the layer needs about {need:.3g} spheres, more than "
                             f"{MAX_SPHERES}: give larger spheres, a thinner layer or a smaller substrate")


# ---------------------------------------------------------------------------------------------
# Building

def make_packing(values: dict, substrate_size, seed=None) -> Packing:
    """The Packing of the ``[powder]`` table ``values`` on a substrate of ``substrate_size`` =
    (Lx, Ly, Lz) m (``geometry.size``); ``seed``, when given, replaces ``powder.seed``.  See the
    module doc for the three kinds; raises SceneError naming ``powder.<key>``."""
    v = _complete(values)
    if seed is not None:
        v["seed"] = seed
    validate_powder(v, substrate_size)
    _check_keys(v)                       # normalises diameters "" -> ()
    size = _check_substrate(substrate_size)
    if v["packing"] == "cluster":
        return _cluster(v["cluster_radius"], size, v["neck"])
    if v["packing"] == "file":
        return read_packing(v["file"], size, v["layer_thickness"], v["neck"])
    return _generate(v, size)


def _cluster(r: float, size: tuple, neck: float) -> Packing:
    h = math.sqrt(3.0) * r
    xy = [(0.0, 0.0), (2 * r, 0.0), (r, h), (-r, h), (-2 * r, 0.0), (-r, -h), (r, -h)]
    centres = [(x, y, -r) for x, y in xy]
    return Packing(centres, [r] * 7, (size[0], size[1], size[2], -2.0 * r), neck,
                   source=f"cluster of 7 spheres of radius {r:.6g} m")


def read_packing(path, substrate_size, layer_thickness: float, neck: float = 0.0) -> Packing:
    """The spheres of a CSV file (module doc: ``packing = "file"``) on a substrate of
    ``substrate_size`` = (Lx, Ly, Lz) whose top is at -``layer_thickness``; SceneError naming
    ``powder.file``, the file and the line."""
    path = Path(path)
    lx, ly, lz = _check_substrate(substrate_size)
    z_top = -float(layer_thickness)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"powder.file: cannot read {str(path)!r}: {e}") from None

    def bad(line_no, what):
        return SceneError(f"powder.file: {str(path)!r}, line {line_no}: {what}")

    rows, header = [], None
    for line_no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cols = [c.strip() for c in s.split(",")]
        if header is None:
            header = line_no
            if [c.lower() for c in cols] != ["x", "y", "z", "r"]:
                raise bad(line_no, f"expected the header x,y,z,r, got {s!r}")
            continue
        if len(cols) != 4:
            raise bad(line_no, f"expected 4 columns (x, y, z, r), got {len(cols)}: {s!r}")
        try:
            x, y, z, r = (float(c) for c in cols)
        except ValueError:
            raise bad(line_no, f"expected four numbers, got {s!r}") from None
        if not all(math.isfinite(c) for c in (x, y, z, r)):
            raise bad(line_no, f"expected four finite numbers, got {s!r}")
        if not r > 0:
            raise bad(line_no, f"radius r must be > 0, got {r!r}")
        tol = FILE_TOL * r
        if abs(x) + r > 0.5 * lx + tol or abs(y) + r > 0.5 * ly + tol:
            raise bad(line_no, f"the sphere at ({x:.6g}, {y:.6g}) of radius {r:.6g} m leaves the substrate's "
                               f"footprint [{-0.5 * lx:.6g}, {0.5 * lx:.6g}] x [{-0.5 * ly:.6g}, {0.5 * ly:.6g}] m")
        if z - r < z_top - tol:
            raise bad(line_no, f"the sphere at z = {z:.6g} of radius {r:.6g} m reaches below the substrate's "
                               f"top z = {z_top:.6g} m (-powder.layer_thickness)")
        rows.append((x, y, z, r))
    if header is None:
        raise bad(1, "empty: expected the header x,y,z,r and one sphere a line")
    if not rows:
        raise bad(header, "no spheres after the header")
    a = np.array(rows, dtype=float)
    return Packing(a[:, :3], a[:, 3], (lx, ly, lz, z_top), neck, source=str(path))


def _draw_diameters(v: dict, rng, count: int) -> list:
    """``count`` diameters of the size distribution (module doc), rounded to 12 digits."""
    if len(v["diameters"]):
        pick = rng.integers(0, len(v["diameters"]), size=count)
        return [float(v["diameters"][i]) for i in pick.tolist()]
    mu, s = _lognormal_mu(v), v["spread"]
    d_min, d_max = _truncation(v)
    if s == 0:
        return [float(v["mean_diameter"])] * count
    out = []
    while len(out) < count:
        for z in rng.standard_normal(2 * (count - len(out)) + 8).tolist():
            d = float(f"{math.exp(mu + s * z):.12g}")
            if d_min <= d <= d_max:
                out.append(d)
                if len(out) == count:
                    break
    return out


def _generate(v: dict, size: tuple) -> Packing:
    lx, ly, lz = size
    t = v["layer_thickness"]
    z_top = -t
    seeds = np.random.SeedSequence(v["seed"]).spawn(2)
    size_rng, drop_rng = np.random.default_rng(seeds[0]), np.random.default_rng(seeds[1])
    target = v["packing_fraction"] * lx * ly * t
    d_big = max(v["diameters"]) if len(v["diameters"]) else _truncation(v)[1]
    bed = _Bed(lx, ly, z_top, 0.0, 0.5 * d_big)
    volume, batch, swept, in_a_row = 0.0, [], 0, 0
    while volume < target:
        if not batch:
            batch = _draw_diameters(v, size_rng, 256)[::-1]
        r = 0.5 * batch.pop()
        for _ in range(v["attempts"]):
            if bed.drop(r, drop_rng):
                volume += 4.0 / 3.0 * math.pi * r * r * r
                in_a_row = 0
                break
        else:
            swept += 1
            in_a_row += 1
            if in_a_row == FULL_AFTER:
                reached = volume / (lx * ly * t)
                raise SceneError(
                    f"powder.packing_fraction: {v['packing_fraction']:.4g} cannot be reached: the layer is full at "
                    f"{reached:.4g} ({bed.n} spheres; {FULL_AFTER} spheres in a row found no place in "
                    f"powder.attempts = {v['attempts']} drops each): lower it, or thicken the layer or widen "
                    "the substrate (a patch packs less densely along its edges)")
    return Packing(bed.centres[:bed.n], bed.radii[:bed.n], (lx, ly, lz, z_top), v["neck"],
                   source=f"generated ({bed.n} spheres, seed {v['seed']}, {swept} swept off)", swept=swept)


# ---------------------------------------------------------------------------------------------
# Sequential deposition (the "generate" packing)

_G = (0.0, 0.0, -1.0)           # gravity's direction
_T_EPS = 1e-10                  # half-angle tangents below this are the current point (not an event)
_LAM_EPS = 1e-12                # contact forces and approach speeds below -this are negative


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


def _down_crossing(alpha, beta, gamma):
    """Per element, the smallest half-angle tangent t = tan(phi / 2) > _T_EPS at which
    f(phi) = alpha cos(phi) + beta sin(phi) - gamma crosses from positive to negative (inf: none).
    With cos = (1 - t^2)/(1 + t^2), sin = 2t/(1 + t^2), sign f = sign of a2 t^2 + a1 t + a0."""
    a2 = -(gamma + alpha)
    a1 = 2.0 * beta
    a0 = alpha - gamma
    disc = a1 * a1 - 4.0 * a2 * a0
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.where(disc > 0, disc, 0.0))
        t = np.where(a1 > 0, (-a1 - sq) / (2.0 * a2), 2.0 * a0 / (sq - a1))
    return np.where((disc > 0) & (t > _T_EPS) & np.isfinite(t), t, np.inf)


class _Bed:
    """The growing deposit: spheres in arrays and a grid of columns (x, y) for neighbour search."""

    def __init__(self, lx, ly, z_floor, z_lid, r_max):
        self.hx, self.hy = 0.5 * lx, 0.5 * ly
        self.z_floor, self.z_lid, self.r_max = z_floor, z_lid, r_max
        self.cell = 2.0 * r_max
        self.n = 0
        self.centres = np.empty((64, 3))
        self.radii = np.empty(64)
        self.grid: dict = {}

    # -- storage --------------------------------------------------------------------------------
    def _key(self, x, y):
        return (math.floor((x + self.hx) / self.cell), math.floor((y + self.hy) / self.cell))

    def _add(self, p, r):
        if self.n == len(self.radii):
            self.centres = np.concatenate([self.centres, np.empty_like(self.centres)])
            self.radii = np.concatenate([self.radii, np.empty_like(self.radii)])
        self.centres[self.n] = p
        self.radii[self.n] = r
        self.grid.setdefault(self._key(p[0], p[1]), []).append(self.n)
        self.n += 1

    def near(self, x, y, reach):
        """Indices of the spheres whose centres may lie within ``reach`` of (x, y) horizontally."""
        i0, j0 = self._key(x - reach, y - reach)
        i1, j1 = self._key(x + reach, y + reach)
        out = []
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                out.extend(self.grid.get((i, j), ()))
        return np.array(out, dtype=np.int64)

    # -- one drop -------------------------------------------------------------------------------
    def drop(self, r, rng) -> bool:
        """Drop a sphere of radius r at a random (x, y); add it where it comes to rest and return
        True, or False when the drop is discarded (module doc)."""
        xl, yl = self.hx - r, self.hy - r
        x = float(rng.uniform(-xl, xl)) if xl > 0 else 0.0
        y = float(rng.uniform(-yl, yl)) if yl > 0 else 0.0
        p = self._settle(x, y, r, xl, yl)
        if p is None or p[2] + r > self.z_lid + CONTACT_TOL * r:
            return False
        near = self.near(p[0], p[1], r + self.r_max)
        if len(near):
            c = self.centres[near]
            d = np.sqrt((c[:, 0] - p[0]) ** 2 + (c[:, 1] - p[1]) ** 2 + (c[:, 2] - p[2]) ** 2)
            gap = d - (self.radii[near] + r)
            if float(gap.min()) < -CONTACT_TOL * r:        # a contact missed (a grazing path): discard
                return False
        self._add(p, r)
        return True

    def _fall(self, p, r, exclude):
        """Fall vertically from p (z may be inf): the resting point and the spheres it then
        touches ([]: it rests on the substrate)."""
        floor = self.z_floor + r
        cand = self.near(p[0], p[1], r + self.r_max)
        for i in exclude:
            cand = cand[cand != i]
        if len(cand):
            c = self.centres[cand]
            s = self.radii[cand] + r
            h2 = s * s - ((c[:, 0] - p[0]) ** 2 + (c[:, 1] - p[1]) ** 2)
            zc = np.where(h2 > 0, c[:, 2] + np.sqrt(np.where(h2 > 0, h2, 0.0)), -np.inf)
            zc = np.where(zc <= p[2] + CONTACT_TOL * r, zc, -np.inf)
            k = int(np.argmax(zc))
            if zc[k] > floor:
                q = (p[0], p[1], float(zc[k]))
                return q, self.touching(q, r) or [int(cand[k])]
        return (p[0], p[1], floor), []

    def touching(self, p, r, but=()):
        """The spheres (not in ``but``) that a sphere of radius r at p touches, to 1e-9."""
        cand = self.near(p[0], p[1], r + self.r_max)
        for i in but:
            cand = cand[cand != i]
        if not len(cand):
            return []
        c = self.centres[cand]
        s = (self.radii[cand] + r) * (1.0 + CONTACT_TOL)
        d2 = (c[:, 0] - p[0]) ** 2 + (c[:, 1] - p[1]) ** 2 + (c[:, 2] - p[2]) ** 2
        return cand[d2 <= s * s].tolist()

    def _normals(self, p, contacts):
        out = []
        for i in contacts:
            d = _sub(p, tuple(self.centres[i]))
            out.append(_scale(d, 1.0 / _norm(d)))
        return out

    def _motion(self, p, contacts):
        """The quasi-static motion at p on the spheres ``contacts`` (frictionless): the projection
        d of gravity onto the directions that penetrate none, with the contacts that carry the
        sphere.  Returns (carrying indices, d); d = None: at rest."""
        normals = self._normals(p, contacts)
        m = len(contacts)
        subsets = [()] + [(a,) for a in range(m)] + [(a, b) for a in range(m) for b in range(a + 1, m)] \
            + [(a, b, c) for a in range(m) for b in range(a + 1, m) for c in range(b + 1, m)]
        for sub in subsets:
            lam = _forces([normals[a] for a in sub])
            if lam is None or any(x < -_LAM_EPS for x in lam):
                continue
            d = _G
            for a, x in zip(sub, lam):
                d = (d[0] + x * normals[a][0], d[1] + x * normals[a][1], d[2] + x * normals[a][2])
            if any(_dot(d, normals[b]) < -_LAM_EPS for b in range(m) if b not in sub):
                continue
            if len(sub) == 3:
                return [contacts[a] for a in sub], None
            return [contacts[a] for a in sub], d
        return None, "stuck"

    def _settle(self, x, y, r, xl, yl):
        """Where a sphere of radius r dropped at (x, y) comes to rest, or None (discarded)."""
        p, contacts = self._fall((x, y, math.inf), r, ())
        for _ in range(MAX_EVENTS):
            if p[2] == self.z_floor + r:
                return p                           # on the substrate
            carrying, d = self._motion(p, contacts)
            if carrying is None:
                return None
            if d is None:
                return p
            if _norm(d) < 1e-9:                    # balanced on a ridge or a peak: unstable
                return None
            if not carrying:                       # free fall
                p, contacts = self._fall(p, r, contacts)
                continue
            event = self._roll(p, r, carrying, d, xl, yl)
            if event is None:
                return None
            p, what, who = event
            if what == "floor":
                return p
            if what == "wall":
                return None
            contacts = self.touching(p, r, but=(who,) if what == "loss" else ())
            if what == "sphere" and who not in contacts:
                contacts.append(who)
        return None

    def _roll(self, p, r, carrying, d, xl, yl):
        """Roll from p along the arc on one carrying sphere (a great circle) or two (the circle
        where both touch) in the direction d; the first event: (point, kind, index) with kind
        "sphere" (a new contact), "floor", "wall" or "loss" (a carrying contact's force turns
        negative), or None."""
        c0 = tuple(self.centres[carrying[0]])
        if len(carrying) == 1:
            q = c0
        else:
            c1 = tuple(self.centres[carrying[1]])
            axis = _sub(c1, c0)
            length = _norm(axis)
            axis = _scale(axis, 1.0 / length)
            h0 = _dot(_sub(p, c0), axis)
            q = (c0[0] + h0 * axis[0], c0[1] + h0 * axis[1], c0[2] + h0 * axis[2])
        e1 = _sub(p, q)
        rho = _norm(e1)
        e1 = _scale(e1, 1.0 / rho)
        tv = (d[0] - _dot(d, e1) * e1[0], d[1] - _dot(d, e1) * e1[1], d[2] - _dot(d, e1) * e1[2])
        if len(carrying) == 2:
            k = _dot(tv, axis)
            tv = (tv[0] - k * axis[0], tv[1] - k * axis[1], tv[2] - k * axis[2])
        tv = _scale(tv, 1.0 / _norm(tv))
        # the events, each as f = alpha cos(phi) + beta sin(phi) - gamma crossing to negative:
        # first the fixed ones (floor, four walls, the carrying contacts' forces), then the spheres
        fixed_a = [e1[2], -e1[0], e1[0], -e1[1], e1[1]]
        fixed_b = [tv[2], -tv[0], tv[0], -tv[1], tv[1]]
        fixed_g = [(self.z_floor + r - q[2]) / rho, -(xl - q[0]) / rho, -(xl + q[0]) / rho,
                   -(yl - q[1]) / rho, -(yl + q[1]) / rho]
        if len(carrying) == 1:
            fixed_a.append(e1[2])
            fixed_b.append(tv[2])
            fixed_g.append(0.0)
        else:
            h1 = h0 - length                       # (q - c1) . axis
            fixed_a += [-h1 / rho * e1[2], h0 / rho * e1[2]]
            fixed_b += [-h1 / rho * tv[2], h0 / rho * tv[2]]
            fixed_g += [-axis[2], axis[2]]
        n_fixed = len(fixed_a)
        cand = self.near(q[0], q[1], rho + r + self.r_max)
        for i in carrying:
            cand = cand[cand != i]
        if len(cand):
            w = self.centres[cand]
            wx, wy, wz = q[0] - w[:, 0], q[1] - w[:, 1], q[2] - w[:, 2]
            s = self.radii[cand] + r
            alpha = np.concatenate([fixed_a, e1[0] * wx + e1[1] * wy + e1[2] * wz])
            beta = np.concatenate([fixed_b, tv[0] * wx + tv[1] * wy + tv[2] * wz])
            gamma = np.concatenate([fixed_g, (s * s - (wx * wx + wy * wy + wz * wz) - rho * rho) / (2.0 * rho)])
        else:
            alpha, beta, gamma = np.array(fixed_a), np.array(fixed_b), np.array(fixed_g)
        ts = _down_crossing(alpha, beta, gamma)
        k = int(np.argmin(ts))
        t = float(ts[k])
        if not math.isfinite(t):
            return None
        cos, sin = (1.0 - t * t) / (1.0 + t * t), 2.0 * t / (1.0 + t * t)
        point = (q[0] + rho * (cos * e1[0] + sin * tv[0]), q[1] + rho * (cos * e1[1] + sin * tv[1]),
                 q[2] + rho * (cos * e1[2] + sin * tv[2]))
        if k == 0:                              # exactly on the substrate
            return (point[0], point[1], self.z_floor + r), "floor", -1
        if k < 5:
            return point, "wall", -1
        if k < n_fixed:
            return point, "loss", carrying[k - 5]
        return point, "sphere", int(cand[k - n_fixed])


def _forces(normals):
    """The contact forces lambda with (g + sum lambda_i n_i) . n_j = 0 for every j (g = -z), by
    Cramer's rule on the Gram matrix (plain floats: the same everywhere); None if singular."""
    m = len(normals)
    if m == 0:
        return ()
    b = [n[2] for n in normals]                  # -g . n_j
    if m == 1:
        return (b[0],)
    if m == 2:
        c = _dot(normals[0], normals[1])
        det = 1.0 - c * c
        if det < 1e-14:
            return None
        return ((b[0] - c * b[1]) / det, (b[1] - c * b[0]) / det)
    g = [[_dot(a, bb) for bb in normals] for a in normals]

    def det3(m3):
        return (m3[0][0] * (m3[1][1] * m3[2][2] - m3[1][2] * m3[2][1])
                - m3[0][1] * (m3[1][0] * m3[2][2] - m3[1][2] * m3[2][0])
                + m3[0][2] * (m3[1][0] * m3[2][1] - m3[1][1] * m3[2][0]))

    det = det3(g)
    if abs(det) < 1e-14:
        return None
    out = []
    for col in range(3):
        mcol = [[b[i] if j == col else g[i][j] for j in range(3)] for i in range(3)]
        out.append(det3(mcol) / det)
    return tuple(out)
