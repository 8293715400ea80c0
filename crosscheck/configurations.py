"""The configurations of the accuracy-cost study, adapted to a scene.

Families (one colour each in the figure): the paper's plain SPH (h 2.5, no surface treatment), the
accurate SPH (h 1.5 with the scene's surface treatment: mirror ghosts on a cuboid, tangent planes on
the hemisphere), the accurate SPH with the fourth-order Laplacian, variants of that one in time
stepping and ranks, and FEM P1 and P2.  Within a family the configurations differ in resolution
only (particles per side; mesh level).  Every SPH configuration states all its sph keys, so a
change of the scene defaults does not change what the study measures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# (sph.method, h_ratio, surface_treatment, laplacian); the treatment "SCENE" is the shape's own
METHODS = {
    "paper": ("paper", 2.5, "none", "standard"),
    "accurate": ("accurate", 1.5, "SCENE", "standard"),
    "fourth": ("accurate", 1.5, "SCENE", "fourth_order"),
}
SHAPE_TREATMENT = {"cuboid": "mirror", "hemisphere": "corrected"}
QUICK_SIZES = {"paper": (11, 15), "accurate": (15,), "fourth": (11, 15, 21)}
FULL_SIZES = (21, 31, 41, 51, 61)
FULL_MAX_PARTICLES = 150_000       # full mode: the larger sizes of a long body (moving-cuboid) are left out
PAPER_MAX_PER_SIDE = 51            # the plain wide kernel beyond 51 per side: minutes, no news
VARIANT_SIZES = (31, 51)           # time-stepping and rank variants of the fourth-order family
QUICK_FEM = {1: (-3, -2, -1), 2: (-2,)}
FULL_FEM_ANALYTIC = {1: (0, 1, 2), 2: (0, 1)}
FULL_FEM_FEM_REFERENCE = {1: (-1, 0, 1), 2: (-1, 0)}     # the reference (one level finer, P2) stays affordable
PAPER_DT = 5e-7                    # s: the scene step the implicit variants multiply


class Configuration:
    """What the study shows of a configuration: its family (one colour), its size (the point's
    label), and both together."""

    @property
    def label(self) -> str:
        return f"{self.family}, {self.size_text}"


@dataclass(frozen=True)
class SphConfig(Configuration):
    family: str
    per_side: int
    sph: tuple                     # (method, h_ratio, surface_treatment, laplacian)
    run_set: tuple = ()            # further --set overrides of the variant (run.dt)
    petsc: tuple = ()
    ranks: int = 1
    method = "sph"

    @property
    def size_text(self) -> str:
        return f"{self.per_side}/side"

    @property
    def resolution(self) -> str:
        return str(self.per_side)

    def overrides(self, common) -> list:
        method, h, treatment, laplacian = self.sph
        # bare words: --set reads a value that is not TOML as a plain string (readable command lines)
        return [f"particles.per_side={self.per_side}", f"sph.method={method}", f"sph.h_ratio={h}",
                f"sph.surface_treatment={treatment}", f"sph.laplacian={laplacian}", *common,
                *self.run_set]


@dataclass(frozen=True)
class FemConfig(Configuration):
    order: int
    level: int
    method = "fem"

    @property
    def family(self) -> str:
        return f"FEM P{self.order}"

    @property
    def size_text(self) -> str:
        return f"level {self.level}"

    @property
    def resolution(self) -> str:
        return f"L{self.level}"


def _family_name(key, treatment) -> str:
    method, h, _, laplacian = METHODS[key]
    if key == "paper":
        return "SPH paper (h 2.5, no treatment)"
    return f"SPH h {h:g} {treatment}" + (" + 4th-order Laplacian" if laplacian == "fourth_order" else "")


def _sph(key, n, scene_treatment, **variant) -> SphConfig:
    method, h, treatment, laplacian = METHODS[key]
    treatment = scene_treatment if treatment == "SCENE" else treatment
    suffix = variant.pop("suffix", "")
    return SphConfig(family=_family_name(key, treatment) + suffix, per_side=n,
                     sph=(method, h, treatment, laplacian), **variant)


def estimated_particles(scene, per_side) -> int:
    """Solid particles at ``per_side``: body volume over dx^3 (the hemisphere's dome included)."""
    dx = min(scene.geometry.size[0], scene.geometry.size[1]) / per_side
    volume = math.prod(scene.geometry.size)
    if scene.geometry.shape == "hemisphere":
        volume += 2.0 / 3.0 * math.pi * scene.geometry.radius ** 3
    return int(volume / dx ** 3)


def _variants(key, n, treatment) -> list:
    """The fourth-order family's time-stepping and rank variants at one size."""
    auto = ("run.dt=auto",)
    out = [_sph(key, n, treatment, suffix=", 2 ranks", ranks=2),
           _sph(key, n, treatment, suffix=", euler dt auto", run_set=auto),
           _sph(key, n, treatment, suffix=", cn dt auto", run_set=auto, petsc=("-ts_type", "cn"))]
    for ts, factor in (("beuler", 10), ("cn", 10), ("bdf", 20)):
        out.append(_sph(key, n, treatment, suffix=f", {ts} {factor}x dt",
                        petsc=("-ts_type", ts, "-ts_time_step", f"{PAPER_DT * factor:g}", "-ts_adapt_type", "none")))
    return out


def sph_configurations(scene, quick: bool) -> tuple:
    """(configurations, the one at the scene's own resolution whose surface layer judges the FEM)."""
    treatment = SHAPE_TREATMENT[scene.geometry.shape]
    own = scene.particles.per_side
    points_config = _sph("accurate", own, treatment)
    configs = []
    if quick:
        for key, sizes in QUICK_SIZES.items():
            configs += [_sph(key, n, treatment) for n in sizes]
    else:
        sizes = [n for n in FULL_SIZES if estimated_particles(scene, n) <= FULL_MAX_PARTICLES]
        for key in METHODS:
            configs += [_sph(key, n, treatment) for n in sizes if key != "paper" or n <= PAPER_MAX_PER_SIDE]
        for n in VARIANT_SIZES:
            if n in sizes:
                configs += _variants("fourth", n, treatment)
    if points_config not in configs:
        configs.append(points_config)
    return configs, points_config


def fem_configurations(quick: bool, analytic: bool) -> list:
    table = QUICK_FEM if quick else (FULL_FEM_ANALYTIC if analytic else FULL_FEM_FEM_REFERENCE)
    return [FemConfig(order, level) for order, levels in table.items() for level in levels]


def reference_level(fem_configs) -> int:
    """The reference FEM's mesh level: one finer than the finest FEM configuration."""
    return max(c.level for c in fem_configs) + 1
