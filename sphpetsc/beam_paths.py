"""Where each beam of a scene goes: its ScanPath from a [scan] raster, a scan-path file or the
straight pass (laser.x0, y0, velocity / nu), and whether a lit spot leaves the body.  Used by
scene.py while a scene is loaded (errors name the scene key) and by the run's notices."""

from __future__ import annotations

import difflib
from pathlib import Path

import numpy as np

from .errors import SceneError
from .path import ScanPath
from .raster import raster_path, validate_raster
from .scanpath_files import FORMATS as PATH_FORMATS
from .scanpath_files import read_scan_path


def suggest(key: str, options) -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else ""


def linear_velocity(laser, material) -> float:
    if laser.nu > 0:
        return laser.nu * 4.0 * material.diffusivity / laser.w0
    return laser.velocity


def resolve_file(name: str, source: str, key: str) -> Path:
    """A path file named in a scene: relative to the scene file's folder, else to the working
    directory."""
    p = Path(name).expanduser()
    candidates = [p] if p.is_absolute() else ([Path(source).parent / p] if source else []) + [Path.cwd() / p]
    for c in candidates:
        if c.is_file():
            return c
    where = " or ".join(repr(str(c)) for c in candidates)
    raise SceneError(f"{key}: scan-path file {name!r} not found (looked for {where})")


def beam_path(las, raster: dict | None, prefix: str, material, end_time: float, source: str) -> ScanPath:
    """The beam's ScanPath from its [scan] raster, its path file, or x0/y0/velocity."""
    straight = las.velocity > 0 or las.nu > 0 or las.x0 != 0 or las.y0 != 0
    if raster is not None or las.path:
        if raster is not None and las.path:
            raise SceneError(f"{prefix}.path: give a path file or a [scan] raster, not both")
        if straight:
            raise SceneError(f"{prefix}.path: a beam on a scan path takes its positions from the path; "
                             "drop laser.x0, y0, velocity and nu")
    if raster is not None:
        validate_raster(raster)
        return raster_path(raster, las.power)
    if las.path:
        if las.path_format not in PATH_FORMATS:
            raise SceneError(f"{prefix}.path_format: " + ("required with laser.path" if not las.path_format
                             else f"unknown format {las.path_format!r}{suggest(las.path_format, PATH_FORMATS)}")
                             + "; one of " + ", ".join(PATH_FORMATS))
        return read_scan_path(resolve_file(las.path, source, f"{prefix}.path"), las.path_format, las.power)
    if las.path_format:
        raise SceneError(f"{prefix}.path_format: given without laser.path")
    return ScanPath.linear_pass(las.x0, las.y0, linear_velocity(las, material), end_time, las.power)


def spot_leaves_body(scene) -> list:
    """One message per beam whose lit spot centre leaves the body's top footprint before the run's
    end (it then deposits nothing there; the run goes on)."""
    g = scene.geometry
    half_x, half_y = g.size[0] / 2, g.size[1] / 2
    out = []
    for i, (las, path) in enumerate(zip(scene.lasers, scene.paths)):
        if not las.enabled:
            continue
        times = []
        for ta, tb, seg in path.pieces(path.t_start, scene.end_time):
            if seg.power <= 0:
                continue
            ts = np.linspace(ta, tb, 33)
            x, y = path.centre(ts)
            off = (np.abs(x) > half_x + 2 * las.w0) | (np.abs(y) > half_y + 2 * las.w0)
            if g.shape == "hemisphere":
                off |= np.hypot(x, y) > g.radius + 2 * las.w0
            if off.any():
                times.append(float(ts[np.argmax(off)]))
                break
        if times:
            x, y = path.centre(times[0])
            out.append(f"laser{'' if len(scene.lasers) == 1 else f' {i + 1}'}: the spot leaves the body at "
                       f"t = {times[0]:.4g} s (x = {float(x):.3g}, y = {float(y):.3g} m); it deposits nothing "
                       "while off the body")
    return out
