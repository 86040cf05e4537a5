"""Corrections that let any network mesh: each local, measured and reported.

A real network has a few places the mesher cannot follow as they are: a hairpin tighter
than the lumen, a daughter leaving backwards, two daughters that stay fused for several
radii, a thin parent feeding thick daughters.  :func:`correct` finds them part by part
and changes the model there only, least first:

0. a merged furcation of four daughters or more whose block meshes worse than its
   furcations apart: its lumen thinned until they separate (:func:`_thin_apart`);
1. the data the fit had to leave (the hairpins of :attr:`NetworkModel.hairpins`): reported;
2. a vessel whose centerline bends tighter than its lumen (curvature x radius over
   :data:`VESSEL_MAX_KR`): its radius lowered there (:func:`vascmesh.model.adjust.bound_vessel_radius`);
3. a furcation whose block does not reach :data:`TARGET` (minimum scaled Jacobian): the
   ladder :data:`FURCATION_LADDER` -- longer outlet cuts, a longer inlet cut, both, then a
   thinner junction -- each tried on that furcation (and the ones it moves), the first
   that reaches the target kept, else the best; when none reaches it, longer cuts
   (:data:`LONGER_CUTS`), and when the ladder's best still has inverted cells, the
   daughters that leave backwards are turned forwards (:data:`LAST_RESORT`).  A trial
   that takes another furcation's block under the target, where it was above, or inverts
   cells of a valid one, is kept only when no rung passes without doing so.  Blocks whose
   tubes cut across their data are listed (``bend_cut``, :data:`CUT_ACROSS_RADII`);
4. a vessel swept over less than :data:`SHORT_SWEEP_RADII` between two blocks, under the
   target: the upstream bifurcation block's outlet turned to take the twist between the
   blocks' frames (:func:`_untwist_short_vessels`; a block repair, the model unchanged).

Every change is a :class:`vascmesh.corrections.Correction` with the file's point ids and
its largest departure from the data in mm and in radii.  The blocks built on the way are
returned, so :func:`vascmesh.mesh.build.build_with` does not build them again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from vascmesh.corrections import Correction, point_ids_of
from vascmesh.errors import EditError, MeshError, ModelError
from vascmesh.mesh.parts import TARGET_QUALITY, MeshOptions, build_furcation, is_swept, sweep_vessel
from vascmesh.model.adjust import (REPLACED_REACH, bound_vessel_radius, regularize_furcation, scale_furcation_radius,
                                   turn_daughters)
from vascmesh.model.fit import adjust_cuts, clusters, holding, stale_furcations, thin_clusters
from vascmesh.model.geometry import arc_at_t, curvature, sample_polyline, t_at_arc
from vascmesh.parallel import build_furcations, resolve_workers

#: the minimum scaled Jacobian every block should reach (the solver's checks pass there)
TARGET = TARGET_QUALITY
#: swept vessels are kept under this curvature x radius (a swept tube folds at 1)
VESSEL_MAX_KR = 0.8
#: the furcation corrections, least first: (kind, options)
FOLLOW = (1.5, 2.0, 3.0, 4.0, 6.0, float("inf"))  # tubes follow the vessels past 1.5-6 radii
FURCATION_LADDER = (
    ("outlets_recut", {"outlet_cut_radii": 2.0}),
    ("outlets_recut", {"outlet_cut_radii": 3.0}),
    ("junction_regularized", {"spread_deg": 30.0, "max_turn_deg": 40.0, "reach_radii": 3.0}),
    ("tubes_reshaped", {"blend_radii": FOLLOW, "outlet_cut_radii": 2.0}),
    ("junction_regularized", {"spread_deg": 25.0, "max_turn_deg": 30.0, "reach_radii": 4.0}),
    ("outlets_recut", {"outlet_cut_radii": 4.0}),
    ("inlet_moved", {"inlet_cut_radii": 3.5}),
    ("junction_regularized", {"spread_deg": 25.0, "max_turn_deg": 30.0, "reach_radii": 4.0,
                              "outlet_cut_radii": 3.0}),
    ("outlets_recut", {"outlet_cut_radii": 5.0}),
    # wider Ys: BraVa BG11 furcation 59 passes at 35 deg (0.342, skewness 3.79) where 25-30
    # reach 0.31-0.33 at skewness 4.4-4.7; BG0002records 17: 0.168 at 30, 0.252 at 40
    ("junction_regularized", {"spread_deg": 35.0, "max_turn_deg": 40.0, "reach_radii": 3.0}),
    ("junction_regularized", {"spread_deg": 40.0, "max_turn_deg": 40.0, "reach_radii": 3.0}),
    # a longer rejoin: on the plain bifurcations still under the target on BraVa (11 of 13
    # tried) it passes at 0.31-0.50, where the rejoin over 3 radii bends the daughters too
    # sharply back onto their data (BG18 furcation 33: inverted -> 0.434)
    ("junction_regularized", {"spread_deg": 40.0, "max_turn_deg": 40.0, "reach_radii": 5.0}),
    ("radius_scaled", {"factor": 0.85}),
    ("radius_scaled", {"factor": 0.7, "outlet_cut_radii": 4.0}),
)
#: tried, each built in full, on a furcation no rung of the ladder took to the target:
#: longer cuts, alone or with a thinner lumen, for the n-furcations (there is no regular Y
#: for them).  On BraVa they take BG13 furcation 97, BG11 3, BG17 104 (merged
#: trifurcations, inverted after the ladder) to 0.30-0.44
LONGER_CUTS = (
    ("outlets_recut", {"outlet_cut_radii": 6.0}),
    ("radius_scaled", {"factor": 0.85, "outlet_cut_radii": 5.0}),
    ("outlets_recut", {"outlet_cut_radii": 7.0}),
    ("radius_scaled", {"factor": 0.6}),
)
#: tried, each built in full, on a furcation the ladder left with inverted cells (or face
#: pyramids the solver refuses), kept when it ranks better than the ladder's best.  The
#: daughters move by 1-3 radii, and on a block that is valid but just under the target the
#: trade is not worth it (on random trees it lowered the network's minimum through the
#: vessels and furcations next to the turned daughters: 0.387 -> 0.158); on one far under
#: it (:data:`FAR_UNDER`) it is tried when the turned daughters sweep no worse
LAST_RESORT = (
    ("daughters_turned", {"max_angle_deg": 60.0, "reach_radii": 3.0}),
    ("daughters_turned", {"max_angle_deg": 45.0, "reach_radii": 4.0}),
)
#: a block the ladder leaves valid but under this share of the target also gets the last
#: resort (its turned daughters must then sweep no worse than that block)
FAR_UNDER = 0.5
#: passes of the ladder over a block it leaves under the target, each from the block the
#: pass before kept (vascpy's one_loop, merged trifurcation 4: thinned to 0.6 x it keeps 647
#: inverted cells, thinned again it is valid at 0.13; BraVa BG10 furcation 2 0.102 -> passes,
#: BG06 furcation 61 0.239 -> passes, BG0021 furcation 19 0.256 -> 0.292)
LADDER_PASSES = 2


@dataclass
class Corrected:
    """The corrected model, what was corrected, and the furcation blocks built for it."""

    model: object
    corrections: list = field(default_factory=list)
    furcation_parts: dict = field(default_factory=dict)
    seconds: float = 0.0


def _branch_points(model, vessel):
    v = model.vessels[vessel]
    if v.branch < 0 or model.network is None:
        return np.zeros(0, dtype=np.int64)
    return model.network.topology().branch(v.branch)


def _points_between(model, vessel, t_lo, t_hi):
    """Network points of a vessel's branch whose nearest point on the vessel's centerline
    lies in [t_lo, t_hi]."""
    pts = _branch_points(model, vessel)
    if pts.size == 0:
        return pts
    poly, t = sample_polyline(model.vessels[vessel], 400)
    _, _, f = poly.nearest(model.network.positions[pts])
    u = np.interp(f, np.arange(t.size), t)
    return pts[(u >= t_lo - 1e-9) & (u <= t_hi + 1e-9)]


def _hairpins(model) -> list[Correction]:
    out = []
    network = model.network
    for h in model.hairpins:
        v = model.vessels[h["vessel"]]
        t = np.asarray(h["t"], dtype=float)
        lo, hi = float(t.min()), float(t.max())
        pts = _points_between(model, v.id, lo, hi)
        r = float(np.mean(v.evaluate(np.linspace(lo, hi, 5))[:, 3]))
        length = float(arc_at_t(v, hi) - arc_at_t(v, lo)) + 2.0 * r
        where = network.describe_points(pts) if pts.size and network is not None else f"vessel {v.id}"
        out.append(Correction(
            kind="bend_smoothed", stage="model", vessel=int(v.id), branch=int(v.branch),
            point_ids=point_ids_of(network, pts) if pts.size else (),
            deviation_mm=float(h["departure_radii"]) * r, deviation_radii=float(h["departure_radii"]),
            length_mm=length, location=tuple(v.evaluate(0.5 * (lo + hi))[0, :3].tolist()),
            message=(f"vessel {v.id} ({where}): the data bend tighter than the lumen radius; the model follows "
                     f"a bend of curvature x radius {h['curvature_radius']:.2f} and leaves them up to "
                     f"{h['departure_radii']:.2f} radii away (edit those points, or --max-correction R to refuse)")))
    return out


def _bound_vessels(model, corrections, report):
    """Radius bound on every swept vessel that bends tighter than VESSEL_MAX_KR."""
    network = model.network
    swept = [v for v in model.vessels if is_swept(v)]
    for k, v in enumerate(swept):
        report("correcting vessels", (k + 1) / max(len(swept), 1))
        t = np.linspace(v.t_start, v.t_end, 257)
        kr = curvature(model.vessels[v.id], t) * model.vessels[v.id].evaluate(t)[:, 3]
        if kr.max() <= VESSEL_MAX_KR:
            continue
        result = bound_vessel_radius(model, v.id, VESSEL_MAX_KR * 0.98)
        if result is None:
            continue
        edit, (lo, hi), drop_mm, drop_rel = result
        model = edit.model
        pts = _points_between(model, v.id, lo, hi)
        nv = model.vessels[v.id]
        corrections.append(Correction(
            kind="radius_bounded", stage="model", vessel=int(v.id), branch=int(v.branch),
            point_ids=point_ids_of(network, pts) if pts.size and network is not None else (),
            deviation_mm=drop_mm, deviation_radii=drop_rel,
            length_mm=float(arc_at_t(nv, hi) - arc_at_t(nv, lo)),
            location=tuple(nv.evaluate(0.5 * (lo + hi))[0, :3].tolist()),
            message=(f"vessel {v.id}: its centerline bends tighter than its lumen (curvature x radius "
                     f"{kr.max():.2f}); radius lowered by up to {drop_mm:.3g} mm ({100 * drop_rel:.0f} %) "
                     "there so the wall cannot fold")))
    return model


def _block_data(model, fid) -> np.ndarray:
    """The network points inside furcation ``fid``'s block: those of its parent past the
    inlet cut and of its daughters before their outlet cuts."""
    f = model.furcations[fid]
    pts = [_points_between(model, f.parent, model.vessels[f.parent].t_end, 1.0)]
    for d in f.daughters:
        pts.append(_points_between(model, d, 0.0, model.vessels[d].t_start))
    return np.unique(np.concatenate(pts))


def _block_length(model, fid) -> float:
    """The centerline length (mm) inside furcation ``fid``'s block: its parent past the inlet
    cut and its daughters up to their outlet cuts."""
    f = model.furcations[fid]
    pv = model.vessels[f.parent]
    return float(pv.length_mm - arc_at_t(pv, pv.t_end)) + sum(
        float(arc_at_t(model.vessels[d], model.vessels[d].t_start)) for d in f.daughters)


def _departures(model, fid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The data points inside a furcation's block, their distances (mm) to the nearest of
    its tubes' centerlines, and those distances in radii: over the larger of that tube's
    radius and the point's own (a point of a wide parent near a thin daughter's tube is
    not counted in the daughter's radii, nor a thin daughter's point inside the parent's
    lumen in its own)."""
    pts = _block_data(model, fid) if model.network is not None else np.zeros(0, dtype=np.int64)
    if pts.size == 0:
        return pts, np.zeros(0), np.zeros(0)
    xyz = model.network.positions[pts]
    best_d = np.full(pts.size, np.inf)
    best_r = np.ones(pts.size)
    for tube in model.furcations[fid].tubes:
        d, r, _ = sample_polyline(tube, 200)[0].nearest(xyz)
        better = d < best_d
        best_d = np.where(better, d, best_d)
        best_r = np.where(better, r, best_r)
    return pts, best_d, best_d / np.maximum(best_r, model.network.radii[pts])


