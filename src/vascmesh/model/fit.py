"""Fitting a NetworkModel to a Network, editing it locally, sampling it, and measuring the fit.

Order of work: vessels are fitted from the inlets downstream, so each daughter can be
constrained to start exactly at its parent's end point (x, y, z), keeping the model
centerline connected.  C1 continuity of the lumen is made at the cuts, where the vessels
meet the furcation tubes (see :mod:`vascmesh.model.furcation`): each tube is a Hermite
curve carrying the vessels' tangents, so the daughter's own tangent at the furcation
point stays free to follow its data.  Then each furcation is modelled upstream first
(:mod:`vascmesh.model.furcation`); furcations too close to be cut apart are merged, and
:func:`thin_clusters` thins a merged group of four daughters or more apart (the mesher
decides where, :mod:`vascmesh.mesh.correct`).
"""

from __future__ import annotations

import copy
import dataclasses
import time

import numpy as np

from vascmesh.errors import EditError, ModelError
from vascmesh.model import spline
from vascmesh.model.base import ModelEdit, NetworkModel, VesselModel
from vascmesh.model.furcation import CutConflict, Group, build_group, furcation_angles
from vascmesh.model.geometry import Polyline, arc_at_t, curvature, greville, sample_polyline, vessel_arc

DEFAULTS = {
    "penalty_order": 2,
    "control_ratio": 0.6,
    "max_control": 80,
    "inlet_cut_radii": 2.0,
    "outlet_cut_radii": 1.0,
    "nfurcation_outlet_cut_radii": 3.0,
    "min_sweep_radii": 0.25,
    "max_curvature_radius": 0.5,
    "curvature_tolerance_radii": 0.75,
}


def _branch_order(topo) -> list[int]:
    """Branches from the inlets downstream (parents before daughters), then any left (loops)."""
    parent = topo.branch_parent
    children = topo.branch_children
    order, seen = [], np.zeros(topo.n_branches, bool)
    stack = list(np.flatnonzero(parent < 0)[::-1])
    while stack:
        b = int(stack.pop())
        if seen[b]:
            continue
        seen[b] = True
        order.append(b)
        stack.extend(int(c) for c in children[b][::-1] if not seen[c])
    order.extend(int(b) for b in np.flatnonzero(~seen))
    return order


def _branch_data(network, points: np.ndarray) -> np.ndarray:
    data = np.column_stack([network.positions[points], network.radii[points]])
    if data.shape[0] < 4:  # a cubic needs 4 points: add midpoints on the chords
        u = np.linspace(0, 1, 4)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(data[:, :3], axis=0), axis=1))])
        if s[-1] <= 0:
            raise ModelError(f"branch from point {points[0]} to {points[-1]} has zero length")
        data = np.column_stack([np.interp(u * s[-1], s, data[:, c]) for c in range(4)])
    return data


def fit_vessel(vessel: VesselModel, problem, lambda_s, lambda_r, options):
    P, ls, lr = spline.fit_pspline(problem, lambda_s, lambda_r,
                                   max_curvature_radius=options.get("max_curvature_radius"),
                                   tolerance_radii=options.get("curvature_tolerance_radii", 0.25))
    vessel.control_points = P
    vessel.knots = problem.knots
    vessel.lambda_s, vessel.lambda_r = ls, lr
    vessel.length_mm = float(vessel_arc(vessel)[1][-1])


def fit(network, lambda_s: float | None = None, lambda_r: float | None = None, **options) -> NetworkModel:
    """Fit the vessel splines and furcation models of a network.

    Parameters
    ----------
    network : Network (mm, edges downstream).
    lambda_s, lambda_r : smoothing weights for space and radius used for every vessel;
        None (default) = chosen per vessel by AIC.
    penalty_order : difference penalty order, 2 (default) or 3.
    control_ratio : control points per data point (default 0.6; at least 4, at most
        ``max_control`` = 80).
    inlet_cut_radii : inlet cut distance upstream of the furcation point, in parent radii (2).
    outlet_cut_radii : outlet cut distance downstream of the apex, in daughter radii (1).
    nfurcation_outlet_cut_radii : the same for planar n-furcations (degree >= 3), meshed as
        successive bifurcation blocks that need the room (3).
    min_sweep_radii : shortest plain-tube part left on a vessel between cuts, in radii (0.25).

    Returns
    -------
    NetworkModel, one vessel per topology branch (``vessels[i].branch == i``).

    Raises
    ------
    ModelError : empty network, a zero-length branch, a negative or non-finite smoothing
        weight, or an unknown option.
    """
    for name, lam in (("lambda_s", lambda_s), ("lambda_r", lambda_r)):
        if lam is not None and not (isinstance(lam, (int, float, np.floating)) and np.isfinite(lam) and lam >= 0):
            raise ModelError(f"{name} must be a finite number >= 0 (or None for AIC), got {lam!r}")
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise ModelError(f"unknown model option(s): {', '.join(sorted(unknown))} (known: {', '.join(DEFAULTS)})")
    opts = {**DEFAULTS, **options}
    if opts["penalty_order"] not in (2, 3):
        raise ModelError(f"penalty_order must be 2 or 3, got {opts['penalty_order']}")
    topo = network.topology()
    if topo.n_branches == 0:
        raise ModelError("the network has no branch to model (fewer than two connected points)")
    start = time.process_time()
    vessels: list[VesselModel | None] = [None] * topo.n_branches
    for b in _branch_order(topo):
        pts = topo.branch(b)
        vessel = VesselModel(id=b, branch=b, start_point=int(pts[0]), end_point=int(pts[-1]))
        parent = int(topo.branch_parent[b])
        pv = vessels[parent] if parent >= 0 else None
        vessel.problem, vessel.fixed_start = vessel_problem(network, pts, pv, opts)
        fit_vessel(vessel, vessel.problem, lambda_s, lambda_r, opts)
        vessels[b] = vessel
    for f in topo.furcations:
        for b in np.flatnonzero(topo.branch_end == f):
            vessels[int(b)].feeds_furcation = True
    model = NetworkModel(network=network, vessels=vessels, furcations=[], options=opts, warnings=[])
    model.groups = _initial_groups(model, topo)
    _build_all_furcations(model)
    find_hairpins(model)
    _report_lambda_edges(model)
    model.seconds = time.process_time() - start
    return model


