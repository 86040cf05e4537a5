"""The parametric furcation model (Zakaria et al. 2008; Decroocq et al., MedIA 2023).

The furcation surface is the union of tubes sharing the inlet section: one 4-D tube
per daughter, running along the parent from the inlet cut to the furcation point and
then along the daughter to its outlet cut.  Because every daughter spline starts at
the parent's end with the parent's 4-D tangent (the junction constraint of
:mod:`vascmesh.model.fit`), each tube is C1 and the union is watertight.

Parameters of the model:

- inlet: the parent section ``inlet_cut_radii`` parent radii upstream of the furcation
  point (shrunk towards ``0.5`` radius when the parent is short);
- apex points: for each pair of neighbouring daughters (ordered around the parent
  axis), the most downstream point where their tube surfaces still meet, i.e. where
  the daughters separate; found along the inner wall line of one tube (the wall
  points facing the other tube) as the last crossing of the other tube's surface;
- outlets: each daughter's section ``outlet_cut_radii`` daughter radii downstream of
  its apex points, pushed further until the outlet disc lies outside every other
  tube (so the furcation block cannot self-intersect).

Beyond the anchor: non-planar n-furcations are handled by ordering the daughters by
azimuth around the inlet normal and taking the apexes cyclically (degree apexes);
planar ones (all daughters in one plane with the parent) get degree - 1 apexes.
Furcations too close to be cut apart (the vessel between them cannot hold the upstream
outlet cut, the downstream inlet cut and a minimal swept length) are merged into one
n-furcation whose tubes run through the separating vessel: merging keeps every tube
a single C1 curve, while decomposing would need a virtual vessel shorter than the cuts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vascmesh.model.base import FurcationModel, Section
from vascmesh.model.geometry import JoinedCurve, Polyline, arc_at_t, curvature, sample_polyline, t_at_arc


@dataclass
class Group:
    """A (possibly merged) furcation before modelling: parent vessel, daughters with the
    internal vessels their tubes run through."""

    point: int
    parent: int
    daughters: list = field(default_factory=list)  # [(vessel id, [internal vessel ids])]
    internal: list = field(default_factory=list)


class CutConflict(Exception):
    """The parent of a group is too short to hold its cuts (the group must merge upstream)."""


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _section(curve, t) -> Section:
    e = curve.evaluate(t)[0]
    return Section(center=e[:3].copy(), normal=curve.tangent(t)[0].copy(), radius=float(e[3]))


def order_daughters(inlet: Section, directions: np.ndarray):
    """Order daughters around the inlet normal.

    Returns the order and whether the furcation is planar (then degree - 1 apexes, between
    consecutive daughters in the plane; otherwise degree apexes, cyclic by azimuth).
    """
    n = inlet.normal
    d = _unit(directions)
    degree = d.shape[0]
    if degree == 2:
        return np.arange(2), True
    # Planar: the daughter directions and the parent axis span a plane.
    stack = np.vstack([n, d])
    sv = np.linalg.svd(stack - 0.0, compute_uv=False)
    if sv[2] / sv[0] < 0.1:
        _, _, vt = np.linalg.svd(stack)
        normal_plane = vt[2]
        side = np.cross(normal_plane, n)
        angle = np.arctan2(d @ side, d @ n)
        return np.argsort(angle), True
    ref = _unit(np.cross(n, np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])))
    w = np.cross(n, ref)
    azimuth = np.arctan2(d @ w, d @ ref)
    return np.argsort(azimuth), False


def apex_between(tube_i, tube_j, n: int = 200):
    """The apex of two tubes sharing the inlet: the last point along tube i's wall facing
    tube j where it crosses tube j's surface.  Returns (point (3,), t on tube i)."""
    poly_j, _ = sample_polyline(tube_j, 400)
    t = np.linspace(0.0, 1.0, n)
    e = tube_i.evaluate(t)
    c, r = e[:, :3], e[:, 3]
    tangent = tube_i.tangent(t)

    def wall_sd(tt, cc, rr, tan):
        # Inner wall point of tube i facing tube j, and its signed distance to tube j.
        _, _, f = poly_j.nearest(cc)
        k = np.clip(f.astype(int), 0, poly_j.points.shape[0] - 2)
        w = f - k
        q = (1 - w[:, None]) * poly_j.points[k] + w[:, None] * poly_j.points[k + 1]
        v = q - cc
        v = v - np.einsum("ij,ij->i", v, tan)[:, None] * tan
        ok = np.linalg.norm(v, axis=1) > 1e-9 * rr
        wall = cc + rr[:, None] * _unit(v)
        dist, rj, _ = poly_j.nearest(wall)
        return wall, np.where(ok, dist - rj, 0.0)

    wall, sd = wall_sd(t, c, r, tangent)
    inside = np.flatnonzero(sd < -1e-3 * r)
    if inside.size == 0:
        k = 0
    else:
        k = int(inside[-1])
    if k >= n - 1:
        return wall[-1], 1.0
    lo, hi = t[k], t[k + 1]
    for _ in range(20):  # bisection on the sign change of the signed distance
        mid = 0.5 * (lo + hi)
        em = tube_i.evaluate(mid)
        wm, sdm = wall_sd(None, em[:, :3], em[:, 3], tube_i.tangent(mid))
        if sdm[0] < 0:
            lo = mid
        else:
            hi = mid
    em = tube_i.evaluate(0.5 * (lo + hi))
    wm, _ = wall_sd(None, em[:, :3], em[:, 3], tube_i.tangent(0.5 * (lo + hi)))
    return wm[0], 0.5 * (lo + hi)