def _departure(model, fid) -> tuple[float, float]:
    """Largest distance (mm, and in radii: :func:`_departures`) from the data points inside
    a furcation's block to the nearest of its tubes' centerlines: how far the block's lumen
    axis sits from the data it replaces."""
    _, mm, radii = _departures(model, fid)
    if mm.size == 0:
        return 0.0, 0.0
    return float(mm.max()), float(radii.max())


#: a furcation block whose tubes pass further than this (radii, :func:`_departures`) from
#: the data inside it cuts across them (a daughter curling back, a U-turn at the junction:
#: the cuts moved out until the tubes bend no tighter than the lumen allows), and is listed
#: as a ``bend_cut`` correction.  Under it: the junction's own rounding (BraVa P1 at most
#: 1.5 radii, the ICA 0.3); over it on the corpus: CEREBRAL furcation 0 (a U-turn, 10.6 mm),
#: BraVa BG0019 furcation 50 (31 mm of a curling daughter cut across, 9.2 mm off).
CUT_ACROSS_RADII = 2.0


def _cut_across(model, fid) -> Correction | None:
    """The ``bend_cut`` correction of furcation ``fid`` when its block's tubes leave the
    data further than :data:`CUT_ACROSS_RADII` (None otherwise)."""
    pts, mm, radii = _departures(model, fid)
    if radii.size == 0 or radii.max() <= CUT_ACROSS_RADII:
        return None
    f = model.furcations[fid]
    far = pts[radii > CUT_ACROSS_RADII]
    network = model.network
    k = int(np.argmax(radii))
    vessels = sorted(int(v) for v in {f.parent, *f.daughters} if np.isin(far, _branch_points(model, v)).any())
    return Correction(
        kind="bend_cut", stage="model", furcation=int(fid), point_ids=point_ids_of(network, far),
        deviation_mm=float(mm[k]), deviation_radii=float(radii[k]), length_mm=_block_length(model, fid),
        location=tuple(network.positions[pts[k]].tolist()),
        message=(f"furcation {fid} at {network.describe_points([f.point])}: its block's tubes cut across the data "
                 f"of vessel(s) {', '.join(map(str, vessels))} ({network.describe_points(far)}), up to "
                 f"{mm[k]:.2f} mm ({radii[k]:.1f} radii) from them: the data bend or curl tighter than the lumen "
                 "allows there (edit those points, or --max-correction R to refuse)"))


