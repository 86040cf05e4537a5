"""Small vectorised geometry helpers for the model: arc length, point-to-centerline distance,
curvature, joined curves."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vascmesh.model.base import Curve4D

ARC_SAMPLES = 257


def arc_table(curve, a: float = 0.0, b: float = 1.0, n: int = ARC_SAMPLES):
    """Parameters (n,) in [a, b] and cumulative arc length (n,) in mm along ``curve``."""
    t = np.linspace(a, b, n)
    p = curve.evaluate(t)[:, :3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return t, s


def greville(vessel) -> np.ndarray:
    """Greville abscissae (K,) of the vessel's control points (where each one pulls)."""
    p = vessel.degree
    t = vessel.knots
    K = vessel.control_points.shape[0]
    return np.array([t[k + 1:k + p + 1].mean() for k in range(K)])


def vessel_arc(vessel):
    """Cached arc-length table of a vessel (rebuilt when its control points change)."""
    cache = vessel._arc_cache
    if cache is None or cache[0] is not vessel.control_points:
        t, s = arc_table(vessel)
        cache = (vessel.control_points, t, s)
        vessel._arc_cache = cache
    return cache[1], cache[2]


def t_at_arc(vessel, s_mm):
    """Vessel parameter at arc length ``s_mm`` from its start (clipped to the vessel)."""
    t, s = vessel_arc(vessel)
    return np.interp(s_mm, s, t)


def arc_at_t(vessel, t_value):
    """Arc length (mm) from the vessel's start to parameter ``t_value``."""
    t, s = vessel_arc(vessel)
    return np.interp(t_value, t, s)


def curvature(curve, t) -> np.ndarray:
    """Curvature (1/mm) of the centerline at parameters ``t``: |x' x x''| / |x'|^3."""
    d1 = curve.evaluate(t, 1)[:, :3]
    d2 = curve.evaluate(t, 2)[:, :3]
    speed = np.linalg.norm(d1, axis=1)
    return np.linalg.norm(np.cross(d1, d2), axis=1) / np.maximum(speed, 1e-300) ** 3


def integrated_squared_curvature(curve, n: int = 513) -> float:
    """Integral of curvature^2 over arc length (1/mm), trapezoidal on ``n`` samples."""
    t = np.linspace(0.0, 1.0, n)
    k = curvature(curve, t)
    speed = np.linalg.norm(curve.evaluate(t, 1)[:, :3], axis=1)
    return float(np.trapezoid(k**2 * speed, t))


