"""Point-level network edits the editor needs beyond :mod:`vascmesh.edit`: delete a point,
add a point, add a branch, and move several points at once.

Each is a pure function of a :class:`~vascmesh.network.Network` returning an
:class:`~vascmesh.edit.EditResult`, like the edits of :mod:`vascmesh.edit` (they belong
there; they live here until the core takes them).  A structural edit records the
branch map (old branch id -> new) the way :mod:`vascmesh.edit` does: the new branch
that ends where the old one ended.
"""

from __future__ import annotations

import numpy as np

from vascmesh import geometry
from vascmesh.edit import EditResult
from vascmesh.errors import EditError
from vascmesh.network import Network


def _point(net: Network, point) -> int:
    try:
        p = int(point)
    except (TypeError, ValueError):
        raise EditError(f"point id must be an integer, got {point!r}") from None
    if not 0 <= p < net.n_points:
        raise EditError(f"point {point} does not exist (the network has {net.n_points} points)")
    return p


def _result(old: Network, new: Network, old_to_new, changed, removed, description) -> EditResult:
    """An EditResult with the branch map when the core's EditResult carries one."""
    topo = old.topology()
    mapping = np.full(topo.n_branches, -1, dtype=np.int64)
    ends = old_to_new[topo.branch_end]
    ok = ends >= 0
    mapping[ok] = new.topology().branch_of_point[ends[ok]]
    fields = dict(changed_points=np.asarray(changed, dtype=np.int64),
                  removed_points=np.asarray(removed, dtype=np.int64),
                  old_to_new=old_to_new, topology_changed=True, description=description)
    if "branch_map" in EditResult.__dataclass_fields__:
        fields["branch_map"] = mapping
    return EditResult(new, **fields)


def _carry(net: Network, positions, radii, edges, keep=None, added: int = 0) -> Network:
    """A new network from ``net``'s metadata (warnings, source, file ids where the core has them)."""
    extra = {}
    if "point_ids" in Network.__dataclass_fields__ and getattr(net, "point_ids", None) is not None:
        ids = net.point_ids if keep is None else net.point_ids[keep]
        extra["point_ids"] = np.concatenate([ids, np.full(added, -1, dtype=np.int64)])
        extra["id_name"] = net.id_name
    return Network(positions, radii, edges, net.warnings, net.source, **extra)


def move_points(net: Network, points, xyz=None, radii=None) -> EditResult:
    """Move several points and / or set their radii at once (the editor's pending changes).

    Parameters
    ----------
    points : (K,) point indices.
    xyz : (K, 3) new positions (mm), rows of NaN keep a point where it is; None keeps all.
    radii : (K,) new radii (mm, > 0), NaN keeps a radius; None keeps all.

    Returns
    -------
    EditResult; the topology (and every branch id) is shared.

    Raises
    ------
    EditError : unknown point, or a radius <= 0.
    """
    idx = np.array([_point(net, p) for p in np.atleast_1d(points)], dtype=np.int64)
    positions = net.positions.copy()
    rad = net.radii.copy()
    if xyz is not None:
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        keep = np.isfinite(xyz).all(axis=1)
        positions[idx[keep]] = xyz[keep]
    if radii is not None:
        values = np.asarray(radii, dtype=np.float64).reshape(-1)
        keep = np.isfinite(values)
        if (values[keep] <= 0).any():
            raise EditError(f"radii must be > 0 mm, got {values[keep].min():g}")
        rad[idx[keep]] = values[keep]
    return EditResult(net.replace(positions=positions, radii=rad), changed_points=idx,
                      description=f"move / resize {idx.size} point(s)")


def delete_point(net: Network, point) -> EditResult:
    """Delete one point that is not a furcation, joining its neighbours.

    A point inside a branch is removed and its upstream neighbour joined to its
    downstream one; an outlet or an inlet end is removed with its edge.

    Raises
    ------
    EditError : unknown point, a furcation or confluence (remove a branch instead), or a
        point whose removal would leave a branch with no edge.
    """
    p = _point(net, point)
    topo = net.topology()
    if topo.out_degree[p] >= 2 or topo.in_degree[p] >= 2:
        raise EditError(f"point {p} is a furcation: remove one of its branches instead")
    edges = net.edges
    into = np.flatnonzero(edges[:, 1] == p)
    out_of = np.flatnonzero(edges[:, 0] == p)
    if into.size + out_of.size == 0:
        raise EditError(f"point {p} has no edge")
    if into.size and out_of.size:
        a, b = int(edges[into[0], 0]), int(edges[out_of[0], 1])
        new_edges = edges.copy()
        new_edges[into[0]] = (a, b)
        new_edges = np.delete(new_edges, out_of[0], axis=0)
    else:
        other = int(edges[into[0], 0]) if into.size else int(edges[out_of[0], 1])
        if topo.in_degree[other] + topo.out_degree[other] <= 1:
            raise EditError(f"point {p} ends a one-edge branch: remove the branch instead")
        new_edges = np.delete(edges, np.concatenate([into, out_of]), axis=0)
    keep = np.ones(net.n_points, dtype=bool)
    keep[p] = False
    old_to_new = np.full(net.n_points, -1, dtype=np.int64)
    old_to_new[keep] = np.arange(net.n_points - 1)
    new = _carry(net, net.positions[keep], net.radii[keep], old_to_new[new_edges], keep=keep)
    return _result(net, new, old_to_new, [], [p], f"delete point {p}")


