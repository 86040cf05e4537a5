"""Input conditioning: make a network read from a real file fit to be modelled.

Each step changes the data only where a defect is found, and returns a
:class:`~vascmesh.corrections.Correction` naming the file's point ids:

1. :func:`reorient`: a tree whose root lies in the middle of a vessel (BraVa "records"
   SWC files: the root has two children) is re-oriented from a proper inlet, the
   terminal with the largest radius (as VMTK and VaMPy users expect), or from the point
   the user names (``inlet=``, a file id, for every format).
2. :func:`cut_loops`: a graph with loops (VesselGraph, vascpy) is cut into a tree: each
   independent cycle loses the edge where the flows from the inlet meet (the point of
   the cycle farthest from the inlet), trimmed back by a radius on each side so the two
   new ends do not touch.  A structured hexahedral mesh sweeps trees only.
3. :func:`smooth_points`: points far closer together than the lumen radius whose path
   wanders (path length over chord above 1.1 within half a radius) carry the tracer's
   jitter, not the lumen's shape: they are averaged over that window (key points stay);
   back-tracking points (the path turns back by more than 120 degrees between two short
   segments) are moved onto the midpoint of their neighbours.

4. :func:`extend_short_ends`: an inlet or outlet branch shorter than
   ``MIN_END_BRANCH_RADII`` radii leaves no room for the furcation it joins; it is
   prolonged straight along its end direction to that length (as a flow extension is).

:func:`condition` runs the four in that order.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from vascmesh.corrections import Correction, point_ids_of
from vascmesh.errors import EditError
from vascmesh.network import Network

#: points closer than ``JITTER_SPACING_RADII`` radii to both neighbours whose path wanders
#: (path over chord > ``JITTER_PATH_OVER_CHORD`` over a window of +- ``SMOOTH_WINDOW_RADII``
#: radii of arc length) are averaged over that window
SMOOTH_WINDOW_RADII = 0.5
JITTER_SPACING_RADII = 0.25
JITTER_PATH_OVER_CHORD = 1.1
#: the progress per point is measured as the chord over +- this many points
PROGRESS_SLOTS = 5
#: a point where the path turns back by more than this angle between two segments shorter
#: than ``BACKTRACK_SEGMENT_RADII`` radii is a tracing back-track
BACKTRACK_ANGLE_DEG = 120.0
BACKTRACK_SEGMENT_RADII = 3.0
#: an inlet / outlet branch shorter than this many radii is prolonged to it
MIN_END_BRANCH_RADII = 4.0
#: a correction that moves no point further than this fraction of the radius is not reported
REPORT_FROM_RADII = 0.05


@dataclass(frozen=True)
class Conditioned:
    """The conditioned network and the corrections made to it."""

    network: Network
    corrections: tuple[Correction, ...]


def condition(network: Network, inlet: int | None = None, smooth: bool = True) -> Conditioned:
    """Re-orient, cut loops and smooth the points of a network read from a file.

    Parameters
    ----------
    network : a Network as read.
    inlet : file id of the inlet point (SWC id, VMTK point id, ...); None = keep each
        tree's inlet unless it lies in the middle of a vessel.
    smooth : average points much closer than the radius and move back-tracking points.

    Returns
    -------
    Conditioned (network, corrections).

    Raises
    ------
    EditError : ``inlet`` names no point, or a point with no edge.
    """
    corrections: list[Correction] = []
    network, made = reorient(network, inlet)
    corrections += made
    network, made = cut_loops(network)
    corrections += made
    if smooth:
        network, made = smooth_points(network)
        corrections += made
    network, made = extend_short_ends(network)
    corrections += made
    if corrections:
        network = dataclasses.replace(network, corrections=tuple(network.corrections) + tuple(corrections),
                                      _shared_topology=network.topology())
    return Conditioned(network, tuple(corrections))


# ------------------------------------------------------------------ orientation
def _undirected(network: Network):
    n = network.n_points
    e = network.edges
    graph = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    return (graph + graph.T).tocsr()


def reorient(network: Network, inlet: int | None = None) -> tuple[Network, list[Correction]]:
    """Direct every tree away from a proper inlet.

    A tree keeps its orientation when it has one inlet with a single downstream edge.
    Otherwise (its root has two or more children, i.e. lies mid-vessel, or it has no or
    several inlets), its new inlet is its terminal with the largest radius.  ``inlet``
    (a file id) overrides the choice for its tree.  Edges are directed by breadth-first
    depth from the inlets, so on a tree every point but the inlet has exactly one
    upstream edge.

    Returns
    -------
    (network, corrections): one ``"reoriented"`` correction per re-oriented tree.
    """
    topo = network.topology()
    if network.n_edges == 0:
        return network, []
    named = None
    if inlet is not None:
        named = network.index_of_id(inlet)
        if topo.in_degree[named] + topo.out_degree[named] == 0:
            raise EditError(f"the inlet {network.describe_points([named])} has no edge")
    graph = _undirected(network)
    degree = np.diff(graph.indptr)
    n_trees, label = topo.n_trees, topo.tree_of_point
    inlets_per_tree = np.bincount(label[topo.inlets], minlength=n_trees)
    proper = np.zeros(n_trees, dtype=bool)
    single = topo.inlets[(inlets_per_tree[label[topo.inlets]] == 1) & (topo.out_degree[topo.inlets] == 1)]
    proper[label[single]] = True
    root = np.full(n_trees, -1, dtype=np.int64)
    root[label[single]] = single
    # largest-radius terminal (undirected degree 1) of every tree; any point if none
    score = np.where(degree == 1, network.radii, -np.inf)
    score = np.where(degree == 0, -np.inf, score)
    order = np.lexsort((np.arange(network.n_points), -score, label))
    first = order[np.r_[True, label[order][1:] != label[order][:-1]]]
    best_terminal = np.full(n_trees, -1, dtype=np.int64)
    best_terminal[label[first]] = first
    redo = ~proper
    if named is not None:
        redo[label[named]] = root[label[named]] != named
    isolated_tree = np.bincount(label, weights=(degree > 0).astype(float), minlength=n_trees) == 0
    redo &= ~isolated_tree
    if not redo.any():
        return network, []
    new_root = root.copy()
    new_root[redo] = best_terminal[redo]
    if named is not None:
        new_root[label[named]] = named
    no_terminal = redo & ~np.isfinite(score[np.maximum(new_root, 0)])
    for t in np.flatnonzero(no_terminal):  # a tree that is one ring: its widest point
        members = np.flatnonzero(label == t)
        new_root[t] = members[np.argmax(network.radii[members])]
    roots = new_root[(new_root >= 0) & ~isolated_tree]
    depth = csgraph.dijkstra(graph, indices=roots, unweighted=True, directed=False, min_only=True)
    a, b = network.edges[:, 0], network.edges[:, 1]
    forward = (depth[a] < depth[b]) | ((depth[a] == depth[b]) & (a < b))
    edges = np.where(forward[:, None], network.edges, network.edges[:, ::-1])
    corrections = []
    for t in np.flatnonzero(redo):
        old = topo.inlets[label[topo.inlets] == t]
        why = ("the point you named" if named is not None and label[named] == t else
               "its terminal with the largest radius")
        what = (f"root {network.describe_points(old)} lies in the middle of a vessel"
                if old.size == 1 and topo.out_degree[old[0]] >= 2 else
                f"{old.size} inlets" if old.size != 1 else f"inlet {network.describe_points(old)}")
        r = new_root[t]
        corrections.append(Correction(
            kind="reoriented", stage="input",
            message=(f"tree of {network.describe_points(old[:1]) if old.size else 'no inlet'}: {what}; flow now "
                     f"starts at {network.describe_points([r])} (r = {network.radii[r]:.3g} mm), {why} "
                     "(choose another with --inlet ID)"),
            point_ids=point_ids_of(network, [r, *old.tolist()]),
            location=tuple(network.positions[r].tolist())))
    out = network.replace(edges=edges, warnings=network.warnings + tuple(c.message for c in corrections))
    return out, corrections


# ------------------------------------------------------------------------ loops
def cut_loops(network: Network) -> tuple[Network, list[Correction]]:
    """Cut each independent cycle where the flows from the inlet meet.

    The edges of a spanning tree grown breadth first from the inlets (weighted by edge
    length, so the tree follows the shortest paths) stay; every other edge closes a cycle.
    Its two end points are the meeting place of the flow: the edge is removed, and the
    two new dead ends are trimmed back by one local radius along their branch so that
    the two tubes do not touch.

    Returns
    -------
    (network, corrections): one ``"loop_cut"`` correction per cycle.
    """
    topo = network.topology()
    if topo.loops == 0:
        return network, []
    n = network.n_points
    e = network.edges
    lengths = np.maximum(network.edge_lengths_mm, 1e-9)
    graph = sparse.coo_matrix((lengths, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    graph = (graph + graph.T).tocsr()
    inlets = topo.inlets if topo.inlets.size else np.array([int(np.argmax(network.radii))])
    # one inlet per tree at least (a ring tree has none)
    trees_with_inlet = np.unique(topo.tree_of_point[inlets])
    missing = np.setdiff1d(np.arange(topo.n_trees), trees_with_inlet)
    extra = [np.flatnonzero(topo.tree_of_point == t)[np.argmax(network.radii[topo.tree_of_point == t])]
             for t in missing]
    sources = np.concatenate([inlets, np.array(extra, dtype=np.int64)])
    dist, pred = csgraph.dijkstra(graph, indices=sources, min_only=True, return_predecessors=True)[:2]
    a, b = e[:, 0], e[:, 1]
    in_tree = (pred[b] == a) | (pred[a] == b)
    # duplicate undirected edges: only one copy can be a tree edge
    key = np.minimum(a, b) * n + np.maximum(a, b)
    first_copy = np.zeros(len(e), dtype=bool)
    first_copy[np.unique(key, return_index=True)[1]] = True
    in_tree &= first_copy
    closing = np.flatnonzero(~in_tree & (a != b))
    keep = np.ones(len(e), dtype=bool)
    keep[closing] = False
    # the tree's edges point away from the inlets, along the shortest paths
    tree_edges = np.where((pred[e[:, 1]] == e[:, 0])[:, None], e, e[:, ::-1])[keep]
    cut = Network(network.positions, network.radii, tree_edges, network.warnings, network.source,
                  network.point_ids, network.id_name, network.corrections, network.pathologies)
    # trim the new dead ends: walk back from each cut end while within one radius
    corrections = []
    drop = np.zeros(n, dtype=bool)
    degree_after = np.bincount(tree_edges.ravel(), minlength=n)
    for k in closing.tolist():  # one pass per cycle (a handful), not per point
        trimmed = []
        for end in (int(a[k]), int(b[k])):
            trimmed += _trim_dead_end(cut, end, degree_after, float(network.radii[end]), drop)
        meet = 0.5 * (network.positions[a[k]] + network.positions[b[k]])
        r = float(max(network.radii[a[k]], network.radii[b[k]]))
        length = float(lengths[k])
        corrections.append(Correction(
            kind="loop_cut", stage="input",
            message=(f"loop cut between {network.describe_points([a[k], b[k]])} (where the flows from the inlet "
                     f"meet); {len(trimmed)} point(s) trimmed so the two ends do not touch (a structured hex "
                     "mesh needs a tree; remove the loop yourself with vascmesh edit to choose the cut)"),
            point_ids=point_ids_of(network, [a[k], b[k], *trimmed]),
            deviation_mm=length + 2.0 * r, deviation_radii=(length + 2.0 * r) / r, length_mm=length + 2.0 * r,
            location=tuple(meet.tolist())))
    if drop.any():
        cut, _ = cut.subnetwork(~drop)
    out = cut.replace(warnings=cut.warnings + tuple(c.message for c in corrections))
    return out, corrections


def _trim_dead_end(network: Network, end: int, degree: np.ndarray, reach_mm: float, drop: np.ndarray) -> list[int]:
    """Mark for removal the points of the dead end at ``end`` within ``reach_mm`` of it
    (arc length), stopping before a key point; returns their indices."""
    if degree[end] != 1:
        return []
    e = network.edges
    trimmed, point, walked = [], end, 0.0
    while degree[point] == 1 and walked < reach_mm:
        nxt = np.concatenate([e[e[:, 0] == point, 1], e[e[:, 1] == point, 0]])
        nxt = nxt[~drop[nxt]]
        if nxt.size != 1 or degree[nxt[0]] != 2:
            break
        drop[point] = True
        trimmed.append(int(point))
        walked += float(np.linalg.norm(network.positions[nxt[0]] - network.positions[point]))
        degree[nxt[0]] -= 1
        point = int(nxt[0])
    return trimmed


# -------------------------------------------------------------------- smoothing
def _branch_arc(network: Network, topo):
    """Slot arrays over all branches laid end to end: point index, arc length along its
    branch (mm), branch id, whether the slot is a branch end."""
    bp, off = topo.branch_points, topo.branch_offsets
    branch = np.repeat(np.arange(topo.n_branches), np.diff(off))
    seg = np.linalg.norm(np.diff(network.positions[bp], axis=0), axis=1)
    seg = np.concatenate([[0.0], seg])
    seg[off[:-1]] = 0.0
    arc = np.cumsum(seg)
    arc = arc - arc[off[:-1]][branch]
    end = np.zeros(bp.size, dtype=bool)
    end[off[:-1]] = True
    end[off[1:] - 1] = True
    return bp, arc, branch, end


def smooth_points(network: Network) -> tuple[Network, list[Correction]]:
    """Average points much closer together than the radius, and move back-tracking points.

    1. Jitter: an interior point whose neighbours advance less than ``JITTER_SPACING_RADII``
       radii per point (the chord over +- ``PROGRESS_SLOTS`` points) and whose window of
       +- ``SMOOTH_WINDOW_RADII`` radii of that progress wanders
       (path over chord > ``JITTER_PATH_OVER_CHORD``), becomes the mean of the window's
       points (symmetric, clipped at the branch ends, whose key points stay).  Sparse
       data (points a radius or more apart, as BraVa's) and smooth dense data (VMTK's)
       do not move.
    2. Back-tracks: an interior point where the path turns by more than
       ``BACKTRACK_ANGLE_DEG`` between two segments shorter than
       ``BACKTRACK_SEGMENT_RADII`` radii goes to the midpoint of its neighbours.

    Returns
    -------
    (network, corrections): at most one ``"smoothed_points"`` correction per branch that
    moved by more than ``REPORT_FROM_RADII`` radii.
    """
    topo = network.topology()
    if topo.n_branches == 0:
        return network, []
    bp, arc, branch, end = _branch_arc(network, topo)
    pos = network.positions[bp]
    radius = network.radii[bp]
    k = np.arange(bp.size)
    first = topo.branch_offsets[:-1][branch]
    last = topo.branch_offsets[1:][branch] - 1
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(pos, axis=0)])

    def symmetric(half_slots):
        """Window [lo, hi) of +- half_slots slots, clipped symmetrically to the branch."""
        side = np.minimum(np.minimum(half_slots, k - first), last - k)
        return k - side, k + side + 1

    # progress per point: the chord over +- PROGRESS_SLOTS slots (a jitter's own segments
    # are long, its steps go sideways; the chord over several of them is not)
    lo, hi = symmetric(np.full(bp.size, PROGRESS_SLOTS))
    progress = np.linalg.norm(pos[hi - 1] - pos[lo], axis=1) / np.maximum(hi - lo - 1, 1)
    # the window: +- SMOOTH_WINDOW_RADII radii of progress, in slots
    ratio = SMOOTH_WINDOW_RADII * radius / np.maximum(progress, 1e-300)
    half_slots = np.floor(np.clip(ratio, 0, bp.size)).astype(np.int64)
    lo, hi = symmetric(half_slots)
    mean = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
    # jitter: points far closer than the radius whose window wanders (path over chord);
    # a smooth dense centerline (VMTK's) has path / chord ~ 1 + (kappa w)^2 / 24 and is kept
    path = arc[hi - 1] - arc[lo]
    chord = np.linalg.norm(pos[hi - 1] - pos[lo], axis=1)
    dense = progress < JITTER_SPACING_RADII * radius
    jitter = dense & (hi - lo >= 3) & (path > JITTER_PATH_OVER_CHORD * np.maximum(chord, 1e-300))
    new = np.where((jitter & ~end)[:, None], mean, pos)
    # back-tracks (on the averaged points)
    k_in = np.flatnonzero(~end)
    if k_in.size:
        u = new[k_in] - new[k_in - 1]
        v = new[k_in + 1] - new[k_in]
        lu, lv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
        cos = np.einsum("ij,ij->i", u, v) / np.maximum(lu * lv, 1e-300)
        limit = BACKTRACK_SEGMENT_RADII * radius[k_in]
        back = (cos < np.cos(np.radians(BACKTRACK_ANGLE_DEG))) & (lu < limit) & (lv < limit)
        kb = k_in[back]
        # one point out of line turns the path back twice (at it and at a neighbour): of two
        # neighbouring back-turns, only the point farther from its neighbours' midpoint moves
        shift = np.linalg.norm(new[kb] - 0.5 * (new[kb - 1] + new[kb + 1]), axis=1)
        after = np.r_[kb[1:] == kb[:-1] + 1, False]
        before = np.r_[False, kb[1:] == kb[:-1] + 1]
        next_shift = np.r_[shift[1:], -np.inf]
        prev_shift = np.r_[-np.inf, shift[:-1]]
        keep = ~(after & (next_shift > shift)) & ~(before & (prev_shift >= shift))
        kb = kb[keep]
        new[kb] = 0.5 * (new[kb - 1] + new[kb + 1])
    moved = np.linalg.norm(new - pos, axis=1)
    if not (moved > 0).any():
        return network, []
    positions = network.positions.copy()
    positions[bp[~end]] = new[~end]
    corrections = []
    rel = moved / np.maximum(radius, 1e-12)
    for b in np.unique(branch[rel > REPORT_FROM_RADII]).tolist():
        sel = np.flatnonzero((branch == b) & (moved > 0))
        worst = sel[np.argmax(rel[sel])]
        corrections.append(Correction(
            kind="smoothed_points", stage="input", branch=int(b),
            message=(f"branch {b}: {sel.size} jittering or back-tracking point(s) "
                     f"smoothed (largest move {moved[worst]:.3g} mm = {rel[worst]:.2f} r at "
                     f"{network.describe_points([bp[worst]])})"),
            point_ids=point_ids_of(network, bp[sel]),
            deviation_mm=float(moved[worst]), deviation_radii=float(rel[worst]),
            length_mm=float(np.ptp(arc[sel])) if sel.size > 1 else float(2 * SMOOTH_WINDOW_RADII * radius[worst]),
            location=tuple(pos[worst].tolist())))
    out = network.replace(positions=positions, warnings=network.warnings + tuple(c.message for c in corrections))
    return out, corrections


# ------------------------------------------------------------------- short ends
def extend_short_ends(network: Network) -> tuple[Network, list[Correction]]:
    """Prolong inlet and outlet branches shorter than ``MIN_END_BRANCH_RADII`` radii.

    A branch from a furcation to an outlet (or from an inlet to a furcation) must hold
    the furcation's cut and a swept piece; a stub shorter than that (a 5-point SWC whose
    daughter is 0.9 radius long) gets new points straight ahead of its end (behind its
    start for an inlet branch), spaced by half its end radius, with its end radius.

    Returns
    -------
    (network, corrections): one ``"end_extended"`` correction per prolonged branch, its
    deviation the added length.
    """
    topo = network.topology()
    if topo.n_branches == 0:
        return network, []
    pos, rad = network.positions, network.radii
    new_pos, new_rad, new_edges, new_ids, corrections = [], [], [], [], []
    count = network.n_points
    for b in range(topo.n_branches):  # per branch (hundreds), not per point
        pts = topo.branch(b)
        start, end = int(pts[0]), int(pts[-1])
        at_outlet = topo.out_degree[end] == 0 and topo.out_degree[start] >= 2
        at_inlet = topo.in_degree[start] == 0 and topo.out_degree[end] >= 2
        if not (at_outlet or at_inlet):
            continue
        length = float(np.linalg.norm(np.diff(pos[pts], axis=0), axis=1).sum())
        tip = end if at_outlet else start
        r = float(rad[tip])
        need = MIN_END_BRANCH_RADII * r - length
        if need <= 1e-9 or r <= 0:
            continue
        inner = pts[-2] if at_outlet else pts[1]
        direction = pos[tip] - pos[inner]
        norm = float(np.linalg.norm(direction))
        if norm <= 0:
            continue
        direction /= norm
        n_new = max(1, int(np.ceil(need / (0.5 * r))))
        steps = need * np.arange(1, n_new + 1) / n_new
        xyz = pos[tip] + steps[:, None] * direction
        ids = count + np.arange(n_new)
        chain = np.concatenate([[tip], ids])
        pairs = np.column_stack([chain[:-1], chain[1:]])
        new_edges.append(pairs if at_outlet else pairs[:, ::-1])
        new_pos.append(xyz)
        new_rad.append(np.full(n_new, r))
        new_ids.append(np.full(n_new, -1, dtype=np.int64))
        count += n_new
        what = "outlet" if at_outlet else "inlet"
        corrections.append(Correction(
            kind="end_extended", stage="input", branch=int(b), point_ids=point_ids_of(network, [tip]),
            deviation_mm=need, deviation_radii=need / r, length_mm=need, location=tuple(pos[tip].tolist()),
            message=(f"branch {b}: {what} branch {length:.3g} mm long (< {MIN_END_BRANCH_RADII:g} radii) prolonged "
                     f"straight by {need:.3g} mm beyond {network.describe_points([tip])} so its furcation fits "
                     f"(remove it with vascmesh edit --remove-branch {b} if it is an artefact)")))
    if not corrections:
        return network, []
    out = Network(np.vstack([pos, *new_pos]), np.concatenate([rad, *new_rad]),
                  np.vstack([network.edges, *new_edges]), network.warnings + tuple(c.message for c in corrections),
                  network.source, np.concatenate([network.file_ids, *new_ids]), network.id_name, network.corrections,
                  network.pathologies)
    return out, corrections