def circle_points(section: Section, n: int = 48) -> np.ndarray:
    """Points (n, 3) on the boundary circle of a section."""
    nrm = section.normal
    ref = np.array([1.0, 0, 0]) if abs(nrm[0]) < 0.9 else np.array([0, 1.0, 0])
    u = _unit(np.cross(nrm, ref))
    v = np.cross(nrm, u)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return section.center + section.radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)


def _path_pieces(vessels, parent, t_in, path, daughter, t_out):
    pieces = [(vessels[parent], t_in, 1.0)]
    pieces += [(vessels[v], 0.0, 1.0) for v in path]
    pieces.append((vessels[daughter], 0.0, t_out))
    return pieces


def build_group(vessels, group: Group, fid: int, options: dict, warnings: list) -> FurcationModel:
    """Model one (merged) furcation and set the cut parameters of the vessels around it.

    The parent's ``t_start`` must already be final (groups are built upstream first).
    Raises CutConflict when the parent cannot hold the inlet cut.
    """
    beta = options["inlet_cut_radii"]
    alpha = options["outlet_cut_radii"]
    min_sweep = options["min_sweep_radii"]
    pv = vessels[group.parent]
    L_p = pv.length_mm
    r_f = float(pv.evaluate(1.0)[0, 3])
    s_lo = arc_at_t(pv, pv.t_start) + min_sweep * r_f if pv.upstream_furcation >= 0 else min_sweep * r_f
    s_in = L_p - beta * r_f
    if s_in < s_lo:
        s_in = s_lo
        if s_in > L_p - 0.5 * r_f:
            if pv.upstream_furcation >= 0:
                raise CutConflict(group.parent)
            s_in = max(0.0, min(s_in, L_p - 0.5 * r_f))
            warnings.append(f"vessel {pv.id}: too short for the inlet cut of furcation at point {group.point}")
    t_in = float(t_at_arc(pv, s_in))

    # Tubes over a generous stretch of each daughter, to find the apexes.
    reach = []
    for d, path in group.daughters:
        dv = vessels[d]
        reach.append(float(t_at_arc(dv, min(dv.length_mm, 8.0 * r_f + 4.0 * float(dv.evaluate(0.0)[0, 3])))))
    long_tubes = [JoinedCurve(_path_pieces(vessels, group.parent, t_in, path, d, tr))
                  for (d, path), tr in zip(group.daughters, reach)]
    inlet = _section(pv, t_in)
    directions = np.array([tb.evaluate(1.0)[0, :3] - inlet.center for tb in long_tubes])
    order, planar = order_daughters(inlet, directions)
    daughters = [group.daughters[i] for i in order]
    long_tubes = [long_tubes[i] for i in order]
    degree = len(daughters)
    pairs = [(k, k + 1) for k in range(degree - 1)]
    if not planar:
        pairs.append((degree - 1, 0))
    apex = []
    for i, j in pairs:
        apex.append(apex_between(long_tubes[i], long_tubes[j])[0])
    apex = np.array(apex).reshape(-1, 3)

    polys = [sample_polyline(tb, 300)[0] for tb in long_tubes]
    t_outs = []
    for k, (d, path) in enumerate(daughters):
        dv = vessels[d]
        poly_d, t_d = sample_polyline(dv, 300)
        adjacent = [a for a, (i, j) in enumerate(pairs) if k in (i, j)]
        s_apex = 0.0
        if adjacent:
            _, _, f = poly_d.nearest(apex[adjacent])
            s_apex = float(np.max(arc_at_t(dv, np.interp(f, np.arange(t_d.size), t_d))))
        if path:  # the apex may lie on the internal vessels: measure from the daughter's start
            s_apex = max(s_apex, 0.0)
        L_d = dv.length_mm
        s_hi = L_d - min_sweep * float(dv.evaluate(1.0)[0, 3])
        s_out = s_apex + alpha * float(dv.evaluate(t_at_arc(dv, s_apex))[0, 3])
        # Push the outlet downstream until its disc is clear of every other tube.
        others = [polys[j] for j in range(degree) if j != k]
        for _ in range(40):
            if s_out >= s_hi:
                break
            sec = _section(dv, float(t_at_arc(dv, s_out)))
            ring = circle_points(sec)
            clear = all((p.nearest(ring)[0] - p.nearest(ring)[1]).min() > 0 for p in others)
            if clear:
                break
            s_out += 0.25 * sec.radius
        if s_out >= s_hi:
            s_out = max(min(s_out, s_hi), 0.5 * L_d if s_hi <= 0 else min(s_hi, s_out))
            warnings.append(f"vessel {d}: too short for the outlet cut of furcation at point {group.point}")
        t_outs.append(float(t_at_arc(dv, s_out)))

    tubes = [JoinedCurve(_path_pieces(vessels, group.parent, t_in, path, d, to))
             for (d, path), to in zip(daughters, t_outs)]
    outlets = [_section(vessels[d], to) for (d, _), to in zip(daughters, t_outs)]
    apical = []
    for a, (i, j) in enumerate(pairs):
        poly, tt = sample_polyline(tubes[i], 300)
        _, _, f = poly.nearest(apex[a:a + 1])
        apical.append(_section(tubes[i], float(np.interp(f[0], np.arange(tt.size), tt))))

    pv.t_end = t_in
    pv.downstream_furcation = fid
    for (d, path), to in zip(daughters, t_outs):
        vessels[d].t_start = to
        vessels[d].upstream_furcation = fid
    for v in group.internal:
        vessels[v].t_start = vessels[v].t_end = 0.5
        vessels[v].upstream_furcation = vessels[v].downstream_furcation = fid
    return FurcationModel(
        id=fid, point=int(group.point), parent=int(group.parent), daughters=[int(d) for d, _ in daughters],
        inlet=inlet, outlets=outlets, tubes=tubes, apex=apex, apical_sections=apical,
        internal=[int(v) for v in group.internal],
    )


