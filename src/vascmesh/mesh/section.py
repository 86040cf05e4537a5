"""The O-grid cross-section template: a unit disk meshed with quads.

Layout (DESIGN.md section 4): ``nodes`` (N, a multiple of 8) nodes on the wall
circle, rings of quads from the wall inward (a wall ring, then a middle ring) and a
core of (N/4) x (N/4) quads whose boundary carries the same N nodes as each ring.
Wall node k sits at the angle 2 pi k / N; node 0 is the middle of the core's +x side,
so the template is symmetric under the quarter turn and under the mirror y -> -y.
Those symmetries are what the sweeps use: a quarter turn relabels a section
without moving it (twist absorption), the mirror folds one half of a section onto
the separation surface of a furcation.

Every section of the mesh is this template placed in 3-D as
``center + radius * (x * e1 + y * e2)`` with ``e1 x e2`` the downstream normal; the
quads are counter-clockwise about +z, so a hexahedron made of a quad and the same
quad one section downstream is right-handed (VTK order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vascmesh.errors import MeshError


@dataclass(eq=False)
class SectionTemplate:
    """An O-grid on the unit disk.

    Attributes
    ----------
    nodes : N, nodes on the wall circle.
    xy : (n_nodes, 2) node coordinates (unit radius).
    quads : (n_quads, 4) node indices, counter-clockwise about +z.
    wall : (N,) the wall nodes, ``wall[k]`` at angle 2 pi k / N.
    wall_edges : (N, 2) wall edges ``(wall[k], wall[k+1])``, counter-clockwise.
    wall_quads : (N,) the quad each wall edge bounds (the cell column under the wall face).
    center : index of the node at the origin.
    mirror : (n_nodes,) node index of the mirror image (x, -y) of each node.
    quarter_turn : (n_nodes,) node index of the image of each node under the
        counter-clockwise rotation by 90 degrees.
    level : (n_nodes,) radial level of each node: 0 inside the core (and on its
        boundary), 1..counts[1] in the middle ring, up to counts[0]+counts[1] at the wall.
    """

    nodes: int
    xy: np.ndarray
    quads: np.ndarray
    wall: np.ndarray
    wall_edges: np.ndarray
    wall_quads: np.ndarray
    center: int
    mirror: np.ndarray
    quarter_turn: np.ndarray
    level: np.ndarray

    @property
    def n_nodes(self) -> int:
        return int(self.xy.shape[0])

    @property
    def n_quads(self) -> int:
        return int(self.quads.shape[0])

    def turn(self, quarters: int) -> np.ndarray:
        """Node permutation of a rotation by ``quarters`` x 90 degrees counter-clockwise."""
        perm = np.arange(self.n_nodes)
        for _ in range(int(quarters) % 4):
            perm = self.quarter_turn[perm]
        return perm


def swept_hexahedra(rows: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """The hexahedra between consecutive sections of a sweep.

    Parameters
    ----------
    rows : (S, n) node ids, one row per section (the template's node order).
    quads : (Q, 4) the template's quads.

    Returns
    -------
    ((S - 1) * Q, 8) node ids, VTK order (right-handed: see the module docstring).
    """
    rows = np.asarray(rows)
    return np.concatenate([rows[:-1][:, quads], rows[1:][:, quads]], axis=2).reshape(-1, 8)


def _edge_quads(quads: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(E,) the quad holding each edge (a, b) of ``edges`` (boundary edges: exactly one)."""
    side = np.stack([quads, np.roll(quads, -1, axis=1)], axis=2).reshape(-1, 2)  # (4Q, 2) quad edges
    side = np.sort(side, axis=1)
    owner = np.repeat(np.arange(quads.shape[0]), 4)
    key = side[:, 0] * (int(quads.max()) + 1) + side[:, 1]
    order = np.argsort(key)
    wanted = np.sort(edges, axis=1)
    at = np.searchsorted(key[order], wanted[:, 0] * (int(quads.max()) + 1) + wanted[:, 1])
    return owner[order[at]]


def _match(xy: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Index of the node of ``xy`` at each point of ``image`` (the template is symmetric)."""
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(xy).query(image)
    if dist.max() > 1e-9:
        raise MeshError("section template is not symmetric (internal error)")
    return idx


def quad_scaled_jacobian(xy: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Planar scaled Jacobian of quads: the minimum over the 4 corners of the sine of the
    corner angle (signed), i.e. the scaled Jacobian of the prism they extrude to.

    Parameters
    ----------
    xy : (n, 2) coordinates. quads : (q, 4) counter-clockwise node indices.

    Returns
    -------
    (q,) values in [-1, 1].
    """
    p = xy[quads]
    a = np.roll(p, -1, axis=1) - p
    b = np.roll(p, 1, axis=1) - p
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return (cross / (np.linalg.norm(a, axis=2) * np.linalg.norm(b, axis=2))).min(axis=1)


def ogrid_template(nodes: int = 48, layers=(0.2, 0.4, 0.4), counts=(4, 4),
                   grading: float | None = None, core_bulge: float = 0.35) -> SectionTemplate:
    """Build the O-grid cross-section template.

    Parameters
    ----------
    nodes : number of nodes on the wall circle, a multiple of 8 (>= 8).
    layers : radial fractions of the radius (wall ring, middle ring, core), summing
        to 1: with (0.2, 0.4, 0.4) the wall ring spans radii 0.8-1.0, the middle ring
        reaches in to the core, whose boundary lies at about 0.4 of the radius.
    counts : number of cell layers in the (wall ring, middle ring).
    grading : ratio between the thicknesses of consecutive wall-ring cells going
        toward the wall (geometric growth; < 1 makes the cells at the wall thinner,
        a boundary-layer mesh for wall shear stress). None means uniform.
    core_bulge : how far the core boundary bulges from the square toward the
        circle (0 square, 1 circle); 0.35 maximises the template's minimum quality
        at the defaults.

    Returns
    -------
    SectionTemplate

    Raises
    ------
    MeshError : invalid parameters (nodes not a multiple of 8, layers not positive
        or not summing to 1, counts < 1, grading <= 0).
    """
    nodes = int(nodes)
    if nodes < 8 or nodes % 8:
        raise MeshError(f"nodes must be a positive multiple of 8, got {nodes}")
    layers = tuple(float(v) for v in layers)
    if len(layers) != 3 or min(layers) <= 0 or abs(sum(layers) - 1.0) > 1e-6:
        raise MeshError(f"layers must be 3 positive fractions summing to 1, got {layers}")
    counts = tuple(int(c) for c in counts)
    if len(counts) != 2 or min(counts) < 1:
        raise MeshError(f"counts must be 2 integers >= 1 (wall ring, middle ring), got {counts}")
    if grading is not None and grading <= 0:
        raise MeshError(f"grading must be > 0, got {grading}")

    m = nodes // 4  # core quads per side
    half = m // 2
    # Core boundary: perimeter of the square with corners on the unit circle,
    # walked counter-clockwise from the middle of the +x side (angle 0), blended
    # toward the circle through the wall node at the same index.
    k = np.arange(nodes)
    theta = 2 * np.pi * k / nodes
    side = ((k + half) // m) % 4  # 0: +x side, 1: +y, 2: -x, 3: -y
    pos = ((k + half) % m) / m * 2 - 1  # -1 .. 1 along the side
    s = 1 / np.sqrt(2)
    sq = np.empty((nodes, 2))
    sq[side == 0] = np.c_[np.full((side == 0).sum(), s), s * pos[side == 0]]
    sq[side == 1] = np.c_[-s * pos[side == 1], np.full((side == 1).sum(), s)]
    sq[side == 2] = np.c_[np.full((side == 2).sum(), -s), -s * pos[side == 2]]
    sq[side == 3] = np.c_[s * pos[side == 3], np.full((side == 3).sum(), -s)]
    circle = np.c_[np.cos(theta), np.sin(theta)]
    core_radius = layers[2]
    core_boundary = core_radius * ((1 - core_bulge) * sq + core_bulge * circle)

    # Core grid node (i, j) for i, j in 0..m; perimeter index of each boundary node.
    ii, jj = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="xy")
    ii, jj = ii.ravel(), jj.ravel()  # node id = i + j * (m + 1)
    perim = np.empty(nodes, dtype=np.int64)  # perimeter index -> core node id
    for kk in range(nodes):  # N small: the template is built once per mesh
        sd, p = side[kk], (kk + half) % m
        if sd == 0:
            i, j = m, p
        elif sd == 1:
            i, j = m - p, m
        elif sd == 2:
            i, j = 0, m - p
        else:
            i, j = p, 0
        perim[kk] = i + j * (m + 1)
    # Transfinite (Coons) interpolation of the core from its four sides.
    bottom = np.empty((m + 1, 2)); top = np.empty((m + 1, 2))
    left = np.empty((m + 1, 2)); right = np.empty((m + 1, 2))
    xy_boundary = {int(perim[kk]): core_boundary[kk] for kk in range(nodes)}
    for t in range(m + 1):
        bottom[t] = xy_boundary[t + 0 * (m + 1)]
        top[t] = xy_boundary[t + m * (m + 1)]
        left[t] = xy_boundary[0 + t * (m + 1)]
        right[t] = xy_boundary[m + t * (m + 1)]
    u = (ii / m)[:, None]
    v = (jj / m)[:, None]
    core_xy = ((1 - v) * bottom[ii] + v * top[ii] + (1 - u) * left[jj] + u * right[jj]
               - ((1 - u) * (1 - v) * bottom[0] + u * (1 - v) * bottom[m]
                  + (1 - u) * v * top[0] + u * v * top[m]))
    n_core = (m + 1) ** 2

    # Ring levels: 0 = core boundary, counts[1] = middle/wall-ring interface (circle of
    # radius 1 - layers[0]), counts[0] + counts[1] = wall.
    n_mid, n_wall = counts[1], counts[0]
    inner_circle = (1 - layers[0]) * circle
    levels_xy = [core_boundary]
    for l in range(1, n_mid + 1):
        f = l / n_mid
        levels_xy.append((1 - f) * core_boundary + f * inner_circle)
    if grading is None or abs(grading - 1) < 1e-12:
        thick = np.ones(n_wall)
    else:
        thick = grading ** np.arange(n_wall)
    edges = np.concatenate([[0], np.cumsum(thick)]) / thick.sum()
    for l in range(1, n_wall + 1):
        rho = (1 - layers[0]) + layers[0] * edges[l]
        levels_xy.append(rho * circle)
    ring_xy = np.concatenate(levels_xy[1:], axis=0)
    xy = np.concatenate([core_xy, ring_xy], axis=0)
    n_levels = n_mid + n_wall

    def ring_ids(l: int) -> np.ndarray:
        return perim if l == 0 else n_core + (l - 1) * nodes + k

    # Quads, counter-clockwise about +z.
    a = (ii + jj * (m + 1)).reshape(m + 1, m + 1)
    core_quads = np.stack([a[:-1, :-1], a[:-1, 1:], a[1:, 1:], a[1:, :-1]], axis=-1).reshape(-1, 4)
    ring_quads = []
    for l in range(n_levels):
        inner, outer = ring_ids(l), ring_ids(l + 1)
        ring_quads.append(np.stack([inner, outer, np.roll(outer, -1), np.roll(inner, -1)], axis=1))
    quads = np.concatenate([core_quads] + ring_quads, axis=0).astype(np.int64)
    # Orientation check (and fix) by the signed area.
    p = xy[quads]
    area = 0.5 * np.sum(p[:, :, 0] * np.roll(p[:, :, 1], -1, 1) - np.roll(p[:, :, 0], -1, 1) * p[:, :, 1], axis=1)
    quads[area < 0] = quads[area < 0][:, ::-1]

    wall = ring_ids(n_levels).astype(np.int64)
    level = np.zeros(xy.shape[0], dtype=np.int64)
    for l in range(1, n_levels + 1):
        level[ring_ids(l)] = l
    center = int(np.argmin(np.linalg.norm(xy, axis=1)))
    mirror = _match(xy, xy * np.array([1.0, -1.0]))
    quarter = _match(xy, np.c_[-xy[:, 1], xy[:, 0]])
    wall_edges = np.stack([wall, np.roll(wall, -1)], axis=1)
    template = SectionTemplate(nodes=nodes, xy=xy, quads=quads, wall=wall, wall_edges=wall_edges,
                               wall_quads=_edge_quads(quads, wall_edges),
                               center=center, mirror=mirror, quarter_turn=quarter, level=level)
    if quad_scaled_jacobian(xy, quads).min() <= 0:
        raise MeshError(f"O-grid template with layers={layers}, counts={counts}, grading={grading} "
                        "has inverted quads")
    return template