def vessel_problem(network, points: np.ndarray, parent_vessel, opts):
    """The P-spline problem of the branch with ``points`` (network indices), its start pinned
    to ``parent_vessel``'s end when it has one; returns (problem, number of pinned control
    points)."""
    data = _branch_data(network, points)
    u, _ = spline.chord_parameter(data)
    K = spline.n_control_points(data.shape[0], opts["control_ratio"], opts["max_control"])
    knots = spline.clamped_knots(K)
    fixed, pinned = {}, 0
    if parent_vessel is not None:
        end = parent_vessel.evaluate(1.0)[0]
        # Pin the position only: the furcation point's radius is the parent's, and
        # forcing it on the daughter makes the radius overshoot (negative) when a
        # thin daughter leaves a thick parent; the tubes carry the radius across.
        data = data.copy()
        data[0, :3] = end[:3]
        data[0, 3] = data[1, 3]
        fixed = {0: np.concatenate([end[:3], [np.nan]])}
        pinned = 1
    return spline.PSplineProblem(u=u, data=data, knots=knots, order=opts["penalty_order"], fixed=fixed), pinned


def _report_lambda_edges(model: NetworkModel) -> None:
    """One warning per kind of smoothing choice left on an end of its grid."""
    low = [v.id for v in model.vessels if v.problem is not None and
           any(e[0] == "low" for e in v.problem.aic_edge.values())]
    if low:
        model.warnings.append(
            f"vessel(s) {', '.join(map(str, low[:10]))}{' ...' if len(low) > 10 else ''}: the smoothing chosen by "
            "AIC sits at the lowest lambda tried (the data are followed almost exactly); give --lambda-s / "
            "--lambda-r to smooth more")
    straight = [v.id for v in model.vessels if v.problem is not None and
                v.problem.aic_edge.get("lambda_r", ("",))[0] == "high"]
    if straight:
        model.warnings.append(f"{len(straight)} vessel(s): the radius data show no resolvable variation along "
                              "the vessel; the model radius is linear there (lambda_r at the top of its grid)")


def find_hairpins(model: NetworkModel) -> None:
    """Data points of a swept vessel part that the curvature-bounded fit had to leave further
    than the tolerance (the data turn tighter than the lumen can): a hairpin."""
    model.hairpins = []
    for v in model.vessels:
        record = (v.problem.curvature if v.problem is not None else None) or {}
        far = record.get("too_far")
        if far is None or not v.swept:
            continue
        u = v.problem.u
        inside = far & (u >= v.t_start) & (u <= v.t_end)
        over = record["over_bound_t"]
        over = over[(over >= v.t_start) & (over <= v.t_end)]
        if inside.any() or over.size:
            dep = float(record["departure_radii"][inside].max()) if inside.any() else 0.0
            model.hairpins.append({"vessel": v.id, "t": sorted(u[inside].tolist() + over.tolist()),
                                   "departure_radii": dep, "curvature_radius": record["kr"]})
            model.warnings.append(
                f"vessel {v.id} (from point {v.start_point} to {v.end_point}): the data bend tighter than its lumen "
                f"radius allows (unbounded curvature x radius {record['free_kr']:.2f}); bounded to "
                f"{record['bound']:.2f}, the model reaches {record['kr']:.2f} and leaves {int(inside.sum())} data "
                f"point(s) up to {dep:.2f} radii away")


def check_model(model: NetworkModel, max_curvature_radius: float = 0.9, n: int = 400) -> list[str]:
    """Problems that would make a swept mesh of the model fold or misrepresent the data.

    Checks: the hairpins found by :func:`fit`; curvature x radius of every swept vessel
    part and every furcation tube below ``max_curvature_radius`` (a swept tube folds at
    1; edits such as :func:`move_control_point` can break the bound the fit keeps);
    each furcation by :func:`vascmesh.model.furcation.check_furcation`.

    Parameters
    ----------
    model : NetworkModel.
    max_curvature_radius : the largest curvature x radius tolerated (dimensionless).
    n : samples per vessel / tube.

    Returns
    -------
    list of str, empty when the model can be meshed.
    """
    from vascmesh.model.furcation import check_furcation

    problems = [f"vessel {h['vessel']}: hairpin, the data bend tighter than the lumen radius "
                f"(model curvature x radius {h['curvature_radius']:.2f}, {h['departure_radii']:.2f} radii away from "
                "the data)" for h in model.hairpins]
    for v in model.vessels:
        if not v.swept:
            continue
        t = np.linspace(v.t_start, v.t_end, n)
        kr = curvature(v, t) * v.evaluate(t)[:, 3]
        if kr.max() >= max_curvature_radius:
            problems.append(f"vessel {v.id}: curvature x radius reaches {kr.max():.2f} at t = {t[np.argmax(kr)]:.3f} "
                            "(the swept tube folds at 1)")
    t = np.linspace(0.0, 1.0, n)
    for f in model.furcations:
        for k, tube in enumerate(f.tubes):
            kr = curvature(tube, t) * tube.evaluate(t)[:, 3]
            if kr.max() >= max_curvature_radius:
                problems.append(f"furcation {f.id} (point {f.point}): tube {k} curvature x radius reaches {kr.max():.2f}")
        problems += [f"furcation {f.id} (point {f.point}): {p}" for p in check_furcation(f) if "curvature" not in p]
    return problems


