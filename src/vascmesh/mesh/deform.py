"""Deform a HexMesh onto a target lumen surface (e.g. a segmentation's STL / VTP / VTK).

Algorithm
---------
1. The wall nodes are the nodes of the ``wall`` patch. Each one gets a ray from
   its section centre: the wall quads are classified by the (region, section) of
   the hexahedron they bound; an edge between two wall quads of different
   sections (or on a cap) is circumferential, and the circumferential edges form
   the section rings. A ring that is a simple cycle gives its centroid as the
   section centre and ``wall node - centre`` as the radial ray. Where no clean
   ring exists (e.g. at a furcation apex) the ray is the mean outward normal of
   the adjacent wall quads, and the local radius is the nearest ring's.
2. Each ray (both ways) is intersected with the target triangles (vectorised
   Moller-Trumbore on the candidate triangles found with a k-d tree); the wall
   node moves to the nearest intersection when it is within ``max_distance_mm``,
   otherwise it stays where it is.
3. Every other node (interior, caps) moves by a blend of the displacements of
   its nearest wall nodes, each scaled by how far along that wall node's ray the
   node lies (0 at the centre, 1 at the wall): a uniform dilation of a section is
   reproduced exactly, so cell shapes are kept.
4. If a cell that was valid becomes inverted, the displacement of its nodes is
   halved (up to 8 times, then removed), so the deformation never creates an
   invalid cell.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vascmesh.errors import MeshError, ReadError


@dataclass(eq=False)
class DeformReport:
    """What :func:`deform_to_surface` did.

    Attributes
    ----------
    n_wall_nodes : wall nodes of the mesh.
    n_moved : wall nodes moved onto the target.
    n_out_of_range : wall nodes left in place: no target within ``max_distance_mm`` along their ray.
    n_interior_moved : other nodes moved by the blending.
    n_backed_off : nodes whose displacement was reduced to keep every cell valid.
    max_displacement_mm, mean_displacement_mm : over the moved wall nodes.
    quality_before, quality : QualityReport of the mesh before and after.
    """

    n_wall_nodes: int
    n_moved: int
    n_out_of_range: int
    n_interior_moved: int
    n_backed_off: int
    max_displacement_mm: float
    mean_displacement_mm: float
    quality_before: object
    quality: object

    def to_dict(self) -> dict:
        return {"wall_nodes": self.n_wall_nodes, "moved": self.n_moved, "out_of_range": self.n_out_of_range,
                "interior_moved": self.n_interior_moved, "backed_off": self.n_backed_off,
                "max_displacement_mm": self.max_displacement_mm,
                "mean_displacement_mm": self.mean_displacement_mm,
                "scaled_jacobian_before": {"min": self.quality_before.min,
                                           "n_nonpositive": self.quality_before.n_nonpositive},
                "scaled_jacobian": {"min": self.quality.min, "mean": self.quality.mean,
                                    "n_nonpositive": self.quality.n_nonpositive}}


# --------------------------------------------------------------------------- target surface
def _target_triangles(surface) -> np.ndarray:
    """(T, 3, 3) triangle corners (mm) from a path, a vtk/pyvista PolyData, or (vertices, triangles)."""
    if isinstance(surface, tuple) and len(surface) == 2:
        vertices, triangles = (np.asarray(a) for a in surface)
        return vertices[triangles].astype(np.float64)
    if isinstance(surface, (str, Path)):
        path = Path(surface)
        if not path.exists():
            raise ReadError(path, "target surface does not exist")
        try:
            from vascmesh.io.surface import read_surface  # the team's surface reader, when present
        except ImportError:
            read_surface = None
        if read_surface is not None:
            surface = read_surface(path)
        else:
            import pyvista as pv

            try:
                surface = pv.read(path)
            except Exception as exc:  # pyvista raises many types for unreadable files
                raise ReadError(path, f"cannot read the target surface: {exc}") from exc
    if not hasattr(surface, "GetNumberOfPoints") and hasattr(surface, "points") and hasattr(surface, "faces"):
        # vascmesh.io.surface.Surface: points (V, 3), triangles (T, 3)
        vertices, faces = np.asarray(surface.points, dtype=np.float64), np.asarray(surface.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ReadError(getattr(surface, "path", None), "target surface has no triangles")
        return vertices[faces]
    import pyvista as pv

    mesh = pv.wrap(surface) if not isinstance(surface, pv.DataSet) else surface
    if not isinstance(mesh, pv.PolyData):
        mesh = mesh.extract_surface()
    mesh = mesh.triangulate()
    faces = mesh.faces.reshape(-1, 4) if mesh.n_cells else np.empty((0, 4), int)
    if len(faces) == 0 or not (faces[:, 0] == 3).all():
        raise ReadError(None, "target surface has no triangles")
    return np.asarray(mesh.points, dtype=np.float64)[faces[:, 1:]]


def ray_triangle_distances(origins, directions, triangles, max_distance_mm, chunk_pairs=2_000_000):
    """Signed distance along each ray to the nearest target triangle within ``max_distance_mm``.

    Parameters
    ----------
    origins, directions : (n, 3) ray origins (mm) and unit directions.
    triangles : (T, 3, 3) target triangles (mm).
    max_distance_mm : only intersections with |t| <= max_distance_mm count.

    Returns
    -------
    (n,) signed distance t (the hit is origins + t * directions); NaN where none.
    """
    origins = np.asarray(origins, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    best = np.full(len(origins), np.nan)
    if len(origins) == 0 or len(triangles) == 0:
        return best
    centroids = triangles.mean(axis=1)
    reach = np.linalg.norm(triangles - centroids[:, None], axis=2).max()
    tree = cKDTree(centroids)
    radius = max_distance_mm + reach
    counts = tree.query_ball_point(origins, radius, return_length=True)
    bounds = np.r_[0, np.cumsum(counts)]
    start = 0
    while start < len(origins):
        # as many rays as fit in chunk_pairs candidate pairs (at least one)
        stop = max(start + 1, int(np.searchsorted(bounds, bounds[start] + chunk_pairs, side="right")) - 1)
        stop = min(stop, len(origins))
        lists = tree.query_ball_point(origins[start:stop], radius)
        lengths = np.fromiter((len(x) for x in lists), dtype=np.int64, count=stop - start)
        if lengths.sum():
            ray = np.repeat(np.arange(start, stop), lengths)
            tri = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists if len(x)])
            # Moller & Trumbore (1997), "Fast, minimum storage ray-triangle intersection".
            v0, e1, e2 = triangles[tri, 0], triangles[tri, 1] - triangles[tri, 0], triangles[tri, 2] - triangles[tri, 0]
            d = directions[ray]
            p = np.cross(d, e2)
            det = np.einsum("ij,ij->i", e1, p)
            ok = np.abs(det) > 1e-14 * np.einsum("ij,ij->i", e1, e1)
            inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
            s = origins[ray] - v0
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = np.einsum("ij,ij->i", d, q) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
            eps = 1e-12
            hit = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (np.abs(t) <= max_distance_mm)
            if hit.any():
                ray, t = ray[hit], t[hit]
                order = np.lexsort((np.abs(t), ray))
                ray, t = ray[order], t[order]
                first = np.r_[True, ray[1:] != ray[:-1]]
                best[ray[first]] = t[first]
        start = stop
    return best


# --------------------------------------------------------------------------- rays from the mesh
def _wall_face_cells(mesh, wall_faces: np.ndarray) -> np.ndarray:
    """The hexahedron each wall quad bounds."""
    hexes = np.asarray(mesh.hexahedra)
    is_wall_node = np.zeros(mesh.n_points, dtype=bool)
    is_wall_node[wall_faces] = True
    candidates = np.flatnonzero(is_wall_node[hexes].sum(axis=1) >= 4)
    local = np.array([[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])
    faces = np.sort(hexes[candidates][:, local].reshape(-1, 4), axis=1)
    owner = np.repeat(candidates, 6)
    keys = np.vstack([np.sort(wall_faces, axis=1), faces])
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    slot = np.full(inverse.max() + 1, -1, dtype=np.int64)
    slot[inverse[len(wall_faces):]] = owner
    cells = slot[inverse[:len(wall_faces)]]
    if (cells < 0).any():
        bad = int(np.flatnonzero(cells < 0)[0])
        raise MeshError(f"wall face {bad} {wall_faces[bad].tolist()} bounds no hexahedron")
    return cells


def wall_rays(mesh):
    """Per wall node: its section centre (mm), unit radial ray, and whether it lies on a clean ring.

    Returns
    -------
    wall_nodes (W,), centres (W, 3), rays (W, 3), on_ring (W,) bool.
    """
    if "wall" not in mesh.patch_names:
        raise MeshError("the mesh has no 'wall' patch to deform")
    wall_faces = np.asarray(mesh.patch_faces("wall"))
    wall_nodes, local = np.unique(wall_faces, return_inverse=True)
    local = local.reshape(-1, 4)
    points = mesh.points[wall_nodes]
    cells = _wall_face_cells(mesh, wall_faces)
    slab = np.asarray(mesh.cell_region)[cells].astype(np.int64) * (int(np.max(mesh.cell_section)) + 1) \
        + np.asarray(mesh.cell_section)[cells]

    edges = np.sort(np.concatenate([local[:, [0, 1]], local[:, [1, 2]], local[:, [2, 3]], local[:, [3, 0]]]), axis=1)
    edge_face = np.tile(np.arange(len(local)), 4)
    unique_edges, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    # slab of each edge's faces: min and max over the (one or two) faces
    lo = np.full(len(unique_edges), np.iinfo(np.int64).max)
    hi = np.full(len(unique_edges), np.iinfo(np.int64).min)
    np.minimum.at(lo, inverse, slab[edge_face])
    np.maximum.at(hi, inverse, slab[edge_face])
    circumferential = (counts == 1) | (lo != hi)
    ring_edges = unique_edges[circumferential]
    n = len(wall_nodes)
    graph = sparse.coo_matrix((np.ones(len(ring_edges)), (ring_edges[:, 0], ring_edges[:, 1])), shape=(n, n))
    graph = (graph + graph.T).tocsr()
    degree = np.diff(graph.indptr)
    n_comp, label = connected_components(graph, directed=False)
    comp_size = np.bincount(label, minlength=n_comp)
    comp_bad = np.bincount(label, weights=(degree != 2), minlength=n_comp) > 0
    on_ring = ~comp_bad[label] & (comp_size[label] >= 3)
    centroid = np.stack([np.bincount(label, weights=points[:, k], minlength=n_comp) for k in range(3)], 1)
    centroid /= comp_size[:, None]
    centres = centroid[label]
    rays = points - centres
    length = np.linalg.norm(rays, axis=1)

    # Fallback rays: the mean outward normal of the adjacent wall quads (area weighted).
    quad = points[local]
    normal = 0.5 * np.cross(quad[:, 2] - quad[:, 0], quad[:, 3] - quad[:, 1])
    node_normal = np.zeros_like(points)
    for corner in range(4):
        np.add.at(node_normal, local[:, corner], normal)
    node_normal /= np.maximum(np.linalg.norm(node_normal, axis=1, keepdims=True), 1e-300)
    good = on_ring & (length > 0)
    rays[good] /= length[good, None]
    if (~good).any():
        rays[~good] = node_normal[~good]
        if good.any():
            _, nearest = cKDTree(points[good]).query(points[~good])
            radius = length[good][nearest]
        else:
            radius = np.full((~good).sum(), np.median(np.linalg.norm(quad[:, 0] - quad[:, 2], axis=1)))
        centres[~good] = points[~good] - rays[~good] * radius[:, None]
    return wall_nodes, centres, rays, good


# --------------------------------------------------------------------------- deformation
def deform_to_surface(mesh, surface, max_distance_mm: float, neighbours: int = 6):
    """Move the wall of ``mesh`` radially onto ``surface`` where it is within ``max_distance_mm``.

    Parameters
    ----------
    mesh : HexMesh (mm).
    surface : the target lumen surface: a path (STL / VTP / VTK, in mm), a vtk or
        pyvista PolyData, or a ``(vertices (V, 3), triangles (T, 3))`` pair.
    max_distance_mm : a wall node moves only where its ray meets the target within
        this distance (inwards or outwards); elsewhere it stays.
    neighbours : wall nodes blended for each interior node.

    Returns
    -------
    (HexMesh, DeformReport): a new mesh (same connectivity, patches, regions) and
    what was moved, with the quality after.

    Raises
    ------
    ReadError : the surface cannot be read or has no triangles.
    MeshError : the mesh has no wall patch, or ``max_distance_mm`` is not positive.
    """
    from vascmesh.mesh.quality import report, scaled_jacobian

    if not max_distance_mm > 0:
        raise MeshError(f"max_distance_mm must be positive, got {max_distance_mm}")
    triangles = _target_triangles(surface)
    wall_nodes, centres, rays, _ = wall_rays(mesh)
    points0 = np.asarray(mesh.points, dtype=np.float64)
    wall_points = points0[wall_nodes]
    t = ray_triangle_distances(wall_points, rays, triangles, max_distance_mm)
    moved = np.isfinite(t)
    wall_disp = np.where(moved[:, None], rays * np.nan_to_num(t)[:, None], 0.0)

    displacement = np.zeros_like(points0)
    displacement[wall_nodes] = wall_disp
    is_wall = np.zeros(mesh.n_points, dtype=bool)
    is_wall[wall_nodes] = True
    others = np.flatnonzero(~is_wall)
    n_interior_moved = 0
    if moved.any() and others.size:
        k = min(neighbours, len(wall_nodes))
        distance, nearest = cKDTree(wall_points).query(points0[others], k=k)
        distance, nearest = distance.reshape(len(others), k), nearest.reshape(len(others), k)
        ray_length = np.linalg.norm(wall_points - centres, axis=1)
        # how far along each neighbour's ray the node lies: 0 at the centre, 1 at the wall
        along = np.einsum("nkj,nkj->nk", points0[others][:, None] - centres[nearest], rays[nearest])
        fraction = np.clip(along / np.maximum(ray_length[nearest], 1e-300), 0.0, 1.0)
        weight = 1.0 / np.maximum(distance, 1e-12) ** 2
        weight /= weight.sum(axis=1, keepdims=True)
        displacement[others] = np.einsum("nk,nk,nkj->nj", weight, fraction, wall_disp[nearest])
        n_interior_moved = int(np.count_nonzero(np.linalg.norm(displacement[others], axis=1) > 0))

    sj_before = mesh.scaled_jacobian()  # of the undeformed points (points0)
    was_valid = sj_before > 0
    scale = np.ones(mesh.n_points)
    backed_off = np.zeros(mesh.n_points, dtype=bool)
    hexes = np.asarray(mesh.hexahedra)
    for attempt in range(9):  # halve the motion of nodes of newly inverted cells; give up after 8 halvings
        points = points0 + scale[:, None] * displacement
        sj = scaled_jacobian(points, hexes)
        broken = np.flatnonzero((sj <= 0) & was_valid)
        if broken.size == 0:
            break
        nodes = np.unique(hexes[broken])
        backed_off[nodes] = True
        scale[nodes] = 0.0 if attempt == 7 else scale[nodes] * 0.5
    # the quality of the moved points (replace would carry the undeformed mesh's cell_quality over)
    new_mesh = replace(mesh, points=points, repaired=list(mesh.repaired), warnings=list(mesh.warnings),
                       cell_quality=sj)
    disp_norm = np.linalg.norm((scale[:, None] * displacement)[wall_nodes], axis=1)
    n_moved = int(np.count_nonzero(moved & (disp_norm > 0)))
    result = DeformReport(
        n_wall_nodes=len(wall_nodes),
        n_moved=n_moved,
        n_out_of_range=int(np.count_nonzero(~moved)),
        n_interior_moved=n_interior_moved,
        n_backed_off=int(np.count_nonzero(backed_off & (np.linalg.norm(displacement, axis=1) > 0))),
        max_displacement_mm=float(disp_norm.max()) if disp_norm.size else 0.0,
        mean_displacement_mm=float(disp_norm[moved].mean()) if moved.any() else 0.0,
        quality_before=report(mesh, scaled_jacobian_values=sj_before),
        quality=report(new_mesh, scaled_jacobian_values=sj),
    )
    return new_mesh, result
