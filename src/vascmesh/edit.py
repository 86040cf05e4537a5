"""Editing a Network: pure functions that return a new Network, and an undo/redo History.

Every edit takes a :class:`~vascmesh.network.Network` and returns an
:class:`EditResult`: the new network plus what a viewer needs to redraw only what
changed (the points that moved or appeared, the points that disappeared, the map
from old to new point indices, and whether the topology changed).  Networks are
immutable, so an edit never touches its input and :class:`History` can restore any
earlier state exactly by keeping the objects.

Branch and point ids refer to the network passed in: ``net.topology().branch(b)``
and row ``i`` of ``net.positions``.  Geometric edits (move, radius, rotation) keep
the topology and therefore every branch id; structural edits (resample, crop,
remove) renumber points (see ``old_to_new``) and recompute the branches, but keep
the relative order of the surviving branches.

Example
-------
>>> from vascmesh import edit
>>> net = ...                                      # doctest: +SKIP
>>> history = edit.History(net)                    # doctest: +SKIP
>>> history.apply(edit.rotate_branch, 3, angle_deg=15.0)   # doctest: +SKIP
>>> history.apply(edit.remove_branch, 7)           # doctest: +SKIP
>>> history.undo(); history.undo()                 # doctest: +SKIP
>>> history.current.identical(net)                 # doctest: +SKIP
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from numbers import Integral

import numpy as np

from vascmesh import geometry
from vascmesh.errors import EditError
from vascmesh.network import Network

_EMPTY = np.zeros(0, dtype=np.int64)
_EMPTY.setflags(write=False)

# Arc-length gap put between consecutive branches when all branches are laid end to end
# on one coordinate (see _BranchArcLength); any positive value keeps them apart.
_BRANCH_GAP_MM = 1.0


@dataclass(frozen=True, eq=False)
class EditResult:
    """The outcome of one edit.

    Attributes
    ----------
    network : the new Network.
    changed_points : indices (in the new network) of points that moved, changed
        radius or were created.
    removed_points : indices (in the old network) of points that no longer exist.
    old_to_new : (N_old,) new index of every old point, -1 where removed; ``None``
        when the point indices are unchanged.
    topology_changed : whether branches/key points may differ from the old network
        (a viewer then rebuilds its branch list).
    description : one line saying what was done, for histories and logs.
    branch_map : (B_old,) new branch id of every old branch, -1 where it was removed
        (a branch merged with its parent or daughter maps to the merged branch);
        ``None`` when branch ids are unchanged (geometric edits).
    """

    network: Network
    changed_points: np.ndarray = field(default_factory=lambda: _EMPTY)
    removed_points: np.ndarray = field(default_factory=lambda: _EMPTY)
    old_to_new: np.ndarray | None = None
    topology_changed: bool = False
    description: str = ""
    branch_map: np.ndarray | None = None


# ---------------------------------------------------------------- validation
def _point_id(net: Network, point) -> int:
    if isinstance(point, bool) or not isinstance(point, Integral):
        raise EditError(f"point id must be an integer, got {point!r}")
    if not 0 <= int(point) < net.n_points:
        raise EditError(f"point {point} does not exist (the network has {net.n_points} points)")
    return int(point)


def _branch_id(net: Network, branch) -> int:
    if isinstance(branch, bool) or not isinstance(branch, Integral):
        raise EditError(f"branch id must be an integer, got {branch!r}")
    n = net.topology().n_branches
    if not 0 <= int(branch) < n:
        raise EditError(f"branch {branch} does not exist (the network has {n} branches, 0..{n - 1})")
    return int(branch)


def _branch_ids(net: Network, branches) -> np.ndarray:
    if isinstance(branches, Integral) and not isinstance(branches, bool):
        branches = [branches]
    try:
        items = list(branches)
    except TypeError:
        raise EditError(f"expected a branch id or a list of branch ids, got {branches!r}") from None
    if not items:
        raise EditError("no branch given")
    return np.array([_branch_id(net, b) for b in items], dtype=np.int64)


def _finite_positive(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise EditError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise EditError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def _vector3(value, name: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise EditError(f"{name} must be three numbers, got {value!r}") from None
    if not np.isfinite(v).all():
        raise EditError(f"{name} must be finite, got {v.tolist()}")
    return v


# ------------------------------------------------------- branch-level helpers
def _branch_pairs(topo) -> tuple[np.ndarray, np.ndarray]:
    """The edges of every branch as consecutive point pairs (P, 2) and the branch of each pair."""
    bp, off = topo.branch_points, topo.branch_offsets
    lengths = np.diff(off)
    branch_of_slot = np.repeat(np.arange(topo.n_branches), lengths)
    inner = np.ones(bp.shape[0], dtype=bool)
    inner[off[1:] - 1] = False  # the last slot of a branch starts no edge inside it
    first = np.flatnonzero(inner)
    return np.stack([bp[first], bp[first + 1]], axis=1), branch_of_slot[first]


def _points_on(topo, branch_mask: np.ndarray) -> np.ndarray:
    """Bool (N,): points that lie on at least one branch where ``branch_mask`` is true."""
    slot_mask = np.repeat(branch_mask, np.diff(topo.branch_offsets))
    on = np.zeros(topo.n_points, dtype=bool)
    on[topo.branch_points[slot_mask]] = True
    return on


class _BranchArcLength:
    """All branches laid end to end on one arc-length coordinate, so that points at given
    arc lengths along many branches are found with one ``np.interp`` (no Python loop).

    ``coord[k]`` is the coordinate of slot ``k`` of ``topo.branch_points``; branch ``b``
    covers ``[start[b], start[b] + length_mm[b]]``, separated from the next by a gap.
    """

    def __init__(self, net: Network, topo):
        bp, off = topo.branch_points, topo.branch_offsets
        seg = geometry.norm(np.diff(net.positions[bp], axis=0)) if bp.size > 1 else np.zeros(0)
        if seg.size:
            seg[off[1:-1] - 1] = _BRANCH_GAP_MM  # the jump from one branch's end to the next one's start
        self.coord = np.concatenate([[0.0], np.cumsum(seg)])
        self.start = self.coord[off[:-1]]
        self.length_mm = self.coord[off[1:] - 1] - self.start
        self._bp = bp
        self._net = net

    def at(self, branches: np.ndarray, s_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (M, 3) and radii (M,) at arc length ``s_mm`` (clamped to the branch)
        from the upstream end of each of ``branches``."""
        s = np.clip(s_mm, 0.0, self.length_mm[branches])
        g = self.start[branches] + s
        pos = self._net.positions[self._bp]
        xyz = np.column_stack([np.interp(g, self.coord, pos[:, k]) for k in range(3)])
        r = np.interp(g, self.coord, self._net.radii[self._bp])
        return xyz, r