def _initial_groups(model: NetworkModel, topo) -> list[Group]:
    """One furcation group per furcation point with exactly one upstream branch, parents
    before daughters."""
    groups = []
    by_start = {}
    for v in model.vessels:
        by_start.setdefault(v.start_point, []).append(v.id)
    for f in topo.furcations:
        ending = np.flatnonzero(topo.branch_end == f)
        if ending.size != 1:
            model.warnings.append(f"furcation at point {int(f)} has {ending.size} upstream branches: not modelled")
            continue
        daughters = by_start.get(int(f), [])
        groups.append(Group(point=int(f), parent=int(ending[0]), daughters=[(d, []) for d in daughters]))
    order = {b: i for i, b in enumerate(_branch_order(topo))}
    groups.sort(key=lambda g: order[g.parent])
    return groups


def _forget_group(vessels, group) -> None:
    """Undo what building ``group`` set on the vessels (their cuts at its end)."""
    vessels[group.parent].t_end, vessels[group.parent].downstream_furcation = 1.0, -1
    for d, _ in group.daughters:
        vessels[d].t_start, vessels[d].upstream_furcation = 0.0, -1
    for v in group.internal:
        vessels[v].t_start, vessels[v].t_end = 0.0, 1.0
        vessels[v].upstream_furcation = vessels[v].downstream_furcation = -1


def _build_all_furcations(model: NetworkModel) -> None:
    """Build every group upstream first; merge a group into the one upstream when its parent
    cannot hold the cuts, and go on from the merged group (the groups before it, upstream or
    in other subtrees, only set cuts that the merged one reads: they stand)."""
    vessels = model.vessels
    for v in vessels:
        v.t_start, v.t_end = 0.0, 1.0
        v.upstream_furcation = v.downstream_furcation = -1
    warnings: list[str] = []
    furcations = []
    marks = []  # len(warnings) before each group was built
    while True:
        conflict = None
        for fid in range(len(furcations), len(model.groups)):
            group = model.groups[fid]
            marks.append(len(warnings))
            try:
                furcations.append(build_group(vessels, group, fid, model.options, warnings))
            except CutConflict:
                conflict = group
                break
        if conflict is None:
            break
        again, upstream = next((i, g) for i, g in enumerate(model.groups)
                               if any(d == conflict.parent for d, _ in g.daughters))
        for group in model.groups[again:len(furcations)]:
            _forget_group(vessels, group)
        _forget_group(vessels, conflict)  # what it set before its conflict was found
        del furcations[again:]
        del warnings[marks[again]:]
        del marks[again:]
        new_daughters = []
        for d, path in upstream.daughters:
            if d == conflict.parent:
                new_daughters += [(dd, path + [d] + pp) for dd, pp in conflict.daughters]
            else:
                new_daughters.append((d, path))
        upstream.daughters = new_daughters
        upstream.internal = upstream.internal + [conflict.parent] + conflict.internal
        model.groups.remove(conflict)
        model.warnings.append(
            f"furcations at points {upstream.point} and {conflict.point} are too close to be cut apart: "
            f"merged into one {len(new_daughters)}-furcation"
        )
    model.furcations = furcations
    model.warnings.extend(warnings)


#: a merged furcation with more daughters than this is thinned apart (:func:`thin_clusters`)
MAX_MERGED_DAUGHTERS = 3
#: the lumen factors tried on such a cluster, mildest first
CLUSTER_FACTORS = (0.85, 0.7, 0.6)
#: over how many radii past a thinned furcation's cuts the lumen returns to the data
THIN_TAPER_RADII = 3.0
#: the share of a thinned member's swept range its taper may take when that member ends in
#: a protected furcation (see :func:`thin_group`)
TAPER_ROOM = 0.9


def thin_group(vessels, group: Group, factor: float, taper_radii: float = THIN_TAPER_RADII,
               protect=()) -> tuple[float, dict]:
    """Thin a furcation group's lumen by ``factor``, in place on ``vessels`` (the caller's
    own copies of the group's members): the parent from its inlet cut to its end, the
    internal vessels, each daughter from its start to its outlet cut; the factor tapers
    linearly back to 1 over ``taper_radii`` radii beyond the cuts, on the radius control
    points (a convex combination: the radius stays positive and smooth, and the pinned
    start of a daughter keeps its parent's end radius).  Returns the largest radius
    reduction (mm) and, per vessel, the arc range thinned ``(from, to)`` (mm).

    A member that ends in a furcation of ``protect`` (ids) tapers within
    :data:`TAPER_ROOM` of its swept range, so that that neighbour's block keeps its lumen:
    the ladder of :mod:`vascmesh.mesh.correct` protects the blocks it corrected before
    (centerlinesCEREBRAL, measured while warm rebuilds still drifted: furcation 1 thinned
    to 0.6 took furcation 0, corrected to 0.425, to 10 053 inverted cells, protected to
    0.288; with the drift fixed the protection changes CEREBRAL's blocks by 0.001).
    Elsewhere the taper takes its full length: restricted everywhere, BraVa BG0002.CNG's
    merged 4-furcation 0 thinned to 0.7 was inverted."""
    worst, ranges = 0.0, {}
    for vid in [group.parent, *group.internal, *(d for d, _ in group.daughters)]:
        v = vessels[vid]
        s = arc_at_t(v, greville(v))  # arc length of each control point, mm
        L = v.length_mm
        r = v.control_points[:, 3]
        swept = float(arc_at_t(v, v.t_end) - arc_at_t(v, v.t_start))
        if vid == group.parent:
            full = L - float(arc_at_t(v, v.t_end))  # from the inlet cut to the end
            dist = np.maximum(L - s - full, 0.0)
            neighbour = v.upstream_furcation in protect
        elif vid in group.internal:
            full = L
            dist = np.zeros_like(s)
            neighbour = False
        else:
            full = float(arc_at_t(v, v.t_start))  # from the start to the outlet cut
            dist = np.maximum(s - full, 0.0)
            neighbour = v.downstream_furcation in protect
        room = TAPER_ROOM * max(swept, 0.0) if neighbour else np.inf
        span = np.maximum(np.minimum(taper_radii * r, room), 1e-12)
        ramp = np.clip(1.0 - dist / span, 0.0, 1.0)
        P = v.control_points.copy()
        P[:, 3] = r * (1.0 - (1.0 - factor) * ramp)
        worst = max(worst, float(np.max(r - P[:, 3])))
        reach = min(L, full + (min(taper_radii * float(np.median(r)), room) if vid not in group.internal else 0.0))
        ranges[vid] = (L - reach, L) if vid == group.parent else (0.0, reach)
        v.control_points = P
        v.length_mm = float(vessel_arc(v)[1][-1])
    return worst, ranges


