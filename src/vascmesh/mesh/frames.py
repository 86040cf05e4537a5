"""Rotation-minimizing frames along centerlines.

The double reflection method (W. Wang, B. Juettler, D. Zheng, Y. Liu, "Computation
of rotation minimizing frames", ACM Trans. Graph. 27(1), 2008, Algorithm 1):
the reference vector of section i+1 is the one of section i reflected in the
bisector plane of the two section centres, then in the plane that maps the
reflected tangent onto the tangent of section i+1. Its error is O(h^4) per step,
and each step is a handful of dot products.

The recurrence is sequential along a vessel, so :func:`rotation_minimizing_frames`
advances all vessels at once, one step per section index: the Python loop runs
over the longest vessel's sections, the work inside is on (n_vessels, 3) arrays.
"""

from __future__ import annotations

import numpy as np

from vascmesh.geometry import unit


def rotation_minimizing_frames(centers: np.ndarray, tangents: np.ndarray, counts: np.ndarray,
                               first: np.ndarray) -> np.ndarray:
    """Propagate a reference vector along many centerlines at once (double reflection).

    Parameters
    ----------
    centers : (V, S, 3) section centres in mm; vessel v uses its first ``counts[v]``
        rows (the rest is padding).
    tangents : (V, S, 3) unit tangents at the centres (downstream).
    counts : (V,) number of sections of each vessel.
    first : (V, 3) reference vector at the first section of each vessel,
        perpendicular to its tangent.

    Returns
    -------
    (V, S, 3) unit reference vectors ``e1``, perpendicular to the tangents; the frame of
    a section is ``(e1, tangent x e1, tangent)``. Padding rows repeat the last frame.
    """
    centers = np.asarray(centers, dtype=np.float64)
    tangents = np.asarray(tangents, dtype=np.float64)
    n_vessels, n_steps = centers.shape[:2]
    counts = np.asarray(counts)
    if n_vessels <= 2:
        # A few curves (the furcation tubes): numpy's per-call overhead on (V, 3) arrays
        # dominates, plain floats are ~10x faster for the same recurrence.
        return np.stack([_rmf_single(centers[v], tangents[v], int(counts[v]), first[v])
                         for v in range(n_vessels)])
    out = np.empty_like(centers)
    r = unit(first - np.einsum("vi,vi->v", first, tangents[:, 0])[:, None] * tangents[:, 0])
    out[:, 0] = r
    for i in range(n_steps - 1):
        active = counts > i + 1
        v1 = centers[:, i + 1] - centers[:, i]
        c1 = np.einsum("vi,vi->v", v1, v1)
        c1 = np.where(c1 > 0, c1, 1.0)  # coincident centres: the first reflection is the identity
        r_l = r - (2 / c1 * np.einsum("vi,vi->v", v1, r))[:, None] * v1
        t_l = tangents[:, i] - (2 / c1 * np.einsum("vi,vi->v", v1, tangents[:, i]))[:, None] * v1
        v2 = tangents[:, i + 1] - t_l
        c2 = np.einsum("vi,vi->v", v2, v2)
        c2 = np.where(c2 > 1e-30, c2, 1.0)
        r_next = r_l - (2 / c2 * np.einsum("vi,vi->v", v2, r_l))[:, None] * v2
        # Re-orthogonalise against round-off drift over thousands of steps.
        t = tangents[:, i + 1]
        r_next = unit(r_next - np.einsum("vi,vi->v", r_next, t)[:, None] * t)
        r = np.where(active[:, None], r_next, r)
        out[:, i + 1] = r
    return out


def _rmf_single(centers: np.ndarray, tangents: np.ndarray, count: int, first: np.ndarray) -> np.ndarray:
    """:func:`rotation_minimizing_frames` of one curve, the same double reflection on floats."""
    from math import sqrt

    c = centers.tolist()
    t = tangents.tolist()
    out = np.empty_like(centers)
    tx, ty, tz = t[0]
    fx, fy, fz = (float(v) for v in first)
    d = fx * tx + fy * ty + fz * tz
    rx, ry, rz = fx - d * tx, fy - d * ty, fz - d * tz
    n = sqrt(rx * rx + ry * ry + rz * rz)
    rx, ry, rz = rx / n, ry / n, rz / n
    rows = [(rx, ry, rz)]
    for i in range(min(count, len(c)) - 1):
        (ax, ay, az), (bx, by, bz) = c[i], c[i + 1]
        v1x, v1y, v1z = bx - ax, by - ay, bz - az
        c1 = v1x * v1x + v1y * v1y + v1z * v1z
        if c1 <= 0:
            c1 = 1.0
        (t0x, t0y, t0z), (t1x, t1y, t1z) = t[i], t[i + 1]
        k = 2 / c1 * (v1x * rx + v1y * ry + v1z * rz)
        lx, ly, lz = rx - k * v1x, ry - k * v1y, rz - k * v1z
        k = 2 / c1 * (v1x * t0x + v1y * t0y + v1z * t0z)
        v2x, v2y, v2z = t1x - (t0x - k * v1x), t1y - (t0y - k * v1y), t1z - (t0z - k * v1z)
        c2 = v2x * v2x + v2y * v2y + v2z * v2z
        if c2 <= 1e-30:
            c2 = 1.0
        k = 2 / c2 * (v2x * lx + v2y * ly + v2z * lz)
        rx, ry, rz = lx - k * v2x, ly - k * v2y, lz - k * v2z
        d = rx * t1x + ry * t1y + rz * t1z
        rx, ry, rz = rx - d * t1x, ry - d * t1y, rz - d * t1z
        n = sqrt(rx * rx + ry * ry + rz * rz)
        rx, ry, rz = rx / n, ry / n, rz / n
        rows.append((rx, ry, rz))
    out[:len(rows)] = rows
    out[len(rows):] = rows[-1]
    return out


def signed_angle(a: np.ndarray, b: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle in radians, in (-pi, pi], of the rotation about ``axis`` taking ``a`` to ``b``
    (all (..., 3); a and b perpendicular to axis)."""
    cross = np.einsum("...i,...i->...", np.cross(a, b), axis)
    dot = np.einsum("...i,...i->...", a, b)
    return np.arctan2(cross, dot)


def rotate_about(vectors: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate ``vectors`` perpendicular to unit ``axis`` by ``angle`` radians (Rodrigues,
    with the axial component zero): v cos a + (axis x v) sin a."""
    angle = np.asarray(angle)[..., None]
    return vectors * np.cos(angle) + np.cross(axis, vectors) * np.sin(angle)