class Polyline:
    """A sampled centerline (possibly several pieces) with radii, for nearest-point queries.

    ``seg_valid[k]`` tells whether samples k and k + 1 are joined.
    """

    def __init__(self, points: np.ndarray, radii: np.ndarray, seg_valid: np.ndarray | None = None):
        self.points = np.asarray(points, float)
        self.radii = np.asarray(radii, float)
        n = self.points.shape[0]
        self.seg_valid = np.ones(max(n - 1, 0), bool) if seg_valid is None else np.asarray(seg_valid, bool)
        self.tree = cKDTree(self.points)

    def nearest(self, query: np.ndarray):
        """Distance (q,) from each query point to the polyline, the interpolated radius there
        and the fractional sample index of the nearest point."""
        query = np.atleast_2d(query)
        _, idx = self.tree.query(query)
        n = self.points.shape[0]
        best_d = np.linalg.norm(query - self.points[idx], axis=1)
        best_r = self.radii[idx].copy()
        best_f = idx.astype(float)
        for first in (idx - 1, idx):  # the two segments around the nearest sample
            ok = (first >= 0) & (first < n - 1)
            ok[ok] &= self.seg_valid[first[ok]]
            a = self.points[np.where(ok, first, 0)]
            b = self.points[np.where(ok, first + 1, 0)]
            ab = b - a
            w = np.einsum("ij,ij->i", query - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
            w = np.clip(w, 0.0, 1.0)
            d = np.linalg.norm(query - (a + w[:, None] * ab), axis=1)
            better = ok & (d < best_d)
            f = np.where(ok, first, 0)
            r = (1 - w) * self.radii[f] + w * self.radii[np.minimum(f + 1, n - 1)]
            best_d = np.where(better, d, best_d)
            best_r = np.where(better, r, best_r)
            best_f = np.where(better, f + w, best_f)
        return best_d, best_r, best_f


def sample_polyline(curve, n: int = 400, a: float = 0.0, b: float = 1.0) -> tuple[Polyline, np.ndarray]:
    """A Polyline of ``curve`` over [a, b] with ``n`` samples, and their parameters."""
    t = np.linspace(a, b, n)
    e = curve.evaluate(t)
    return Polyline(e[:, :3], e[:, 3]), t


class JoinedCurve(Curve4D):
    """Pieces ``(curve, a, b)`` joined end to end and parametrised on [0, 1] in proportion to
    their arc lengths, so the speed |dx/dt| is nearly the same on both sides of a join.

    Used for the furcation tubes: parent [t_end, 1], then (merged furcations) whole
    internal vessels, then the daughter [0, t_start].
    """

    def __init__(self, pieces, max_curvature_radius: float = float("nan")):
        self.pieces = [(c, float(a), float(b)) for c, a, b in pieces]
        lengths = np.array([max(arc_table(c, a, b, 33)[1][-1], 1e-12) for c, a, b in self.pieces])
        self.breaks = np.concatenate([[0.0], np.cumsum(lengths) / lengths.sum()])
        self.length_mm = float(lengths.sum())
        #: the largest curvature x radius along the curve, when the builder measured it
        self.max_curvature_radius = float(max_curvature_radius)

    def evaluate(self, t, derivative: int = 0) -> np.ndarray:
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=np.float64)), 0.0, 1.0)
        k = np.clip(np.searchsorted(self.breaks, t, side="right") - 1, 0, len(self.pieces) - 1)
        out = np.empty((t.shape[0], 4))
        for i, (curve, a, b) in enumerate(self.pieces):
            sel = k == i
            if not sel.any():
                continue
            t0, t1 = self.breaks[i], self.breaks[i + 1]
            scale = (b - a) / (t1 - t0)
            local = a + (t[sel] - t0) * scale
            out[sel] = curve.evaluate(local, derivative) * scale**derivative
        return out


class HermiteTube(Curve4D):
    """A cubic Hermite curve in 4-D from (p0, d0) at t = 0 to (p1, d1) at t = 1.

    The furcation tubes: it starts on the inlet section with the parent's tangent and radius
    slope and ends on an outlet section with the daughter's, so the model is C1 at both cuts
    whatever the data do near the furcation point.
    """

    def __init__(self, p0, d0, p1, d1, max_curvature_radius: float = float("nan")):
        self.p0, self.d0, self.p1, self.d1 = (np.asarray(a, float) for a in (p0, d0, p1, d1))
        self.length_mm = float(arc_table(self, 0.0, 1.0, 65)[1][-1])
        #: the largest curvature x radius along the tube, when the builder measured it
        self.max_curvature_radius = float(max_curvature_radius)

    def evaluate(self, t, derivative: int = 0) -> np.ndarray:
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=np.float64)), 0.0, 1.0)
        # t**2 and t**3 once (the furcation blocks evaluate their tubes at ~10^7 points), and
        # the sum built as (4, n) rows, not (n, 1) x (4,) broadcasts: the same operations on
        # each number, so the same values
        if derivative == 0:
            t2, t3 = t**2, t**3
            h = (2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2)
        elif derivative == 1:
            t2 = t**2
            h = (6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t)
        elif derivative == 2:
            h = (12 * t - 6, 6 * t - 4, -12 * t + 6, 6 * t - 2)
        else:
            raise ValueError("derivative must be 0, 1 or 2")
        out = self.p0[:, None] * h[0]
        out += self.d0[:, None] * h[1]
        out += self.p1[:, None] * h[2]
        out += self.d1[:, None] * h[3]
        return np.ascontiguousarray(out.T)