def _points_in_ranges(model: NetworkModel, topo, ranges: dict) -> np.ndarray:
    """The network points of the vessels' branches whose nearest point on the vessel lies
    in its arc range (mm), ``ranges = {vessel: (from, to)}``."""
    found = [np.zeros(0, dtype=np.int64)]
    for vid, (lo, hi) in ranges.items():
        v = model.vessels[vid]
        if v.branch < 0:
            continue
        pts = topo.branch(v.branch)
        poly, t = sample_polyline(v, 400)
        _, _, f = poly.nearest(model.network.positions[pts])
        s = arc_at_t(v, np.interp(f, np.arange(t.size), t))
        found.append(pts[(s >= lo - 1e-9) & (s <= hi + 1e-9)])
    return np.unique(np.concatenate(found))


def _cluster_points(model: NetworkModel, group: Group) -> set[int]:
    """The network furcation points a (merged) group holds: its own and those at the ends
    of its internal vessels."""
    return {int(group.point), *(int(model.vessels[v].end_point) for v in group.internal)}


def _cluster_shape(model: NetworkModel, points: set[int]) -> tuple[int, float]:
    """The most daughters of a group holding one of ``points``, and the largest curvature x
    radius of those groups' tubes."""
    t = np.linspace(0.0, 1.0, 200)
    held = holding(model, points)
    degree = max((len(model.groups[k].daughters) for k in held), default=0)
    kr = max((float((curvature(tube, t) * tube.evaluate(t)[:, 3]).max())
              for k in held for tube in model.furcations[k].tubes), default=0.0)
    return degree, kr


def _rebuild_groups(model: NetworkModel, topo, warnings: list[str]) -> None:
    """Group and build every furcation of ``model`` afresh (merging where needed) and find
    its hairpins; its warnings are ``warnings`` and the new ones of the grouping."""
    model.warnings = []
    model.groups = _initial_groups(model, topo)
    _build_all_furcations(model)
    find_hairpins(model)
    model.warnings = list(warnings) + [w for w in model.warnings if w not in warnings]


def clusters(model: NetworkModel) -> list[int]:
    """The network points of the merged furcations of more than :data:`MAX_MERGED_DAUGHTERS`
    daughters (the candidates of :func:`thin_clusters`)."""
    return sorted(int(g.point) for g in model.groups if len(g.daughters) > MAX_MERGED_DAUGHTERS)


def thin_clusters(model: NetworkModel, points) -> tuple[NetworkModel, list]:
    """Thin apart the merged furcations at ``points`` (see :func:`clusters`).

    Furcations so close, for their radii, that the vessels between them cannot hold their
    cuts are merged into one block; with four daughters or more, leaving over a wide solid
    angle from one inlet, that block often meshes poorly or not at all (BraVa BG05 at
    0.03, BG09, BG17, BG18 inverted; vascpy's one_loop, an 8-furcation, 3 532 inverted
    cells), though not always (BG0002.CNG, BG15: valid merged, worse apart).  Each
    cluster's lumen is thinned (:func:`thin_group`), mildest of :data:`CLUSTER_FACTORS`
    first, until its furcations separate into groups of at most
    :data:`MAX_MERGED_DAUGHTERS` daughters whose tubes bend no tighter than the merged
    block's (or than curvature x radius 1), else at the first factor that separates
    them; a cluster no factor separates is left as it was.  The clusters are thinned
    together, factor by factor (one build of the model per factor, whatever their number).

    Returns
    -------
    (the new model -- its own copy of every vessel, furcations grouped and built afresh --,
    [(Correction ``cluster_thinned``, the network furcation points of the cluster)]).
    ``model`` is left untouched.
    """
    from vascmesh.corrections import Correction, point_ids_of

    network = model.network
    if network is None:
        raise ModelError("thin_clusters needs the network the model was fitted to (model.network is None)")
    topo = network.topology()
    new = model.copy()
    new.vessels = [copy.copy(v) for v in model.vessels]
    pending = {}  # point -> (group, cluster points, degree, merged kr)
    for point in sorted({int(p) for p in points}):
        group = next((g for g in model.groups if g.point == point and len(g.daughters) > MAX_MERGED_DAUGHTERS),
                     None)
        if group is not None:
            cluster = _cluster_points(model, group)
            pending[point] = (group, cluster, *_cluster_shape(model, cluster))
    members = sorted({v for group, *_ in pending.values()
                      for v in (group.parent, *group.internal, *(d for d, _ in group.daughters))})

    def thin(factors: dict) -> dict:
        """Every cluster thinned by its factor (None: as fitted) and the whole model grouped
        and built once: {point: thin_group's (worst, ranges)} of the thinned ones."""
        for v in members:
            new.vessels[v] = copy.copy(model.vessels[v])  # carrying the merged build's cuts
        thinned = {p: thin_group(new.vessels, pending[p][0], f) for p, f in factors.items() if f is not None}
        _rebuild_groups(new, topo, model.warnings)
        return thinned

    # All clusters are thinned together, the mildest factor first, one build of the model
    # per factor: each thinned alone took a build per factor and cluster (23 s a build on
    # the VesselGraph sample of 1 466 furcations: correct's cluster step 775-857 s CPU,
    # together 238-242 s).  Separated, preferably with no
    # tube bending tighter than the merged block's (or than a swept tube folds at): BraVa
    # BG15 at 0.85 splits its 4-furcation into bifurcations, one with a daughter at 98
    # degrees whose tube bends to 1.93 (342 inverted cells), at 0.7 to 0.97; BG17 bends to
    # 2.1-4.7 at every factor, and its bifurcations still mesh where the merged block did not
    chosen: dict = {}
    separated: dict = {p: {} for p in pending}
    state: dict = {}
    for factor in CLUSTER_FACTORS:
        open_points = [p for p in pending if p not in chosen]
        if not open_points:
            break
        state = {p: chosen.get(p, factor) for p in pending}
        thinned = thin(state)
        for p in open_points:
            _, cluster, _, merged_kr = pending[p]
            got, kr = _cluster_shape(new, cluster)
            if got <= MAX_MERGED_DAUGHTERS:
                separated[p][factor] = thinned[p]
                if kr <= max(merged_kr, 1.0):
                    chosen[p] = factor
    for p in pending:
        if p not in chosen:
            chosen[p] = next(iter(separated[p]), None)
    if chosen != state:  # the last round built the model in another state
        thin(chosen)
    made = []
    for point, (group, cluster, degree, _) in pending.items():
        if chosen[point] is None:
            continue
        worst_mm, ranges = separated[point][chosen[point]]
        touched = _points_in_ranges(new, topo, ranges)
        where = network.describe_points(sorted(cluster))
        degrees = sorted((len(new.groups[k].daughters) for k in holding(new, cluster)), reverse=True)
        made.append((Correction(
            kind="cluster_thinned", stage="model", point_ids=point_ids_of(network, touched, limit=touched.size),
            deviation_mm=worst_mm, deviation_radii=1.0 - chosen[point],
            length_mm=float(sum(hi - lo for lo, hi in ranges.values())),
            location=tuple(new.vessels[group.parent].evaluate(1.0)[0, :3].tolist()),
            message=(f"furcations at {where} lie too close for their radii to be cut apart (one {degree}-furcation, "
                     f"which does not mesh well): their lumen is thinned to {chosen[point]:g} x there, back to the "
                     f"data's radius over {THIN_TAPER_RADII:g} radii, so they mesh as "
                     f"{' + '.join(f'{n}-furcation' if n > 2 else 'bifurcation' for n in degrees)} "
                     "(edit the radii there, or --max-correction R to refuse)")), cluster))
    new.warnings.extend(c.message for c, _ in made)
    return new, made


