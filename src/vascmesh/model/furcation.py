"""The parametric furcation model (Zakaria et al. 2008; Decroocq et al., MedIA 2023).

The furcation surface is the union of tubes sharing the inlet section: one 4-D tube
per daughter, from the inlet cut on the parent to that daughter's outlet cut.  Each
tube is a cubic Hermite curve whose end derivatives are the vessels' 4-D tangents at
the cuts, so the model (swept vessels + furcation blocks) is C1 at every junction by
construction, and the tube is smooth even where the data kink at the furcation point
(BraVa's sparse, back-tracking points near furcations).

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

from vascmesh.geometry import unit
from vascmesh.model.base import FurcationModel, Section
from vascmesh.model.geometry import HermiteTube, JoinedCurve, arc_at_t, curvature, sample_polyline, t_at_arc


@dataclass
class Group:
    """A (possibly merged) furcation before modelling: parent vessel, daughters with the
    internal vessels their tubes run through."""

    point: int
    parent: int
    daughters: list = field(default_factory=list)  # [(vessel id, [internal vessel ids])]
    internal: list = field(default_factory=list)
    cuts: tuple | None = None  # (inlet arc mm, {daughter: outlet arc mm}) of the last build
    # this furcation's own outlet / inlet cut distances in radii (None: the model options);
    # set by :func:`vascmesh.model.fit.adjust_cuts` where the mesher needs longer cuts
    outlet_cut_radii: float | None = None
    inlet_cut_radii: float | None = None
    # the Hermite blend reaches of this furcation's tubes (None: BLEND_RADII)
    blend_radii: tuple | None = None


class CutConflict(Exception):
    """The parent of a group is too short to hold its cuts (the group must merge upstream)."""


def _section(curve, t) -> Section:
    e = curve.evaluate(t)[0]
    return Section(center=e[:3].copy(), normal=curve.tangent(t)[0].copy(), radius=float(e[3]))


def order_daughters(inlet: Section, directions: np.ndarray):
    """Order daughters around the inlet normal.

    Returns the order and whether the furcation is planar (then degree - 1 apexes, between
    consecutive daughters in the plane; otherwise degree apexes, cyclic by azimuth).
    """
    n = inlet.normal
    d = unit(directions)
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
    ref = unit(np.cross(n, np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])))
    w = np.cross(n, ref)
    azimuth = np.arctan2(d @ w, d @ ref)
    return np.argsort(azimuth), False


def apex_between(tube_i, tube_j, n: int = 200, n_other: int = 400):
    """The apex of two tubes sharing the inlet: the last point along tube i's wall facing
    tube j where it crosses tube j's surface.  Returns (point (3,), t on tube i)."""
    poly_j, _ = sample_polyline(tube_j, n_other)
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
        wall = cc + rr[:, None] * unit(v)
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
    # Linear interpolation of the signed distance between the last inside sample and the
    # next one (200 samples along the tube: the apex is placed to ~0.5 % of its length).
    w = sd[k] / (sd[k] - sd[k + 1]) if sd[k] != sd[k + 1] else 0.0
    t_apex = float(t[k] + np.clip(w, 0.0, 1.0) * (t[k + 1] - t[k]))
    em = tube_i.evaluate(t_apex)
    wm, _ = wall_sd(None, em[:, :3], em[:, 3], tube_i.tangent(t_apex))
    return wm[0], t_apex


def circle_points(section: Section, n: int = 48) -> np.ndarray:
    """Points (n, 3) on the boundary circle of a section."""
    nrm = section.normal
    ref = np.array([1.0, 0, 0]) if abs(nrm[0]) < 0.9 else np.array([0, 1.0, 0])
    u = unit(np.cross(nrm, ref))
    v = np.cross(nrm, u)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return section.center + section.radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)


