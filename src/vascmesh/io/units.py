"""Length units: conversion to millimetres and detection of implausible scales.

A file carries no unit; read as millimetres, a file in metres or centimetres gives a vessel tree
a thousand or ten times too small.  Human vessels worth meshing have radii from about 0.2 mm
(small cerebral arteries) to 30 mm (an aneurysmal aorta), and a network or surface spans from
a fraction of a millimetre (a stub of two points) to a few metres; a scale is *plausible* when both the
typical radius and the extent (bounding-box diagonal) fall in those ranges.  A file that is
implausible in millimetres but plausible in exactly one of centimetres (x10) or metres (x1000)
is reported as such (if both, the one whose radius is nearer 1.5 mm); a file implausible in all
three (synthetic trees in voxel units, micro-vasculature) raises no doubt: nothing tells.  Both
ranges matter: an aorta in metres (radius 0.012, extent 0.3) has a plausible centimetre radius
(0.12 mm is not: below 0.2) but only a metre reading puts radius and extent both in range.

The typical radius is the median radius of a centerline; of a surface, twice its enclosed volume
over its area (``2 V / A`` is the radius of a tube, whatever its length).  Messages name the CLI
option (``--units m``), the same word as the Python keyword.
"""

from __future__ import annotations

import numpy as np

from vascmesh.errors import ReadError

TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 1e-3}
RADIUS_RANGE_MM = (0.2, 30.0)
EXTENT_RANGE_MM = (0.2, 3000.0)
_NAMES = {"m": "metres", "cm": "centimetres"}


def _plausible(radius: float, extent: float, scale: float) -> bool:
    return (RADIUS_RANGE_MM[0] <= radius * scale <= RADIUS_RANGE_MM[1]
            and EXTENT_RANGE_MM[0] <= extent * scale <= EXTENT_RANGE_MM[1])


def guess_scale(radius: float, extent: float) -> str | None:
    """``"m"`` or ``"cm"`` when only that unit makes ``radius`` and ``extent`` plausible, else ``None``.

    Parameters
    ----------
    radius : typical vessel radius, in the file's unit.
    extent : bounding-box diagonal, in the file's unit.
    """
    if not (np.isfinite(radius) and np.isfinite(extent)) or radius <= 0 or extent <= 0:
        return None
    if _plausible(radius, extent, 1.0):
        return None
    fits = [u for u in ("cm", "m") if _plausible(radius, extent, TO_MM[u])]
    if not fits:
        return None
    return min(fits, key=lambda u: abs(np.log(radius * TO_MM[u] / 1.5)))


def guess_units(radii: np.ndarray, positions: np.ndarray) -> str | None:
    """``"m"`` or ``"cm"`` when a centerline's scale looks like those units, ``None`` when it looks like mm."""
    if radii.size == 0 or positions.size == 0:
        return None
    return guess_scale(float(np.median(radii)), float(np.linalg.norm(np.ptp(positions, axis=0))))


def surface_radius(points: np.ndarray, faces: np.ndarray) -> float:
    """Typical vessel radius of a triangle surface: 2 V / A (the radius of a tube of any length).

    The volume is that of the cones from the vertex mean to every triangle (exact for a closed
    surface, close for one with small open ends); winding is taken as it is, so the absolute
    value is used.
    """
    if faces.shape[0] == 0:
        return float("nan")
    centre = points.mean(axis=0)
    p0, p1, p2 = (points[faces[:, k]] - centre for k in range(3))
    volume = abs(float(np.einsum("ij,ij->i", p0, np.cross(p1, p2)).sum())) / 6.0
    area = 0.5 * float(np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1).sum())
    return 2.0 * volume / area if area > 0 else float("nan")


def units_doubt(unit: str, radius: float, extent: float, what: str = "median radius") -> str:
    """The warning for a file read as mm that looks like ``unit``."""
    return (f"implausible units: {what} {radius:.3g} and extent {extent:.3g} look like {_NAMES[unit]}; "
            f"read with --units {unit} to convert to mm")


def surface_units_warning(points: np.ndarray, faces: np.ndarray) -> str | None:
    """A warning when a surface read as mm looks like metres or centimetres, else ``None``."""
    if points.size == 0:
        return None
    radius = surface_radius(points, faces)
    extent = float(np.linalg.norm(np.ptp(points, axis=0)))
    unit = guess_scale(radius, extent)
    return None if unit is None else units_doubt(unit, radius, extent, "vessel radius (2 V / A)")


def apply_units(network, units: str, path=None):
    """Scale a freshly read network from ``units`` to mm, or warn when mm looks implausible."""
    if units not in TO_MM:
        raise ReadError(path, f"unknown units {units!r} (use one of {', '.join(TO_MM)})")
    scale = TO_MM[units]
    if scale != 1.0:
        return network.replace(positions=network.positions * scale, radii=network.radii * scale,
                               warnings=network.warnings + (f"converted from {units} to mm (x{scale:g})",))
    guess = guess_units(network.radii, network.positions)
    if guess is None:
        return network
    extent = float(np.linalg.norm(np.ptp(network.positions, axis=0)))
    return network.with_warnings(units_doubt(guess, float(np.median(network.radii)), extent))