def _merge(first, second):
    from vascmesh.model.base import ModelEdit

    return ModelEdit(second.model, tuple(sorted(set(first.vessels) | set(second.vessels))),
                     tuple(sorted(set(first.furcations) | set(second.furcations))), second.description)


def _apply(model, fid, kind, options):
    """The trial edit of one ladder rung, and its own departure (mm, radii) when it moves
    the lumen (None: measured afterwards from the data in the block)."""
    if kind in ("junction_regularized", "daughters_turned"):
        shape = {k: v for k, v in options.items() if k in ("spread_deg", "max_turn_deg", "max_angle_deg", "reach_radii")}
        reshape = regularize_furcation if kind == "junction_regularized" else turn_daughters
        edit, dev_mm, dev_r = reshape(model, fid, **shape)
        cuts = {k: v for k, v in options.items() if k not in shape}
        if cuts:
            edit = _merge(edit, adjust_cuts(edit.model, fid, **cuts))
        return edit, (dev_mm, dev_r)
    if kind == "radius_scaled":
        # (the blocks corrected before this one keep their lumen)
        edit, _ = scale_furcation_radius(model, fid, options["factor"], protect=range(fid))
        cuts = {k: v for k, v in options.items() if k != "factor"}
        if cuts:
            edit = _merge(edit, adjust_cuts(edit.model, fid, **cuts))
        return edit, None
    return adjust_cuts(model, fid, **options), None