def holding(model: NetworkModel, cluster) -> list[int]:
    """The ids of ``model``'s furcations that hold one of the network furcation points
    ``cluster`` (as :func:`thin_clusters` returns them)."""
    cluster = set(int(p) for p in cluster)
    return [fid for fid, g in enumerate(model.groups) if _cluster_points(model, g) & cluster]


def own_vessels(model: NetworkModel, vessel_ids) -> None:
    """Replace the model's entries for ``vessel_ids`` by copies (the model must itself be a
    copy): cut parameters set on them then leave the edited model's vessels untouched."""
    for v in set(int(i) for i in vessel_ids):
        model.vessels[v] = copy.copy(model.vessels[v])


def rebuild_furcations(model: NetworkModel, vessel_ids) -> list[int]:
    """Rebuild, in ``model`` (a copy), the furcations touching ``vessel_ids`` (no merging
    during edits); returns their ids.  Their groups and member vessels are copied first."""
    touched = []
    wanted = set(int(v) for v in vessel_ids)
    for fid, g in enumerate(model.groups):
        members = {g.parent, *g.internal, *(d for d, _ in g.daughters)}
        if members & wanted:
            touched.append(fid)
    rebuild_furcation_ids(model, touched)
    return touched


def recut_outlets(model: NetworkModel, furcation: int, outlet_cut_radii: float) -> ModelEdit:
    """Cut furcation ``furcation``'s outlets ``outlet_cut_radii`` daughter radii past its
    apexes (see :func:`adjust_cuts`)."""
    return adjust_cuts(model, furcation, outlet_cut_radii=outlet_cut_radii)


