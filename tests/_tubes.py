"""A straight O-grid tube HexMesh built with numpy alone, independent of ``vascmesh.mesh``:
a known geometry (exact polygonal volume, exact Poiseuille solution) for testing the
quality, deformation and export code on cells the mesher did not make."""

from __future__ import annotations

import numpy as np

from vascmesh.mesh.hexmesh import HexMesh


def ogrid_section(radius_mm: float, n_circ: int, n_rings: int, core_fraction: float = 0.55,
                  wall_ratio: float = 1.0):
    """2-D O-grid of a disc: nodes (n, 2), quads (q, 4) counter-clockwise, and the
    wall node indices (n_circ,) in counter-clockwise order.

    The core is an (m x m) square, m = n_circ / 4, whose nodes lie at
    ``a tan(phi)`` so its rim nodes sit at the same polar angles as the uniform
    wall nodes; ``n_rings`` rings join the core rim to the circle (geometric
    growth ``wall_ratio`` of the ring thickness towards the core).
    """
    if n_circ % 4:
        raise ValueError("n_circ must be a multiple of 4")
    m = n_circ // 4
    half = core_fraction * radius_mm / np.sqrt(2.0)  # core corner at core_fraction * R
    t = np.tan(np.linspace(-np.pi / 4, np.pi / 4, m + 1))
    cx, cy = np.meshgrid(t, t, indexing="ij")
    core = half * np.stack([cx.ravel(), cy.ravel()], axis=1)
    cid = np.arange((m + 1) ** 2).reshape(m + 1, m + 1)  # cid[i, k]: x index i, y index k
    quads = [np.stack([cid[:-1, :-1], cid[1:, :-1], cid[1:, 1:], cid[:-1, 1:]], -1).reshape(-1, 4)]
    # Core rim counter-clockwise, starting at angle -45 degrees (the corner (+,-)).
    rim = np.concatenate([cid[m, :-1], cid[::-1, m][:-1], cid[0, ::-1][:-1], cid[:, 0][:-1]])
    angles = np.arctan2(core[rim, 1], core[rim, 0])
    wall_xy = radius_mm * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    steps = wall_ratio ** np.arange(n_rings)[::-1]
    levels = np.cumsum(steps) / steps.sum()  # 0 < s <= 1, last ring on the wall
    nodes = [core]
    previous = rim
    for s in levels:
        ring_xy = (1.0 - s) * core[rim] + s * wall_xy
        ids = sum(len(n) for n in nodes) + np.arange(n_circ)
        nodes.append(ring_xy)
        nxt = np.roll(np.arange(n_circ), -1)
        quads.append(np.stack([previous, ids, ids[nxt], previous[nxt]], axis=1))
        previous = ids
    return np.concatenate(nodes), np.concatenate(quads), previous


def tube_mesh(radius_mm: float = 1.25, length_mm: float = 20.0, n_circ: int = 16, n_rings: int = 3,
              n_axial: int = 10, wall_ratio: float = 1.0, axis=(0.0, 0.0, 1.0),
              label_dtype=np.int64) -> HexMesh:
    """A straight O-grid tube along ``axis`` from the origin: patches wall, inlet_0, outlet_0
    (connectivity in ``label_dtype``)."""
    xy, quads, wall = ogrid_section(radius_mm, n_circ, n_rings, wall_ratio=wall_ratio)
    n2 = xy.shape[0]
    z = np.linspace(0.0, length_mm, n_axial + 1)
    local = np.concatenate([np.tile(xy, (n_axial + 1, 1)), np.repeat(z, n2)[:, None]], axis=1)
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    # A right-handed frame (e1, e2, axis) keeps the cells right-handed.
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    points = local @ np.stack([e1, e2, axis])
    quads = quads.astype(label_dtype)
    wall = wall.astype(label_dtype)
    layer = (np.arange(n_axial)[:, None, None] * n2).astype(label_dtype)
    hexes = np.empty((n_axial, quads.shape[0], 8), dtype=label_dtype)
    hexes[:, :, :4] = quads[None] + layer
    hexes[:, :, 4:] = hexes[:, :, :4] + label_dtype(n2)
    hexes = hexes.reshape(-1, 8)
    nxt = np.roll(np.arange(wall.size), -1)
    wall_quads = np.stack([wall, wall[nxt], wall[nxt] + n2, wall + n2], axis=1)
    wall_faces = (wall_quads[None] + layer).reshape(-1, 4)
    inlet = quads[:, ::-1]
    outlet = quads + n_axial * n2
    boundary = np.concatenate([wall_faces, inlet, outlet])
    patch = np.concatenate([np.zeros(len(wall_faces), np.int8), np.ones(len(quads), np.int8),
                            np.full(len(quads), 2, np.int8)])
    n_cells = hexes.shape[0]
    return HexMesh(points=points, hexahedra=hexes, cell_region=np.zeros(n_cells, np.int32),
                   cell_section=np.repeat(np.arange(n_axial, dtype=np.int32), quads.shape[0]),
                   regions=[("vessel", 0)], boundary_faces=boundary, boundary_patch=patch,
                   patch_names=["wall", "inlet_0", "outlet_0"])
