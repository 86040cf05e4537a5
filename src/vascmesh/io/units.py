"""Length units: conversion to millimetres and detection of implausible scales.

Human vessels that are worth meshing have radii from about 0.1 mm (small
cerebral arteries) to 15 mm (aorta).  A network whose median radius is below
0.01 is almost surely in metres; one whose median radius is below 0.2 while the
whole network spans less than 30 units is probably in centimetres.
"""

from __future__ import annotations

import numpy as np

from vascmesh.errors import ReadError

TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 1e-3}


def guess_units(radii: np.ndarray, positions: np.ndarray) -> str | None:
    """``"m"`` or ``"cm"`` when the scale looks like those units, ``None`` when it looks like mm."""
    if radii.size == 0:
        return None
    median_r = float(np.median(radii))
    extent = float(np.linalg.norm(np.ptp(positions, axis=0))) if positions.size else 0.0
    if median_r < 0.01 and extent < 1.0:
        return "m"
    if median_r < 0.2 and extent < 30.0:
        return "cm"
    return None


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
    median_r = float(np.median(network.radii))
    return network.with_warnings(
        f"implausible units: median radius {median_r:.3g} looks like {'metres' if guess == 'm' else 'centimetres'}"
        f"; read with units=\"{guess}\" to convert to mm")