def adjust_cuts(model: NetworkModel, furcation: int, outlet_cut_radii: float | None = None,
                inlet_cut_radii: float | None = None, blend_radii: tuple | None = None) -> ModelEdit:
    """Move one furcation's cuts: its outlets ``outlet_cut_radii`` daughter radii past its
    apexes and / or its inlet ``inlet_cut_radii`` parent radii upstream of the furcation
    point; every other furcation and every vessel spline unchanged.

    Longer outlet cuts give the furcation block room behind the apex: its separation
    surface can then end on the true crease of the tubes instead of inside the lumen,
    where the daughters' first cells would each get half of the 360 deg around the
    separation edge (scaled Jacobian near 0; BraVa P1 furcations 27, 51, 74).  A longer
    inlet cut gives a daughter that turns sharply room to turn on the parent's side.  Only
    the cut parameters change (``t_start`` of the daughters, ``t_end`` of the parent); a
    downstream furcation is rebuilt only where a daughter no longer holds its inlet cut.

    Parameters
    ----------
    model : the NetworkModel; left untouched (the new model shares its vessel splines).
    furcation : furcation id.
    outlet_cut_radii, inlet_cut_radii : the new distances (> 0), or None to keep them.
    blend_radii : the reaches tried for the tubes' Hermite blend around the furcation point
        (see :data:`vascmesh.model.furcation.BLEND_RADII`; short reaches make the tubes
        follow the vessels and part where the data part), or None to keep them.

    Returns
    -------
    ModelEdit: the new model, the vessels whose cuts changed, the furcations rebuilt.

    Raises
    ------
    EditError : unknown furcation or non-positive distance.
    ModelError : a vessel too short for the cuts (of this furcation, or of a downstream
        one whose inlet cut had to move).
    """
    if not 0 <= furcation < len(model.furcations):
        raise EditError(f"furcation {furcation} does not exist (the model has {len(model.furcations)})")
    for name, value in (("outlet_cut_radii", outlet_cut_radii), ("inlet_cut_radii", inlet_cut_radii)):
        if value is not None and not value > 0:
            raise EditError(f"{name} must be > 0, got {value}")
    new = model.copy()
    warnings: list[str] = []
    min_sweep = model.options["min_sweep_radii"]
    changed_vessels: set[int] = set()
    rebuilt: list[int] = []
    # The furcation, then each downstream one whose parent lost the room for its inlet
    # cut (that one's inlet cut moves downstream, as a fresh fit would place it).
    todo = [furcation]
    while todo:
        fid = todo.pop()
        group = copy.copy(new.groups[fid])
        if fid == furcation:
            if outlet_cut_radii is not None:
                group.outlet_cut_radii = float(outlet_cut_radii)
            if inlet_cut_radii is not None:
                group.inlet_cut_radii = float(inlet_cut_radii)
            if blend_radii is not None:
                group.blend_radii = tuple(float(b) for b in blend_radii)
        members = [group.parent, *group.internal, *(d for d, _ in group.daughters)]
        own_vessels(new, members)
        try:
            new.furcations[fid] = build_group(new.vessels, group, fid, model.options, warnings)
        except CutConflict as exc:
            raise ModelError(f"furcation {furcation}: these cuts leave vessel {group.parent} too short for the "
                             f"cuts of furcation {fid}") from exc
        new.groups[fid] = group
        changed_vessels.update(members)
        rebuilt.append(fid)
        for d, _ in group.daughters:
            dv = new.vessels[d]
            down = dv.downstream_furcation
            if down < 0:
                continue
            room = float(arc_at_t(dv, dv.t_end) - arc_at_t(dv, dv.t_start))
            if room < min_sweep * float(dv.evaluate(1.0)[0, 3]) - 1e-9:
                todo.append(down)
    new.warnings.extend(warnings)
    what = ", ".join(f"{n} {v:g} radii" for n, v in (("outlets cut", outlet_cut_radii),
                                                       ("inlet cut", inlet_cut_radii)) if v is not None)
    if blend_radii is not None:
        what += (", " if what else "") + f"tubes blended within {blend_radii[0]:g} radii"
    return ModelEdit(new, tuple(sorted(changed_vessels)), tuple(sorted(rebuilt)), f"furcation {furcation}: {what}")


def _check_vessel(model: NetworkModel, vessel: int) -> VesselModel:
    if not 0 <= vessel < len(model.vessels):
        raise EditError(f"vessel {vessel} does not exist (the model has {len(model.vessels)})")
    return model.vessels[vessel]


def _daughters_of(model: NetworkModel, vessel: int) -> list[int]:
    v = model.vessels[vessel]
    return [w.id for w in model.vessels if w.fixed_start and w.start_point == v.end_point and w.id != vessel]


def _reconstrain_daughters(model: NetworkModel, vessel: int) -> tuple[list[int], list[int]]:
    """After the end of ``vessel`` moved, move each daughter's pinned first control point with
    it (the daughter's far end is untouched: a clamped cubic's end depends only on its last
    two), in ``model`` (a copy; the daughters and their problems are copied).

    Returns (the daughters moved, those whose own downstream furcation must be rebuilt)."""
    pv = model.vessels[vessel]
    moved, downstream = [], []
    end = pv.evaluate(1.0)[0]
    for d in _daughters_of(model, vessel):
        dv = copy.copy(model.vessels[d])
        prob = copy.copy(dv.problem)
        P = dv.control_points.copy()
        P[0, :3] = end[:3]
        prob.fixed = {**prob.fixed, 0: np.concatenate([end[:3], [np.nan]])}
        prob.data = prob.data.copy()
        prob.data[0, :3] = end[:3]
        dv.problem = prob
        dv.control_points = P
        dv.length_mm = float(vessel_arc(dv)[1][-1])
        model.vessels[d] = dv
        moved.append(d)
        # P0 only shapes the first degree + 1 knot spans: the daughter's own downstream
        # furcation needs a rebuild only when its inlet cut lies there.
        if dv.t_end < dv.knots[spline.DEGREE + 1]:
            downstream.append(d)
    return moved, downstream


def edit_record(model: NetworkModel, new: NetworkModel, description: str) -> ModelEdit:
    """The ModelEdit from ``model`` to ``new``: the entries that are new objects changed."""
    vessels = tuple(i for i, (a, b) in enumerate(zip(model.vessels, new.vessels)) if a is not b)
    furcations = tuple(i for i, (a, b) in enumerate(zip(model.furcations, new.furcations)) if a is not b)
    return ModelEdit(new, vessels, furcations, description)