# Tangent lengths tried for the Hermite tubes, in chords: 9 log-spaced values each end.
_LENGTHS = np.geomspace(0.35, 3.0, 9)
_T = np.linspace(0.0, 1.0, 33)
# Hermite basis (value, first, second derivative) at _T: columns p0, d0, p1, d1.
_H = [np.stack(h, axis=1) for h in (
    (2 * _T**3 - 3 * _T**2 + 1, _T**3 - 2 * _T**2 + _T, -2 * _T**3 + 3 * _T**2, _T**3 - _T**2),
    (6 * _T**2 - 6 * _T, 3 * _T**2 - 4 * _T + 1, -6 * _T**2 + 6 * _T, 3 * _T**2 - 2 * _T),
    (12 * _T - 6, 6 * _T - 4, -12 * _T + 6, 6 * _T - 2))]


def tube_tangent_lengths(a, ta, b, tb):
    """Hermite tangent lengths (mm) of the tube from (a, ta) to (b, tb) that keep it least bent.

    ``a``, ``b``: (4,) end points (x, y, z, r); ``ta``, ``tb``: (4,) 4-D tangents scaled to
    unit spatial length (radius slope per mm).  The tube's shape depends on the two
    lengths only: they are chosen on a 9 x 9 grid (0.35 to 3 chords, all candidates
    evaluated at once) to minimise the largest curvature x radius along it, so the swept
    furcation tube cannot fold (kappa r < 1) where the default (one chord each, as in
    Zakaria et al.) would, e.g. when a daughter leaves at a wide angle close to the
    inlet.  Ties go to the candidate nearest one chord each.

    Returns (length at a, length at b, largest curvature x radius of that tube).
    """
    chord = max(float(np.linalg.norm(b[:3] - a[:3])), 1e-9)
    la, lb = np.meshgrid(chord * _LENGTHS, chord * _LENGTHS, indexing="ij")
    la, lb = la.ravel(), lb.ravel()  # (C,)
    # position / derivatives for every candidate: fixed part plus length x tangent part
    out = []
    for h in _H:
        fixed = h[:, 0:1] * a + h[:, 2:3] * b  # (S, 4)
        out.append(fixed[None] + la[:, None, None] * (h[:, 1:2] * ta)[None]
                   + lb[:, None, None] * (h[:, 3:4] * tb)[None])  # (C, S, 4)
    value, d1, d2 = out
    v1, v2 = d1[..., :3], d2[..., :3]
    cross = np.stack([v1[..., 1] * v2[..., 2] - v1[..., 2] * v2[..., 1],
                      v1[..., 2] * v2[..., 0] - v1[..., 0] * v2[..., 2],
                      v1[..., 0] * v2[..., 1] - v1[..., 1] * v2[..., 0]], axis=-1)
    speed = np.sqrt((v1**2).sum(axis=-1))
    kappa = np.sqrt((cross**2).sum(axis=-1)) / np.maximum(speed, 1e-12) ** 3
    radius = value[..., 3]
    kr = np.where(radius > 0, kappa * radius, np.inf).max(axis=1)
    kr = np.where(speed.min(axis=1) > 1e-6 * chord, kr, np.inf)  # no cusp
    score = kr + 1e-3 * (np.log(la / chord) ** 2 + np.log(lb / chord) ** 2)
    best = int(np.argmin(score))
    return float(la[best]), float(lb[best]), float(kr[best])


#: the Hermite blend of a furcation tube reaches this many radii (at most) from the furcation
#: point along the parent and along the daughter, tried in order until the tube bends no
#: tighter than the bound (the last, infinite, spans the whole tube); beyond it the tube is
#: the vessel itself.  Cuts within 6 radii (nearly all) get one Hermite over the whole
#: tube: it smooths the kink the data make at the junction (ICA furcation 1: a 1.5-radius
#: blend kept the kink and its block inverted, the whole-tube blend gives 0.49)
BLEND_RADII = (6.0, 9.0, np.inf)


def _hermite(a, ta, b, tb) -> HermiteTube:
    la, lb, kr = tube_tangent_lengths(a, ta, b, tb)
    return HermiteTube(a, ta * la, b, tb * lb, max_curvature_radius=kr)