def add_point(net: Network, point, xyz=None, r=None) -> EditResult:
    """Add a point after ``point``: beyond it when it is an outlet (the vessel grows),
    else in the middle of the edge leaving it.

    Parameters
    ----------
    point : the point to add after.
    xyz : (3,) position, mm; default: one edge length further along the last edge (at an
        outlet), the edge's midpoint otherwise.
    r : radius, mm; default: that of ``point`` (outlet) or the mean of the edge's ends.

    Raises
    ------
    EditError : unknown point, a furcation (ambiguous edge), or an isolated point.
    """
    p = _point(net, point)
    topo = net.topology()
    edges = net.edges
    out_of = np.flatnonzero(edges[:, 0] == p)
    into = np.flatnonzero(edges[:, 1] == p)
    n = net.n_points
    if out_of.size == 0:
        if into.size == 0:
            raise EditError(f"point {p} has no edge to extend")
        prev = int(edges[into[0], 0])
        step = net.positions[p] - net.positions[prev]
        position = net.positions[p] + step if xyz is None else np.asarray(xyz, dtype=np.float64)
        radius = float(net.radii[p]) if r is None else float(r)
        new_edges = np.vstack([edges, [[p, n]]])
        description = f"add a point after outlet {p}"
    else:
        if topo.out_degree[p] >= 2:
            raise EditError(f"point {p} is a furcation: select a point inside the branch")
        b = int(edges[out_of[0], 1])
        position = 0.5 * (net.positions[p] + net.positions[b]) if xyz is None else np.asarray(xyz, dtype=np.float64)
        radius = 0.5 * float(net.radii[p] + net.radii[b]) if r is None else float(r)
        new_edges = edges.copy()
        new_edges[out_of[0]] = (p, n)
        new_edges = np.vstack([new_edges, [[n, b]]])
        description = f"add a point between {p} and {b}"
    if not radius > 0:
        raise EditError(f"radius must be > 0 mm, got {radius}")
    positions = np.vstack([net.positions, np.asarray(position, dtype=np.float64).reshape(1, 3)])
    radii = np.concatenate([net.radii, [radius]])
    old_to_new = np.arange(n, dtype=np.int64)
    new = _carry(net, positions, radii, new_edges, added=1)
    return _result(net, new, old_to_new, [n], [], description)


def add_branch(net: Network, point, direction, length_mm: float | None = None, n_points: int = 6,
               radius_mm: float | None = None) -> EditResult:
    """Grow a new straight branch from ``point`` (a point inside a branch becomes a furcation).

    Parameters
    ----------
    point : where the branch starts.
    direction : (3,) its direction (any length but zero).
    length_mm : its length; default 6 radii of ``point``.
    n_points : points of the new branch, its start excluded (>= 1).
    radius_mm : its radius; default 0.7 x the radius at ``point``.

    Raises
    ------
    EditError : unknown point, zero direction, a non-positive length or radius.
    """
    p = _point(net, point)
    direction = np.asarray(direction, dtype=np.float64).reshape(3)
    if not np.isfinite(direction).all() or geometry.norm(direction) == 0:
        raise EditError("the branch direction must be a non-zero vector")
    r0 = float(net.radii[p])
    length = 6.0 * r0 if length_mm is None else float(length_mm)
    radius = 0.7 * r0 if radius_mm is None else float(radius_mm)
    n_points = int(n_points)
    if not (length > 0 and radius > 0 and n_points >= 1):
        raise EditError(f"a branch needs a length > 0, a radius > 0 and a point, got {length}, {radius}, {n_points}")
    unit = geometry.unit(direction)
    s = np.arange(1, n_points + 1) * (length / n_points)
    new_points = net.positions[p] + s[:, None] * unit
    n = net.n_points
    ids = np.arange(n, n + n_points)
    new_edges = np.vstack([net.edges, np.column_stack([np.r_[p, ids[:-1]], ids])])
    positions = np.vstack([net.positions, new_points])
    radii = np.concatenate([net.radii, np.full(n_points, radius)])
    new = _carry(net, positions, radii, new_edges, added=n_points)
    return _result(net, new, np.arange(n, dtype=np.int64), ids, [],
                   f"add a branch of {n_points} point(s) from point {p}")


__all__ = ["move_points", "delete_point", "add_point", "add_branch"]
