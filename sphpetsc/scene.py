"""Scenes: TOML files -> validated, immutable objects.

A scene is a TOML document with the tables below; every value has a default (the paper's, SPEC
section 7), so a scene file only states what differs.  ``--set key=value`` overrides any value
by its dotted path.  Every error names the offending key path and is raised as
:class:`SceneError`, which the command line turns into one line on stderr and exit code 2.

All quantities are SI: metres, seconds, watts, kelvin.  Temperatures are rises above ambient.
"""

from __future__ import annotations

import difflib
import importlib.resources
import math
import tomllib
from dataclasses import dataclass, field, fields, make_dataclass
from pathlib import Path
from typing import Any

from .effects import effect_tables
from .errors import SceneError
from .path import LinearPath

FACES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")


# ---------------------------------------------------------------------------------------------
# The schema: section -> key -> (kind, default, check).  ``kind`` is one of
# "float", "int", "str", "bool", "vec3", "faces", "floats", "float_or_auto".
# ``check`` is None or (predicate, description) applied to the converted value.

def _positive(v):
    return v > 0


def _nonneg(v):
    return v >= 0


POSITIVE = (_positive, "must be > 0")
NONNEG = (_nonneg, "must be >= 0")


def _choice(*options):
    return (lambda v: v in options, "must be one of " + ", ".join(repr(o) for o in options))


def _range(lo, hi):
    return (lambda v: lo <= v <= hi, f"must lie in [{lo}, {hi}]")


SCHEMA: dict[str, dict[str, tuple]] = {
    "": {
        "name": ("str", "unnamed", None),
        "description": ("str", "", None),
    },
    "material": {
        "k": ("float", 0.10, POSITIVE),                  # W/(m K)
        "cp": ("float", 1.00e3, POSITIVE),               # J/(kg K)
        "rho": ("float", 1.00e3, POSITIVE),              # kg/m^3
        # Optional second material in the half x > contrast_x (conductivity-contrast scenes).
        "k_contrast": ("float", 0.0, NONNEG),             # 0 = none
        "contrast_x": ("float", 0.0, None),
    },
    "geometry": {
        "shape": ("str", "cuboid", _choice("cuboid", "hemisphere")),
        # Cuboid body, or the hemisphere's base: [Lx, Ly, Lz].
        "size": ("vec3", (1.0e-4, 1.0e-4, 5.0e-5), (lambda v: min(v) > 0, "must have three values > 0")),
        "radius": ("float", 5.0e-5, POSITIVE),            # hemisphere radius
    },
    "particles": {
        "per_side": ("int", 31, _range(1, 400)),          # particles along the shorter horizontal side
        "jitter": ("float", 0.0, _range(0.0, 0.45)),      # random displacement, fraction of dx
        "seed": ("int", 0, NONNEG),
    },
    "boundary": {
        # Faces held at T = temperature by layers of wall particles; the others are free surfaces.
        "dirichlet": ("faces", ("xmin", "xmax", "ymin", "ymax", "zmin"), None),
        "temperature": ("float", 0.0, None),
    },
    "sph": {
        # "accurate": the defaults below chosen for accuracy (METHOD_DEFAULTS); "paper": the paper's
        # plain SPH (h_ratio 2.5, no surface treatment).  Keys given explicitly win over the method.
        "method": ("str", "accurate", _choice("accurate", "paper")),
        "kernel": ("str", "wendland_c2", _choice("wendland_c2")),
        "h_ratio": ("float_or_auto", "auto", _range(1.0, 4.0)),
        "conductivity_mean": ("str", "arithmetic", _choice("arithmetic", "harmonic")),
        "surface_treatment": ("str", "auto", _choice("auto", "none", "mirror", "corrected")),
        # "fourth_order": cancel the O(h^2) kernel-smoothing error (kernels.fourth_order_F)
        "laplacian": ("str", "auto", _choice("auto", "standard", "fourth_order")),
    },
    "laser": {
        "enabled": ("bool", True, None),
        "power": ("float", 0.01, POSITIVE),               # W
        "w0": ("float", 1.0e-5, POSITIVE),                # 1/e intensity radius at the waist, m
        "alpha": ("float", 2.0e5, POSITIVE),              # absorption coefficient, 1/m
        "eta": ("float", 1.0, (lambda v: 0 < v <= 1, "must lie in (0, 1]")),
        "wavelength": ("float", 1.06e-5, POSITIVE),
        "index": ("float", 1.0, POSITIVE),                # refractive index n in zR = n pi w0^2 / lambda
        "radius": ("str", "constant", _choice("constant", "caustic")),
        "waist_depth": ("float", 0.0, None),              # waist position below the entry surface
        "direction": ("vec3", (0.0, 0.0, -1.0), (lambda v: math.hypot(*v) > 0, "must be a non-zero vector")),
        "x0": ("float", 0.0, None),                       # spot centre at t = 0
        "y0": ("float", 0.0, None),
        "velocity": ("float", 0.0, NONNEG),               # m/s along +x
        "nu": ("float", 0.0, NONNEG),                     # dimensionless speed v w0 / (4 D)
        "depth": ("str", "auto", _choice("auto", "plane", "detect")),
        # "point": the Gaussian sampled at the particles, normalised to the exact power (the
        # shape an SPH particle represents); "cell": integrated over each cell.  Both are exact
        # in total; in depth both are the cell integral.
        "deposition": ("str", "point", _choice("point", "cell")),
    },
    "surface": {
        # Marrone et al. (2010) detection (SPEC section 5) and the beam-entry depth
        "threshold": ("float", 0.75, _range(0.05, 1.0)),    # lambda below which a particle is a candidate
        "scan_factor": ("float", 1.33, _range(0.5, 3.0)),   # H = scan_factor * dx
        "scan_angle_deg": ("float", 45.0, _range(5.0, 89.0)),
        # Lateral reach of the entry-surface fit, in dx.  The paper used 3 dx with a plain IDW mean;
        # the quadratic fit used here needs a wider footprint to average the lattice's staircase:
        # max |depth error| near the hemisphere's axis 0.29 / 0.13 dx at 3 / 6 dx (37 per side).
        "idw_radius": ("float", 6.0, _range(1.0, 20.0)),
    },
    "run": {
        "dt": ("float_or_auto", 5.0e-7, POSITIVE),
        "end_tau": ("float", 4.0, POSITIVE),              # tau = 4 D t / w0^2
        "output_every_tau": ("float", 0.2, POSITIVE),
        "ts_type": ("str", "euler", None),                # PETSc -ts_type overrides
    },
}


