"""Local adjustments of a fitted model, each a pure edit returning a :class:`ModelEdit`.

They are the model side of vascmesh's corrections (:mod:`vascmesh.mesh.correct` chooses
them, :mod:`vascmesh.corrections` reports them): each changes the model only near one
vessel or one furcation, and says by how much.

- :func:`bound_vessel_radius`: where a vessel's centerline bends tighter than its lumen
  can follow (curvature x radius near 1: the swept tube would fold on itself), the
  radius is lowered just enough to keep curvature x radius under a bound.
- :func:`scale_furcation_radius`: the lumen of a furcation and of the vessels where they
  meet it, thinned by a factor that tapers back to 1 over a few radii (thinner tubes
  separate sooner and bend less relative to their radius).

Cut positions are adjusted by :func:`vascmesh.model.fit.adjust_cuts`.
"""

from __future__ import annotations

import copy

import numpy as np

from vascmesh.errors import EditError
from vascmesh.model.base import ModelEdit, NetworkModel
from vascmesh.model.fit import _find_hairpins, _own_vessels, _rebuild_furcations
from vascmesh.model.geometry import arc_at_t, curvature, vessel_arc

#: samples per knot span where curvature is measured for the radius bound
_SAMPLES_PER_SPAN = 16


def _greville(vessel) -> np.ndarray:
    """Greville abscissae (K,) of the vessel's control points (where each one pulls)."""
    p = vessel.degree
    t = vessel.knots
    K = vessel.control_points.shape[0]
    return np.array([t[k + 1:k + p + 1].mean() for k in range(K)])


def bound_vessel_radius(model: NetworkModel, vessel: int, max_curvature_radius: float = 0.8,
                        t_range: tuple[float, float] | None = None):
    """Lower the radius of ``vessel`` where curvature x radius exceeds the bound.

    Each radius control point is capped at ``max_curvature_radius`` / (the largest
    curvature over the knot spans it shapes), in the swept part ``t_range`` (default the
    vessel's ``[t_start, t_end]``).  A clamped B-spline radius is a convex combination
    of the active control points, so the bound then holds everywhere there; the
    centerline is unchanged.

    Returns
    -------
    (ModelEdit, (t_lo, t_hi) the parameter range changed, the largest radius reduction in
    mm, and relative to the radius there) or None when the bound already holds.

    Raises
    ------
    EditError : unknown vessel or a bound not in (0, 1).
    """
    if not 0 <= vessel < len(model.vessels):
        raise EditError(f"vessel {vessel} does not exist (the model has {len(model.vessels)})")
    if not 0 < max_curvature_radius < 1:
        raise EditError(f"max_curvature_radius must be in (0, 1), got {max_curvature_radius}")
    v = model.vessels[vessel]
    lo, hi = (v.t_start, v.t_end) if t_range is None else t_range
    knots, p = v.knots, v.degree
    K = v.control_points.shape[0]
    n = max(64, _SAMPLES_PER_SPAN * (K - p))
    t = np.linspace(0.0, 1.0, n + 1)
    kappa = curvature(v, t)
    radius = v.evaluate(t)[:, 3]
    in_range = (t >= lo) & (t <= hi)
    if not in_range.any() or float((kappa * radius)[in_range].max()) <= max_curvature_radius:
        return None
    P = v.control_points.copy()
    changed = np.zeros(K, dtype=bool)
    for k in range(K):  # K <= 80 control points, each with its own support
        support = (t >= knots[k]) & (t <= knots[k + p + 1]) & in_range
        if not support.any():
            continue
        allowed = max_curvature_radius / max(float(kappa[support].max()), 1e-300)
        if P[k, 3] > allowed:
            P[k, 3] = allowed
            changed[k] = True
    if not changed.any():
        return None
    new = model.copy()
    w = copy.copy(v)
    w.control_points = P
    w.length_mm = float(vessel_arc(w)[1][-1])
    new.vessels[vessel] = w
    after = w.evaluate(t)[:, 3]
    drop = radius - after
    worst = int(np.argmax(drop))
    ks = np.flatnonzero(changed)
    t_lo, t_hi = float(knots[ks.min()]), float(knots[ks.max() + p + 1])
    rebuilt = _rebuild_furcations(new, [vessel]) if (t_lo <= v.t_start or t_hi >= v.t_end) else []
    _find_hairpins(new)
    edit = ModelEdit(new, (vessel,), tuple(rebuilt),
                     f"vessel {vessel}: radius lowered to keep curvature x radius <= {max_curvature_radius:g}")
    return edit, (t_lo, t_hi), float(drop[worst]), float(drop[worst] / max(radius[worst], 1e-300))


def scale_furcation_radius(model: NetworkModel, furcation: int, factor: float, taper_radii: float = 3.0):
    """Thin a furcation and the vessel ends that meet it by ``factor``.

    The parent from its inlet cut to its end, the internal vessels of a merged furcation,
    and each daughter from its start to its outlet cut get ``factor`` x their radius; the
    factor tapers linearly back to 1 over ``taper_radii`` radii beyond the cuts, on the
    radius control points (a convex combination: the radius stays positive and smooth).
    The furcation is then built again (its cuts found afresh for the thinner tubes), with
    the furcations at the changed vessels' other ends where the taper reaches them.

    Returns
    -------
    (ModelEdit, the largest radius reduction in mm).

    Raises
    ------
    EditError : unknown furcation or a factor not in (0, 1].
    """
    if not 0 <= furcation < len(model.furcations):
        raise EditError(f"furcation {furcation} does not exist (the model has {len(model.furcations)})")
    if not 0 < factor <= 1:
        raise EditError(f"factor must be in (0, 1], got {factor}")
    f = model.furcations[furcation]
    group = model.groups[furcation]
    new = model.copy()
    members = [group.parent, *group.internal, *(d for d, _ in group.daughters)]
    _own_vessels(new, members)
    worst = 0.0
    for vid in members:
        v = new.vessels[vid]
        s = arc_at_t(v, _greville(v))  # arc length of each control point, mm
        L = v.length_mm
        r = v.control_points[:, 3]
        if vid == group.parent:
            full = L - float(arc_at_t(v, v.t_end))  # from the inlet cut to the end
            dist = np.maximum(L - s - full, 0.0)
        elif vid in group.internal:
            dist = np.zeros_like(s)
        else:
            full = float(arc_at_t(v, v.t_start))  # from the start to the outlet cut
            dist = np.maximum(s - full, 0.0)
        ramp = np.clip(1.0 - dist / np.maximum(taper_radii * r, 1e-12), 0.0, 1.0)
        scale = 1.0 - (1.0 - factor) * ramp
        P = v.control_points.copy()
        P[:, 3] = r * scale
        worst = max(worst, float(np.max(r - P[:, 3])))
        v.control_points = P
        v.length_mm = float(vessel_arc(v)[1][-1])
    # fresh cuts for this furcation (the warm start would keep the thick tubes' cuts)
    fresh = copy.copy(new.groups[furcation])
    fresh.cuts = None
    new.groups[furcation] = fresh
    rebuilt = _rebuild_furcations(new, members)
    _find_hairpins(new)
    return ModelEdit(new, tuple(sorted(set(members))), tuple(rebuilt),
                     f"furcation {furcation}: radius x {factor:g} near the junction"), worst