def _tangent4(vessel, t) -> tuple[np.ndarray, np.ndarray]:
    e, d = vessel.evaluate(t)[0], vessel.evaluate(t, 1)[0]
    return e, d / np.linalg.norm(d[:3])


def _hermite_tube(vessels, parent: int, t_in: float, daughter: int, t_out: float, max_kr: float = 0.48,
                  blend_radii=BLEND_RADII):
    """The tube from the parent's inlet section to a daughter's outlet section.

    Near the furcation point the tube is a cubic Hermite blend whose end derivatives are
    the vessels' 4-D tangents (direction and radius slope per mm) scaled by the lengths of
    :func:`tube_tangent_lengths`, so position, direction and radius are continuous and it
    bends as little as its ends allow.  The blend reaches :data:`BLEND_RADII` radii along
    each vessel (the shortest that keeps curvature x radius under ``max_kr``); beyond, up
    to the cuts, the tube is the vessels themselves (``max_curvature_radius`` is then the
    blend's: the cut search controls it).  When the cuts are close (the usual
    1-3 radii) the blend spans the whole tube (a plain Hermite tube); when the model had to
    cut far from the furcation (a daughter leaving almost parallel to its sibling), a
    single cubic over tens of radii would leave the tortuous vessel it stands for.
    """
    pv, dv = vessels[parent], vessels[daughter]
    s_in = float(arc_at_t(pv, t_in))
    s_out = float(arc_at_t(dv, t_out))
    L = pv.length_mm
    r_p = float(pv.evaluate(1.0)[0, 3])
    r_d = float(dv.evaluate(0.0)[0, 3])
    best = None
    for k in blend_radii:
        b_p = min(k * r_p, L - s_in)
        b_d = min(k * r_d, s_out)
        whole = b_p >= L - s_in - 1e-9 and b_d >= s_out - 1e-9
        t_a = t_in if b_p >= L - s_in - 1e-9 else float(t_at_arc(pv, L - b_p))
        t_b = t_out if b_d >= s_out - 1e-9 else float(t_at_arc(dv, b_d))
        a, ta = _tangent4(pv, t_a)
        b, tb = _tangent4(dv, t_b)
        blend = _hermite(a, ta, b, tb)
        # the cuts control the blend's bending; the vessel pieces bend as the fit lets them
        # anywhere along the vessel (their bound is the vessel's own)
        kr = blend.max_curvature_radius
        if whole:
            tube = blend
        else:
            pieces = ([(pv, t_in, t_a)] if t_a > t_in else []) + [(blend, 0.0, 1.0)] + \
                     ([(dv, t_b, t_out)] if t_out > t_b else [])
            tube = JoinedCurve(pieces, max_curvature_radius=kr)
        if best is None or kr < best[0]:
            best = (kr, tube)
        if kr <= max_kr or whole:
            break
    return best[1]


def _data_tube(vessels, parent, t_in, path, daughter, t_reach):
    """The vessels themselves joined (parent end, internal vessels, daughter start): used
    only to place the first apex estimate."""
    pieces = [(vessels[parent], t_in, 1.0)]
    pieces += [(vessels[v], 0.0, 1.0) for v in path]
    pieces.append((vessels[daughter], 0.0, t_reach))
    return JoinedCurve(pieces)


def _clear(ring, polys) -> bool:
    for p in polys:
        d, r, _ = p.nearest(ring)
        if (d - r).min() <= 0:
            return False
    return True


