"""Small vector-geometry helpers shared by editing, modeling and meshing.

All functions broadcast over leading dimensions: vectors are ``(..., 3)`` arrays.
Angles are in degrees at the public interface (the unit the users type) and the
function names say so.
"""

from __future__ import annotations

import numpy as np

_TINY = 1e-300


def norm(vectors: np.ndarray) -> np.ndarray:
    """Euclidean length of ``(..., 3)`` vectors, shape ``(...)``."""
    v = np.asarray(vectors, dtype=np.float64)
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def unit(vectors: np.ndarray) -> np.ndarray:
    """The vectors scaled to length 1; zero vectors stay zero (no NaN)."""
    v = np.asarray(vectors, dtype=np.float64)
    length = norm(v)
    return v / np.where(length > _TINY, length, 1.0)[..., None]


def angle_between_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unsigned angle between vectors ``u`` and ``v`` in degrees, in [0, 180].

    Uses ``atan2(|u x v|, u . v)``, which stays accurate for nearly parallel and
    nearly opposite vectors where ``arccos`` of the dot product loses half the digits.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    cross = norm(np.cross(u, v))
    dot = np.einsum("...i,...i->...", u, v)
    return np.degrees(np.arctan2(cross, dot))


def rotation_matrix(axis, angle_deg: float) -> np.ndarray:
    """The 3x3 matrix of a right-handed rotation by ``angle_deg`` about ``axis``.

    Rodrigues' formula: ``R = I + sin(a) K + (1 - cos(a)) K^2`` with ``K`` the
    cross-product matrix of the unit axis.

    Parameters
    ----------
    axis : (3,) rotation axis, any non-zero length.
    angle_deg : rotation angle in degrees (counter-clockwise looking down the axis).

    Raises
    ------
    ValueError : the axis is zero or not finite.
    """
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    length = float(norm(axis))
    if not np.isfinite(length) or length == 0.0:
        raise ValueError(f"rotation axis must be a finite non-zero vector, got {axis.tolist()}")
    k = axis / length
    a = np.radians(float(angle_deg))
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * kx + (1.0 - np.cos(a)) * (kx @ kx)


def rotate_about(points: np.ndarray, center, axis, angle_deg: float) -> np.ndarray:
    """Rotate ``points`` (M, 3) rigidly about the line through ``center`` along ``axis``."""
    center = np.asarray(center, dtype=np.float64).reshape(3)
    rot = rotation_matrix(axis, angle_deg)
    return (np.asarray(points, dtype=np.float64) - center) @ rot.T + center


def plane_normal(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unit normal ``u x v / |u x v|`` of the plane spanned by ``u`` and ``v`` (zero when parallel)."""
    return unit(np.cross(u, v))


def any_perpendicular(v: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each ``v`` (..., 3), chosen stably.

    Crosses ``v`` with the coordinate axis it is least aligned with, so the result
    never degenerates for a non-zero ``v``.
    """
    v = np.asarray(v, dtype=np.float64)
    pick = np.argmin(np.abs(v), axis=-1)
    e = np.zeros(v.shape)
    np.put_along_axis(e, pick[..., None], 1.0, axis=-1)
    return unit(np.cross(v, e))


def polyline_arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (M,) along a polyline (M, 3), starting at 0."""
    p = np.asarray(points, dtype=np.float64)
    seg = norm(np.diff(p, axis=0))
    return np.concatenate([[0.0], np.cumsum(seg)])