def refit_vessel(model: NetworkModel, vessel: int, network=None, lambda_s: float | None = None,
                 lambda_r: float | None = None) -> ModelEdit:
    """Re-fit one vessel with given smoothing weights (None = back to AIC).

    The vessel keeps its junction constraints: its start stays on its parent's end, and
    when it has daughters its end point and end tangent are kept, so no other vessel
    changes; only the furcations at its two ends are rebuilt.

    Parameters
    ----------
    model : the NetworkModel (left untouched).
    vessel : vessel id.
    network : the current network (e.g. after ``vascmesh.edit.move_point``): the vessel is
        fitted to its branch's points there (same topology as the model's network); None =
        the data it was fitted to.
    lambda_s, lambda_r : smoothing weights (>= 0) or None.

    Returns
    -------
    ModelEdit (new model, changed vessels, rebuilt furcations).

    Raises
    ------
    EditError : unknown vessel, negative weight, or a network of another topology.
    """
    v = _check_vessel(model, vessel)
    for name, lam in (("lambda_s", lambda_s), ("lambda_r", lambda_r)):
        if lam is not None and not (np.isfinite(lam) and lam >= 0):
            raise EditError(f"{name} must be a finite number >= 0, got {lam}")
    if v.problem is None or v.branch < 0:
        raise EditError(f"vessel {vessel} was not fitted to data: nothing to re-fit")
    new = model.copy()
    if network is not None:
        topo = network.topology()
        if topo.n_branches != model.network.topology().n_branches:
            raise EditError(f"the network has {topo.n_branches} branches, the model {len(model.vessels)}: "
                            "fit the edited network again (vascmesh.model.fit)")
        parent = new.vessels[int(topo.branch_parent[v.branch])] if topo.branch_parent[v.branch] >= 0 else None
        problem, _ = vessel_problem(network, topo.branch(v.branch), parent, model.options)
        new.network = network
    else:
        problem = copy.copy(v.problem)
    fixed = dict(problem.fixed)
    has_daughters = bool(_daughters_of(model, vessel))
    if has_daughters:
        fixed.update(spline.end_constraint(_fitted_controls(v)))
    problem.fixed = fixed
    w = _refitted(v, problem, lambda_s, lambda_r, model.options, fixed_end=2 if has_daughters else 0)
    new.vessels[vessel] = w
    rebuild_furcations(new, [vessel])
    find_hairpins(new)
    return edit_record(model, new, f"refit vessel {vessel} (lambda_s {w.lambda_s:.3g}, lambda_r {w.lambda_r:.3g})")


def _fitted_controls(vessel: VesselModel) -> np.ndarray:
    """The control points of the fitted spline, without the flow extensions' straight
    pieces (``degree`` control points each side)."""
    from vascmesh.model.extensions import ExtendedVesselModel

    P = vessel.control_points
    if isinstance(vessel, ExtendedVesselModel):
        p = vessel.degree
        P = P[(p if vessel.extension_mm[0] > 0 else 0): P.shape[0] - (p if vessel.extension_mm[1] > 0 else 0)]
    return P


def _refitted(vessel: VesselModel, problem, lambda_s, lambda_r, options, fixed_end: int) -> VesselModel:
    """A new VesselModel fitted from ``problem``, with ``vessel``'s identity and cuts; a
    vessel with flow extensions gets the same extensions on its new spline (its furcation
    end's cut is then set again by the furcation rebuild)."""
    from vascmesh.model.extensions import ExtendedVesselModel, extend_vessel

    values = {f.name: getattr(vessel, f.name) for f in dataclasses.fields(VesselModel) if f.init}
    values.update(problem=problem, fixed_end=fixed_end)
    w = VesselModel(**values)
    fit_vessel(w, problem, lambda_s, lambda_r, options)
    if isinstance(vessel, ExtendedVesselModel):
        w.t_start = 0.0 if vessel.extension_mm[0] > 0 else w.t_start
        w.t_end = 1.0 if vessel.extension_mm[1] > 0 else w.t_end
        w = extend_vessel(w, *vessel.extension_mm)
    return w


def move_control_point(model: NetworkModel, vessel: int, index: int, xyz=None, r: float | None = None) -> ModelEdit:
    """Move one control point of a vessel (position and/or radius).

    When the last control point moves, the daughters' pinned first control points follow
    it; only this vessel, its daughters' first spans and the furcations around them change.

    Parameters
    ----------
    model : the NetworkModel (left untouched).
    vessel : vessel id.
    index : control point index (0 .. K-1); the first ``fixed_start`` points of a daughter
        are pinned to its parent and cannot be moved.
    xyz : new position (3,) in mm, or None to keep it.
    r : new radius in mm (> 0), or None to keep it.

    Returns
    -------
    ModelEdit (new model, changed vessels, rebuilt furcations).

    Raises
    ------
    EditError : unknown vessel or index, pinned control point, non-positive radius.
    """
    v = _check_vessel(model, vessel)
    K = v.control_points.shape[0]
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not -K <= index < K:
        raise EditError(f"vessel {vessel} has {K} control points, no index {index}")
    index = int(index) % K
    if index < v.fixed_start:
        raise EditError(f"control point {index} of vessel {vessel} is pinned to its parent's end (C1 junction)")
    if r is not None and not (np.isfinite(r) and r > 0):
        raise EditError(f"radius must be a finite number > 0 mm, got {r}")
    P = v.control_points.copy()
    if xyz is not None:
        xyz = np.asarray(xyz, float).reshape(-1)
        if xyz.shape != (3,) or not np.isfinite(xyz).all():
            raise EditError(f"xyz must be 3 finite numbers, got {xyz.tolist()}")
        P[index, :3] = xyz
    if r is not None:
        P[index, 3] = r
    new = model.copy()
    w = copy.copy(v)
    w.control_points = P
    w.length_mm = float(vessel_arc(w)[1][-1])
    new.vessels[vessel] = w
    # A control point shapes the knot spans [knots[k], knots[k + degree + 1]]: a furcation
    # at the vessel's start needs a rebuild only when they reach its outlet cut, one at its
    # end only when they reach its inlet cut (a drag in the middle of a vessel moves no block).
    lo, hi = float(v.knots[index]), float(v.knots[index + v.degree + 1])
    ends = []
    if v.upstream_furcation >= 0 and lo < v.t_start + 1e-12:
        ends.append(v.upstream_furcation)
    if v.downstream_furcation >= 0 and hi > v.t_end - 1e-12:
        ends.append(v.downstream_furcation)
    furcations = set(ends)
    if index == K - 1:
        _, downstream = _reconstrain_daughters(new, vessel)
        for d in downstream:
            if new.vessels[d].downstream_furcation >= 0:
                furcations.add(new.vessels[d].downstream_furcation)
        for d in _daughters_of(new, vessel):
            if new.vessels[d].upstream_furcation >= 0:
                furcations.add(new.vessels[d].upstream_furcation)
    rebuild_furcation_ids(new, sorted(furcations))
    return edit_record(model, new, f"move control point {index} of vessel {vessel}")