def build_group(vessels, group: Group, fid: int, options: dict, warnings: list,
                warm_start: bool = False) -> FurcationModel:
    """Model one (merged) furcation and set the cut parameters of the vessels around it.

    The parent's ``t_start`` must already be final (groups are built upstream first).
    ``warm_start`` (edits): the cut search starts from the last build's cuts where those
    were longer, so a drag does not search again for the lengths it already found
    (cuts then never shorten during an edit session; a fresh fit finds the shortest).
    Raises CutConflict when the parent cannot hold the inlet cut.
    """
    beta = options["inlet_cut_radii"] if group.inlet_cut_radii is None else group.inlet_cut_radii
    alpha = options["outlet_cut_radii"] if group.outlet_cut_radii is None else group.outlet_cut_radii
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
    inlet = _section(pv, t_in)

    # 1. First apex estimate on the vessels themselves, over a generous stretch of each daughter.
    reach = []
    for d, _ in group.daughters:
        dv = vessels[d]
        reach.append(float(t_at_arc(dv, min(dv.length_mm, 8.0 * r_f + 4.0 * float(dv.evaluate(0.0)[0, 3])))))
    data_tubes = [_data_tube(vessels, group.parent, t_in, path, d, tr)
                  for (d, path), tr in zip(group.daughters, reach)]
    directions = np.array([tb.evaluate(1.0)[0, :3] - inlet.center for tb in data_tubes])
    order, planar = order_daughters(inlet, directions)
    daughters = [group.daughters[i] for i in order]
    data_tubes = [data_tubes[i] for i in order]
    degree = len(daughters)
    pairs = [(k, k + 1) for k in range(degree - 1)]
    if not planar:
        pairs.append((degree - 1, 0))
    apex = np.array([apex_between(data_tubes[i], data_tubes[j], 100, 200)[0] for i, j in pairs]).reshape(-1, 3)

    # 2. Outlet cuts alpha radii past the apexes (measured along each daughter).  A planar
    #    n-furcation is meshed as successive bifurcation blocks (vascmesh.mesh.nfurcation):
    #    the second block needs room past the first one's separation, so its outlets are cut
    #    further downstream (longer tubes bend less: continuity and the curvature bound hold).
    if degree >= 3 and planar:
        alpha = max(alpha, options.get("nfurcation_outlet_cut_radii", alpha))
    s_out, s_hi = [], []
    for k, (d, path) in enumerate(daughters):
        dv = vessels[d]
        poly_d, t_d = sample_polyline(dv, 300)
        adjacent = [a for a, (i, j) in enumerate(pairs) if k in (i, j)]
        _, _, f = poly_d.nearest(apex[adjacent])
        s_apex = float(np.max(arc_at_t(dv, np.interp(f, np.arange(t_d.size), t_d))))
        s_out.append(s_apex + alpha * float(dv.evaluate(t_at_arc(dv, s_apex))[0, 3]))
        s_hi.append(dv.length_mm - min_sweep * float(dv.evaluate(1.0)[0, 3]))
    s_out, s_hi = np.array(s_out), np.array(s_hi)

    # 3. Hermite tubes to the outlets.  Push an outlet downstream until its disc is clear
    #    of every other tube (then the union of tubes cannot fold over an outlet) and
    #    until its tube bends no tighter than curvature x radius = max_kr (a swept tube
    #    folds at 1): a daughter leaving at a wide angle needs a longer tube to turn.
    #    When an outlet cannot move further, the inlet cut moves upstream instead.
    # the inlet cut moves at most 8 radii upstream of where a fresh build starts it, warm
    # or not: bounded from the last build's cut instead, every rebuild of an unchanged
    # furcation moved it 8 radii further (centerlinesCEREBRAL furcation 0, corrected to
    # 0.425, rebuilt as its neighbour's ladder tried a rung: inlet 12 mm upstream, inverted)
    s_in_lo = max(s_lo, s_in - 8.0 * r_f)
    if warm_start and group.cuts is not None:
        s_in_prev, s_out_prev = group.cuts
        s_in = float(np.clip(min(s_in, s_in_prev), s_in_lo, s_in))
        t_in = float(t_at_arc(pv, s_in))
        inlet = _section(pv, t_in)
        s_out = np.maximum(s_out, [s_out_prev.get(d, 0.0) for d, _ in daughters])
    max_kr = 0.96 * options.get("max_curvature_radius", 0.5)
    blend = BLEND_RADII if group.blend_radii is None else tuple(group.blend_radii)
    _tube_cache: dict = {}
    # a daughter that feeds a furcation keeps room for that one's inlet cut (no merging
    # caused by a longer tube)
    s_bent_hi = np.array([max(s0, min(hi, vessels[d].length_mm - (beta + min_sweep) * float(vessels[d].evaluate(1.0)[0, 3])))
                          if vessels[d].feeds_furcation else hi
                          for (d, _), s0, hi in zip(daughters, s_out, s_hi)])
    for _ in range(40):
        s_out = np.minimum(s_out, s_hi)
        t_outs = [float(t_at_arc(vessels[d], s)) for (d, _), s in zip(daughters, s_out)]
        # only the tubes whose cuts moved are rebuilt (the length search is the costly part)
        tubes = [_tube_cache.get((d, t_in, to)) or _tube_cache.setdefault(
                 (d, t_in, to), _hermite_tube(vessels, group.parent, t_in, d, to, max_kr, blend))
                 for (d, _), to in zip(daughters, t_outs)]
        outlets = [_section(vessels[d], to) for (d, _), to in zip(daughters, t_outs)]
        kr = np.array([tb.max_curvature_radius for tb in tubes])
        bent = kr > max_kr
        radii = np.array([o.radius for o in outlets])
        room = s_out < s_bent_hi - 1e-9
        # A bend of angle theta at the furcation point fits in a fillet of radius
        # r / max_kr reaching (r / max_kr) tan(theta / 2) along both vessels: the inlet
        # cut moves upstream with the outlet cut whenever the parent's share of the tube
        # is the shorter one (in radii), not only when the outlet cannot move.
        parent_span = (L_p - s_in) / r_f
        daughter_span = s_out / radii
        pull = (bool((bent & (~room | (daughter_span >= parent_span))).any())
                and s_in > s_in_lo + 1e-9)
        if (bent & room).any() or pull:
            # the clearance check waits until the tubes are bent right (they change)
            # kappa r falls about as 1 / chord: lengthen each bent tube's chord in
            # proportion, at most 2 radii a step (a cut never jumps past what it needs)
            chords = np.array([np.linalg.norm(o.center - inlet.center) for o in outlets])
            step = np.clip(chords * (np.minimum(kr / max_kr, 4.0) - 1.0), 0.25 * radii, 2.0 * radii)
            s_out = np.where(bent & room, np.minimum(s_out + step, s_bent_hi), s_out)
            if pull:
                s_in = max(s_in_lo, s_in - 0.5 * r_f)
                t_in = float(t_at_arc(pv, s_in))
                inlet = _section(pv, t_in)
            continue
        polys = [sample_polyline(tb, 300)[0] for tb in tubes]
        blocked = np.array([not _clear(circle_points(outlets[k]), polys[:k] + polys[k + 1:]) for k in range(degree)])
        movable = blocked & (s_out < s_hi - 1e-9)
        if not movable.any():
            break
        s_out = s_out + movable * 0.25 * radii
    else:
        polys = [sample_polyline(tb, 300)[0] for tb in tubes]
        blocked = np.array([not _clear(circle_points(outlets[k]), polys[:k] + polys[k + 1:]) for k in range(degree)])
    for k in np.flatnonzero(blocked):
        warnings.append(f"vessel {daughters[k][0]}: too short to clear the outlet of furcation at point {group.point}")
    for k in np.flatnonzero(bent):
        warnings.append(f"furcation at point {group.point}: the tube to vessel {daughters[k][0]} bends to "
                        f"curvature x radius {tubes[k].max_curvature_radius:.2f} with its cuts at their limits")

    # 4. Final apexes on the tubes themselves, and the apical sections there.
    apex, apical = [], []
    for i, j in pairs:
        point, t_apex = apex_between(tubes[i], tubes[j])
        apex.append(point)
        apical.append(_section(tubes[i], t_apex))
    apex = np.array(apex).reshape(-1, 3)

    group.cuts = (float(s_in), {d: float(so) for (d, _), so in zip(daughters, s_out)})
    pv.t_end = t_in
    pv.downstream_furcation = fid
    for (d, _), to in zip(daughters, t_outs):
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
        dirs.append(unit(v))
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
