"""Pre-processing of a lumen surface before ROSA (Shi, Guo et al., section II-A, Table I).

Steps, all vectorised:

1. merge duplicate vertices closer than ``epsilon`` (STL stores every facet's
   vertices separately; quads with duplicated vertices also occur);
2. drop degenerate and repeated triangles left by the merge;
3. keep the largest connected piece;
4. make the winding consistent (real files mix inward and outward caps), then
   orient it outward (positive enclosed volume) and average the face normals
   onto the merged vertices (area weighted);
5. remove end-cap centre points: vertices whose incident facets all have the
   same normal and that are shared by many facets (the centre of a fan cap);
   their fan is removed, which turns the cap into an open end;
6. find the boundary loops (open ends) and refuse holes in the wall.

The result records a Table-I-style report: vertices in, merged duplicates, cap
centres removed, vertices after.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from vascmesh.errors import ExtractionError
from vascmesh.extract._unique import unique


@dataclass(eq=False)
class PreparedSurface:
    """A cleaned, consistently oriented, outward-wound triangle surface.

    Attributes
    ----------
    points : (V, 3) float64, mm.
    faces : (F, 3) int64, outward winding.
    normals : (V, 3) unit outward vertex normals (area-weighted face normals).
    face_normals : (F, 3) unit outward face normals.
    edges : (M, 2) unique undirected mesh edges (sorted pairs).
    boundary_loops : list of (k,) arrays, the ordered vertices of each open end.
    diagonal_mm : bounding-box diagonal L.
    report : dict, the pre-processing report (Table I of Shi, Guo et al.).
    """

    points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    face_normals: np.ndarray
    edges: np.ndarray
    boundary_loops: list
    diagonal_mm: float
    report: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


def _face_normals(points, faces):
    cross = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    area2 = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    return cross, area2


def merge_duplicates(points: np.ndarray, faces: np.ndarray, epsilon: float):
    """Merge vertices closer than ``epsilon`` (mm); returns points, faces, number merged."""
    pairs = cKDTree(points).query_pairs(epsilon, output_type="ndarray")
    n = points.shape[0]
    if pairs.shape[0] == 0:
        return points, faces, 0
    graph = sparse.coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_groups, label = csgraph.connected_components(graph, directed=False)
    counts = np.bincount(label, minlength=n_groups).astype(np.float64)
    merged = np.stack([np.bincount(label, weights=points[:, k], minlength=n_groups) for k in range(3)], axis=1)
    return merged / counts[:, None], label[faces], n - n_groups


def unique_edges(faces: np.ndarray, n_points: int) -> np.ndarray:
    """(M, 2) unique undirected edges of the triangles, sorted pairs in lexicographic order.

    Through 1-D keys ``lo * n + hi`` (``np.unique(axis=0)`` sorts rows: ~10x slower, 2 s of a
    190 k-vertex surface's pre-processing).
    """
    a = faces.reshape(-1)
    b = faces[:, [1, 2, 0]].reshape(-1)
    key = unique(np.minimum(a, b).astype(np.int64) * n_points + np.maximum(a, b))
    return np.stack([key // n_points, key % n_points], axis=1)


def _clean_faces(faces):
    """Drop triangles with a repeated vertex and repeated triangles (any winding)."""
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok]
    tri = np.sort(faces, axis=1).astype(np.int64)
    n = int(tri.max()) + 1 if tri.size else 1
    if n < 2**21:  # one int64 key per triangle (n^3 < 2^63)
        _, first = np.unique((tri[:, 0] * n + tri[:, 1]) * n + tri[:, 2], return_index=True)
    else:
        _, first = np.unique(tri, axis=0, return_index=True)
    return faces[np.sort(first)], int((~ok).sum()), int(ok.sum() - first.shape[0])


def _edge_table(faces, n_points):
    """Directed half-edges of every face, their undirected edge id and the face."""
    a = faces.reshape(-1)
    b = faces[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * n_points + hi
    edge_keys, edge_id = np.unique(key, return_inverse=True)
    edges = np.stack([edge_keys // n_points, edge_keys % n_points], axis=1)
    face_of = np.repeat(np.arange(faces.shape[0]), 3)
    forward = a < b
    return edges, edge_id, face_of, forward


def make_winding_consistent(faces: np.ndarray, n_points: int):
    """Flip triangles so that every manifold edge is traversed in opposite directions.

    The face adjacency graph (across edges shared by exactly two faces) is walked
    breadth-first; the flip parity of a face is the XOR of the "inconsistent"
    flags along its BFS-tree path to the root, accumulated by pointer jumping.

    Returns the new faces, the number flipped and the number of non-manifold edges.
    """
    edges, edge_id, face_of, forward = _edge_table(faces, n_points)
    count = np.bincount(edge_id, minlength=edges.shape[0])
    order = np.argsort(edge_id, kind="stable")
    sorted_edge = edge_id[order]
    starts = np.searchsorted(sorted_edge, np.arange(edges.shape[0]))
    manifold = np.flatnonzero(count == 2)
    h1, h2 = order[starts[manifold]], order[starts[manifold] + 1]
    f1, f2 = face_of[h1], face_of[h2]
    inconsistent = (forward[h1] == forward[h2]).astype(np.int8)
    n_faces = faces.shape[0]
    adjacency = sparse.coo_matrix((inconsistent.astype(np.float64) + 1.0, (f1, f2)), shape=(n_faces, n_faces)).tocsr()
    adjacency = adjacency + adjacency.T
    n_comp, comp = csgraph.connected_components(adjacency, directed=False)
    roots = np.unique(comp, return_index=True)[1]
    # One BFS for all pieces: a virtual node joined to the first face of each piece.
    link = sparse.coo_matrix((np.ones(roots.shape[0]), (np.full(roots.shape[0], n_faces), roots)),
                             shape=(n_faces + 1, n_faces + 1))
    extended = sparse.bmat([[adjacency, None], [None, sparse.csr_matrix((1, 1))]]).tocsr() + link + link.T
    _, pred = csgraph.breadth_first_order(extended, n_faces, directed=False, return_predecessors=True)
    pred = pred[:n_faces]
    is_root = (pred < 0) | (pred == n_faces)
    parent = np.where(is_root, np.arange(n_faces), pred)
    rel = np.zeros(n_faces, dtype=np.int8)
    child = np.flatnonzero(~is_root)
    rel[child] = (np.asarray(adjacency[child, parent[child]]).ravel() - 1.0).round().astype(np.int8)
    parity = rel.copy()
    jump = parent.copy()
    for _ in range(int(np.ceil(np.log2(max(n_faces, 2)))) + 1):
        parity = parity ^ parity[jump]
        jump = jump[jump]
    # parity now holds the XOR along the path to the root (the root's own rel is 0)
    flip = parity.astype(bool)
    out = faces.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out, int(flip.sum()), int((count > 2).sum()), comp


def boundary_loops(faces: np.ndarray, n_points: int) -> list[np.ndarray]:
    """The open ends: closed loops of boundary edges (edges of one face), each ordered."""
    a = faces.reshape(-1)
    b = faces[:, [1, 2, 0]].reshape(-1)
    key = np.minimum(a, b) * n_points + np.maximum(a, b)
    uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    boundary = cnt[inv] == 1
    if not boundary.any():
        return []
    src, dst = a[boundary], b[boundary]
    graph = sparse.coo_matrix((np.ones(src.shape[0]), (src, dst)), shape=(n_points, n_points))
    n_comp, label = csgraph.connected_components(graph, directed=False)
    loops = []
    on = unique(np.concatenate([src, dst]))
    for c in np.unique(label[on]).tolist():  # one per open end
        verts = on[label[on] == c]
        start = int(verts[0])
        order = csgraph.depth_first_order(graph, start, directed=False, return_predecessors=False)
        loops.append(np.asarray(order, dtype=np.int64))
    return loops


def _flat_cap_faces(points, faces, unit_normals, cap_centre, angle_deg):
    """The faces of each flat cap: the fan of a cap centre grown across coplanar neighbours.

    Removing only the fan would leave a small hole inside a cap made of several
    rings; removing the whole planar region turns the cap into a clean open end.
    """
    n_points = int(faces.max()) + 1
    edges, edge_id, face_of, _ = _edge_table(faces, n_points)
    order = np.argsort(edge_id, kind="stable")
    count = np.bincount(edge_id, minlength=edges.shape[0])
    starts = np.searchsorted(edge_id[order], np.arange(edges.shape[0]))
    manifold = np.flatnonzero(count == 2)
    f1, f2 = face_of[order[starts[manifold]]], face_of[order[starts[manifold] + 1]]
    n_faces = faces.shape[0]
    removed = np.zeros(n_faces, dtype=bool)
    corner_faces = np.repeat(np.arange(n_faces), 3)
    for centre in np.flatnonzero(cap_centre).tolist():  # one per cap: a handful
        fan = corner_faces[faces.reshape(-1) == centre]
        cap_normal = unit_normals[fan].mean(axis=0)
        cap_normal /= np.linalg.norm(cap_normal)
        flat = unit_normals @ cap_normal > np.cos(np.radians(angle_deg))
        both = flat[f1] & flat[f2]
        graph = sparse.coo_matrix((np.ones(int(both.sum())), (f1[both], f2[both])), shape=(n_faces, n_faces))
        _, label = csgraph.connected_components(graph, directed=False)
        region = np.isin(label, np.unique(label[fan])) & flat
        # A cap is a disc; a flat strip (a fan of slivers along a straight wall) is not.
        spread = np.linalg.svd(points[faces[region].reshape(-1)] - points[centre], compute_uv=False)
        if spread.shape[0] >= 2 and spread[1] > 0.5 * spread[0]:
            removed |= region
    return removed


def preprocess(surface, epsilon_rel: float = 1e-6, cap_angle_deg: float = 3.0, cap_valence: int = 16,
               hole_tolerance: float = 0.6) -> PreparedSurface:
    """Clean a surface for ROSA and report what was done.

    Parameters
    ----------
    surface : :class:`vascmesh.io.surface.Surface`.
    epsilon_rel : duplicate-vertex distance, relative to the bounding-box diagonal.
    cap_angle_deg : a vertex whose incident facet normals all lie within this angle
        of their mean is flat; if also shared by ``cap_valence`` facets or more it
        is an end-cap centre point and is removed with its fan.
    hole_tolerance : a boundary loop whose adjacent facets' normals are, on average,
        more aligned than this with the loop's own plane normal lies *in* the wall
        (a hole), not across the vessel (an open end).

    Returns
    -------
    PreparedSurface

    Raises
    ------
    ExtractionError : fewer than 4 triangles, a non-manifold surface, or a hole in the wall.
    """
    points, faces = surface.points, surface.faces
    where = surface.path or "<surface>"
    vertices_in = int(points.shape[0])
    if faces.shape[0] < 4:
        raise ExtractionError(f"{where}: {faces.shape[0]} triangle(s): a vessel surface needs a tube of triangles")
    diagonal = float(np.linalg.norm(np.ptp(points, axis=0)))
    if not diagonal > 0:
        raise ExtractionError(f"{where}: all vertices coincide")
    points, faces, n_merged = merge_duplicates(points, faces, epsilon_rel * diagonal)
    faces, n_degenerate, n_repeated = _clean_faces(faces)
    warnings = []
    _, area2 = _face_normals(points, faces)
    faces = faces[area2 > 1e-12 * diagonal**2]
    if faces.shape[0] < 4:
        raise ExtractionError(f"{where}: fewer than 4 non-degenerate triangles")

    faces, n_flipped, n_nonmanifold, comp = make_winding_consistent(faces, points.shape[0])
    n_edges_total = unique_edges(faces, points.shape[0]).shape[0]
    if n_nonmanifold > max(2, 0.01 * n_edges_total):
        raise ExtractionError(f"{where}: non-manifold surface: {n_nonmanifold} edges are shared by more than "
                              f"two triangles (of {n_edges_total}); repair the mesh first")
    _, area2 = _face_normals(points, faces)
    piece_area = np.bincount(comp, weights=area2)
    if piece_area.shape[0] > 1:
        keep = comp == int(np.argmax(piece_area))
        warnings.append(f"kept the largest of {piece_area.shape[0]} disconnected pieces "
                        f"({int((~keep).sum())} triangles dropped)")
        faces = faces[keep]

    # Outward: positive signed volume of the surface (closed) or of its cone to the centroid (open).
    centre = points[unique(faces)].mean(axis=0)
    p0, p1, p2 = (points[faces[:, k]] - centre for k in range(3))
    if np.einsum("ij,ij->i", p0, np.cross(p1, p2)).sum() < 0:
        faces = faces[:, [0, 2, 1]]

    # End-cap centre points: a fan of coplanar facets around a much-shared vertex.
    cross, area2 = _face_normals(points, faces)
    unit = cross / np.maximum(area2, 1e-300)[:, None]
    n_points = points.shape[0]
    corner = faces.reshape(-1)
    corner_face = np.repeat(np.arange(faces.shape[0]), 3)
    valence = np.bincount(corner, minlength=n_points)
    mean_n = np.stack([np.bincount(corner, weights=unit[corner_face, k], minlength=n_points) for k in range(3)], 1)
    mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1), 1e-300)[:, None]
    cos_dev = np.einsum("ij,ij->i", unit[corner_face], mean_n[corner])
    min_cos = np.full(n_points, 1.0)
    np.minimum.at(min_cos, corner, cos_dev)
    on_boundary = np.zeros(n_points, dtype=bool)
    file_loops = boundary_loops(faces, n_points)
    for loop in file_loops:
        on_boundary[loop] = True
    cap_centre = (valence >= cap_valence) & (min_cos >= np.cos(np.radians(cap_angle_deg))) & ~on_boundary
    n_caps = 0
    if cap_centre.any():
        cap_faces = _flat_cap_faces(points, faces, unit, cap_centre, cap_angle_deg)
        n_caps = int((cap_centre & np.isin(np.arange(n_points), faces[cap_faces])).sum())
        faces = faces[~cap_faces]

    used = unique(faces)
    old_to_new = np.full(n_points, -1, dtype=np.int64)
    old_to_new[used] = np.arange(used.shape[0])
    points = points[used]
    faces = old_to_new[faces]

    cross, area2 = _face_normals(points, faces)
    face_normals = cross / np.maximum(area2, 1e-300)[:, None]
    corner = faces.reshape(-1)
    normals = np.stack([np.bincount(corner, weights=np.repeat(cross[:, k], 3), minlength=points.shape[0])
                        for k in range(3)], 1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]

    loops = boundary_loops(faces, points.shape[0])
    _check_holes(where, points, faces, face_normals, loops, hole_tolerance)
    edges = unique_edges(faces, points.shape[0])
    report = {
        "vertices_in": vertices_in,
        "duplicates_merged": int(n_merged),
        "degenerate_faces_removed": int(n_degenerate + n_repeated),
        "faces_flipped": int(n_flipped),
        "non_manifold_edges": int(n_nonmanifold),
        "cap_centres_removed": n_caps,
        "vertices_after_preprocessing": int(points.shape[0]),
        "faces": int(faces.shape[0]),
        "open_ends_in_file": len(file_loops),
        "open_ends": len(loops),
    }
    return PreparedSurface(points, faces, normals, face_normals, edges, loops, diagonal, report, warnings)


def subdivide(points: np.ndarray, faces: np.ndarray, edges: np.ndarray):
    """Linear 1-to-4 subdivision: a vertex at every edge's midpoint, four triangles per triangle.

    The surface is unchanged (flat facets), only sampled finer, so its mesh-graph geodesics are
    closer to the true ones and its iso-contours can be spaced closer than a coarse edge.  The
    original vertices keep their indices (the midpoints follow them), so boundary loops and any
    per-vertex label of the original surface still apply.

    Returns points (V + M, 3), faces (4F, 3), unique sorted edges.
    """
    n = points.shape[0]
    key = edges[:, 0] * n + edges[:, 1]
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]

    def mid(u, v):
        return n + np.searchsorted(key, np.minimum(u, v) * n + np.maximum(u, v))

    ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
    new_points = np.concatenate([points, 0.5 * (points[edges[:, 0]] + points[edges[:, 1]])])
    new_faces = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1),
                                np.stack([ab, bc, ca], 1)])
    return new_points, new_faces, unique_edges(new_faces, new_points.shape[0])


def _check_holes(where, points, faces, face_normals, loops, tolerance):
    """Refuse boundary loops that lie in the wall: an open end cuts across the vessel."""
    if not loops:
        return
    n = points.shape[0]
    for loop in loops:
        ring = points[loop]
        centred = ring - ring.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        plane_normal = vt[2]
        on_loop = np.zeros(n, dtype=bool)
        on_loop[loop] = True
        touching = on_loop[faces].any(axis=1)
        alignment = float(np.abs(face_normals[touching] @ plane_normal).mean())
        if len(loop) < 3 or alignment > tolerance:
            c = ring.mean(axis=0)
            raise ExtractionError(
                f"{where}: the surface has a hole in its wall near ({c[0]:.3g}, {c[1]:.3g}, {c[2]:.3g}) mm "
                f"({len(loop)} boundary edges): an open end must cut across the vessel; close the hole first")
