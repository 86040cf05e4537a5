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
from vascmesh.geometry import any_perpendicular
from vascmesh.mesh.frames import rotate_about, rotation_minimizing_frames, signed_angle


def section_parameters(vessel, density: float, t_start: float | None = None,
                       t_end: float | None = None, min_intervals: int = 1) -> np.ndarray:
    """Curve parameters of the sections of one vessel.

    Parameters
    ----------
    vessel : a Curve4D (``evaluate(t, derivative)`` -> (n, 4) x, y, z, r in mm).
    density : one section every ``density x local radius`` of arc length (dimensionless).
    t_start, t_end : swept parameter range (default: the vessel's own).
    min_intervals : at least this many section intervals.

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
    n_intervals = max(1, int(min_intervals), int(round(cum[-1])))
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
    first = np.array([any_perpendicular(tangents[v][0]) if first_e1[v] is None else first_e1[v]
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
                   e1: np.ndarray, normals: np.ndarray, tangents: np.ndarray | None = None) -> np.ndarray:
    """3-D nodes of sections: ``center + radius * (x e1 + y (normal x e1))``.

    Parameters
    ----------
    template_xy : (n_nodes, 2) unit-disk template. centers : (S, 3) mm. radii : (S,) mm.
    e1 : (S, 3) unit reference vectors. normals : (S, 3) unit downstream normals.
    tangents : optional (S, 3) unit centreline tangents. Where a section is tilted from
        its tangent (a repaired vessel, see :func:`smooth_section_normals`) the disk is
        stretched into the tube's oblique cut, an ellipse of semi-axes r and
        r / cos(tilt) along the tilt direction, so the wall nodes stay on the lumen.

    Returns
    -------
    (S, n_nodes, 3) coordinates in mm.
    """
    e2 = np.cross(normals, e1)
    x = template_xy[:, 0]
    y = template_xy[:, 1]
    # One broadcast per vessel, accumulated in place: (S, n_nodes, 3) is the only
    # array of the vessel's size that is allocated.
    re1 = radii[:, None] * e1
    re2 = radii[:, None] * e2
    out = np.multiply(x[None, :, None], re1[:, None, :])
    out += y[None, :, None] * re2[:, None, :]
    if tangents is not None:
        cos_tilt = np.clip(np.einsum("si,si->s", tangents, normals), 1e-3, 1.0)
        tilted = np.flatnonzero(cos_tilt < 1.0 - 1e-12)
        if tilted.size:
            t = tangents[tilted]
            d = t - cos_tilt[tilted, None] * normals[tilted]
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
            w = out[tilted]  # (T, n_nodes, 3) offsets in the section plane
            along = np.einsum("tki,ti->tk", w, d)
            w += ((1.0 / cos_tilt[tilted] - 1.0)[:, None] * along)[..., None] * d[:, None, :]
            out[tilted] = w
    out += centers[:, None, :]
    return out


#: a vessel's consecutive sections must clear each other by this fraction of their
#: spacing (see :func:`section_clearance`); below it the section normals are smoothed.
MIN_CLEARANCE = 0.2
#: largest tilt of a repaired section from its tangent: beyond it the oblique cut is
#: too elongated for the O-grid.
MAX_TILT_DEG = 60.0


def section_clearance(centers: np.ndarray, normals: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """How far consecutive section disks are from crossing, relative to their spacing.

    Disk k (centre c_k, unit normal n_k, radius r_k) lies entirely upstream of the plane
    of section k+1 iff ``(c_{k+1} - c_k) . n_{k+1} > r_k sin(theta)``, theta the angle
    between the normals (the farthest point of disk k from that plane is at r_k sin theta);
    symmetrically for disk k+1 and plane k. On a smooth centreline sampled every h
    with sections normal to the tangent, theta ~ kappa h and the clearance is
    ~ 1 - kappa r: the sections cross inside the lumen, and the inner-wall cells invert,
    exactly where the curvature radius falls below the lumen radius, whatever the spacing.

    Parameters
    ----------
    centers : (S, 3) mm. normals : (S, 3) unit. radii : (S,) mm.

    Returns
    -------
    (S - 1,) ``min(chord . n_{k+1} - r_k sin theta, chord . n_k - r_{k+1} sin theta) / |chord|``:
    1 for parallel sections, <= 0 where consecutive disks intersect.
    """
    chord = np.diff(centers, axis=0)
    length = np.maximum(np.linalg.norm(chord, axis=1), 1e-300)
    cos = np.clip(np.einsum("si,si->s", normals[:-1], normals[1:]), -1.0, 1.0)
    sin = np.sqrt(1.0 - cos * cos)
    ahead = np.einsum("si,si->s", chord, normals[1:]) - radii[:-1] * sin
    behind = np.einsum("si,si->s", chord, normals[:-1]) - radii[1:] * sin
    return np.minimum(ahead, behind) / length


def smooth_section_normals(centers: np.ndarray, normals: np.ndarray, radii: np.ndarray,
                           min_clearance: float = MIN_CLEARANCE, max_tilt_deg: float = MAX_TILT_DEG,
                           rounds: int = 8):
    """Repair a sweep whose consecutive sections cross inside the lumen (sharp turns).

    Where :func:`section_clearance` falls below ``min_clearance`` the section normals are
    smoothed (repeated averaging with their neighbours, the two end sections pinned:
    they are shared with furcation blocks or are the caps) over a window that starts at
    the offending sections and doubles each round, so that the turn of the normals is
    spread over the straighter centreline on either side of the bend; the centres stay
    on the centreline. It fails when the bend turns by more than its length allows
    (a hairpin tighter than its radius): then the normals are returned unchanged and
    the quality check reports the inverted cells.

    Parameters
    ----------
    centers : (S, 3) section centres, mm. normals : (S, 3) unit section normals (the
        tangents). radii : (S,) mm.
    min_clearance : required clearance between consecutive sections (fraction of spacing).
    max_tilt_deg : largest allowed angle between a smoothed normal and its tangent.
    rounds : number of window doublings tried.

    Returns
    -------
    normals : (S, 3) the repaired (or unchanged) normals.
    repair : None when nothing needed repair, else a dict with ``sections`` (first, last
        section index smoothed), ``max_tilt_deg``, ``min_clearance_before`` / ``_after``
        and ``ok`` (whether every interval now clears ``min_clearance``).
    """
    tangents = np.asarray(normals, dtype=np.float64)
    clearance = section_clearance(centers, tangents, radii)
    n_sections = tangents.shape[0]
    if clearance.size == 0 or clearance.min() >= min_clearance:
        return tangents, None
    before = float(clearance.min())
    cos_max = np.cos(np.radians(max_tilt_deg))
    best = None
    if n_sections >= 3:
        n = tangents.copy()
        width = 2
        for _ in range(rounds):
            bad = np.zeros(n_sections, dtype=np.int64)
            where = np.flatnonzero(clearance < min_clearance)
            bad[where] = 1
            bad[where + 1] = 1
            # dilate the offending sections by ``width`` (running window sum)
            csum = np.concatenate([[0], np.cumsum(bad)])
            idx = np.arange(n_sections)
            window = (csum[np.minimum(idx + width + 1, n_sections)] - csum[np.maximum(idx - width, 0)]) > 0
            window[0] = window[-1] = False
            inner = window[1:-1]
            for _ in range(4 * width):  # diffusion reaches ~sqrt(iterations) sections per pass
                avg = n[:-2] + n[1:-1] + n[2:]
                avg /= np.linalg.norm(avg, axis=1, keepdims=True)
                n[1:-1][inner] = avg[inner]
            clearance = section_clearance(centers, n, radii)
            tilt_ok = np.einsum("si,si->s", n, tangents).min() >= cos_max
            if clearance.min() >= min_clearance and tilt_ok:
                best = n
                break
            width *= 2
            if width > n_sections:
                break
    if best is None:
        return tangents, {"sections": (0, n_sections - 1), "max_tilt_deg": 0.0,
                          "min_clearance_before": before, "min_clearance_after": before, "ok": False}
    moved = np.flatnonzero(np.abs(best - tangents).max(axis=1) > 1e-12)
    tilt = np.degrees(np.arccos(np.clip(np.einsum("si,si->s", best, tangents), -1, 1))).max()
    return best, {"sections": (int(moved.min()), int(moved.max())) if moved.size else (0, 0),
                  "max_tilt_deg": float(tilt), "min_clearance_before": before,
                  "min_clearance_after": float(clearance.min()), "ok": True}
