"""Vessel sweeps: where the sections of a vessel go and how they are oriented.

A vessel is swept over ``[t_start, t_end]`` with one section every
``density x radius`` of arc length (local radius), each section normal to the spline
tangent. The frames come from one rotation-minimizing propagation per vessel
(:mod:`vascmesh.mesh.frames`); when the vessel ends at a furcation whose inlet
section has a prescribed orientation, the twist between the propagated frame and
that orientation is absorbed by the best quarter-turn relabelling of the O-grid
(free: the template is symmetric) and the remainder, at most 45 degrees, is spread
linearly in arc length along the vessel.
"""

from __future__ import annotations

import numpy as np

from vascmesh.errors import MeshError
from vascmesh.mesh.frames import perpendicular, rotate_about, rotation_minimizing_frames, signed_angle


def section_parameters(vessel, density: float, t_start: float | None = None,
                       t_end: float | None = None) -> np.ndarray:
    """Curve parameters of the sections of one vessel.

    Parameters
    ----------
    vessel : a Curve4D (``evaluate(t, derivative)`` -> (n, 4) x, y, z, r in mm).
    density : one section every ``density x local radius`` of arc length (dimensionless).
    t_start, t_end : swept parameter range (default: the vessel's own).

    Returns
    -------
    (n,) increasing parameters, n >= 2, from t_start to t_end; the sections are at
    equal steps of the integral of ds / (density r(s)).

    Raises
    ------
    MeshError : the range is empty or reversed, or the radius is not positive.
    """
    t0 = vessel.t_start if t_start is None else t_start
    t1 = vessel.t_end if t_end is None else t_end
    if not t1 > t0:
        raise MeshError(f"vessel {getattr(vessel, 'id', '?')}: swept range [{t0}, {t1}] is empty "
                        "(furcation cuts overlap)", [("vessel", getattr(vessel, "id", -1))])
    n_samples = 65
    for _ in range(2):  # coarse pass to size the fine one
        t = np.linspace(t0, t1, n_samples)
        xyzr = vessel.evaluate(t)
        seg = np.linalg.norm(np.diff(xyzr[:, :3], axis=0), axis=1)
        r_mid = 0.5 * (xyzr[1:, 3] + xyzr[:-1, 3])
        if not np.all(r_mid > 0):
            raise MeshError(f"vessel {getattr(vessel, 'id', '?')}: non-positive radius",
                            [("vessel", getattr(vessel, "id", -1))])
        cum = np.concatenate([[0.0], np.cumsum(seg / (density * r_mid))])
        wanted = int(min(max(65, 8 * np.ceil(cum[-1]) + 1), 200001))
        if wanted <= n_samples:
            break
        n_samples = wanted
    n_intervals = max(1, int(round(cum[-1])))
    targets = np.linspace(0.0, cum[-1], n_intervals + 1)
    params = np.interp(targets, cum, t)
    params[0], params[-1] = t0, t1
    return params


def vessel_frames(centers: list[np.ndarray], tangents: list[np.ndarray],
                  first_e1: list[np.ndarray | None], last_e1: list[np.ndarray | None],
                  last_axis: list[np.ndarray | None]):
    """Section frames of many vessels: one rotation-minimizing propagation each, plus twist.

    Parameters
    ----------
    centers, tangents : per vessel, (n_v, 3) section centres (mm) and unit tangents.
    first_e1 : per vessel, the prescribed reference vector of the first section (the
        upstream furcation's outlet frame), or None for a free start.
    last_e1 : per vessel, the reference vector the last section must match up to a
        quarter turn (the downstream furcation's inlet frame), or None.
    last_axis : per vessel, the normal about which ``last_e1`` is measured.

    Returns
    -------
    e1 : list of (n_v, 3) unit reference vectors per section.
    quarters : (V,) int, the number of counter-clockwise quarter turns q such that the
        vessel's last section, node i, is the furcation inlet's node ``turn(-q)[i]``.
    twist_deg : (V,) the remainder angle spread along each vessel, degrees.
    """
    n_vessels = len(centers)
    counts = np.array([c.shape[0] for c in centers])
    n_max = int(counts.max())
    c_pad = np.empty((n_vessels, n_max, 3))
    t_pad = np.empty((n_vessels, n_max, 3))
    for v in range(n_vessels):  # a copy per vessel, not per section
        n = counts[v]
        c_pad[v, :n], c_pad[v, n:] = centers[v], centers[v][-1]
        t_pad[v, :n], t_pad[v, n:] = tangents[v], tangents[v][-1]
    first = np.array([perpendicular(tangents[v][0]) if first_e1[v] is None else first_e1[v]
                      for v in range(n_vessels)])
    e1_pad = rotation_minimizing_frames(c_pad, t_pad, counts, first)
    out, quarters, twist = [], np.zeros(n_vessels, dtype=np.int64), np.zeros(n_vessels)
    for v in range(n_vessels):
        n = counts[v]
        e1 = e1_pad[v, :n]
        if last_e1[v] is not None:
            axis = last_axis[v]
            psi = float(signed_angle(e1[-1], last_e1[v], axis))
            q = int(np.round(psi / (np.pi / 2)))
            rest = psi - q * np.pi / 2
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centers[v], axis=0), axis=1))])
            frac = arc / arc[-1] if arc[-1] > 0 else np.linspace(0, 1, n)
            e1 = rotate_about(e1, tangents[v], rest * frac)
            quarters[v] = q % 4
            twist[v] = np.degrees(rest)
        out.append(e1)
    return out, quarters, twist


def section_points(template_xy: np.ndarray, centers: np.ndarray, radii: np.ndarray,
                   e1: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """3-D nodes of sections: ``center + radius * (x e1 + y (normal x e1))``.

    Parameters
    ----------
    template_xy : (n_nodes, 2) unit-disk template. centers : (S, 3) mm. radii : (S,) mm.
    e1 : (S, 3) unit reference vectors. normals : (S, 3) unit downstream normals.

    Returns
    -------
    (S, n_nodes, 3) coordinates in mm.
    """
    e2 = np.cross(normals, e1)
    x = template_xy[:, 0]
    y = template_xy[:, 1]
    return (centers[:, None, :]
            + radii[:, None, None] * (x[None, :, None] * e1[:, None, :] + y[None, :, None] * e2[:, None, :]))