def _quality_text(part) -> str:
    text = f"min scaled Jacobian {part.min_quality:.3f}"
    text += f", max skewness {part.solver.max_skewness:.2f}"
    return text


def _describe(kind, options, before, after):
    what = {"outlets_recut": "outlets cut {outlet_cut_radii:g} radii past the apex",
            "inlet_moved": "inlet cut {inlet_cut_radii:g} radii upstream",
            "cuts_moved": "outlets cut {outlet_cut_radii:g} radii past the apex, inlet {inlet_cut_radii:g} upstream",
            "radius_scaled": "lumen thinned to {factor:g} x near the junction",
            "tubes_reshaped": "furcation tubes made to follow the vessels past 1.5 radii of the junction",
            "junction_regularized": "junction made a regular Y (daughters {spread_deg:g} deg either side of their "
                                    "bisector, rejoining their data {reach_radii:g} radii on)",
            "daughters_turned": "daughters leaving backwards turned to {max_angle_deg:g} deg from the vessel they "
                                "leave (rejoining their data {reach_radii:g} radii on)",
            }[kind].format(**options)
    if kind in ("tubes_reshaped", "daughters_turned") and "outlet_cut_radii" in options:
        what += ", outlets cut {outlet_cut_radii:g} radii past the apex".format(**options)
    if kind == "radius_scaled" and len(options) > 1:
        what += " and its cuts moved"
    return f"{what} (block {_quality_text(before)} -> {_quality_text(after)})"


#: a trial whose unoptimised block is this close to the target (or has no inverted cell)
#: is built in full (the node optimisation lifts a block's minimum by 0.05-0.3)
ROUGH_MARGIN = 0.15
#: at most this many trials of one furcation are built in full (with the optimisation)
FULL_TRIALS = 4


def _rough_part(fid, furcation, template, density):
    """The furcation's block without the node optimisation (a cheap first look)."""
    from vascmesh.mesh.nfurcation import geometric_block
    from vascmesh.mesh.parts import FurcationPart

    apex = furcation.apex[0] if furcation.apex is not None and len(furcation.apex) else None
    block = geometric_block(furcation.inlet, furcation.outlets, furcation.tubes, furcation.daughters, template,
                            density, apex=apex if len(furcation.tubes) == 2 else None)
    return FurcationPart.of(fid, block, template)


class _Trial(NamedTuple):
    """A rung of the ladder built in full: the rank of the furcation's block, the rung, its
    model edit, the blocks of every furcation it rebuilt, its own departure from the data
    (or None) and its :class:`Harm`."""

    rank: tuple
    kind: str
    options: dict
    edit: object
    parts: dict
    own: tuple | None
    harm: Harm

    def clean_pass(self, fid: int, target: float) -> bool:
        """The furcation's block passes and no neighbour's was taken under the target."""
        return self.parts[fid].passes(target) and not self.harm.count


