"""Furcation blocks as hexahedra: node storage, cells, quality and node optimisation.

Every furcation block (bifurcation, n-furcation, sector) has ``allocate(store,
inlet_ids=None) -> {"inlet", "sweeps", "outlets", "crease"}``: its sections as rows of node
ids in template order (consecutive rows make hexahedra), given by a :class:`NodeStore`.
The functions here work on any block through that method.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vascmesh.mesh.section import swept_hexahedra
from vascmesh.mesh.tube import sphere_samples


class NodeStore:
    """Append-only node store: blocks of coordinates get contiguous ids; it remembers the
    arrays it was given, so that new coordinates can be written back into them (in place:
    the block optimisation)."""

    def __init__(self):
        self.arrays: list[np.ndarray] = []
        self.count = 0

    def add(self, xyz: np.ndarray) -> np.ndarray:
        n = int(np.prod(xyz.shape[:-1]))
        ids = np.arange(self.count, self.count + n, dtype=np.int64).reshape(xyz.shape[:-1])
        self.arrays.append(xyz)
        self.count += n
        return ids

    def points(self) -> np.ndarray:
        """All nodes (count, 3), in id order."""
        if not self.arrays:
            return np.empty((0, 3))
        return np.concatenate([np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in self.arrays], axis=0)

    def write_back(self, points: np.ndarray) -> None:
        start = 0
        for a in self.arrays:
            n = int(np.prod(a.shape[:-1]))
            a[...] = points[start:start + n].reshape(a.shape)
            start += n


def block_cells(block, template, crease_on_wall: bool = False):
    """The block's own node store, hexahedra (local ids), fixed and wall node masks
    (``crease_on_wall``: the separation surface's wall nodes counted as wall too).

    Returns
    -------
    (store, hexahedra (H, 8), fixed (P,) bool, wall (P,) bool): the fixed nodes are the
    inlet and outlet sections (shared with the vessels); the wall nodes those of the
    template's wall in every row.
    """
    store = NodeStore()
    ids = block.allocate(store)
    quads = template.quads
    hexes, wall = [], np.zeros(store.count, dtype=bool)
    for sweep in ids["sweeps"]:
        rows = np.stack(sweep)
        wall[rows[:, template.wall].ravel()] = True
        hexes.append(swept_hexahedra(rows, quads))
    # The crease (the separation surface's boundary, where the daughters' walls meet)
    # is not held on the tubes: the wedge there makes the daughters' first wall cells
    # thin, and letting the optimisation round it off is what lifts them (an apex
    # smoothing; the crease is a line of the surface, so it stays within a fraction of a
    # cell of it).
    if not crease_on_wall:
        wall[np.asarray(ids.get("crease", []), dtype=np.int64)] = False
    fixed = np.zeros(store.count, dtype=bool)
    fixed[ids["inlet"]] = True
    for out in ids["outlets"].values():
        fixed[out] = True
    return store, np.concatenate(hexes), fixed, wall


def block_quality(block, template, fold_rows: int | None = None) -> tuple[int, float]:
    """(number of cells with scaled Jacobian <= 0, minimum scaled Jacobian) of a block.

    ``fold_rows``: only the cells of the last ``fold_rows`` section pairs of the trunk and
    the first ``fold_rows`` of each daughter sweep (around the fold, where a bifurcation
    block's poor cells are; the rest is swept along single tubes); None: all cells.
    """
    from vascmesh.mesh.quality import swept_scaled_jacobian

    store = NodeStore()
    ids = block.allocate(store)
    pts = store.points()
    n_bad, min_quality = 0, np.inf
    for k, sweep in enumerate(ids["sweeps"]):
        rows = np.stack(sweep)
        if fold_rows is not None:
            rows = rows[-fold_rows - 1:] if k == 0 else rows[:fold_rows + 1]
        cell = swept_scaled_jacobian(pts[rows], template.quads)
        n_bad += int((cell <= 0).sum())
        min_quality = min(min_quality, float(cell.min()))
    return n_bad, min_quality


def optimise_block(block, template, centers: np.ndarray, radii: np.ndarray, **options) -> None:
    """Raise the worst scaled Jacobians of a block in place (see
    :func:`vascmesh.mesh.smoothing.optimise_hexahedra`); wall nodes stay on the union of
    spheres ``centers`` (S, 3) mm, ``radii`` (S,) mm (the furcation surface)."""
    from vascmesh.mesh.smoothing import optimise_hexahedra, sphere_projector

    store, hexes, fixed, wall = block_cells(block, template)
    pts = store.points()
    new = optimise_hexahedra(pts, hexes, fixed, wall=wall, project=sphere_projector(centers, radii), **options)
    store.write_back(new)


def optimise_furcation_block(block, tubes, template) -> None:
    """Optimise, in place, an unoptimised block (:func:`vascmesh.mesh.furcation.furcation_block`
    with ``optimise=False``): :func:`optimise_block` with the wall held on the union of
    spheres sampled along ``tubes`` and the tubes of its sub-blocks."""
    centers, radii = sphere_samples(all_tubes(block, tubes))
    optimise_block(block, template, centers, radii)


class WallFreed(NamedTuple):
    """What :func:`untangle_block` did: inverted cells and minimum scaled Jacobian before and
    after, and the largest node move (mm)."""

    inverted_before: int
    inverted_after: int
    min_before: float
    min_after: float
    move_mm: float


#: a pass with the wall free that leaves the inverted cells as they were is kept only when
#: it raises the minimum scaled Jacobian by this much
WALL_FREED_MIN_GAIN = 0.01


def untangle_block(block, template, max_move_mm: float, target: float = 0.3,
                   passes: int = 3) -> WallFreed | None:
    """Optimise an optimised block once more with its wall nodes free (not held on the
    tubes), to untangle the cells the wall held inverted or lift the worst ones to
    ``target``; applied in place when it helps and no node moved more than ``max_move_mm``.

    Up to ``passes`` optimisations in a row, while cells stay inverted or the minimum
    scaled Jacobian stays under ``target`` and the pass still helps (each pass starts from
    the last one's nodes: the optimisation stops at a fixed step budget).  The last state
    within the bound is kept when it has fewer inverted cells, or as many and a minimum
    higher by :data:`WALL_FREED_MIN_GAIN`.  Returns what it did, or None (the block is
    unchanged).  A wall node the optimisation held on the surface can leave a corner
    folded by a few hundredths (BraVa BG13records furcation 97: min -0.016; freed, it moves
    0.004 mm; BG0002.CNG furcation 0 at the defaults: 8 cells at -0.014, 0 after one pass
    that moves the wall 0.069 mm, 0.08 radii, min 0.30 after three).
    """
    from vascmesh.mesh.smoothing import corner_scaled_jacobian, optimise_hexahedra

    store, hexes, fixed, _ = block_cells(block, template)
    start = store.points()

    def state(pts):
        worst = corner_scaled_jacobian(pts, hexes).min(axis=1)
        return int((worst <= 0).sum()), -float(worst.min())  # a sort key: smaller is better

    before = state(start)
    if before[0] == 0 and -before[1] >= target:
        return None
    pts, current = start, before  # a pass is kept only when it improves on the last one
    for _ in range(passes):
        new = optimise_hexahedra(pts, hexes, fixed, wall=None)
        reached = state(new)
        if float(np.linalg.norm(new - start, axis=1).max()) > max_move_mm or reached >= current:
            break
        pts, current = new, reached
        if reached[0] == 0 and -reached[1] >= target:
            break
    if not (current[0] < before[0] or (current[0] == before[0] and before[1] - current[1] >= WALL_FREED_MIN_GAIN)):
        return None
    store.write_back(pts)
    return WallFreed(before[0], current[0], -before[1], -current[1], float(np.linalg.norm(pts - start, axis=1).max()))


def all_tubes(block, tubes) -> list:
    """The real tubes and those of every sub-block (virtual group tubes, group tubes)."""
    return list(tubes) + block.all_tubes()


#: hexahedron edges (VTK order)
_HEX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


def relax_skewness(block, template, max_skewness: float, min_quality: float, iterations: int = 8) -> bool:
    """Lower a block's face skewness (checkMesh's) by Laplacian steps of its interior nodes.

    The node optimisation raises the worst scaled Jacobians but does not see skewness: at
    a bifurcation's fold the first cells of a daughter can be well shaped and still have
    faces whose centre sits far from the line between their cells' centres (checkMesh
    fails at 4).  Each step moves the nodes off the wall, the crease and the shared
    sections toward the mean of their edge neighbours (by 1/2, 1/4 or 1/10), and is kept
    only when the largest skewness falls and the minimum scaled Jacobian stays at or
    above ``min(min_quality, its value before)``; stops under ``max_skewness`` or when no
    step helps.  In place; returns whether the block changed.
    """
    from vascmesh.mesh.quality import scaled_jacobian
    from vascmesh.mesh.solver_quality import hex_faces, solver_quality

    store, hexes, fixed, wall = block_cells(block, template, crease_on_wall=True)
    pts = store.points()
    free = ~fixed & ~wall
    if not free.any():
        return False
    pairs = hexes[:, _HEX_EDGES].reshape(-1, 2).astype(np.int64)
    n = np.int64(pts.shape[0])
    keys = np.unique(np.minimum(pairs[:, 0], pairs[:, 1]) * n + np.maximum(pairs[:, 0], pairs[:, 1]))
    edges = np.stack([keys // n, keys % n], axis=1)  # np.unique(axis=0) sorts rows: 30x slower
    degree = np.bincount(edges.ravel(), minlength=pts.shape[0])
    faces = hex_faces(hexes)  # the nodes move, the faces stay paired
    skew = solver_quality(pts, hexes, faces=faces, tets=False).max_skewness
    worst = float(scaled_jacobian(pts, hexes).min())
    floor = min(min_quality, worst)
    changed = False
    for _ in range(iterations):
        if skew < max_skewness:
            break
        neighbours = np.zeros_like(pts)
        for k in range(3):
            neighbours[:, k] = (np.bincount(edges[:, 0], weights=pts[edges[:, 1], k], minlength=pts.shape[0])
                                + np.bincount(edges[:, 1], weights=pts[edges[:, 0], k], minlength=pts.shape[0]))
        step = neighbours / np.maximum(degree, 1)[:, None] - pts
        for w in (0.5, 0.25, 0.1):
            trial = pts.copy()
            trial[free] += w * step[free]
            trial_skew = solver_quality(trial, hexes, faces=faces, tets=False).max_skewness
            # (the scaled Jacobians only of a step that lowers the skewness)
            if trial_skew < skew - 1e-3 and float(scaled_jacobian(trial, hexes).min()) >= floor:
                pts, skew, changed = trial, trial_skew, True
                break
        else:
            break
    if changed:
        store.write_back(pts)
    return changed