def _suggest(key: str, options) -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _convert(path: str, kind: str, value: Any):
    def bad(expected):
        return SceneError(f"{path}: expected {expected}, got {value!r}")

    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        value = float(value)
        if not math.isfinite(value):
            raise bad("a finite number")
        return value
    if kind == "float_or_auto":
        if value == "auto":
            return "auto"
        return _convert(path, "float", value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise bad("an integer")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if kind == "vec3":
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise bad("a list of three numbers")
        return tuple(_convert(f"{path}[{i}]", "float", v) for i, v in enumerate(value))
    if kind == "faces":
        if not isinstance(value, (list, tuple)):
            raise bad("a list of face names")
        out = []
        for v in value:
            if v not in FACES:
                raise SceneError(f"{path}: unknown face {v!r}{_suggest(str(v), FACES)}; faces are "
                                 + ", ".join(FACES))
            if v not in out:
                out.append(v)
        return tuple(out)
    raise AssertionError(kind)


# ---------------------------------------------------------------------------------------------
# The immutable scene.

@dataclass(frozen=True)
class Material:
    k: float
    cp: float
    rho: float
    k_contrast: float
    contrast_x: float

    @property
    def diffusivity(self) -> float:
        return self.k / (self.rho * self.cp)


@dataclass(frozen=True)
class Geometry:
    shape: str
    size: tuple
    radius: float


@dataclass(frozen=True)
class Particles:
    per_side: int
    jitter: float
    seed: int


@dataclass(frozen=True)
class Boundary:
    dirichlet: tuple
    temperature: float


@dataclass(frozen=True)
class SPH:
    method: str
    kernel: str
    h_ratio: float
    conductivity_mean: str
    surface_treatment: str
    laplacian: str


@dataclass(frozen=True)
class Laser:
    enabled: bool
    power: float
    w0: float
    alpha: float
    eta: float
    wavelength: float
    index: float
    radius: str
    waist_depth: float
    direction: tuple
    x0: float
    y0: float
    velocity: float
    nu: float
    depth: str
    deposition: str

    @property
    def rayleigh_length(self) -> float:
        return self.index * math.pi * self.w0 ** 2 / self.wavelength

    @property
    def absorbed_fraction_power(self) -> float:
        return self.eta * self.power


@dataclass(frozen=True)
class Surface:
    threshold: float
    scan_factor: float
    scan_angle_deg: float
    idw_radius: float


@dataclass(frozen=True)
class Run:
    dt: Any
    end_tau: float
    output_every_tau: float
    ts_type: str


@dataclass(frozen=True)
class Scene:
    name: str
    description: str
    material: Material
    geometry: Geometry
    particles: Particles
    boundary: Boundary
    sph: SPH
    laser: Laser
    surface: Surface
    run: Run
    source: str = ""          # where the scene came from (file path or case name)
    tables: dict = field(default_factory=dict)   # the effects' own tables (effects/), by name

    def __getattr__(self, name):
        """An effect's table reads like a core one: scene.<table>.<key>."""
        tables = self.__dict__.get("tables", {})
        if name in tables:
            return tables[name]
        raise AttributeError(f"Scene has no table {name!r}")

    # --- derived quantities -------------------------------------------------------------
    @property
    def dx(self) -> float:
        """Particle spacing: the shorter horizontal side of the cuboid (or base) over per_side."""
        return min(self.geometry.size[0], self.geometry.size[1]) / self.particles.per_side

    @property
    def lattice_shape(self) -> tuple:
        """Cells (= particles) along x, y, z of the cuboid or of the hemisphere's base."""
        dx = self.dx
        size = self.geometry.size
        return (max(1, round(size[0] / dx)), max(1, round(size[1] / dx)),
                max(1, math.ceil(size[2] / dx - 1e-6)))

    @property
    def body_size(self) -> tuple:
        """The cuboid (or base) as the particle cells tile it: [Lx, Ly, Lz] in m.  Lz is rounded
        up to whole cells (the paper's 31 x 31 x 16 for 5e-5 m), so it can exceed geometry.size."""
        return tuple(n * self.dx for n in self.lattice_shape)

    @property
    def h(self) -> float:
        return self.sph.h_ratio * self.dx

    @property
    def length_scale(self) -> float:
        """w0: the length in tau = 4 D t / w0^2 (also used without a laser)."""
        return self.laser.w0

    def time_of_tau(self, tau):
        return tau * self.length_scale ** 2 / (4.0 * self.material.diffusivity)

    def tau_of_time(self, t):
        return 4.0 * self.material.diffusivity * t / self.length_scale ** 2

    @property
    def velocity(self) -> float:
        """Spot speed along +x in m/s (from laser.velocity or laser.nu)."""
        if self.laser.nu > 0:
            return self.laser.nu * 4.0 * self.material.diffusivity / self.laser.w0
        return self.laser.velocity

    @property
    def path(self):
        """The spot's path (path.LinearPath): its centre at any time."""
        return LinearPath(self.laser.x0, self.laser.y0, self.velocity)

    @property
    def end_time(self) -> float:
        return self.time_of_tau(self.run.end_tau)

    @property
    def output_taus(self) -> tuple:
        """Every output_every_tau up to end_tau, and end_tau itself (an interval longer than the
        run gives one output, at its end)."""
        n = int(math.floor(self.run.end_tau / self.run.output_every_tau + 1e-9))
        taus = [round((i + 1) * self.run.output_every_tau, 12) for i in range(n)]
        if not taus or abs(taus[-1] - self.run.end_tau) > 1e-9 * self.run.end_tau:
            taus.append(self.run.end_tau)
        return tuple(taus)

    @property
    def has_laser(self) -> bool:
        return self.laser.enabled

    def to_dict(self) -> dict:
        out = {"name": self.name, "description": self.description}
        for section in SCHEMA:
            if section:
                obj = getattr(self, section)
                out[section] = {f.name: (list(v) if isinstance(v := getattr(obj, f.name), tuple) else v)
                                for f in fields(obj)}
        return out


SECTION_TYPES = {"material": Material, "geometry": Geometry, "particles": Particles,
                 "boundary": Boundary, "sph": SPH, "laser": Laser, "surface": Surface, "run": Run}
# The effects' tables join the schema: an effect brings its own keys (effects/base.py).
for _table, _spec in effect_tables().items():
    if _table in SCHEMA:
        raise RuntimeError(f"effect table {_table!r} clashes with a scene table")
    SCHEMA[_table] = _spec
EXTENSION_TYPES = {t: make_dataclass(t.title().replace("_", ""), list(spec), frozen=True)
                   for t, spec in effect_tables().items()}


# ---------------------------------------------------------------------------------------------
# Loading.

def builtin_cases() -> dict[str, Path]:
    """The scenes of the top-level cases/ folder, installed as the package sphpetsc.cases."""
    folder = importlib.resources.files("sphpetsc.cases")
    return {Path(p.name).stem: Path(str(p)) for p in sorted(folder.iterdir(), key=lambda p: p.name)
            if p.name.endswith(".toml")}


def resolve_case(case: str) -> Path:
    """A built-in case name or a path to a TOML file."""
    cases = builtin_cases()
    if case in cases:
        return cases[case]
    p = Path(case)
    if p.suffix == ".toml" or p.exists() or "/" in case:
        if not p.is_file():
            raise SceneError(f"scene file {case!r} does not exist or is not a file")
        return p
    raise SceneError(f"unknown case {case!r}{_suggest(case, cases)}; "
                     f"built-in cases: {', '.join(cases)} (or give a .toml path)")


def parse_override(text: str) -> tuple[str, Any]:
    """'sph.h_ratio=1.5' -> ('sph.h_ratio', 1.5); the value is read as a TOML value,
    falling back to a plain string."""
    if "=" not in text:
        raise SceneError(f"--set {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise SceneError(f"--set {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def _apply_override(doc: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    if len(parts) == 1:
        section, name = "", parts[0]
    elif len(parts) == 2:
        section, name = parts
    else:
        raise SceneError(f"--set {key}: keys have the form section.key")
    if section not in SCHEMA:
        raise SceneError(f"--set {key}: unknown section {section!r}{_suggest(section, SCHEMA)}")
    if name not in SCHEMA[section]:
        raise SceneError(f"--set {key}: unknown key{_suggest(name, SCHEMA[section])}")
    target = doc.setdefault(section, {}) if section else doc
    if not isinstance(target, dict):
        raise SceneError(f"{section}: expected a table")
    target[name] = value


# The defaults of sph.method = "accurate", measured on every built-in case (benchmarks/results/
# defaults.md, python -m benchmarks.accuracy.defaults): h_ratio 1.5 (a fifth of h 2.5's neighbours,
# and more accurate), the surface treatment that makes the Laplacian consistent at the free surface
# (mirror ghosts on a declared flat body, tangent-plane ghosts on a detected curved one), and the
# fourth-order Laplacian on the cuboids (3.2 -> 1.15 % at 31 per side; its undershoot, the price of
# its negative weights, stays below 1.1e-11 of max T on every built-in case) but not on the
# hemisphere, where the beam centre against the FEM reference goes from +2.3 % to -3.1 %.
# "paper": the paper's plain SPH.
METHOD_DEFAULTS = {
    "paper": {"cuboid": (2.5, "none", "standard"), "hemisphere": (2.5, "none", "standard")},
    "accurate": {"cuboid": (1.5, "mirror", "fourth_order"), "hemisphere": (1.5, "corrected", "standard")},
}


def resolve_method(sph: dict, shape: str) -> dict:
    """Replace the "auto" values of h_ratio, surface_treatment and laplacian by sph.method's choice
    for this body; explicit values stay."""
    h_ratio, treatment, laplacian = METHOD_DEFAULTS[sph["method"]][shape]
    chosen = {"h_ratio": h_ratio, "surface_treatment": treatment, "laplacian": laplacian}
    return {k: (chosen[k] if v == "auto" and k in chosen else v) for k, v in sph.items()}


def scene_from_dict(doc: dict, source: str = "") -> Scene:
    values: dict[str, dict[str, Any]] = {s: {} for s in SCHEMA}
    for key, value in doc.items():
        if isinstance(value, dict):
            if key not in SCHEMA or key == "":
                raise SceneError(f"[{key}]: unknown table{_suggest(key, [s for s in SCHEMA if s])}")
            for sub, v in value.items():
                if sub not in SCHEMA[key]:
                    raise SceneError(f"{key}.{sub}: unknown key{_suggest(sub, SCHEMA[key])}")
                values[key][sub] = v
        else:
            if key not in SCHEMA[""]:
                options = list(SCHEMA[""]) + [s for s in SCHEMA if s]
                raise SceneError(f"{key}: unknown key{_suggest(key, options)}")
            values[""][key] = value
    if "laser" not in doc:
        values["laser"].setdefault("enabled", False)

    converted: dict[str, dict[str, Any]] = {}
    for section, spec in SCHEMA.items():
        converted[section] = {}
        for name, (kind, default, check) in spec.items():
            path = f"{section}.{name}" if section else name
            if name in values[section]:
                v = _convert(path, kind, values[section][name])
            else:
                v = default
            if check is not None and v != "auto":
                pred, what = check
                if not pred(v):
                    raise SceneError(f"{path}: {what}, got {v!r}")
            converted[section][name] = v

    converted["sph"] = resolve_method(converted["sph"], converted["geometry"]["shape"])
    sections = {s: SECTION_TYPES[s](**converted[s]) for s in SECTION_TYPES}
    tables = {t: EXTENSION_TYPES[t](**converted[t]) for t in EXTENSION_TYPES}
    scene = Scene(name=converted[""]["name"], description=converted[""]["description"],
                  source=source, tables=tables, **sections)
    _check_consistency(scene)
    return scene


def _check_consistency(scene: Scene) -> None:
    g, las = scene.geometry, scene.laser
    dx = scene.dx
    nx, ny, nz = scene.lattice_shape
    if g.size[2] < 0.5 * dx:
        raise SceneError(f"geometry.size: with particles.per_side = {scene.particles.per_side} the body is less than one "
                         f"particle thick (dx = {dx:.3g} m)")
    if nx * ny * nz > 5_000_000:
        raise SceneError(f"particles.per_side: {scene.particles.per_side} gives {nx * ny * nz} particles, more than the "
                         "5,000,000 this solver accepts")
    if g.shape == "hemisphere":
        if 2 * g.radius > min(g.size[0], g.size[1]) * (1 + 1e-9):
            raise SceneError(f"geometry.radius: the hemisphere (diameter {2 * g.radius:.3g} m) does not "
                             f"fit on the base {g.size[0]:.3g} x {g.size[1]:.3g} m")
        if g.radius < 2 * dx:
            raise SceneError(f"geometry.radius: {g.radius:.3g} m is less than two particle spacings")
    if las.velocity > 0 and las.nu > 0:
        raise SceneError("laser.nu: give either laser.velocity or laser.nu, not both")
    if las.enabled:
        d = las.direction
        if g.shape == "cuboid" and las.depth != "detect" and not (d[0] == 0 and d[1] == 0 and d[2] < 0):
            raise SceneError("laser.direction: a beam not along -z needs laser.depth = \"detect\"")
        for key, pos, half in (("x0", las.x0, g.size[0] / 2), ("y0", las.y0, g.size[1] / 2)):
            if abs(pos) > half + 2 * las.w0:
                raise SceneError(f"laser.{key}: the spot at {pos:.3g} m misses the body "
                                 f"(half-width {half:.3g} m)")
        travel = scene.velocity * scene.end_time
        if las.x0 + travel > g.size[0] / 2 + 2 * las.w0:
            raise SceneError(f"laser.velocity: the spot travels {travel:.3g} m and leaves the body "
                             f"(half-length {g.size[0] / 2:.3g} m) before run.end_tau")
        if las.depth == "plane" and g.shape != "cuboid":
            raise SceneError("laser.depth: \"plane\" needs a flat top (geometry.shape = \"cuboid\"); "
                             "use \"detect\" or \"auto\"")
    if "zmax" in scene.boundary.dirichlet and las.enabled:
        raise SceneError("boundary.dirichlet: the laser enters through zmax, which cannot be a wall")


def load_scene(case: str, overrides=()) -> Scene:
    """Load a built-in case or TOML path and apply ``key=value`` overrides (strings or pairs)."""
    path = resolve_case(case)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SceneError(f"scene file {str(path)!r} cannot be read: {exc.strerror}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene file {str(path)!r} is not valid TOML: {exc}") from None
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        _apply_override(doc, key, value)
    doc.setdefault("name", path.stem)
    return scene_from_dict(doc, source=str(path))
