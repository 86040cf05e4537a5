"""Quality optimisation of a block of hexahedra: raise the worst corner scaled Jacobians.

Why an optimisation and not Laplacian smoothing: the furcation blocks have a fold (the
separation surface meets the split section at a right angle) and a concave crease on
the wall; Laplacian smoothing pulls nodes toward the centroid of their neighbours, which
flattens the fold and can invert cells there. Here the objective is the quality metric
itself (Knupp, "Achieving finite element mesh quality via optimization of the Jacobian
matrix norm and associated quantities", IJNME 48, 2000, in spirit): every corner of every
cell whose scaled Jacobian is below a target pays a quadratic penalty

    E = sum over corners (target - s)_+^2,    s = a . (b x c) / (|a| |b| |c|),

with a, b, c the corner's three edge vectors (the Verdict corner frames of
:mod:`vascmesh.mesh.quality`). Its gradient is analytic:

    ds/da = (b x c) / (|a||b||c|) - s a / |a|^2   (and cyclically for b, c),

scattered to the four nodes of each corner with ``np.bincount``. Each iteration moves
every free node against the gradient, scaled by its squared local edge length (a Jacobi
preconditioner: the step is a fraction of the local cell size); a step is accepted only
when the worst scaled Jacobian of the optimised cells does not decrease and the
penalty decreases (else the step is halved), so the result is never worse than the
input. Wall nodes move too, then are projected back onto the surface.
"""

from __future__ import annotations

import numpy as np

# Verdict corner frames (the same as vascmesh.mesh.quality): corner, xi, eta, zeta.
_DEBUG = False
_CORNER = np.array([0, 1, 2, 3, 4, 5, 6, 7])
_XI = np.array([1, 2, 3, 0, 7, 4, 5, 6])
_ETA = np.array([3, 0, 1, 2, 5, 6, 7, 4])
_ZETA = np.array([4, 5, 6, 7, 0, 1, 2, 3])
#: the smallest normal double: the floor of the product of three squared edge lengths (three
#: collapsed edges would underflow it to 0, and a corner of 0 / 0 to NaN)
_TINY = float(np.finfo(float).tiny)


def corner_scaled_jacobian(points: np.ndarray, hexahedra: np.ndarray, gradient: bool = False):
    """Scaled Jacobian at the 8 corners of each hexahedron, and optionally its gradient.

    Parameters
    ----------
    points : (P, 3) node coordinates (any length unit).
    hexahedra : (H, 8) node indices, VTK order.
    gradient : also return the derivatives with respect to the corner's 4 nodes.

    Returns
    -------
    s : (H, 8) corner scaled Jacobians.
    nodes : (H, 8, 4) the node of each corner and its xi, eta, zeta neighbours (only with
        ``gradient``).
    grad : (H, 8, 4, 3) ds/dx of those nodes, in 1 / length unit (only with ``gradient``).
    """
    # Structure of arrays: (H, 8) per coordinate; numpy vectorises these far better than
    # (H, 8, 3) arrays with np.cross (an inner dimension of 3).
    if not gradient and hexahedra.shape[0] > _CHUNK_CELLS:
        # a whole block: chunks of cells whose ~40 work arrays stay in cache (the same
        # operations per cell, so the same values)
        px, py, pz = (np.ascontiguousarray(points[:, k]) for k in range(3))
        out = np.empty(hexahedra.shape)
        for start in range(0, hexahedra.shape[0], _CHUNK_CELLS):
            rows = hexahedra[start:start + _CHUNK_CELLS]
            out[start:start + _CHUNK_CELLS] = _corner_values(px[rows], py[rows], pz[rows])
        return out
    if 3 * hexahedra.size < points.shape[0]:
        # a few cells of a large block (the optimisation's trial steps): gather them first
        corners = points[hexahedra]
        px, py, pz = corners[..., 0], corners[..., 1], corners[..., 2]
    else:
        px, py, pz = (np.ascontiguousarray(points[:, k])[hexahedra] for k in range(3))
    if not gradient:
        return _corner_values(px, py, pz)
    ax, ay, az = px[:, _XI] - px, py[:, _XI] - py, pz[:, _XI] - pz
    bx, by, bz = px[:, _ETA] - px, py[:, _ETA] - py, pz[:, _ETA] - pz
    cx, cy, cz = px[:, _ZETA] - px, py[:, _ZETA] - py, pz[:, _ZETA] - pz
    # b x c, c x a, a x b
    bcx, bcy, bcz = by * cz - bz * cy, bz * cx - bx * cz, bx * cy - by * cx
    la2 = np.maximum(ax * ax + ay * ay + az * az, 1e-300)
    lb2 = np.maximum(bx * bx + by * by + bz * bz, 1e-300)
    lc2 = np.maximum(cx * cx + cy * cy + cz * cz, 1e-300)
    inv_length = 1.0 / np.sqrt(np.maximum(la2 * lb2 * lc2, _TINY))
    s = (ax * bcx + ay * bcy + az * bcz) * inv_length
    cax, cay, caz = cy * az - cz * ay, cz * ax - cx * az, cx * ay - cy * ax
    abx, aby, abz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    fa, fb, fc = s / la2, s / lb2, s / lc2
    ga = np.stack([bcx * inv_length - fa * ax, bcy * inv_length - fa * ay, bcz * inv_length - fa * az], axis=-1)
    gb = np.stack([cax * inv_length - fb * bx, cay * inv_length - fb * by, caz * inv_length - fb * bz], axis=-1)
    gc = np.stack([abx * inv_length - fc * cx, aby * inv_length - fc * cy, abz * inv_length - fc * cz], axis=-1)
    grad = np.stack([-(ga + gb + gc), ga, gb, gc], axis=2)
    nodes = np.stack([hexahedra[:, _CORNER], hexahedra[:, _XI], hexahedra[:, _ETA], hexahedra[:, _ZETA]], axis=2)
    return s, nodes, grad