def _one_diameter_vectors(net: Network, topo, arc: _BranchArcLength, branches: np.ndarray):
    """For each branch starting at a furcation: the vector from the furcation point to the
    point one diameter (2 r at the furcation point) downstream on the branch, and the
    vector along its parent from one diameter upstream to the furcation point (NaN when
    the branch has no parent)."""
    start = topo.branch_start[branches]
    diameter = 2.0 * net.radii[start]
    down, _ = arc.at(branches, diameter)
    daughter = down - net.positions[start]
    parent = np.full((branches.size, 3), np.nan)
    pb = topo.branch_parent[branches]
    has = pb >= 0
    if has.any():
        up, _ = arc.at(pb[has], arc.length_mm[pb[has]] - diameter[has])
        parent[has] = net.positions[start[has]] - up
    return daughter, parent


def _branch_map(topo, new: Network, old_to_new: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """New branch id of each old branch (-1 where removed): the new branch that ends where
    the old one ended (a furcation left with one daughter joins parent and daughter, and
    both map to the joined branch)."""
    out = np.full(topo.n_branches, -1, dtype=np.int64)
    end = old_to_new[topo.branch_end[kept]]
    out[kept] = new.topology().branch_of_point[end]
    return out


def _rebuild(net: Network, topo, keep_point: np.ndarray, keep_branch: np.ndarray, description: str):
    """The network made of the kept points and the edges of the kept branches."""
    old_to_new = np.full(net.n_points, -1, dtype=np.int64)
    old_to_new[keep_point] = np.arange(int(keep_point.sum()))
    pairs, branch_of_pair = _branch_pairs(topo)
    edges = old_to_new[pairs[keep_branch[branch_of_pair]]]
    new = Network(net.positions[keep_point], net.radii[keep_point], edges, net.warnings, net.source,
                  net.file_ids[keep_point], net.id_name, net.corrections, net.pathologies)
    return EditResult(new, changed_points=_EMPTY, removed_points=np.flatnonzero(~keep_point),
                      old_to_new=old_to_new, topology_changed=True, description=description,
                      branch_map=_branch_map(topo, new, old_to_new, np.flatnonzero(keep_branch)))


# ----------------------------------------------------------------- the edits
def move_point(net: Network, point: int, xyz) -> EditResult:
    """Move one point.

    Parameters
    ----------
    net : the network.
    point : point index.
    xyz : (3,) new position in mm.

    Returns
    -------
    EditResult with ``changed_points == [point]``; the topology (and branch ids) is shared.

    Raises
    ------
    EditError : unknown point, or a non-finite position.
    """
    p = _point_id(net, point)
    xyz = _vector3(xyz, "position")
    positions = net.positions.copy()
    positions[p] = xyz
    return EditResult(net.replace(positions=positions), changed_points=np.array([p]),
                      description=f"move point {p} to {xyz.tolist()}")


def set_radius(net: Network, point: int, r: float) -> EditResult:
    """Set the radius (mm, > 0) of one point.

    Raises
    ------
    EditError : unknown point, or a radius that is not a finite number > 0.
    """
    p = _point_id(net, point)
    r = _finite_positive(r, "radius")
    radii = net.radii.copy()
    radii[p] = r
    return EditResult(net.replace(radii=radii), changed_points=np.array([p]),
                      description=f"set radius of point {p} to {r:g} mm")


def scale_branch_radius(net: Network, branch: int, factor: float) -> EditResult:
    """Multiply the radii of one branch by ``factor`` (> 0).

    The branch's own points are scaled: its interior points and its downstream key
    point (``topology.branch_of_point == branch``), plus its upstream point when that
    is an inlet.  The furcation point it starts from belongs to the parent branch and
    is left alone, so the sibling branches keep their radius there.

    Raises
    ------
    EditError : unknown branch, or a factor that is not a finite number > 0.
    """
    b = _branch_id(net, branch)
    factor = _finite_positive(factor, "factor")
    topo = net.topology()
    pts = topo.branch(b)
    own = pts[topo.branch_of_point[pts] == b]
    radii = net.radii.copy()
    radii[own] *= factor
    return EditResult(net.replace(radii=radii), changed_points=own,
                      description=f"scale radius of branch {b} by {factor:g}")


def resample(net: Network, spacing_mm: float) -> EditResult:
    """Resample every branch uniformly by arc length.

    Each branch of length L gets ``n = max(1, round(L / spacing_mm))`` equal segments:
    its key points (inlets, outlets, furcations, confluences) are kept and its interior
    points are replaced by ``n - 1`` points at arc lengths ``k L / n``, with position
    and radius interpolated linearly along the old polyline.  Isolated points are kept.
    All branches are processed together with one interpolation (no loop over branches).

    Parameters
    ----------
    spacing_mm : target distance between consecutive points, mm (> 0).

    Returns
    -------
    EditResult; ``old_to_new`` maps the kept key points (interior points are removed),
    ``changed_points`` are the new points; branch ids keep their order.

    Raises
    ------
    EditError : a spacing that is not a finite number > 0, or one so small that the
        network would exceed 50 million points.
    """
    spacing = _finite_positive(spacing_mm, "spacing_mm")
    topo = net.topology()
    arc = _BranchArcLength(net, topo)
    n_seg = np.maximum(1, np.rint(arc.length_mm / spacing)).astype(np.int64)
    if int(n_seg.sum()) > 50_000_000:
        raise EditError(f"spacing {spacing:g} mm would make {int(n_seg.sum())} points; use a larger spacing")

    bp, off = topo.branch_points, topo.branch_offsets
    interior = np.ones(bp.shape[0], dtype=bool)
    interior[off[:-1]] = False
    interior[off[1:] - 1] = False
    keep = np.ones(net.n_points, dtype=bool)
    keep[bp[interior]] = False
    n_kept = int(keep.sum())
    old_to_new = np.full(net.n_points, -1, dtype=np.int64)
    old_to_new[keep] = np.arange(n_kept)

    # New interior points, branch by branch: k = 1 .. n-1 at s = k L / n.
    n_new = n_seg - 1
    branch_of_new = np.repeat(np.arange(topo.n_branches), n_new)
    new_offsets = np.concatenate([[0], np.cumsum(n_new)])
    k = np.arange(branch_of_new.size) - new_offsets[branch_of_new] + 1
    s = arc.length_mm[branch_of_new] * k / n_seg[branch_of_new]
    xyz, r = arc.at(branch_of_new, s)
    new_index = n_kept + np.arange(branch_of_new.size)

    # Each branch becomes the chain start, new points..., end; edges are consecutive pairs.
    chain_len = n_seg + 1
    chain_off = np.concatenate([[0], np.cumsum(chain_len)])
    chain = np.empty(int(chain_off[-1]), dtype=np.int64)
    chain[chain_off[:-1]] = old_to_new[topo.branch_start]
    chain[chain_off[1:] - 1] = old_to_new[topo.branch_end]
    slot = chain_off[branch_of_new] + k
    chain[slot] = new_index
    starts_edge = np.ones(chain.size, dtype=bool)
    starts_edge[chain_off[1:] - 1] = False
    first = np.flatnonzero(starts_edge)
    edges = np.stack([chain[first], chain[first + 1]], axis=1)

    positions = np.concatenate([net.positions[keep], xyz])
    radii = np.concatenate([net.radii[keep], r])
    ids = np.concatenate([net.file_ids[keep], np.full(xyz.shape[0], -1, dtype=np.int64)])
    new = Network(positions, radii, edges, net.warnings, net.source, ids, net.id_name, net.corrections,
                  net.pathologies)
    return EditResult(new, changed_points=new_index, removed_points=bp[interior],
                      old_to_new=old_to_new, topology_changed=True,
                      description=f"resample every branch at {spacing:g} mm",
                      branch_map=_branch_map(topo, new, old_to_new, np.arange(topo.n_branches)))


def crop(net: Network, branches) -> EditResult:
    """Keep only the given branches and the paths of branches joining them to their inlet.

    Parameters
    ----------
    branches : a branch id or a list of branch ids (of ``net``).

    Returns
    -------
    EditResult; points of other branches (and isolated points) are removed.  A
    furcation left with a single daughter becomes an ordinary point of a longer branch.
    In graphs with loops the path upstream stops at a confluence (where the parent
    branch is ambiguous).

    Raises
    ------
    EditError : an unknown branch id.
    """
    wanted = _branch_ids(net, branches)
    topo = net.topology()
    parent = topo.branch_parent
    keep_branch = np.zeros(topo.n_branches, dtype=bool)
    for b in wanted.tolist():  # a walk over branches (not points): each is visited once
        while b >= 0 and not keep_branch[b]:
            keep_branch[b] = True
            b = int(parent[b])
    return keep_branches(net, keep_branch,
                         description=f"crop to branches {wanted.tolist()} and their paths to the inlet")


def remove_branch(net: Network, branch) -> EditResult:
    """Remove a branch and everything downstream of it (depth-first search over branches).

    The furcation point the branch starts from remains (it belongs to the parent);
    when the parent is then left with a single daughter, that furcation disappears and
    parent and daughter become one branch.  Points that a removed branch shares with a
    branch that stays (a confluence, in graphs with loops) remain as well.

    Parameters
    ----------
    branch : a branch id, or a list of branch ids (all of ``net``) removed together.

    Raises
    ------
    EditError : an unknown branch id, or a removal that would leave no point.
    """
    ids = _branch_ids(net, branch)
    topo = net.topology()
    removed = np.zeros(topo.n_branches, dtype=bool)
    for b in ids.tolist():
        if not removed[b]:
            removed[topo.downstream_branches(b)] = True
    if removed.all() and topo.isolated.size == 0:
        raise EditError(f"removing branch {ids.tolist()} would remove the whole network")
    return keep_branches(net, ~removed, keep_isolated=True,
                         description=f"remove branch {ids.tolist()} and everything downstream")


def remove_and_crop(net: Network, remove=(), crop=None) -> EditResult:
    """Remove branches (with everything downstream) and / or crop to branches, in one edit.

    Parameters
    ----------
    remove : branch ids (of ``net``) removed with their subtrees.
    crop : branch ids kept with their paths to the inlet (None: no crop); a cropped branch
        may not be removed.

    Returns
    -------
    EditResult (with ``branch_map``).

    Raises
    ------
    EditError : an unknown branch id, a branch both cropped and removed, or nothing left.
    """
    topo = net.topology()
    keep = np.ones(topo.n_branches, dtype=bool)
    remove = [] if remove is None else list(remove)
    for b in (_branch_ids(net, remove) if remove else []):
        keep[topo.downstream_branches(int(b))] = False
    if crop is not None:
        wanted = np.zeros(topo.n_branches, dtype=bool)
        for b in _branch_ids(net, crop).tolist():
            if not keep[b]:
                raise EditError(f"branch {b} is given to --crop but removed by --remove-branch")
            while b >= 0 and not wanted[b]:
                wanted[b] = True
                b = int(topo.branch_parent[b])
        keep &= wanted
    parts = ([f"remove branch {remove} and everything downstream"] if remove else []) + \
            ([f"crop to branches {list(crop)} and their paths to the inlet"] if crop is not None else [])
    return keep_branches(net, keep, keep_isolated=crop is None, description="; ".join(parts) or "no change")


def keep_branches(net: Network, keep, keep_isolated: bool = False, description: str = "") -> EditResult:
    """Keep exactly the branches where ``keep`` (bool (B,)) is true, and the points on them.

    The primitive under :func:`crop` and :func:`remove_branch`, for callers that combine
    several selections made on the same network (the ``vascmesh edit`` command does).
    A point shared by a kept and a dropped branch (a furcation) stays.  Key points left
    with one upstream and one downstream edge become ordinary points of a longer branch.

    Parameters
    ----------
    keep : (B,) bool over the branches of ``net``.
    keep_isolated : also keep the points that lie on no branch.

    Raises
    ------
    EditError : ``keep`` has the wrong length, or nothing would remain.
    """
    topo = net.topology()
    keep = np.asarray(keep, dtype=bool).reshape(-1)
    if keep.shape[0] != topo.n_branches:
        raise EditError(f"keep has {keep.shape[0]} entries but the network has {topo.n_branches} branches")
    keep_point = _points_on(topo, keep)
    if keep_isolated:
        keep_point[topo.isolated] = True
    if not keep_point.any():
        raise EditError("the edit would leave no point")
    return _rebuild(net, topo, keep_point, keep, description or f"keep {int(keep.sum())} branches")


def default_rotation_axis(net: Network, branch: int) -> np.ndarray:
    """The normal of the plane of ``branch`` and its parent (unit, (3,)).

    The directions are those of :func:`branch_angles` (one diameter from the
    furcation).  When the branch has no parent or is collinear with it, the plane of
    the branch and its first non-collinear sibling is used.

    Raises
    ------
    EditError : no plane is defined (no parent and no sibling off the branch's line).
    """
    b = _branch_id(net, branch)
    topo = net.topology()
    arc = _BranchArcLength(net, topo)
    start = topo.branch_start[b]
    siblings = np.flatnonzero(topo.branch_start == start)
    daughters, parents = _one_diameter_vectors(net, topo, arc, siblings)
    d = daughters[siblings == b][0]
    p = parents[siblings == b][0]
    candidates = [] if np.isnan(p).any() else [np.cross(p, d)]
    candidates += [np.cross(d, daughters[k]) for k in np.flatnonzero(siblings != b)]
    for c in candidates:
        if geometry.norm(c) > 1e-12 * max(1.0, float(geometry.norm(d)) ** 2):
            return geometry.unit(c)
    raise EditError(f"branch {b}: no plane with its parent or a sibling; give the rotation axis")


def rotate_branch(net: Network, branch: int, axis=None, angle_deg: float | None = None) -> EditResult:
    """Rotate a branch and everything downstream rigidly about the point it starts from.

    Parameters
    ----------
    branch : branch id.
    axis : (3,) rotation axis (any length); default :func:`default_rotation_axis`, the
        normal of the plane of the branch and its parent, so a positive angle opens
        the angle between parent direction and branch.
    angle_deg : rotation angle in degrees, right-handed about ``axis``.

    Returns
    -------
    EditResult with the moved points; the topology and branch ids are shared, and the
    angles between downstream branches are unchanged (the motion is rigid).

    Raises
    ------
    EditError : unknown branch, missing or non-finite angle, zero axis.
    """
    b = _branch_id(net, branch)
    if angle_deg is None:
        raise EditError("rotate_branch needs angle_deg")
    try:
        angle = float(angle_deg)
    except (TypeError, ValueError):
        raise EditError(f"angle_deg must be a number, got {angle_deg!r}") from None
    if not np.isfinite(angle):
        raise EditError(f"angle_deg must be finite, got {angle_deg!r}")
    axis = default_rotation_axis(net, b) if axis is None else _vector3(axis, "axis")
    if geometry.norm(axis) == 0:
        raise EditError("rotation axis must not be zero")
    topo = net.topology()
    downstream = np.zeros(topo.n_branches, dtype=bool)
    downstream[topo.downstream_branches(b)] = True
    pivot = int(topo.branch_start[b])
    moving = _points_on(topo, downstream) & ~_points_on(topo, ~downstream)
    moving[pivot] = False
    moved = np.flatnonzero(moving)
    positions = net.positions.copy()
    positions[moved] = geometry.rotate_about(positions[moved], positions[pivot], axis, angle)
    return EditResult(net.replace(positions=positions), changed_points=moved,
                      description=f"rotate branch {b} by {angle:g} deg about {np.round(axis, 6).tolist()}")


def branch_angles(net: Network) -> list[dict]:
    """Branching angles at every furcation.

    Directions are measured one diameter away from the furcation point (diameter =
    2 x its radius): each daughter's vector joins the furcation point to the point that
    far downstream along the daughter (interpolated by arc length; the daughter's end
    if it is shorter), and the parent's vector joins the point that far upstream along
    the parent to the furcation point.

    Returns
    -------
    One dict per furcation (in point order) with

    - ``furcation``: point index; ``degree``: number of daughters;
    - ``parent_branch``: branch id ending there (-1 at an inlet or a confluence);
    - ``daughter_branches``: the daughters' branch ids;
    - ``parent_angles_deg``: per daughter, the angle between the parent's direction and
      the daughter's (0 = straight on), ``None`` entries without a parent;
    - ``daughter_pairs`` / ``daughter_angles_deg``: neighbouring daughters (one pair at a
      bifurcation; at higher degrees consecutive daughters around the parent axis) and
      the angle between them, degrees.
    """
    topo = net.topology()
    furcations = topo.furcations
    if furcations.size == 0:
        return []
    arc = _BranchArcLength(net, topo)
    is_daughter = topo.out_degree[topo.branch_start] >= 2
    daughters = np.flatnonzero(is_daughter)
    order = daughters[np.argsort(topo.branch_start[daughters], kind="stable")]
    d_vec, p_vec = _one_diameter_vectors(net, topo, arc, order)
    parent_angle = geometry.angle_between_deg(p_vec, d_vec)  # NaN without a parent
    starts = topo.branch_start[order]
    bounds = np.searchsorted(starts, furcations, side="left")
    ends = np.searchsorted(starts, furcations, side="right")

    records = []
    for f, lo, hi in zip(furcations.tolist(), bounds.tolist(), ends.tolist()):  # one pass per furcation
        d = d_vec[lo:hi]
        ids = order[lo:hi]
        has_parent = not np.isnan(p_vec[lo]).any()
        if len(ids) == 2:
            ring = [0, 1]
            pairs = [(0, 1)]
        else:
            axis = geometry.unit(p_vec[lo]) if has_parent else geometry.unit(geometry.unit(d).sum(axis=0))
            if geometry.norm(axis) == 0:
                axis = geometry.any_perpendicular(d[0])
            e1 = geometry.any_perpendicular(axis)
            e2 = np.cross(axis, e1)
            azimuth = np.arctan2(d @ e2, d @ e1)
            ring = np.argsort(azimuth, kind="stable").tolist()
            pairs = [(ring[i], ring[(i + 1) % len(ring)]) for i in range(len(ring))]
        records.append({
            "furcation": f,
            "degree": int(len(ids)),
            "parent_branch": int(topo.branch_parent[ids[0]]),
            "daughter_branches": ids.tolist(),
            "parent_angles_deg": [float(a) if has_parent else None for a in parent_angle[lo:hi]],
            "daughter_pairs": [[int(ids[i]), int(ids[j])] for i, j in pairs],
            "daughter_angles_deg": [float(geometry.angle_between_deg(d[i], d[j])) for i, j in pairs],
        })
    return records


# ------------------------------------------------------------------- history
class History:
    """Undo/redo over any sequence of edits.

    Parameters
    ----------
    network : the starting network.

    Examples
    --------
    >>> history = History(net)                                    # doctest: +SKIP
    >>> result = history.apply(remove_branch, 4)                  # doctest: +SKIP
    >>> history.undo().network.identical(net)                     # doctest: +SKIP
    True
    """

    def __init__(self, network: Network):
        self._networks: list[Network] = [network]
        self._results: list[EditResult | None] = [None]
        self._index = 0

    @property
    def current(self) -> Network:
        """The network after the edits applied so far (and not undone)."""
        return self._networks[self._index]

    @property
    def original(self) -> Network:
        return self._networks[0]

    @property
    def can_undo(self) -> bool:
        return self._index > 0

    @property
    def can_redo(self) -> bool:
        return self._index < len(self._networks) - 1

    @property
    def descriptions(self) -> list[str]:
        """What each applied (not undone) edit did, oldest first."""
        return [r.description for r in self._results[1 : self._index + 1]]

    def apply(self, fn, *args, **kwargs) -> EditResult:
        """Run ``fn(current, *args, **kwargs)`` (an edit of this module) and push its result.

        Edits undone before are dropped (a new branch of history starts).

        Raises
        ------
        EditError : whatever the edit raises; the history is then unchanged.
        """
        result = fn(self.current, *args, **kwargs)
        if not isinstance(result, EditResult):
            raise EditError(f"{getattr(fn, '__name__', fn)} is not an edit: it returned {type(result).__name__}")
        del self._networks[self._index + 1 :]
        del self._results[self._index + 1 :]
        self._networks.append(result.network)
        self._results.append(result)
        self._index += 1
        return result

    def undo(self) -> EditResult:
        """Go back one edit; returns what changed from the undone state to the restored one.

        Raises
        ------
        EditError : nothing to undo.
        """
        if not self.can_undo:
            raise EditError("nothing to undo")
        done = self._results[self._index]
        self._index -= 1
        return _reverse(done, self.current)

    def redo(self) -> EditResult:
        """Re-apply the last undone edit; returns that edit's result.

        Raises
        ------
        EditError : nothing to redo.
        """
        if not self.can_redo:
            raise EditError("nothing to redo")
        self._index += 1
        return self._results[self._index]


def _reverse(done: EditResult, restored: Network) -> EditResult:
    """The EditResult that takes ``done.network`` back to ``restored``."""
    text = f"undo: {done.description}"
    if not done.topology_changed or done.old_to_new is None:
        return EditResult(restored, changed_points=done.changed_points, description=text,
                          topology_changed=done.topology_changed)
    forward = done.old_to_new
    n_new = done.network.n_points
    new_to_old = np.full(n_new, -1, dtype=np.int64)
    survived = forward >= 0
    new_to_old[forward[survived]] = np.flatnonzero(survived)
    return EditResult(restored, changed_points=done.removed_points,
                      removed_points=np.flatnonzero(new_to_old < 0), old_to_new=new_to_old,
                      topology_changed=True, description=text)