def check_furcation(furcation: FurcationModel, n: int = 200) -> list[str]:
    """Problems that would make the furcation surface self-intersect, found by sampling.

    Checks: each tube is a regular canal surface (curvature x radius < 1); each outlet
    disc lies outside every other tube; the apexes lie downstream of the inlet plane.
    Returns an empty list for a valid furcation.
    """
    problems = []
    t = np.linspace(0, 1, n)
    for k, tube in enumerate(furcation.tubes):
        kr = curvature(tube, t) * tube.evaluate(t)[:, 3]
        if kr.max() >= 1.0:
            problems.append(f"tube {k}: curvature x radius reaches {kr.max():.2f} (folds on itself)")
    polys = [sample_polyline(tb, 400)[0] for tb in furcation.tubes]
    for k, outlet in enumerate(furcation.outlets):
        ring = circle_points(outlet, 64)
        for j, p in enumerate(polys):
            if j == k:
                continue
            d, r, _ = p.nearest(ring)
            if (d - r).min() <= 0:
                problems.append(f"outlet {k} cuts into tube {j} (depth {-(d - r).min():.3f} mm)")
    for a, point in enumerate(np.atleast_2d(furcation.apex)):
        if (point - furcation.inlet.center) @ furcation.inlet.normal <= 0:
            problems.append(f"apex {a} lies upstream of the inlet section")
    return problems


def furcation_angles(furcation: FurcationModel, vessels) -> dict:
    """Model-based branch angles of one furcation, degrees.

    The parent direction is the inlet normal; each daughter's direction runs from its
    apical point (the daughter's centerline point level with its nearest apex) to its
    outlet section centre.
    """
    n_in = furcation.inlet.normal
    dirs = []
    apex = np.atleast_2d(furcation.apex)
    for k, d in enumerate(furcation.daughters):
        dv = vessels[d]
        poly, tt = sample_polyline(dv, 300, 0.0, max(dv.t_start, 1e-6))
        dist, _, f = poly.nearest(apex)
        start = poly.points[int(round(f[np.argmin(dist)]))]
        v = furcation.outlets[k].center - start
        if np.linalg.norm(v) < 1e-9:
            v = furcation.outlets[k].normal
        dirs.append(_unit(v))
    dirs = np.array(dirs)
    to_parent = np.degrees(np.arccos(np.clip(dirs @ n_in, -1, 1)))
    between = np.degrees(np.arccos(np.clip(dirs @ dirs.T, -1, 1)))
    return {
        "furcation": furcation.id,
        "point": furcation.point,
        "parent": furcation.parent,
        "daughters": list(furcation.daughters),
        "daughter_parent_deg": to_parent.tolist(),
        "between_daughters_deg": between.tolist(),
    }
