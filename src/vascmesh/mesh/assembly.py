"""Assembly of the whole hexahedral mesh from its parts (:mod:`vascmesh.mesh.parts`).

Every section of the mesh (vessel sections, furcation inlet / outlet sections, the
intermediate sections of the furcation blocks, the folded first sections of each
daughter sweep) is one row of node indices in template order. A vessel shares its
first and last rows with the furcation blocks at its ends, so the mesh is conforming
by construction: no KD-tree merge, no duplicate nodes, no hanging faces. The cells are
then one gather: the hexahedra of a pair of consecutive rows ``(a, b)`` are
``[a[quads], b[quads]]``, and the wall faces ``[a[e0], a[e1], b[e1], b[e0]]`` over the
template's wall edges.  Global node ids, (H, 8) connectivity (int32 while the node
count allows it: half the memory of int64), regions, sections, wall and cap faces are
written once into preallocated arrays.
"""

from __future__ import annotations

import numpy as np

from vascmesh.errors import MeshError
from vascmesh.mesh.hexmesh import HexMesh

#: section pairs gathered at once by the assembly: the side-by-side rows stay in cache
#: (BraVa P1: the gathers 7x faster than in one piece)
ASSEMBLY_CHUNK_PAIRS = 256


def assemble(parts, vessels, keep_parts: bool = True) -> HexMesh:
    """One conforming HexMesh from :class:`~vascmesh.mesh.parts.MeshParts`.

    Parameters
    ----------
    parts : MeshParts (every furcation of the model and every swept vessel).
    vessels : the model's vessels (for the region list: one region per vessel id).
    keep_parts : keep ``parts`` on the mesh (for :func:`vascmesh.mesh.build.remesh`); False
        frees each vessel part's nodes as soon as they are copied (a batch run's peak
        memory: the nodes are held once, not twice).

    Returns
    -------
    HexMesh with ``cell_quality`` (the parts' scaled Jacobians) and ``parts``.

    Raises
    ------
    MeshError : a vessel with fewer than 2 sections.
    """
    template = parts.template
    n_nodes, quads = template.n_nodes, template.quads
    n_q = quads.shape[0]
    n_wall = template.wall_edges.shape[0]
    e0, e1 = template.wall_edges[:, 0], template.wall_edges[:, 1]
    pieces = parts.furcations
    n_furcations = len(pieces)
    regions = [("furcation", fid) for fid in range(n_furcations)] + [("vessel", v.id) for v in vessels]
    swept = list(parts.vessels.values())

    # Sizes: block nodes (their inlet / outlet sections included), then each vessel's own
    # sections (without the end sections it shares with blocks).
    own = []
    for vp in swept:
        n_sections = vp.n_sections
        lo = 1 if vp.upstream is not None else 0
        hi = n_sections - 1 if vp.downstream >= 0 else n_sections
        if n_sections < 2 or hi < lo:
            raise MeshError(f"vessel {vp.vessel} has fewer than 2 sections", [("vessel", vp.vessel)])
        own.append((lo, hi))
    block_offset = np.cumsum([0] + [p.points.shape[0] for p in pieces])
    vessel_offset = block_offset[-1] + np.cumsum([0] + [(hi - lo) * n_nodes for lo, hi in own])
    n_points = int(vessel_offset[-1])
    pair_counts = [sum(rows.shape[0] - 1 for rows in p.sweeps) for p in pieces] + \
                  [vp.n_sections - 1 for vp in swept]
    n_cells = int(sum(pair_counts)) * n_q
    index = np.int32 if n_points < 2**31 - 1 else np.int64

    points = np.empty((n_points, 3))
    hexahedra = np.empty((n_cells, 8), dtype=index)
    cell_region = np.empty(n_cells, dtype=np.int32)
    cell_section = np.empty(n_cells, dtype=np.int32)
    cell_quality = np.empty(n_cells)
    wall = np.empty((int(sum(pair_counts)) * n_wall, 4), dtype=index)
    cursor = {"cell": 0, "wall": 0}
    # The 8 nodes of a cell and the 4 of a wall face as columns of the pair of rows
    # (a, b) side by side: one gather per sweep straight into the output arrays.
    cell_columns = np.concatenate([quads, quads + n_nodes], axis=1)
    wall_columns = np.stack([e0, e1, e1 + n_nodes, e0 + n_nodes], axis=1)

    def emit(rows, region, quality, first_section=0):
        """Cells and wall faces between consecutive rows (S, n_nodes) of global ids."""
        n_pairs = rows.shape[0] - 1
        c, w = cursor["cell"], cursor["wall"]
        cells = hexahedra[c:c + n_pairs * n_q].reshape(n_pairs, n_q, 8)
        faces = wall[w:w + n_pairs * n_wall].reshape(n_pairs, n_wall, 4)
        for k0 in range(0, n_pairs, ASSEMBLY_CHUNK_PAIRS):
            k1 = min(k0 + ASSEMBLY_CHUNK_PAIRS, n_pairs)
            pairs = np.concatenate([rows[k0:k1], rows[k0 + 1:k1 + 1]], axis=1)
            np.take(pairs, cell_columns, axis=1, out=cells[k0:k1])
            np.take(pairs, wall_columns, axis=1, out=faces[k0:k1])
        cell_region[c:c + n_pairs * n_q] = region
        cell_section[c:c + n_pairs * n_q] = np.repeat(np.arange(first_section, first_section + n_pairs,
                                                                dtype=np.int32), n_q)
        cell_quality[c:c + n_pairs * n_q] = quality.reshape(-1)
        cursor["cell"] += n_pairs * n_q
        cursor["wall"] += n_pairs * n_wall

    inlet_ids, outlet_ids = {}, {}
    for fid, piece in enumerate(pieces):
        off = int(block_offset[fid])
        points[off:off + piece.points.shape[0]] = piece.points
        inlet_ids[fid] = (piece.inlet + off).astype(index)
        for j, ids in piece.outlets.items():
            outlet_ids[(fid, j)] = (ids + off).astype(index)
        section = 0
        for rows, quality in zip(piece.sweeps, piece.quality):
            emit((rows + off).astype(index), fid, quality, section)
            section += rows.shape[0] - 1

    inlet_rows, outlet_rows = [], []
    for k, vp in enumerate(swept):
        pts = vp.points
        if pts is None:
            raise MeshError(f"vessel {vp.vessel}: its part was released by an earlier assembly (keep_parts=False)")
        lo, hi = own[k]
        base = int(vessel_offset[k])
        rows = np.empty((pts.shape[0], n_nodes), dtype=index)
        rows[lo:hi] = (base + np.arange((hi - lo) * n_nodes)).reshape(hi - lo, n_nodes)
        points[base:base + (hi - lo) * n_nodes] = pts[lo:hi].reshape(-1, 3)
        if not keep_parts:
            vp.points = None
        if lo == 1:
            rows[0] = outlet_ids[vp.upstream]
        else:
            inlet_rows.append(rows[0].copy())
        if hi < pts.shape[0]:
            rows[-1] = inlet_ids[vp.downstream][template.turn(-int(vp.quarters))]
        else:
            outlet_rows.append(rows[-1].copy())
        emit(rows, n_furcations + vp.vessel, vp.quality)

    patch_names = ["wall"]
    faces = [wall]
    patch = [np.zeros(wall.shape[0], dtype=np.int32)]
    for prefix, caps, flip in (("inlet", inlet_rows, True), ("outlet", outlet_rows, False)):
        for k, row in enumerate(caps):
            patch_names.append(f"{prefix}_{k}")
            # inlet caps face upstream: the template quads reversed
            faces.append(row[quads][:, ::-1] if flip else row[quads])
            patch.append(np.full(n_q, len(patch_names) - 1, dtype=np.int32))
    return HexMesh(points=points, hexahedra=hexahedra, cell_region=cell_region, cell_section=cell_section,
                   regions=regions, boundary_faces=np.concatenate(faces), boundary_patch=np.concatenate(patch),
                   patch_names=patch_names, cell_quality=cell_quality, parts=parts if keep_parts else None)