def _correct_furcation(model, fid, part, template, density, parts, corrections, target, current,
                       pass_no: int = 1, thinned: float = 1.0):
    """Try :data:`FURCATION_LADDER` on furcation ``fid``, least correction first; returns the
    model (corrected or not), the block kept and the last correction recorded (None: none).
    A block kept that still does not pass (``target``, the solver's checks) goes through the
    ladder again, from itself (:data:`LADDER_PASSES` in all; ``pass_no`` counts them,
    ``thinned`` is the factor the passes before thinned its lumen by).

    Each rung's block is first built without the node optimisation (~0.05 s); a rung whose
    rough block is near the target is built in full, and the first full build reaching
    the target is kept (at most :data:`FULL_TRIALS` full builds; else the best)."""
    before = part
    rough_trials = []
    departures = {}  # rung index -> the rung's own departure, when it measures one
    full: list[_Trial] = []

    def build_in_full(kind, options, edit, own) -> bool:
        """Build a trial's blocks in full and keep it in ``full``; whether it passes
        without harming a neighbour."""
        outcome = _full_trial(edit, fid, template, density, parts, target, model)
        if outcome is None:
            return False
        harm = _harm(outcome, fid, target, current)
        full.append(_Trial(outcome[fid].rank(), kind, options, edit, outcome, own, harm))
        return full[-1].clean_pass(fid, target)

    for kind, options in FURCATION_LADDER:
        try:
            edit, own = _apply(model, fid, kind, options)
            rough = _rough_part(fid, edit.model.furcations[fid], template, density)
        except (EditError, ModelError, MeshError):
            continue
        departures[len(rough_trials)] = own
        rough_trials.append((rough.cell_rank(), kind, options, edit))
        best_full = min((item.rank for item in full), default=None)
        promising = not (rough.n_bad and rough.min_quality < target - ROUGH_MARGIN)
        # a rung is built in full when it looks close, or when every full build so far
        # still has inverted cells and this one looks better than the original block
        hopeless = best_full is not None and best_full[0] > 0 and rough.cell_rank() < part.cell_rank()
        if len(full) >= FULL_TRIALS or not (promising or hopeless):
            continue
        if build_in_full(kind, options, edit, own):
            break
    if not any(item.clean_pass(fid, target) for item in full):
        # nothing reached the target: build the untried rungs in full, most promising
        # rough block first (a rough block with inverted cells says little about its
        # optimised version: n-furcations go from hundreds of inverted cells to none)
        tried = {id(item.edit) for item in full}
        order = sorted((j for j in range(len(rough_trials)) if id(rough_trials[j][3]) not in tried),
                       key=lambda j: rough_trials[j][0])
        for i in order[:max(FULL_TRIALS - len(full), 3)]:
            _, kind, options, edit = rough_trials[i]
            if build_in_full(kind, options, edit, departures[i]):
                break
    best_left = min([part.rank()] + [item.rank for item in full])
    # the daughters are turned where the ladder left inverted cells or face pyramids, even
    # when a longer cut then makes the block valid under the target (BraVa BG08's merged
    # trifurcation 48 cropped: thinned to 0.6 it is valid at 0.05, turned 0.37); and where
    # the ladder and the longer cuts leave it valid but under FAR_UNDER x the target, when
    # the turned daughters then sweep no worse than that block (BG18 furcation 99: thinned
    # to 0.6 it is valid at 0.10, turned 0.50)
    inverted = best_left[0] > 0 or best_left[1] > 0
    floor = None  # set for a valid block far under the target: its turned daughters' bar
    for stage in (LONGER_CUTS, LAST_RESORT):
        if stage is LAST_RESORT and not inverted:
            best = min([part] + [item.parts[fid] for item in full], key=lambda p: p.rank())
            if best.rank()[:3] != (0, 0, 0) or best.min_quality >= FAR_UNDER * target:
                break
            floor = best.min_quality
        for kind, options in stage:
            if any(item.clean_pass(fid, target) for item in full):
                break
            try:
                edit, own = _apply(model, fid, kind, options)
            except (EditError, ModelError, MeshError):
                continue
            build_in_full(kind, options, edit, own)
            if floor is not None and full and full[-1].edit is edit and _sweeps_under(
                    edit.model, fid, full[-1].parts, template, density, current, floor):
                full.pop()
    chosen = _choose(full, fid, target)
    if chosen is None or chosen.rank >= part.rank():
        return model, part, None
    kind, options, edit, trial, own = chosen.kind, chosen.options, chosen.edit, chosen.parts, chosen.own
    new_model = edit.model
    after = trial[fid]
    f = new_model.furcations[fid]
    dev_mm, dev_r = _departure(new_model, fid)
    if own is not None:
        dev_mm, dev_r = max(dev_mm, own[0]), max(dev_r, own[1])
    again = pass_no > 1
    if kind == "radius_scaled":
        thinned *= options["factor"]
        dev_r = max(dev_r, 1.0 - thinned)
        dev_mm = max(dev_mm, (1.0 - thinned) * float(f.inlet.radius))
    length = _block_length(new_model, fid)
    network = new_model.network
    where = network.describe_points([f.point]) if network is not None else f"point {f.point}"
    touched = _touched_points(model, new_model, fid, kind, options) if network is not None else None
    correction = Correction(
        kind=kind, stage="mesh", furcation=int(fid),
        point_ids=point_ids_of(network, touched, limit=touched.size) if network is not None else (),
        deviation_mm=dev_mm, deviation_radii=dev_r, length_mm=length, location=tuple(f.inlet.center.tolist()),
        message=(f"furcation {fid} at {where}{' again' if again else ''}: {_describe(kind, options, before, after)}"
                 + (f" ({thinned:.2g} x in all)" if kind == "radius_scaled" and again else "")))
    corrections.append(correction)
    parts.update(trial)
    if pass_no < LADDER_PASSES and not after.passes(target):
        new_model, after, later = _correct_furcation(new_model, fid, after, template, density, parts, corrections,
                                                     target, current, pass_no + 1, thinned)
        correction = later or correction
    return new_model, after, correction