def rebuild_furcation_ids(model: NetworkModel, furcation_ids) -> None:
    """Rebuild, in ``model`` (a copy), the furcations ``furcation_ids`` (warm start, no
    merging), their groups and member vessels copied first."""
    for fid in furcation_ids:
        group = copy.copy(model.groups[fid])
        model.groups[fid] = group
        own_vessels(model, [group.parent, *group.internal, *(d for d, _ in group.daughters)])
        try:
            model.furcations[fid] = build_group(model.vessels, group, fid, model.options, model.warnings,
                                                warm_start=True)
        except CutConflict:
            model.warnings.append(f"furcation {fid}: parent vessel now too short for its cuts; cuts kept")


def stale_furcations(model: NetworkModel, vessel_ids) -> list[int]:
    """The furcations at either end of ``vessel_ids`` whose inlet or outlets no longer sit on
    their vessels at the cuts (more than 0.1 % of the section's radius off): a rebuild that
    kept a furcation as it was (:func:`rebuild_furcation_ids`, its parent now too short for
    its cuts) after that parent was reshaped -- its block and the vessel's sweep would then
    not meet (VesselGraph vertices.csv: a daughter regularised 3 radii on, its downstream
    furcation 4 mm off it, one whole layer of the sweep between them inverted)."""
    stale = []
    for fid in sorted({f for v in vessel_ids for f in (model.vessels[v].upstream_furcation,
                                                         model.vessels[v].downstream_furcation) if f >= 0}):
        f = model.furcations[fid]
        ends = [(model.vessels[f.parent], model.vessels[f.parent].t_end, f.inlet)]
        ends += [(model.vessels[d], model.vessels[d].t_start, o) for d, o in zip(f.daughters, f.outlets)]
        if any(np.linalg.norm(v.evaluate(t)[0, :3] - s.center) > 1e-3 * s.radius for v, t, s in ends):
            stale.append(fid)
    return stale


def sample_model(model: NetworkModel, spacing_mm: float):
    """See :meth:`NetworkModel.sample`."""
    from vascmesh.network import Network

    if not spacing_mm > 0:
        raise ModelError(f"spacing must be > 0 mm, got {spacing_mm}")
    positions, radii, edges = [], [], []
    node_of_key: dict[int, int] = {}
    count = 0
    for v in model.vessels:
        t, s = vessel_arc(v)
        n = max(int(np.ceil(1.02 * s[-1] / spacing_mm)) + 1, 2)  # 2 %: arc-table error
        tt = np.interp(np.linspace(0, s[-1], n), s, t)
        e = v.evaluate(tt)
        ids = np.arange(count, count + n)
        if v.start_point in node_of_key:
            ids = np.concatenate([[node_of_key[v.start_point]], ids[1:] - 1])
            e = e[1:]
        else:
            node_of_key[v.start_point] = int(ids[0])
        positions.append(e[:, :3])
        radii.append(e[:, 3])
        count += e.shape[0]
        node_of_key.setdefault(v.end_point, int(ids[-1]))
        edges.append(np.column_stack([ids[:-1], ids[1:]]))
    return Network(np.vstack(positions), np.concatenate(radii), np.vstack(edges), source=None)


def _model_polyline(model: NetworkModel, spacing_mm: float = 0.05) -> Polyline:
    pts, rad, valid = [], [], []
    for v in model.vessels:
        n = int(np.clip(np.ceil(v.length_mm / spacing_mm), 16, 20000)) + 1
        t, s = vessel_arc(v)
        e = v.evaluate(np.interp(np.linspace(0, s[-1], n), s, t))
        pts.append(e[:, :3])
        rad.append(e[:, 3])
        ok = np.ones(n, bool)
        ok[-1] = False  # no segment from one vessel's last sample to the next vessel
        valid.append(ok)
    valid = np.concatenate(valid)[:-1]
    return Polyline(np.vstack(pts), np.concatenate(rad), valid)


def fit_errors(model: NetworkModel, network=None):
    """Distance from each data point to the model centerline over the local model radius, and
    the relative radius error there: (distance_over_radius (N,), radius_rel_error (N,))."""
    network = model.network if network is None else network
    used = np.zeros(network.n_points, bool)
    used[network.edges.ravel()] = True
    poly = _model_polyline(model)
    d, r_model, _ = poly.nearest(network.positions[used])
    r_data = network.radii[used]
    return d / r_model, np.abs(r_model - r_data) / r_data


def summary(model: NetworkModel) -> dict:
    """The numbers the CLI prints: vessels, furcations per degree, fit errors, lambdas, seconds."""
    dor, rre = fit_errors(model)
    degrees: dict[str, int] = {}
    for f in model.furcations:
        degrees[str(f.degree)] = degrees.get(str(f.degree), 0) + 1
    ls = np.array([v.lambda_s for v in model.vessels])
    lr = np.array([v.lambda_r for v in model.vessels])

    def stats(x):
        return {"min": float(x.min()), "median": float(np.median(x)), "max": float(x.max())}

    return {
        "vessels": len(model.vessels),
        "furcations": dict(sorted(degrees.items())),
        "distance_over_radius": {"median": float(np.median(dor)), "p95": float(np.percentile(dor, 95)),
                                 "max": float(dor.max())},
        "radius_rel_error": {"median": float(np.median(rre)), "p95": float(np.percentile(rre, 95))},
        "lambda_s": stats(ls),
        "lambda_r": stats(lr),
        "seconds": float(model.seconds),
        "hairpins": len(model.hairpins),
        "warnings": list(model.warnings),
    }


def branch_angles(model: NetworkModel) -> list[dict]:
    """Model-based branch angles of every furcation (see
    :func:`vascmesh.model.furcation.furcation_angles`), degrees."""
    return [furcation_angles(f, model.vessels) for f in model.furcations]
