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
from vascmesh.model.base import NetworkModel
from vascmesh.model.fit import edit_record, find_hairpins, own_vessels, rebuild_furcations, thin_group
from vascmesh.model.geometry import arc_at_t, curvature, vessel_arc

#: samples per knot span where curvature is measured for the radius bound
_SAMPLES_PER_SPAN = 16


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
    if t_lo <= v.t_start or t_hi >= v.t_end:
        rebuild_furcations(new, [vessel])
    find_hairpins(new)
    edit = edit_record(model, new, f"vessel {vessel}: radius lowered to keep curvature x radius <= "
                                   f"{max_curvature_radius:g}")
    return edit, (t_lo, t_hi), float(drop[worst]), float(drop[worst] / max(radius[worst], 1e-300))


def scale_furcation_radius(model: NetworkModel, furcation: int, factor: float, taper_radii: float = 3.0,
                           protect=()):
    """Thin a furcation and the vessel ends that meet it by ``factor``.

    The parent from its inlet cut to its end, the internal vessels of a merged furcation,
    and each daughter from its start to its outlet cut get ``factor`` x their radius; the
    factor tapers linearly back to 1 over ``taper_radii`` radii beyond the cuts, on the
    radius control points (a convex combination: the radius stays positive and smooth).
    The furcation is then built again (its cuts found afresh for the thinner tubes), with
    the furcations at the changed vessels' other ends where the taper reaches them; the
    taper stays within the swept range of a vessel ending in a furcation of ``protect``
    (ids: :func:`vascmesh.model.fit.thin_group`).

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
    own_vessels(new, members)
    worst, _ = thin_group(new.vessels, group, factor, taper_radii, protect=frozenset(protect))
    # fresh cuts for this furcation (the warm start would keep the thick tubes' cuts)
    _rebuild_afresh(new, furcation, members)
    return edit_record(model, new, f"furcation {furcation}: radius x {factor:g} near the junction"), worst


def regularize_furcation(model: NetworkModel, furcation: int, spread_deg: float = 30.0,
                         max_turn_deg: float = 40.0, reach_radii: float = 3.0):
    """Give a furcation a regular junction: its daughters leave the furcation point straight,
    in the plane of their own directions, ``spread_deg`` either side of their bisector,
    which turns at most ``max_turn_deg`` from the parent, and join their data again
    ``reach_radii`` radii further on (the daughters' data nearer the junction are replaced).

    The last resort of :mod:`vascmesh.mesh.correct` for a block no cut or blend makes
    meshable: a junction whose data kink, run back, or fuse the daughters for several radii
    gets the shape of a regular Y, which the bifurcation block meshes well, and only there.

    Returns
    -------
    (ModelEdit, the largest distance (mm) from a replaced data point to the new daughter
    centerline, and that distance in local radii).

    Raises
    ------
    EditError : unknown furcation, not a bifurcation, or a daughter that was not fitted.
    """
    from vascmesh.geometry import unit
    from vascmesh.model.geometry import t_at_arc

    if not 0 <= furcation < len(model.furcations):
        raise EditError(f"furcation {furcation} does not exist (the model has {len(model.furcations)})")
    f = model.furcations[furcation]
    if f.degree != 2 or f.internal:
        raise EditError(f"furcation {furcation}: the junction is regularised for plain bifurcations only")
    pv = model.vessels[f.parent]
    origin = pv.evaluate(1.0)[0, :3]
    p_dir = unit(pv.evaluate(1.0, 1)[0, :3])
    # the daughters' own directions, seen from past the junction
    reach_t, dirs, radii = [], [], []
    for d in f.daughters:
        dv = model.vessels[d]
        r_d = float(dv.evaluate(0.0)[0, 3])
        t_far = float(t_at_arc(dv, min(dv.length_mm, (reach_radii + 2.0) * r_d)))
        reach_t.append(t_far)
        dirs.append(unit(dv.evaluate(t_far)[0, :3] - origin))
        radii.append(r_d)
    dirs = np.array(dirs)
    bis = unit(dirs[0] + dirs[1]) if np.linalg.norm(dirs[0] + dirs[1]) > 1e-9 else p_dir
    turn = np.degrees(np.arccos(np.clip(bis @ p_dir, -1.0, 1.0)))
    if turn > max_turn_deg:  # turn the bisector back toward the parent
        axis = unit(np.cross(p_dir, bis))
        from vascmesh.geometry import rotate_about

        bis = unit(rotate_about(p_dir[None], np.zeros(3), axis, max_turn_deg)[0])
    normal = np.cross(dirs[0], dirs[1])
    if np.linalg.norm(normal) < 1e-9:
        normal = np.cross(bis, p_dir)
    if np.linalg.norm(normal) < 1e-9:
        from vascmesh.geometry import any_perpendicular

        normal = any_perpendicular(bis)
    normal = unit(normal - (normal @ bis) * bis)
    side = unit(np.cross(normal, bis))  # in the daughters' plane, perpendicular to the bisector
    sign = np.sign(side @ (dirs[0] - dirs[1])) or 1.0
    a = np.radians(spread_deg)
    canonical = [unit(np.cos(a) * bis + sign * np.sin(a) * side), unit(np.cos(a) * bis - sign * np.sin(a) * side)]
    new = model.copy()
    own_vessels(new, list(f.daughters))
    worst_mm, worst_r = 0.0, 0.0
    for k, d in enumerate(f.daughters):
        dist_mm, dist_r = _straight_start(new, model.vessels[d], pv, origin, canonical[k], reach_radii * radii[k])
        worst_mm, worst_r = max(worst_mm, dist_mm), max(worst_r, dist_r)
    _rebuild_afresh(new, furcation, list(f.daughters))
    return edit_record(model, new, f"furcation {furcation}: junction regularised"), worst_mm, worst_r


def _rebuild_afresh(new: NetworkModel, furcation: int, vessels) -> None:
    """In ``new`` (a copy), rebuild the furcations touching ``vessels``, ``furcation``'s cuts
    found afresh (a warm start would keep the old shape's cuts), and find its hairpins
    again (:func:`edit_record` then names every vessel and furcation that changed)."""
    fresh = copy.copy(new.groups[furcation])
    fresh.cuts = None
    new.groups[furcation] = fresh
    rebuild_furcations(new, vessels)
    find_hairpins(new)


#: a reshaped daughter's data are replaced over this many times its straight start's length
#: (:func:`_straight_start`)
REPLACED_REACH = 1.5


def _straight_start(new: NetworkModel, old, upstream, origin, direction, reach: float) -> tuple[float, float]:
    """Refit daughter ``old.id`` in ``new`` (its entry owned) with the data of its first
    ``1.5 x reach`` mm replaced by a straight start from ``origin`` along ``direction``
    (unit), ``reach`` mm long, pinned to ``upstream``'s end; returns how far the junction
    moved (the old centerline and the replaced data from the new one), in mm and in radii."""
    from vascmesh.model import spline
    from vascmesh.model.fit import fit_vessel, vessel_problem
    from vascmesh.model.geometry import sample_polyline, t_at_arc

    network = new.network
    dv = new.vessels[old.id]
    problem, pinned = vessel_problem(network, network.topology().branch(dv.branch), upstream, new.options)
    data = problem.data
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(data[:, :3], axis=0), axis=1))])
    radius = float(old.evaluate(0.0)[0, 3])
    near = (arc > 0) & (arc < REPLACED_REACH * reach)
    # sampled every quarter radius (sparse files have no point there to move)
    n_new = max(2, int(np.ceil(reach / (0.25 * radius))))
    s_new = reach * np.arange(1, n_new + 1) / n_new
    r_new = np.interp(s_new, arc, data[:, 3])
    straight = np.column_stack([origin + s_new[:, None] * direction, r_new])
    kept = data[~near]
    merged = np.vstack([kept[:1], straight, kept[1:]])
    u_new, _ = spline.chord_parameter(merged)
    K = spline.n_control_points(merged.shape[0], new.options["control_ratio"], new.options["max_control"])
    problem = spline.PSplineProblem(u=u_new, data=merged, knots=spline.clamped_knots(K), order=problem.order,
                                    fixed=problem.fixed)
    dv.problem = problem
    dv.fixed_start = pinned
    fit_vessel(dv, problem, None, None, new.options)
    t_old = np.linspace(0.0, float(t_at_arc(old, REPLACED_REACH * reach)), 64)
    probes = old.evaluate(t_old)[:, :3]
    if near.any():
        probes = np.vstack([probes, data[near, :3]])
    dist, rr, _ = sample_polyline(dv, 400)[0].nearest(probes)
    return float(dist.max()), float((dist / np.maximum(rr, 1e-12)).max())


def turn_daughters(model: NetworkModel, furcation: int, max_angle_deg: float = 60.0, reach_radii: float = 3.0):
    """Turn the daughters of a furcation that leave backwards: a daughter whose direction
    (seen from ``reach_radii + 2`` radii on) makes more than ``max_angle_deg`` with the end
    tangent of the vessel it leaves gets a straight start at ``max_angle_deg``, in the plane
    of the two directions, and joins its data again ``reach_radii`` radii on.

    Unlike :func:`regularize_furcation` it applies to any furcation, merged ones included
    (a daughter of an internal vessel is turned against that vessel), and keeps the
    daughters that leave forwards as they are.

    Returns
    -------
    (ModelEdit, the largest distance (mm) from a replaced data point or the old centerline
    to the new one, and that distance in local radii).

    Raises
    ------
    EditError : unknown furcation, an unfitted daughter, or no daughter over the angle.
    """
    from vascmesh.geometry import any_perpendicular, unit
    from vascmesh.model.geometry import t_at_arc

    if not 0 <= furcation < len(model.furcations):
        raise EditError(f"furcation {furcation} does not exist (the model has {len(model.furcations)})")
    if not 0 < max_angle_deg < 180:
        raise EditError(f"max_angle_deg must be in (0, 180), got {max_angle_deg}")
    f = model.furcations[furcation]
    ends = {model.vessels[v].end_point: model.vessels[v] for v in (f.parent, *f.internal)}
    turns = []
    for d in f.daughters:
        dv = model.vessels[d]
        up = ends.get(dv.start_point)
        if up is None or dv.branch < 0 or dv.problem is None:
            continue
        origin = up.evaluate(1.0)[0, :3]
        axis = unit(up.evaluate(1.0, 1)[0, :3])
        r_d = float(dv.evaluate(0.0)[0, 3])
        far = dv.evaluate(float(t_at_arc(dv, min(dv.length_mm, (reach_radii + 2.0) * r_d))))[0, :3]
        direction = unit(far - origin)
        angle = float(np.degrees(np.arccos(np.clip(direction @ axis, -1.0, 1.0))))
        if angle <= max_angle_deg:
            continue
        side = direction - (direction @ axis) * axis
        side = unit(side) if np.linalg.norm(side) > 1e-9 else any_perpendicular(axis)
        a = np.radians(max_angle_deg)
        turns.append((d, up, origin, unit(np.cos(a) * axis + np.sin(a) * side), reach_radii * r_d))
    if not turns:
        raise EditError(f"furcation {furcation}: no daughter leaves at more than {max_angle_deg:g} deg")
    new = model.copy()
    moved = [d for d, *_ in turns]
    own_vessels(new, moved)
    worst_mm, worst_r = 0.0, 0.0
    for d, up, origin, direction, reach in turns:
        dist_mm, dist_r = _straight_start(new, model.vessels[d], up, origin, direction, reach)
        worst_mm, worst_r = max(worst_mm, dist_mm), max(worst_r, dist_r)
    _rebuild_afresh(new, furcation, moved)
    description = f"furcation {furcation}: daughters {sorted(moved)} turned to {max_angle_deg:g} deg"
    return edit_record(model, new, description), worst_mm, worst_r