def _touched_points(old_model, new_model, fid, kind, options) -> np.ndarray:
    """The network points a ladder correction of furcation ``fid`` touches, the furcation
    point first: the data inside its new block and, where the daughters were reshaped
    (``junction_regularized``, ``daughters_turned``), the data their straight starts
    replaced (:data:`vascmesh.model.adjust.REPLACED_REACH` x the reach from the junction)."""
    f = new_model.furcations[fid]
    found = [_block_data(new_model, fid)]
    if kind in ("junction_regularized", "daughters_turned"):
        for d in f.daughters:
            v = old_model.vessels[d]
            reach = REPLACED_REACH * options["reach_radii"] * float(v.evaluate(0.0)[0, 3])
            found.append(_points_between(old_model, d, 0.0, float(t_at_arc(v, min(reach, v.length_mm)))))
    rest = np.setdiff1d(np.concatenate(found), [f.point])
    return np.concatenate([[f.point], rest]).astype(np.int64)


def _daughter_sweeps(model, furcation, block, downstream_of, template, density, skip: int = -1):
    """The minimum scaled Jacobian of each swept daughter of ``furcation`` (but daughter
    ``skip``) swept from ``block`` into ``downstream_of(furcation id)``; None for one whose
    sweep cannot be made."""
    for k, d in enumerate(furcation.daughters):
        v = model.vessels[d]
        if k == skip or not is_swept(v):
            continue
        down = v.downstream_furcation
        try:
            yield sweep_vessel(v, template, density, upstream=(block, k),
                               downstream=None if down < 0 else downstream_of(down)).min_quality
        except MeshError:
            yield None


def _sweeps_under(model, fid, trial, template, density, current, floor: float) -> bool:
    """Whether a daughter of furcation ``fid`` swept between ``trial``'s blocks (the others
    as they stand, ``current``) falls under ``floor``."""
    return any(q is None or q < floor for q in _daughter_sweeps(
        model, model.furcations[fid], trial[fid], lambda down: trial.get(down) or current(down), template, density))


def _choose(full, fid, target):
    """The trial kept of those built in full: the first that passes without harming a
    neighbour, else the passing one that harms its neighbours least (:class:`Harm`), else
    the best ranked (None when there is none)."""
    clean = [item for item in full if item.clean_pass(fid, target)]
    if clean:
        return clean[0]
    harming = [item for item in full if item.parts[fid].passes(target)]
    if harming:
        return min(harming, key=lambda item: item.harm)
    return min(full, key=lambda item: item.rank) if full else None


def _full_trial(edit, fid, template, density, parts, target, model):
    """Build the blocks of every furcation ``edit`` rebuilt; None when one of the others
    already corrected (a lower id) would fall under the target and under what it had.

    A furcation the loop of :func:`correct` has not reached yet (a higher id) may come out
    under the target: it is corrected in its turn, from the block built here (but see
    :func:`_harm`).  A trial
    whose cuts leave no swept range to a vessel that ``model`` sweeps (between two blocks)
    is refused too: the two blocks would not be joined (``edit.vessels`` names every member
    of a rebuilt furcation: one rebuilt downstream of the edit moves cuts on vessels the
    edit itself never touched; BraVa BG0002.CNG at ``--nodes 16 --density 1``), and so is
    one leaving a furcation off the vessels it joins (:func:`stale_furcations`: kept as it was
    beside a reshaped vessel now too short for both cuts)."""
    if any(is_swept(model.vessels[v]) and not is_swept(edit.model.vessels[v]) for v in edit.vessels):
        return None
    if set(stale_furcations(edit.model, edit.vessels)) - set(stale_furcations(model, edit.vessels)):
        return None
    trial = {}
    try:
        for k in edit.furcations:
            trial[k] = build_furcation(k, edit.model.furcations[k], template, density)
    except MeshError:
        return None
    if fid not in trial:
        return None
    for k, p in trial.items():
        if k < fid and k in parts and p.rank() > parts[k].rank() and not p.passes(target):
            return None
    return trial


class Harm(NamedTuple):
    """What a trial does to the furcations not corrected yet (higher ids): the worst rank
    among the blocks it breaks (``()`` when none) and how many it breaks.  Ordered so
    that a trial taking one neighbour a little under the target is preferred to one
    inverting it."""

    worst: tuple
    count: int