#: cells per chunk of :func:`corner_scaled_jacobian` on a whole block
_CHUNK_CELLS = 2048


def _corner_values(px: np.ndarray, py: np.ndarray, pz: np.ndarray) -> np.ndarray:
    """(H, 8) corner scaled Jacobians from the (H, 8) corner coordinates of H cells."""
    ax, ay, az = px[:, _XI] - px, py[:, _XI] - py, pz[:, _XI] - pz
    bx, by, bz = px[:, _ETA] - px, py[:, _ETA] - py, pz[:, _ETA] - pz
    cx, cy, cz = px[:, _ZETA] - px, py[:, _ZETA] - py, pz[:, _ZETA] - pz
    det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    la2 = np.maximum(ax * ax + ay * ay + az * az, 1e-300)
    lb2 = np.maximum(bx * bx + by * by + bz * bz, 1e-300)
    lc2 = np.maximum(cx * cx + cy * cy + cz * cz, 1e-300)
    return det * (1.0 / np.sqrt(np.maximum(la2 * lb2 * lc2, _TINY)))


def _soa_corner_values(p: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Scaled Jacobian of individual corners from (3, P) coordinates ``p`` and (4, m) corner
    rows (corner node, xi, eta, zeta): the operations of :func:`corner_scaled_jacobian`, in
    the same order (so the same values, bit for bit), on the corners given only (the
    optimisation's trial steps recompute the corners whose nodes moved)."""
    (x0, x1, x2, x3), (y0, y1, y2, y3), (z0, z1, z2, z3) = (np.take(q, rows) for q in p)
    ax, ay, az = x1 - x0, y1 - y0, z1 - z0
    bx, by, bz = x2 - x0, y2 - y0, z2 - z0
    cx, cy, cz = x3 - x0, y3 - y0, z3 - z0
    det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    la2 = np.maximum(ax * ax + ay * ay + az * az, 1e-300)
    lb2 = np.maximum(bx * bx + by * by + bz * bz, 1e-300)
    lc2 = np.maximum(cx * cx + cy * cy + cz * cz, 1e-300)
    return det * (1.0 / np.sqrt(np.maximum(la2 * lb2 * lc2, _TINY)))


def _soa_corner_gradient(p: np.ndarray, rows: np.ndarray):
    """Scaled Jacobian of individual corners and its gradient, from (3, P) coordinates and
    (4, m) corner rows (corner node, xi, eta, zeta).

    Returns s (m,) and the gradient (3, m, 4): component, corner, node of the corner row
    (ds/da of the module docstring for xi, eta, zeta; minus their sum for the corner node).
    The operations are those of the (m, 3) formulation with ``np.cross`` and
    ``np.einsum`` (tests/test_mesh_kernels.py), bit for bit."""
    x0 = p[:, rows[0]]
    a = p[:, rows[1]] - x0
    b = p[:, rows[2]] - x0
    c = p[:, rows[3]] - x0
    bxc = b[_NEXT] * c[_PREV] - b[_PREV] * c[_NEXT]
    cxa = c[_NEXT] * a[_PREV] - c[_PREV] * a[_NEXT]
    axb = a[_NEXT] * b[_PREV] - a[_PREV] * b[_NEXT]
    # np.einsum("mi,mi->m") of the (m, 3) formulation sums (x0 y0 + x2 y2) + x1 y1 (its
    # two-lane inner loop, numpy 2.4): the same association here gives the same values
    la2 = np.maximum((a[0] * a[0] + a[2] * a[2]) + a[1] * a[1], 1e-300)
    lb2 = np.maximum((b[0] * b[0] + b[2] * b[2]) + b[1] * b[1], 1e-300)
    lc2 = np.maximum((c[0] * c[0] + c[2] * c[2]) + c[1] * c[1], 1e-300)
    inv_length = 1.0 / np.sqrt(np.maximum(la2 * lb2 * lc2, _TINY))
    s = ((a[0] * bxc[0] + a[2] * bxc[2]) + a[1] * bxc[1]) * inv_length
    ga = bxc * inv_length - (s / la2) * a
    gb = cxa * inv_length - (s / lb2) * b
    gc = axb * inv_length - (s / lc2) * c
    return s, np.stack([-(ga + gb + gc), ga, gb, gc], axis=2)


# cyclic component order for the cross products on (3, m) arrays
_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


def optimise_hexahedra(points: np.ndarray, hexahedra: np.ndarray, fixed: np.ndarray,
                       wall: np.ndarray | None = None, project=None, target: float = 0.5,
                       iterations: int = 200, step: float = 0.1, active_below: float = 0.75,
                       rings: int = 2, margin: float = 0.05, off_surface: float = 0.1,
                       stall_window: int = 10, stall_gain: float = 0.005) -> np.ndarray:
    """Move the free nodes of a hexahedral block to raise its worst corner scaled Jacobians.

    Parameters
    ----------
    points : (P, 3) node coordinates, mm.
    hexahedra : (H, 8) node indices (VTK order) of the block.
    fixed : (P,) bool, nodes that must not move (sections shared with other blocks).
    wall : optional (P,) bool, nodes on the wall: after each step they are put back on
        the surface by ``project`` (keeping their initial offset from it).
    project : callable ``project(points (K, 3)) -> (K, 3)``, the nearest surface points.
    target : stop when every corner has a scaled Jacobian of at least this.
    iterations : at most this many steps.
    step : largest move of a step, as a fraction of the local edge length.
    active_below : only cells with scaled Jacobian below this, and ``rings`` layers of cells
        around them, are optimised (the rest of the block is already good; this keeps the
        cost proportional to the poor region).
    rings : layers of neighbouring cells added around the poor ones.
    margin : the penalty acts on the corners within ``margin`` of the current worst.
    off_surface : wall nodes farther than this x their local edge length from the surface
        are moved freely (not projected): the construction put them inside the lumen.
    stall_window, stall_gain : stop when the minimum rose by less than ``stall_gain`` over
        the last ``stall_window`` iterations.

    Returns
    -------
    (P, 3) the optimised coordinates (a new array; ``points`` is not modified). The
    minimum corner scaled Jacobian of the block is never lower than the input's.
    """
    pts = np.array(points, dtype=np.float64)
    n_points = pts.shape[0]
    if hexahedra.shape[0] == 0:
        return pts
    corner = corner_scaled_jacobian(pts, hexahedra)
    poor = corner.min(axis=1) < active_below
    if not poor.any() or corner.min() >= target:
        return pts
    # Grow the region by node adjacency: cells sharing a node with a poor cell.
    for _ in range(rings):
        touched = np.zeros(n_points, dtype=bool)
        touched[hexahedra[poor].ravel()] = True
        poor = touched[hexahedra].any(axis=1)
    cells = hexahedra[poor]
    s_cell = corner[poor]  # (C, 8) current corner values
    free = np.zeros(n_points, dtype=bool)
    free[cells.ravel()] = True
    free &= ~np.asarray(fixed, dtype=bool)
    # Only nodes all of whose cells are in the region may move (cells outside it are
    # not re-checked).
    outside = np.zeros(n_points, dtype=bool)
    outside[hexahedra[~poor].ravel()] = True
    free &= ~outside
    on_wall = np.zeros(n_points, bool) if wall is None else np.asarray(wall, dtype=bool) & free
    if project is None:
        free &= ~on_wall
        on_wall[:] = False
    if not free.any():
        return pts
    # From here on the region's nodes only, numbered in increasing global order (so every
    # bincount and node list below sums and lists in the same order as over the whole
    # block): the per-iteration masks and gradient sums cost the region, not the block.
    region_nodes = np.flatnonzero(np.bincount(cells.ravel(), minlength=n_points))
    local = np.full(n_points, -1, dtype=np.int64)
    local[region_nodes] = np.arange(region_nodes.size)
    block_pts, pts = pts, pts[region_nodes]
    cells = local[cells]
    free, on_wall = free[region_nodes], on_wall[region_nodes]
    n_points = region_nodes.size
    # Every corner as (corner node, xi, eta, zeta) rows.
    corner_nodes = np.stack([cells[:, _CORNER], cells[:, _XI], cells[:, _ETA], cells[:, _ZETA]], axis=2)
    corner_rows = corner_nodes.reshape(-1, 4)
    n_cells = cells.shape[0]
    # Squared local edge length per node (mean over its corners' three edges).
    origin = pts[corner_nodes[..., 0]]
    edge2 = np.zeros(corner_nodes.shape[:2])
    for j in (1, 2, 3):
        d = pts[corner_nodes[..., j]] - origin
        edge2 += np.einsum("hki,hki->hk", d, d)
    # bincount, not np.add.at (an unbuffered scatter, ~10x slower): same sums, same order
    edge2 = np.bincount(corner_nodes[..., 0].ravel(), weights=edge2.ravel() / 3, minlength=n_points)
    h = np.sqrt(edge2 / np.maximum(np.bincount(corner_nodes[..., 0].ravel(), minlength=n_points), 1))
    # Keep the wall nodes' offsets from ``project``'s surface (the sweeps put them on the
    # tubes in their normal planes, not exactly on the sphere envelope), so projecting only
    # slides them along the surface.
    wall_nodes = np.flatnonzero(on_wall)
    if wall_nodes.size:
        offset = pts[wall_nodes] - project(pts[wall_nodes])
        # Wall nodes the construction left inside the lumen (the separation surface's
        # crease rounded off short of the outlets, and the rows that blend out of it)
        # are free: held at their offset from the nearest sphere they jam against the
        # crease, where the nearest sphere jumps from one tube to the other.
        inside = np.linalg.norm(offset, axis=1) > off_surface * h[wall_nodes]
        on_wall[wall_nodes[inside]] = False
        wall_nodes, offset = wall_nodes[~inside], offset[~inside]
    else:
        offset = None
    wall_slot = np.full(n_points, -1)
    wall_slot[wall_nodes] = np.arange(wall_nodes.size)

    min_cur = float(s_cell.min())
    eta = step
    failures = 0
    history = []
    # (3, n) coordinates for the corner arithmetic, kept equal to ``pts``
    pts_t = np.ascontiguousarray(pts.T)
    corner_cols = np.ascontiguousarray(corner_rows.T)  # (4, n_cells * 8)
    cell_min = s_cell.min(axis=1)  # per cell, for the minimum outside the moved cells
    # The corners each node takes part in (CSR by node): a step's moved nodes give the
    # corners that change, and their cells, without a pass over the whole region.
    n_corners = corner_rows.shape[0]
    by_node = np.argsort(corner_rows.ravel(), kind="stable")
    node_corners = by_node >> 2
    node_start = np.concatenate([[0], np.cumsum(np.bincount(corner_rows.ravel(), minlength=n_points))])
    for iteration in range(iterations):
        if min_cur >= target:
            break
        # Stop when the worst corner has stopped rising (the steps then only trade
        # corners near the minimum against each other, at full cost).
        history.append(min_cur)
        if iteration >= stall_window and min_cur - history[-stall_window] < stall_gain:
            break
        # Smoothed max-min: a quadratic penalty on the corners within ``margin`` of the
        # worst. When no step along that ascent keeps the worst corner from dropping (the
        # corners just above the margin are the ones that get worse), the margin is
        # doubled, bringing them into the penalty, before giving up.
        goal = min(target, min_cur + margin * 2.0 ** failures)
        hot = np.flatnonzero((s_cell < goal).ravel())
        hot_rows = corner_cols[:, hot]
        s_hot, grad = _soa_corner_gradient(pts_t, hot_rows)
        weight = 2.0 * (goal - s_hot)  # -dE/ds
        nodes = hot_rows.T.ravel()
        # Gradient summed per node over the whole block's numbering (bincount over P is
        # cheaper than a sort-based unique of the hot corners' nodes).
        touched = np.zeros(n_points, dtype=bool)
        touched[nodes] = True
        moved = np.flatnonzero(touched & free)
        if moved.size == 0:
            break
        ascent = np.stack([np.bincount(nodes, weights=(grad[k] * weight[:, None]).ravel(), minlength=n_points)[moved]
                           for k in range(3)], axis=1) * (h[moved] ** 2)[:, None]
        norm = np.linalg.norm(ascent, axis=1) / np.maximum(h[moved], 1e-300)
        if not norm.max() > 0:
            break
        ascent /= norm.max()
        # The corners with a moved node (sorted), and their cells (the cells with a moved
        # node): only those corners change, the trial steps recompute them and keep the
        # others' values (the same numbers a full recomputation gives).
        start, count = node_start[moved], node_start[moved + 1] - node_start[moved]
        entries = np.repeat(start - np.concatenate([[0], np.cumsum(count[:-1])]), count) + np.arange(count.sum())
        changed = np.zeros(n_corners, dtype=bool)
        changed[node_corners[entries]] = True
        dirty_corners = np.flatnonzero(changed)
        cell_of = dirty_corners >> 3
        new_cell = np.concatenate([[True], cell_of[1:] != cell_of[:-1]])
        affected = cell_of[new_cell]
        dirty = (np.cumsum(new_cell) - 1) * 8 + (dirty_corners & 7)  # in the affected cells' (A, 8) values
        dirty_rows = np.take(corner_cols, dirty_corners, axis=1)  # (4, d)
        s_affected = s_cell[affected]
        e_old = np.sum(np.maximum(goal - s_affected, 0.0) ** 2)
        others = np.ones(n_cells, dtype=bool)
        others[affected] = False
        min_others = float(cell_min[others].min()) if others.any() else np.inf
        saved = pts[moved].copy()
        slots = wall_slot[moved]
        w = slots >= 0
        accepted = False
        for _ in range(8):  # backtracking
            trial = saved + eta * ascent
            if w.any():
                trial[w] = project(trial[w]) + offset[slots[w]]
            pts[moved] = trial
            pts_t[:, moved] = trial.T
            s_new = s_affected.copy()
            s_new.reshape(-1)[dirty] = _soa_corner_values(pts_t, dirty_rows)
            e_new = np.sum(np.maximum(goal - s_new, 0.0) ** 2)
            min_new = min(float(s_new.min()), min_others)
            if e_new < e_old and min_new >= min_cur - 1e-12:
                s_cell[affected] = s_new
                cell_min[affected] = s_new.min(axis=1)
                min_cur = min_new
                eta = min(eta * 1.5, step)
                accepted = True
                break
            eta *= 0.5
        if accepted:
            failures = 0
            continue
        pts[moved] = saved
        pts_t[:, moved] = saved.T
        failures += 1
        eta = step
        if failures > 4:
            break
    block_pts[region_nodes] = pts
    return block_pts


def sphere_projector(centers: np.ndarray, radii: np.ndarray, candidates: int = 8):
    """The nearest-point map onto the boundary of a union of spheres (a tube sampled as
    spheres): each point goes onto the sphere of smallest signed distance among the
    ``candidates`` spheres with the nearest centres (the radius varies slowly along a
    tube, so the best sphere is among them).

    Parameters
    ----------
    centers : (S, 3) mm. radii : (S,) mm.

    Returns
    -------
    callable ``project(points (K, 3)) -> (K, 3)`` in mm.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(centers)
    k = min(candidates, centers.shape[0])

    def project(points: np.ndarray) -> np.ndarray:
        dist, idx = tree.query(points, k=k)
        dist, idx = dist.reshape(len(points), -1), idx.reshape(len(points), -1)
        best = np.argmin(dist - radii[idx], axis=1)
        rows = np.arange(points.shape[0])
        sphere = idx[rows, best]
        d = np.maximum(dist[rows, best], 1e-300)
        return centers[sphere] + (radii[sphere] / d)[:, None] * (points - centers[sphere])

    return project
