"""Scenes: TOML files -> validated, immutable objects.

A scene is a TOML document with the tables below; every value has a default (the paper's, SPEC
section 7), so a scene file only states what differs.  ``--set key=value`` overrides any value
by its dotted path.  Every error names the offending key path and is raised as
:class:`SceneError`, which the command line turns into one line on stderr and exit code 2.

All quantities are SI: metres, seconds, watts, kelvin.  Temperatures are rises above ambient.
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib

import numpy as np
from dataclasses import dataclass, field, fields, make_dataclass
from pathlib import Path
from typing import Any

from .effects import effect_tables
from .materials import material_from_table
from .errors import SceneError
from .beam_paths import beam_path, linear_velocity, resolve_file
from .beam_paths import suggest as _suggest
from .path import ScanPath
from .powder import POWDER_KEYS, make_packing
from .raster import RASTER_KEYS

FACES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")


# ---------------------------------------------------------------------------------------------
# The schema: section -> key -> (kind, default, check).  ``kind`` is one of
# "float", "int", "str", "bool", "vec3", "faces", "floats", "float_or_auto", "points" (a list of
# [x, y, z]).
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


# laser.dimensions_are -> dimension / sigma of the volumetric Gaussian (laser.shape = "gaussian";
# the definitions and where they come from are beside laser.dimensions in SCHEMA)
SOURCE_DIMENSIONS = {"1/e^2": 2.0, "2sigma": 2.0, "D4sigma": 4.0, "sqrt6sigma": math.sqrt(6.0),
                     "1/e": math.sqrt(2.0), "sigma": 1.0, "FWHM": 2.0 * math.sqrt(2.0 * math.log(2.0))}


SCHEMA: dict[str, dict[str, tuple]] = {
    "": {
        "name": ("str", "unnamed", None),
        "description": ("str", "", None),
    },
    # Read by materials.material_from_table (the keys listed here are for --set and the messages):
    # k and cp (and *_liquid, *_powder) are a number, {table = [[T, v], ...]} or {polynomial = [c0,
    # c1, ...]} of the absolute temperature; name picks a library material (material_library.toml)
    # whose values the given keys override; solidus, liquidus (K) and latent_heat (J/kg) for melting.
    "material": {
        "name": ("str", "", None),
        "k": ("curve", 0.10, None),                      # W/(m K)
        "cp": ("curve", 1.00e3, None),                   # J/(kg K)
        "rho": ("float", 1.00e3, POSITIVE),              # kg/m^3
        "k_liquid": ("curve", None, None),
        "cp_liquid": ("curve", None, None),
        "k_powder": ("curve", None, None),
        "cp_powder": ("curve", None, None),
        "solidus": ("float", None, None),
        "liquidus": ("float", None, None),
        "latent_heat": ("float", 0.0, None),
        "T_max": ("float", None, None),
        # Optional second material in the half x > contrast_x (conductivity-contrast scenes).
        "k_contrast": ("float", 0.0, NONNEG),             # 0 = none
        "contrast_x": ("float", 0.0, None),
        # The initial and reference temperature, K.  The solver's temperature is the rise above it
        # (every temperature key here is a rise, except where a key says "absolute"); materials whose
        # properties depend on T and radiation use T0 + rise.
        "T0": ("float", 300.0, POSITIVE),
    },
    "geometry": {
        "shape": ("str", "cuboid", _choice("cuboid", "hemisphere", "powder_layer")),
        # Cuboid body, or the hemisphere's base, or the powder layer's substrate: [Lx, Ly, Lz].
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
        # one temperature per face of `dirichlet`, in its order (empty: every face at `temperature`);
        # a wall cell beyond several held faces (an edge, a corner) takes their mean
        "temperatures": ("floats", (), None),
        # "held": every wall particle holds its face's temperature (the paper's walls; the effective
        # wall sits about half a cell off the face, an O(dx) error in the wall flux);
        # "antisymmetric": a wall particle beyond one face takes 2 T_face - T of its mirror image in
        # the body (the classic odd ghost: a linear profile is exact, second order), edge and corner
        # walls held.  Cuboids only.
        "walls": ("str", "held", _choice("held", "antisymmetric")),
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
        # "cut": a pair of particles whose segment leaves the body (across the gap between two powder
        # spheres) does not conduct; "keep": every pair within 2h does; "auto": cut on the powder layer
        # (the only body with gaps), keep elsewhere
        "gap_pairs": ("str", "auto", _choice("auto", "cut", "keep")),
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
        # A scan-path file (relative to the scene file, else to the working directory) and its
        # dialect (scanpath_files.py); instead of x0/y0/velocity.  A [scan] table is the other way.
        "path": ("str", "", None),
        "path_format": ("str", "", None),
        # the beam-entry depth: "plane" (a declared flat top), "detect" (from the detected surface),
        # "column" (the powder layer: solid cells above along the lattice column); "auto" picks
        "depth": ("str", "auto", _choice("auto", "plane", "detect", "column")),
        # "point": the Gaussian sampled at the particles, normalised to the exact power (the
        # shape an SPH particle represents); "cell": integrated over each cell.  Both are exact
        # in total; in depth both are the cell integral.
        "deposition": ("str", "point", _choice("point", "cell")),
        # The source's shape.  "beer_lambert" (SPEC 2): exp(-r^2/w0^2) across the beam times
        # alpha exp(-alpha d) along it.  "gaussian": the volumetric Gaussian of AdditiveFOAM
        # (superGaussian with k = 2) and 3DThesis, a half-Gaussian in the depth d below the entry
        # surface (plane/detect/column, as Beer-Lambert's):
        #     Q = eta P 2 / ((2 pi)^(3/2) sx sy sz) exp(-x^2/(2 sx^2) - y^2/(2 sy^2) - d^2/(2 sz^2)),
        # (x, y) from the spot centre, which integrates to eta P over the half-space d > 0; the body
        # receives eta P times the share of it inside the body.  With "gaussian" laser.alpha is
        # unused, laser.radius must be "constant", and laser.w0 is not given: it is derived, the
        # wider lateral 1/e radius sqrt(2) max(sx, sy) (the time unit w0^2/4D and every "w0"-sized
        # region: output radii, FEM mesh plateau); the time quadrature of the spot's motion uses the
        # narrower one.  A w0 equal to the derived value (a scene written back from summary.json)
        # is accepted; any other is refused.
        "shape": ("str", "beer_lambert", _choice("beer_lambert", "gaussian")),
        # "gaussian" only: [a_x, a_y, c] (m), lateral along x and y and the depth, each a multiple
        # of its sigma as laser.dimensions_are says (required with dimensions).  The definitions
        # (SOURCE_DIMENSIONS: dimension / sigma), read from the peers' code:
        #   "1/e^2"     2       where the intensity is e^-2 of the peak.  AdditiveFOAM's
        #                       "dimensions" (superGaussianCoeffs, k = 2): weight(d) =
        #                       exp(-|d/s|^k), s = dimensions / 2^(1/k), so exp(-2 (x/a)^2 ...),
        #                       depth the same from the beam's z (the top) with |d|, normalised by
        #                       V0 = (2/3) pi sx sy sz Gamma(1 + 3/k), the half-space volume
        #                       (ORNL/AdditiveFOAM 3894f79d79dbbaf6fd2e8b52950bc5a6e590b5db,
        #                       applications/solvers/additiveFoam/movingHeatSource/heatSourceModels/
        #                       superGaussian/superGaussian.C; its qDot() in heatSourceModel/
        #                       heatSourceModel.C renormalises to the sampled weights when they are
        #                       within 5 % of V0, i.e. puts all of eta P into the mesh; here the body
        #                       gets the share inside it, exactly).  AMB2018-02-B:
        #                       tutorials/AMB2018-02-B/constant/heatSourceDict,
        #                       dimensions (85.0e-6 85.0e-6 30e-6): sx = sy = 42.5 um, sz = 15 um
        #   "2sigma"    2       the same numbers (a Gaussian's 1/e^2 radius is 2 sigma)
        #   "D4sigma"   4       ISO 11146 second-moment diameter D4sigma = 4 sigma: a full width, so
        #                       twice the 1/e^2 radius (AMB2018-02-B's 85 um radius is a D4sigma of
        #                       170 um); the depth value likewise 4 sz
        #   "sqrt6sigma" sqrt 6 3DThesis's Beam.txt Width_X, Width_Y, Depth_Z (ax, ay, az): the
        #                       kernel exp(-3 (dx^2/phix + dy^2/phiy + dz^2/phiz)), phi = a^2 +
        #                       12 D tau (src/Grid.cpp Calc_T, src/Calc.cpp), i.e. Goldak's
        #                       semi-axes where Q is e^-3 of its peak: a = sqrt(6) sigma, with
        #                       beta = (3/pi)^(3/2) q and q = 2 P eff (src/Init.cpp SetBeamPower: the
        #                       factor 2 is the half-space, as here) (ORNL-MDF/3DThesis
        #                       34a9a7d515003e0e5f6fdb9dcd2cc5804ae82fe2).  AMB2018-02-B's source
        #                       in 3DThesis terms: 104.1 x 104.1 x 36.7 um
        #   "1/e"       sqrt 2  where the intensity is 1/e of the peak: this project's laser.w0 (with
        #                       [w0, w0, c] a scene's own laser.w0 may stay: it is the derived one)
        #   "sigma"     1       the standard deviations themselves
        #   "FWHM"      2 sqrt(2 ln 2)  the full width at half maximum (a diameter)
        "dimensions": ("floats", (), (lambda v: len(v) in (0, 3) and all(a > 0 for a in v),
                                      "must be three lengths [a_x, a_y, c] > 0 (m)")),
        "dimensions_are": ("str", "", (lambda v: v == "" or v in SOURCE_DIMENSIONS,
                                       "must be one of " + ", ".join(repr(o) for o in SOURCE_DIMENSIONS))),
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
    # A raster scan (raster.py) for the laser, instead of a path file or x0/y0/velocity.
    "scan": RASTER_KEYS,
    # The spheres of geometry.shape = "powder_layer" (powder.py).
    "powder": POWDER_KEYS,
    # Process outputs (observers.HotRegion, observers.ProbeHistories; process_outputs.py).
    "output": {
        # the hot region (the melt pool at the liquidus) above this temperature rise at each output
        # time, K; 0 = none
        "threshold": ("float", 0.0, NONNEG),
        # probe points [[x, y, z], ...] (m, scene frame) whose T is recorded at every step, and/or
        # a line of line_points points from line_start to line_end
        "probes": ("points", (), None),
        "line_start": ("vec3", (0.0, 0.0, 0.0), None),
        "line_end": ("vec3", (0.0, 0.0, 0.0), None),
        "line_points": ("int", 0, _range(0, 10000)),
    },
    "run": {
        "dt": ("float_or_auto", 5.0e-7, POSITIVE),
        # The run's end and output interval, in tau = 4 D t / w0^2 or in seconds (the *_time keys
        # win).  "auto": tau 4, or the end of the scan path when the laser follows one (a longer
        # end_time cools down after it); outputs every tau 0.2.
        "end_tau": ("float_or_auto", "auto", POSITIVE),
        "end_time": ("float_or_auto", "auto", POSITIVE),  # s
        "output_every_tau": ("float_or_auto", "auto", POSITIVE),
        "output_every": ("float_or_auto", "auto", POSITIVE),   # s
        "ts_type": ("str", "euler", None),                # PETSc -ts_type overrides
        # the explicit step's product (sphpetsc/matmult.py): "auto" the compiled AVX-512 loop when
        # it builds here, else PETSc's MatMult; "native" the compiled loop (scalar without AVX-512)
        "matmult": ("str", "auto", _choice("auto", "native", "petsc")),
    },
}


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
    if kind == "floats":
        if not isinstance(value, (list, tuple)):
            raise bad("a list of numbers")
        return tuple(_convert(f"{path}[{i}]", "float", v) for i, v in enumerate(value))
    if kind == "points":
        if not isinstance(value, (list, tuple)):
            raise bad("a list of [x, y, z] points")
        return tuple(_convert(f"{path}[{i}]", "vec3", v) for i, v in enumerate(value))
    if kind == "curve":            # checked by materials.Curve.from_spec
        return value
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
    """The constant properties every part of the solver uses (for a temperature-dependent material
    their values at T0: the time unit tau, the lattice's heat capacity), and the full model."""
    k: float
    cp: float
    rho: float
    k_contrast: float
    contrast_x: float
    T0: float
    model: Any = field(default=None, repr=False, compare=False)   # materials.MaterialModel
    given: Any = field(default=None, repr=False, compare=False)   # the [material] table as given

    @property
    def nonlinear(self) -> bool:
        """k(T), cp(T) or melting: the enthalpy state (material_state.py) instead of T."""
        return self.model is not None and not self.model.constant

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
    temperatures: tuple
    walls: str

    def face_temperature(self, face: str) -> float:
        if self.temperatures:
            return float(self.temperatures[self.dirichlet.index(face)])
        return self.temperature

    @property
    def uniform(self) -> bool:
        """Every held face at boundary.temperature."""
        return all(self.face_temperature(f) == self.temperature for f in self.dirichlet)


@dataclass(frozen=True)
class SPH:
    method: str
    kernel: str
    h_ratio: float
    conductivity_mean: str
    surface_treatment: str
    laplacian: str
    gap_pairs: str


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
    path: str
    path_format: str
    shape: str = "beer_lambert"
    dimensions: tuple = ()
    dimensions_are: str = ""

    @property
    def sigmas(self) -> tuple:
        """(sigma_x, sigma_y, sigma_z) [m] of the volumetric Gaussian (shape = "gaussian"): the
        dimensions divided by their definition's factor (SOURCE_DIMENSIONS)."""
        factor = SOURCE_DIMENSIONS[self.dimensions_are]
        return tuple(a / factor for a in self.dimensions)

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
class Output:
    threshold: float
    probes: tuple
    line_start: tuple
    line_end: tuple
    line_points: int

    @property
    def probe_points(self) -> tuple:
        """The probe points and the line's points, (x, y, z) each."""
        line = ()
        if self.line_points:
            s = np.linspace(0.0, 1.0, self.line_points) if self.line_points > 1 else np.zeros(1)
            a, b = np.asarray(self.line_start), np.asarray(self.line_end)
            line = tuple(tuple(float(v) for v in a + si * (b - a)) for si in s)
        return tuple(self.probes) + line


@dataclass(frozen=True)
class Run:
    dt: Any
    end_tau: float              # resolved: always a number
    end_time: Any
    output_every_tau: float     # resolved: always a number
    output_every: Any
    ts_type: str
    matmult: str = "auto"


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
    output: Output
    run: Run
    source: str = ""          # where the scene came from (file path or case name)
    tables: dict = field(default_factory=dict)   # the effects' own tables (effects/), by name
    lasers: tuple = ()        # every beam ([[laser]]); ``laser`` is the first
    paths: tuple = ()         # path.ScanPath of each beam
    scan: Any = None          # the [scan] table's values (a dict) when the scene has one
    powder: Any = None        # the [powder] table's values (a dict) for a powder layer
    packing: Any = None       # its powder.Packing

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
        """The first beam's speed along +x in m/s (from laser.velocity or laser.nu); 0 for a beam
        on a scan path (see ``path``)."""
        return linear_velocity(self.laser, self.material)

    @property
    def path(self) -> ScanPath:
        """The first beam's path (path.ScanPath): its centre and power at any time."""
        return self.paths[0]

    @property
    def scan_path(self) -> bool:
        """Whether any beam follows a scan path (a file or [scan]) rather than the straight pass."""
        return any(p.linear is None for p in self.paths)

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
        def table(obj):
            return {f.name: (list(v) if isinstance(v := getattr(obj, f.name), tuple) else v) for f in fields(obj)
                    if f.name not in ("model", "given")}
        out = {"name": self.name, "description": self.description}
        for section in SCHEMA:
            if section in ("scan", "powder"):
                values = getattr(self, section)
                if values is not None:
                    out[section] = {k: (list(v) if isinstance(v, tuple) else str(v) if isinstance(v, Path) else v)
                                    for k, v in values.items()}
            elif section == "material" and self.material.nonlinear:
                out["material"] = dict(self.material.given, name=self.material.model.name, T0=self.material.T0)
            elif section == "laser" and len(self.lasers) > 1:
                out["laser"] = [table(las) for las in self.lasers]
            elif section:
                out[section] = table(getattr(self, section))
        return out


SECTION_TYPES = {"material": Material, "geometry": Geometry, "particles": Particles,
                 "boundary": Boundary, "sph": SPH, "laser": Laser, "surface": Surface, "output": Output,
                 "run": Run}
# The effects' tables join the schema: an effect brings its own keys (effects/base.py).
CORE_TABLES = tuple(SCHEMA)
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
    """Set doc[section][name] = value; ``laser.N.key`` (N from 1) picks one beam of a [[laser]]
    array, and ``laser.key`` on an array sets it for every beam."""
    parts = key.split(".")
    beam = None
    if len(parts) == 3 and parts[0] == "laser" and parts[1].isdigit():
        beam, parts = int(parts[1]), ["laser", parts[2]]
    if len(parts) == 1:
        section, name = "", parts[0]
    elif len(parts) == 2:
        section, name = parts
    else:
        raise SceneError(f"--set {key}: keys have the form section.key (laser.N.key for beam N)")
    if section not in SCHEMA:
        raise SceneError(f"--set {key}: unknown section {section!r}{_suggest(section, SCHEMA)}")
    if name not in SCHEMA[section]:
        raise SceneError(f"--set {key}: unknown key{_suggest(name, SCHEMA[section])}")
    target = doc.setdefault(section, {}) if section else doc
    if section == "laser" and isinstance(target, list):
        if beam is not None and not 1 <= beam <= len(target):
            raise SceneError(f"--set {key}: the scene has {len(target)} beams (laser.1 .. laser.{len(target)})")
        for i, table in enumerate(target):
            if beam is None or i == beam - 1:
                table[name] = value
        return
    if beam is not None and beam != 1:
        raise SceneError(f"--set {key}: the scene has one beam (laser.1)")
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
# The powder layer: tangent-plane ghosts as the hemisphere, and the fourth-order Laplacian: beam
# centre against the FEM at tau 1 (benchmarks/results/powder_fem.md) on the seven-sphere cluster
# +6.1/+4.1/+3.9 % -> +2.5/+1.0/+2.4 % at 42/49/56 per side, on the generated bed (72) +12.2 % -> 0.0 %.
# Its undershoot is not negligible there: to tau 1 at most 1.2e-4 of max T (36 per side; 9e-7 on the
# cluster at 42-56), tested below 5e-4 (tests/test_powder.py); over long runs on a bed with gaps
# between spheres it grows to the steady state's 0.7 % (72 per side) .. 24 % (36) of max T, where
# the negative weights of pairs across a gap draw heat from a cold sphere into a hot one.
# "paper": the paper's plain SPH.
METHOD_DEFAULTS = {
    "paper": {"cuboid": (2.5, "none", "standard"), "hemisphere": (2.5, "none", "standard"),
              "powder_layer": (2.5, "none", "standard")},
    "accurate": {"cuboid": (1.5, "mirror", "fourth_order"), "hemisphere": (1.5, "corrected", "standard"),
                 "powder_layer": (1.5, "corrected", "fourth_order")},
}


def resolve_method(sph: dict, shape: str) -> dict:
    """Replace the "auto" values of h_ratio, surface_treatment and laplacian by sph.method's choice
    for this body; explicit values stay."""
    h_ratio, treatment, laplacian = METHOD_DEFAULTS[sph["method"]][shape]
    chosen = {"h_ratio": h_ratio, "surface_treatment": treatment, "laplacian": laplacian,
              "gap_pairs": "cut" if shape == "powder_layer" else "keep"}
    return {k: (chosen[k] if v == "auto" and k in chosen else v) for k, v in sph.items()}


def _convert_table(section: str, given: dict, prefix: str) -> dict:
    """A table's given values -> every key converted and checked (defaults filled in); errors
    name ``prefix.key``."""
    spec = SCHEMA[section]
    for sub in given:
        if sub not in spec:
            raise SceneError(f"{prefix}.{sub}: unknown key{_suggest(sub, spec)}" if prefix
                             else f"{sub}: unknown key{_suggest(sub, list(spec) + [s for s in SCHEMA if s])}")
    out = {}
    for name, (kind, default, check) in spec.items():
        path = f"{prefix}.{name}" if prefix else name
        v = _convert(path, kind, given[name]) if name in given else default
        if check is not None and v != "auto":
            pred, what = check
            if not pred(v):
                raise SceneError(f"{path}: {what}, got {v!r}")
        out[name] = v
    return out


def _source_shape(values: dict, given: dict, prefix: str) -> dict:
    """laser.shape, laser.dimensions, laser.dimensions_are checked together (SCHEMA["laser"]); for
    a volumetric Gaussian, w0 derived from its dimensions (the wider lateral 1/e radius)."""
    if values["shape"] != "gaussian":
        for key in ("dimensions", "dimensions_are"):
            if values[key]:
                raise SceneError(f'{prefix}.{key}: only for {prefix}.shape = "gaussian" (this beam is '
                                 f'{values["shape"]!r})')
        return values
    if not values["dimensions"]:
        raise SceneError(f'{prefix}.dimensions: required with {prefix}.shape = "gaussian": [a_x, a_y, c] in m')
    if not values["dimensions_are"]:
        raise SceneError(f"{prefix}.dimensions_are: required with {prefix}.dimensions: one of "
                         + ", ".join(repr(o) for o in SOURCE_DIMENSIONS))
    if values["radius"] != "constant":
        raise SceneError(f'{prefix}.radius: {values["radius"]!r} is for shape = "beer_lambert"; the '
                         'volumetric Gaussian has no caustic')
    factor = SOURCE_DIMENSIONS[values["dimensions_are"]]
    w0 = math.sqrt(2.0) * max(values["dimensions"][:2]) / factor
    if "w0" in given and not math.isclose(values["w0"], w0, rel_tol=1e-9):
        raise SceneError(f'{prefix}.w0: with {prefix}.shape = "gaussian" the beam\'s radius comes from '
                         f'{prefix}.dimensions (its lateral 1/e radius is {w0:.6g} m here); drop {prefix}.w0')
    return dict(values, w0=w0)


def _beam_tables(doc: dict) -> list:
    """The laser tables as given: [laser] (one beam) or [[laser]] (several), each with the
    raster of its own ``scan`` sub-table or of the top-level [scan] (one beam only)."""
    given = doc.get("laser")
    if given is None:
        beams = [{"enabled": False}]
    elif isinstance(given, dict):
        beams = [dict(given)]
    elif isinstance(given, list) and given and all(isinstance(b, dict) for b in given):
        beams = [dict(b) for b in given]
    else:
        raise SceneError("laser: expected a [laser] table or a [[laser]] array of tables")
    top_scan = doc.get("scan")
    if top_scan is not None and not isinstance(top_scan, dict):
        raise SceneError("scan: expected a table")
    if top_scan is not None:
        if len(beams) > 1:
            raise SceneError("scan: with several [[laser]] beams give each its own [laser.scan] table")
        if "scan" in beams[0]:
            raise SceneError("scan: given both as [scan] and [laser.scan]")
        beams[0]["scan"] = top_scan
    return beams


def _packing(values: dict, geometry: dict, source: str):
    """The powder layer's spheres: generated, read from powder.file (relative to the scene file,
    else to the working directory) or the seven-sphere cluster."""
    values = dict(values)
    if values.get("packing") == "file":
        if not values.get("file"):
            raise SceneError("powder.file: required with powder.packing = \"file\"")
        values["file"] = resolve_file(values["file"], source, "powder.file")
    return make_packing(values, geometry["size"])


def _material(given: dict) -> Material:
    """The [material] table -> its model (materials.material_from_table checks every key) and the
    constant view of it at T0."""
    model = material_from_table(dict(given), "material")
    T0 = model.T0
    contrast = {k: _convert(f"material.{k}", "float", given[k]) for k in ("k_contrast", "contrast_x") if k in given}
    k_contrast = contrast.get("k_contrast", 0.0)
    if k_contrast < 0:
        raise SceneError(f"material.k_contrast: must be >= 0, got {k_contrast!r}")
    if k_contrast > 0 and not model.constant:
        raise SceneError("material.k_contrast: a second material is for constant properties only")
    if model.k_powder is not None or model.cp_powder is not None:
        # the model evaluates the powder curves; the solver has no per-particle phase state yet
        raise SceneError("material.k_powder: the powder phase is not simulated yet (a powder bed is resolved "
                         "spheres of the solid: give k and cp only)")
    return Material(k=float(model.k(np.array([T0]))[0]), cp=float(model.cp(np.array([T0]))[0]), rho=model.rho,
                    k_contrast=k_contrast, contrast_x=contrast.get("contrast_x", 0.0), T0=T0, model=model,
                    given=dict(given))


def _resolve_times(run: dict, material: Material, w0: float, paths_end: float | None) -> dict:
    """end_tau and output_every_tau as numbers, from the seconds keys, the path's end or the
    defaults (see SCHEMA["run"])."""
    unit = w0 ** 2 / (4.0 * material.diffusivity)        # seconds per tau
    out = dict(run)
    if run["end_time"] != "auto":
        out["end_tau"] = run["end_time"] / unit
    elif run["end_tau"] == "auto":
        out["end_tau"] = paths_end / unit if paths_end else 4.0
    if run["output_every"] != "auto":
        out["output_every_tau"] = run["output_every"] / unit
    elif run["output_every_tau"] == "auto":
        out["output_every_tau"] = 0.2
    return out


def scene_from_dict(doc: dict, source: str = "") -> Scene:
    given: dict[str, dict[str, Any]] = {s: {} for s in SCHEMA}
    for key, value in doc.items():
        if key in ("laser", "scan"):
            continue
        if isinstance(value, dict):
            if key not in SCHEMA or key == "":
                raise SceneError(f"[{key}]: unknown table{_suggest(key, [s for s in SCHEMA if s])}")
            given[key] = value
        else:
            if key not in SCHEMA[""]:
                options = list(SCHEMA[""]) + [s for s in SCHEMA if s]
                raise SceneError(f"{key}: unknown key{_suggest(key, options)}")
            given[""][key] = value

    converted = {s: _convert_table(s, given[s], s) for s in SCHEMA if s not in ("laser", "scan", "material")}
    packing = None
    if converted["geometry"]["shape"] == "powder_layer":
        packing = _packing(converted["powder"], converted["geometry"], source)
    elif given["powder"]:
        raise SceneError("[powder]: only for geometry.shape = \"powder_layer\"")
    beams = _beam_tables(doc)
    several = len(beams) > 1
    lasers, rasters = [], []
    for i, table in enumerate(beams):
        prefix = f"laser[{i + 1}]" if several else "laser"
        raster = table.pop("scan", None)
        if raster is not None and not isinstance(raster, dict):
            raise SceneError(f"{prefix}.scan: expected a table")
        lasers.append(Laser(**_source_shape(_convert_table("laser", table, prefix), table, prefix)))
        rasters.append(None if raster is None else _convert_table("scan", raster, "scan" if not several
                                                                  else f"{prefix}.scan"))
    converted["sph"] = resolve_method(converted["sph"], converted["geometry"]["shape"])
    material = _material(given["material"])
    w0 = lasers[0].w0
    # the scan paths first (they may set the run's end), then the straight passes (they last the run)
    prefixes = [f"laser[{i + 1}]" if several else "laser" for i in range(len(lasers))]
    scanned = {i: beam_path(las, r, prefixes[i], material, 0.0, source)
               for i, (las, r) in enumerate(zip(lasers, rasters)) if r is not None or las.path}
    run = _resolve_times(converted["run"], material, w0, max((p.t_end for p in scanned.values()), default=None))
    end_time = run["end_tau"] * w0 ** 2 / (4.0 * material.diffusivity)
    paths = tuple(scanned[i] if i in scanned else beam_path(las, None, prefixes[i], material, end_time, source)
                  for i, las in enumerate(lasers))
    converted["run"] = run
    sections = {s: SECTION_TYPES[s](**converted[s]) for s in SECTION_TYPES if s not in ("laser", "material")}
    tables = {t: EXTENSION_TYPES[t](**converted[t]) for t in EXTENSION_TYPES}
    scene = Scene(name=converted[""]["name"], description=converted[""]["description"],
                  source=source, tables=tables, material=material, laser=lasers[0], lasers=tuple(lasers),
                  paths=paths, scan=rasters[0] if not several else None,
                  powder=converted["powder"] if packing is not None else None, packing=packing, **sections)
    _check_consistency(scene)
    return scene


# Rows are numbered with PETSc's 32-bit PetscInt; a rank's stored entries (about 80 per row at
# h_ratio 1.5) must stay below 2^31 as well, which petsc_operator checks per rank.
MAX_PARTICLES = 2**31 - 1


def _check_consistency(scene: Scene) -> None:
    g = scene.geometry
    dx = scene.dx
    nx, ny, nz = scene.lattice_shape
    if g.size[2] < 0.5 * dx:
        raise SceneError(f"geometry.size: with particles.per_side = {scene.particles.per_side} the body is less than one "
                         f"particle thick (dx = {dx:.3g} m)")
    if nx * ny * nz > MAX_PARTICLES:
        raise SceneError(f"particles.per_side: {scene.particles.per_side} gives {nx * ny * nz} particles, more than the "
                         f"{MAX_PARTICLES:,} this solver accepts (PETSc's 32-bit indices; each rank holds its share)")
    if g.shape == "hemisphere":
        if 2 * g.radius > min(g.size[0], g.size[1]) * (1 + 1e-9):
            raise SceneError(f"geometry.radius: the hemisphere (diameter {2 * g.radius:.3g} m) does not "
                             f"fit on the base {g.size[0]:.3g} x {g.size[1]:.3g} m")
        if g.radius < 2 * dx:
            raise SceneError(f"geometry.radius: {g.radius:.3g} m is less than two particle spacings")
    several = len(scene.lasers) > 1
    enabled = [las for las in scene.lasers if las.enabled]
    if several and len(enabled) != len(scene.lasers):
        raise SceneError("laser.enabled: every beam of a [[laser]] array must be enabled (drop the others)")
    for i, las in enumerate(enabled):
        key = f"laser[{i + 1}]" if several else "laser"
        if las.velocity > 0 and las.nu > 0:
            raise SceneError(f"{key}.nu: give either laser.velocity or laser.nu, not both")
        d = las.direction
        if g.shape == "cuboid" and las.depth != "detect" and not (d[0] == 0 and d[1] == 0 and d[2] < 0):
            raise SceneError(f"{key}.direction: a beam not along -z needs laser.depth = \"detect\"")
        if las.depth == "plane" and g.shape != "cuboid":
            raise SceneError(f"{key}.depth: \"plane\" needs a flat top (geometry.shape = \"cuboid\"); "
                             "use \"detect\" or \"auto\"")
        if several and las.depth != scene.laser.depth:
            raise SceneError(f"{key}.depth: every beam must use the same entry depth ({scene.laser.depth!r})")
        if several and las.direction != scene.laser.direction:
            raise SceneError(f"{key}.direction: every beam must share the first beam's direction")
    if g.shape == "powder_layer" and scene.has_laser:
        las = scene.laser
        if las.depth in ("plane",):
            raise SceneError("laser.depth: \"plane\" needs a flat top; a powder layer uses \"column\" (or \"auto\")")
        if las.depth in ("auto", "column") and not (las.direction[0] == 0 and las.direction[1] == 0
                                                      and las.direction[2] < 0):
            raise SceneError("laser.direction: the powder layer's beam columns are vertical: a beam along -z, "
                             "or laser.depth = \"detect\"")
    if g.shape != "powder_layer" and scene.laser.depth == "column":
        raise SceneError("laser.depth: \"column\" is the powder layer's (geometry.shape = \"powder_layer\")")
    b = scene.boundary
    if b.temperatures and len(b.temperatures) != len(b.dirichlet):
        raise SceneError(f"boundary.temperatures: {len(b.temperatures)} values for the {len(b.dirichlet)} faces of "
                         f"boundary.dirichlet ({', '.join(b.dirichlet)}); give one per face, in that order")
    if b.walls == "antisymmetric" and scene.geometry.shape != "cuboid":
        raise SceneError(f"boundary.walls: \"antisymmetric\" is for a cuboid (geometry.shape = {scene.geometry.shape!r})")
    if "zmax" in scene.boundary.dirichlet and scene.has_laser:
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