def _harm(trial, fid, target, current) -> Harm:
    """The furcations not corrected yet (higher ids) that ``trial`` would break: a block that
    passed (``current(k)``) and would not, or one without inverted cells that would have
    some.  The ladder goes on past a trial that harms one and keeps it only when no rung
    passes without harm, and then the one harming least: on BraVa BG0019 at the defaults,
    furcation 50's regularisation took furcation 53 from 0.305 to 0.086, and 53's own
    ladder then stopped at 0.136 (refusing such trials outright left a block of
    BG0002records at 24/0.5 with 3601 inverted cells); on BG0002records furcation 94's
    recut took furcation 98 from 0.065 (valid, under the target) to 16 868 inverted cells,
    and 98's ladder then stopped at 75.  Keeping the least harmful passing trial rather
    than the first raised BG06records' lowest block from 0.055 to 0.152."""

    def breaks(k, p):
        before = current(k)
        return (before.passes(target) and not p.passes(target)) or (before.n_bad == 0 and p.n_bad > 0)

    broken = [p.rank() for k, p in trial.items() if k > fid and breaks(k, p)]
    return Harm(max(broken, default=()), len(broken))


def _thin_apart(model, template, density) -> tuple[object, list[Correction], dict]:
    """Thin apart the merged furcations of more than 3 daughters whose blocks mesh worse
    merged (:func:`vascmesh.model.fit.thin_clusters`): the poor clusters are thinned in
    one trial, and each kept thinned when the worst of its new blocks ranks better than
    its merged block (all built without correction).  On BraVa the merged 4-furcations of BG05, BG09, BG17 and
    BG18 have 908-2 703 inverted cells merged and 0-971 in their worst block apart, and
    the ladder then makes them all valid; those of BG0002.CNG and BG15 have 344 and 243
    merged, 431 and 357 apart, and the ladder makes them valid merged (0.302, 0.037)
    where apart it left them worse (0.031 with face tets; 37 inverted cells).  Returns
    the model, the ``cluster_thinned`` corrections and the blocks built on the way
    (furcation id -> (the FurcationModel built, its block)) for :func:`correct` to reuse."""
    if model.network is None or not clusters(model):
        return model, [], {}

    def build(of, fids):
        return {k: (of.furcations[k], build_furcation(k, of.furcations[k], template, density)) for k in fids}

    built, merged_of = {}, {}
    for point in clusters(model):
        merged = build(model, holding(model, [point]))
        built.update(merged)
        if not all(part.passes(TARGET) for _, part in merged.values()):
            merged_of[point] = merged
    if not merged_of:
        return model, [], built
    # one trial thins every poor cluster (thin_clusters builds the model once per factor)
    trial, made = thin_clusters(model, sorted(merged_of))
    keep, trial_built = [], {}
    for correction, cluster in made:
        point = next(p for p in merged_of if p in cluster)
        apart = build(trial, holding(trial, cluster))
        trial_built.update(apart)
        if max(part.rank() for _, part in apart.values()) < max(part.rank() for _, part in merged_of[point].values()):
            keep.append(point)
    if not keep:
        return model, [], built
    if len(keep) == len(made):
        thinned = trial
        built.update(trial_built)
    else:
        thinned, made = thin_clusters(model, keep)
    return thinned, [c for c, _ in made], built


#: a swept vessel between two blocks shorter than this (in its radii) takes the twist
#: between their frames (up to 45 degrees) in a few layers: its cells shear by
#: atan(twist x radius / length).  BraVa BG05 vessels 93 and 115: 0.24 and 0.23 radii,
#: twists of -32.5 and 43.9 deg, min 0.218 and 0.246
SHORT_SWEEP_RADII = 1.0
#: the shares of that twist the upstream block is asked to take, the best kept (by the
#: worse of block and vessel): BG05 vessel 93 takes all of it (0.218 -> 0.860, its block
#: 0.459), vessel 115 half (0.246 -> 0.453, its block 0.401, where all of it leaves the
#: block at 0.314)
UNTWIST_SHARES = (1.0, 0.5)


def _sibling_harmed(model, parts, furcation, j, before, after, template, density, target) -> bool:
    """Whether the other daughter of ``furcation`` (its block rebuilt from ``before`` to
    ``after`` with daughter ``j``'s outlet turned) would sweep worse, and under ``target``."""
    sweeps = [_daughter_sweeps(model, furcation, block, parts.get, template, density, skip=j)
              for block in (before, after)]
    return any(old is None or new is None or new < min(old, target) for old, new in zip(*sweeps))


