"""Which sections of a skeleton chain belong to its vessel: a continuity walk that follows radius changes.

The sections of one chain (samples every half radius along a skeleton path, each moved by ROSA
iterations) are the vessel's cross-sections, except where the iteration slid a sample into the
neighbouring vessel near a junction, or where the cut was not a tube section at all (a joint, an
end zone, a lobed section).  ``follow_branch`` decides which belong to the vessel from the section
geometry alone:

- two consecutive trusted sections of one vessel are *continuous*: the later centre steps less
  than ``max_side_step`` radii across the earlier plane per sample step between them, and the
  planes turn by less than ``max_turn_deg`` (mesh noise tilts a plane by ~10 degrees; a siphon
  turns ~33 degrees per half radius).  The radius follows stenoses (to 70 % area reduction over
  a couple of radii: up to 1.55 x from one sample to the next) and dilations; only a jump larger
  than 1.6 x in one step (an aneurysm sac or a junction entered), or a radius that does not come
  back within 1.25 x across skipped samples, says another vessel begins;
- the *core* of the branch is its longest run of continuous sections (not the sample nearest the
  middle of the chain, which can be a bulge whose plane ROSA cannot fix);
- from the core the walk goes outwards, to the first section within ``max_gap`` samples that is
  continuous with the last accepted one: samples skipped on the way are *gaps* (cut again later
  with planes interpolated between their accepted neighbours, :func:`gap_planes`); the walk stops
  where no section within ``max_gap`` continues the vessel (beyond lies a joint or another
  vessel), and never skips a *barrier*: a lobed or unfilled section, two vessels in one cut.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class BranchSections:
    """The sections of one chain that belong to its vessel.

    Attributes
    ----------
    kept : sorted sample ids accepted as the vessel's sections.
    gaps : sample ids between two kept ones that were skipped (to be cut again).
    """

    kept: list = field(default_factory=list)
    gaps: list = field(default_factory=list)


_MAX_RADIUS_RATIO = 1.6  # per sample step: a 70 % stenosis over 2 radii changes it by 1.55 at most
_MAX_SKIP_RADIUS_RATIO = 1.25  # across skipped samples: the vessel resumes its radius after a bulge


def _continuous(a, b, centre, normal, radius, max_turn, max_side_step, steps=None):
    """Whether section ``b`` continues section ``a``, ``steps`` samples further along the chain.

    The side step limit is per sample step; the turn limit is not scaled: a skipped sample is a
    bulge or a defect of a vessel that keeps its direction, while a sample that slid into the
    next vessel at a junction has turned towards it.  The radius may change by a factor
    ``_MAX_RADIUS_RATIO`` from one sample to the next (stenoses, dilations), not more (the cut
    has entered an aneurysm sac or a junction), and by no more than ``_MAX_SKIP_RADIUS_RATIO``
    across skipped samples.
    """
    steps = abs(int(b) - int(a)) if steps is None else steps
    step = centre[b] - centre[a]
    side = np.linalg.norm(step - (step @ normal[a]) * normal[a]) / radius[a]
    turn_ok = abs(float(normal[b] @ normal[a])) >= np.cos(max_turn)
    ratio = max(radius[b] / radius[a], radius[a] / radius[b])
    radius_ok = ratio <= (_MAX_RADIUS_RATIO if steps == 1 else _MAX_SKIP_RADIUS_RATIO)
    return bool(turn_ok and radius_ok and side <= max_side_step * steps)


def follow_branch(ids, trusted, centre, normal, radius, barrier=None, max_turn_deg: float = 40.0,
                  max_side_step: float = 0.35, max_gap: int = 3) -> BranchSections:
    """The sections of one chain that continue its vessel (see the module docstring).

    Parameters
    ----------
    ids : (n,) sample ids of the chain, in order along it.
    trusted : (Q,) bool, the samples whose section passed the shape tests.
    centre, normal, radius : (Q, 3), (Q, 3), (Q,) the sections (mm).
    barrier : (Q,) bool, optional: sections the walk never skips over (a lobed or unfilled
        section: two vessels in one cut, where a junction begins).
    max_turn_deg, max_side_step : continuity limits per sample step (degrees; radii).
    max_gap : the walk skips at most ``max_gap - 1`` samples between two accepted sections.

    Returns
    -------
    BranchSections
    """
    ids = np.asarray(ids, dtype=np.int64)
    good = ids[trusted[ids]]
    if good.size == 0:
        return BranchSections()
    max_turn = np.radians(max_turn_deg)
    position = {int(j): k for k, j in enumerate(ids.tolist())}
    blocked = np.zeros(ids.size, dtype=bool) if barrier is None else np.asarray(barrier)[ids]
    # number of barrier samples before each position along the chain: a barrier lies between
    # samples a and b when the counts differ
    wall = np.concatenate([[0], np.cumsum(blocked)])

    def crosses(a, b):
        lo, hi = sorted((position[int(a)], position[int(b)]))
        return wall[hi] - wall[lo + 1] > 0

    def steps(a, b):
        return abs(position[int(b)] - position[int(a)])

    # runs of continuous consecutive trusted sections; the core is the longest (ties: nearest the middle)
    link = np.array([steps(a, b) <= max_gap and not crosses(a, b)
                     and _continuous(a, b, centre, normal, radius, max_turn, max_side_step, steps(a, b))
                     for a, b in zip(good[:-1], good[1:])], dtype=bool)
    breaks = np.flatnonzero(~link)
    run_start = np.concatenate([[0], breaks + 1])
    run_end = np.concatenate([breaks + 1, [good.size]])
    length = run_end - run_start
    middle = 0.5 * (good.size - 1)
    centre_dist = np.abs(0.5 * (run_start + run_end - 1) - middle)
    best = int(np.lexsort((centre_dist, -length))[0])
    kept = good[run_start[best]:run_end[best]].tolist()
    for direction in (1, -1):
        last = kept[-1] if direction == 1 else kept[0]
        k = int(np.searchsorted(good, last)) + direction
        while 0 <= k < good.size:
            found = None
            for m in range(k, k + direction * max_gap, direction):
                if not 0 <= m < good.size or steps(last, good[m]) > max_gap or crosses(last, good[m]):
                    break
                if _continuous(last, good[m], centre, normal, radius, max_turn, max_side_step, steps(last, good[m])):
                    found = m
                    break
            if found is None:
                break
            last = int(good[found])
            if direction == 1:
                kept.append(last)
            else:
                kept.insert(0, last)
            k = found + direction
    kept = sorted(int(j) for j in kept)
    first, final = position[kept[0]], position[kept[-1]]
    inside = ids[first:final + 1].tolist()
    kept_set = set(kept)
    return BranchSections(kept, [j for j in inside if j not in kept_set])


def gap_planes(ids, kept, centre, normal, radius):
    """Planes for cutting the gaps of a branch again: interpolated between the kept sections around each.

    Parameters
    ----------
    ids : (n,) sample ids of the chain, in order.
    kept : sorted kept sample ids (a subset of ``ids``).
    centre, normal, radius : the sections.

    Returns
    -------
    gap ids (G,), centres (G, 3), unit normals (G, 3), radii (G,): linear interpolation by the
    position along the chain between the two kept neighbours (normals renormalised).
    """
    ids = np.asarray(ids, dtype=np.int64)
    kept = np.asarray(kept, dtype=np.int64)
    if kept.size < 2:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    pos = np.searchsorted(ids, kept) if np.all(np.diff(ids) > 0) else np.array([int(np.flatnonzero(ids == j)[0])
                                                                              for j in kept])
    span = np.arange(pos[0], pos[-1] + 1)
    is_gap = ~np.isin(ids[span], kept)
    where = span[is_gap]
    if where.size == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    right = np.searchsorted(pos, where)
    lo, hi = kept[right - 1], kept[right]
    t = ((where - pos[right - 1]) / (pos[right] - pos[right - 1]))[:, None]
    c = centre[lo] * (1 - t) + centre[hi] * t
    n = normal[lo] * (1 - t) + normal[hi] * np.where((normal[lo] * normal[hi]).sum(1, keepdims=True) < 0, -t, t)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    r = radius[lo] * (1 - t[:, 0]) + radius[hi] * t[:, 0]
    return ids[where], c, n, r