def _untwist_short_vessels(model, parts, template, density, target) -> None:
    """Turn the outlet section of a bifurcation block feeding a short vessel (under
    :data:`SHORT_SWEEP_RADII`) that ends in another block and sweeps under ``target``, so
    that the twist between the two blocks' frames is spread along the daughter's sweep
    inside the upstream block instead; kept (in ``parts``) when the block still ranks no
    worse than before or passes, and the vessel's sweep improves."""
    from vascmesh.geometry import rotate_about

    for fid_down, f_down in enumerate(model.furcations):
        v = model.vessels[f_down.parent]
        fid_up = v.upstream_furcation
        if not is_swept(v) or fid_up < 0 or fid_up not in parts or fid_down not in parts:
            continue
        f_up = model.furcations[fid_up]
        if f_up.degree != 2 or f_up.internal:
            continue
        j = list(f_up.daughters).index(v.id)
        r = float(np.mean(v.evaluate(np.linspace(v.t_start, v.t_end, 5))[:, 3]))
        if arc_at_t(v, v.t_end) - arc_at_t(v, v.t_start) >= SHORT_SWEEP_RADII * r:
            continue
        up, down = parts[fid_up], parts[fid_down]
        try:
            before = sweep_vessel(v, template, density, upstream=(up, j), downstream=down)
        except MeshError:
            continue
        if before.min_quality >= target or abs(before.twist_deg) < 1.0:
            continue
        out = up.block.top_daughters[j]
        worst = min(before.min_quality, up.min_quality)
        kept = None
        for share in UNTWIST_SHARES:
            e1 = [None, None]
            e1[j] = rotate_about(np.asarray(out.outlet_e1, dtype=float)[None], np.zeros(3),
                                 np.asarray(out.outlet_normal, dtype=float), share * before.twist_deg)[0]
            try:
                turned = build_furcation(fid_up, f_up, template, density, outlet_e1=e1)
                after = sweep_vessel(v, template, density, upstream=(turned, j), downstream=down)
            except MeshError:
                continue
            got = min(after.min_quality, turned.min_quality)
            if got > worst and (turned.passes(target) or turned.rank() <= up.rank()) and not _sibling_harmed(
                    model, parts, f_up, j, up, turned, template, density, target):
                worst, kept = got, (share, turned, after)
        if kept is not None:
            share, turned, after = kept
            turned.repair = ((f"{turned.repair}; " if turned.repair else "")
                             + f"outlet {j} turned {share * before.twist_deg:.1f} deg to take the twist of vessel "
                             f"{v.id} (its sweep {before.min_quality:.3f} -> "
                             f"{after.min_quality:.3f})")
            parts[fid_up] = turned


def correct(model, options: MeshOptions | None = None, target: float = TARGET, progress=None,
            workers: int | None = 1) -> Corrected:
    """Correct a fitted model where it cannot be meshed as it is.

    Parameters
    ----------
    model : NetworkModel (``vascmesh.model.fit``); left untouched.
    options : the mesh options the blocks are judged with (default :class:`MeshOptions`).
    target : the minimum scaled Jacobian a furcation block should reach.
    progress : optional ``progress(stage, fraction)``.
    workers : worker processes for the blocks (:func:`vascmesh.parallel.resolve_workers`;
        None: every core): the same result whatever the number.

    Returns
    -------
    Corrected: the model to mesh, the corrections (in the order made) and the furcation
    blocks built for that model (``build_with(..., furcation_parts=...)`` reuses them).
    """
    options = options or MeshOptions()
    report = progress or (lambda stage, fraction: None)
    start = time.process_time()
    template = options.template
    # (the blocks the cluster decision built are taken while their furcation stands)
    model, corrections, prebuilt = _thin_apart(model, template, options.density)
    corrections += _hairpins(model)
    model = _bound_vessels(model, corrections, report)
    parts: dict = {}
    n = len(model.furcations)
    # --- workers (issue 15): with several workers the blocks of the model as it stands are
    # built in parallel first, and the loop takes each one while its furcation is the same
    # object (a correction replaces the furcations it changes); built lazily otherwise.
    if resolve_workers(workers) > 1:
        missing = [fid for fid in range(n) if prebuilt.get(fid, (None,))[0] is not model.furcations[fid]]
        built = build_furcations([model.furcations[fid] for fid in missing], template, options.density, workers,
                                 fids=missing, progress=lambda done, total: report("furcation blocks", done / total))
        prebuilt.update({fid: (model.furcations[fid], part) for fid, part in zip(missing, built)})
    # --- end workers

    def current(k):
        """Furcation k's block for the model as it stands (built once, then kept in ``parts``)."""
        part = parts.get(k)
        if part is None or part.furcation != k:
            made = prebuilt.pop(k, None)
            if made is not None and made[0] is model.furcations[k]:
                part = made[1]
            else:
                part = build_furcation(k, model.furcations[k], template, options.density)
            parts[k] = part
        return part

    for fid in range(n):
        report("furcation blocks", (fid + 1) / max(n, 1))
        part = current(fid)
        if part.passes(target):
            continue
        model, part, _ = _correct_furcation(model, fid, part, template, options.density, parts, corrections, target,
                                            current)
        parts[fid] = part
    # (a correction that rebuilt other furcations put their new blocks into ``parts``)
    _untwist_short_vessels(model, parts, template, options.density, target)
    # blocks whose tubes cut across their data, where no ladder rung (which reports its
    # own departure) was taken
    laddered = {c.furcation for c in corrections if c.stage == "mesh"}
    corrections += [c for c in (_cut_across(model, fid) for fid in range(n) if fid not in laddered) if c is not None]
    if corrections:
        model = model.copy()
        model.corrections = list(model.corrections) + corrections
    return Corrected(model, corrections, parts, time.process_time() - start)
