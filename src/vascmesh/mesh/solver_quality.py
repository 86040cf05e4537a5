"""The checks a finite-volume solver makes, computed on the hexahedra themselves.

OpenFOAM's ``checkMesh -allGeometry -allTopology`` rejects meshes the scaled Jacobian
calls fine: a bifurcation crop with min scaled Jacobian 0.224 had faces of skewness 4.08
and face-pyramid errors.  These are its definitions (``primitiveMeshTools``), vectorised
over the faces of any set of hexahedra (a furcation block, a vessel sweep, a whole mesh):

- face centre and area vector: triangles from the face's mean point, area-weighted;
- cell centre: the volume-weighted centroid of the pyramids on its faces, about the mean of
  its face centres;
- non-orthogonality: the angle between the owner -> neighbour vector and the face normal;
- skewness: the distance from the face centre to where the owner -> neighbour line
  crosses the face, over the face's extent in that direction (boundary faces: the line
  along the normal from the owner centre); checkMesh fails at 4;
- face pyramids: the pyramid from the owner centre on each face must have a positive
  volume, and from the neighbour centre a negative one;
- face tets: the tets of each face's triangles with the cell centres must have the right
  sign (checkMesh's "face tets", counted as checkMesh counts them).

:func:`solver_quality` returns them with the cell each worst value belongs to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the faces of a VTK hexahedron, ordered so their right-hand normals point out of the cell
HEX_FACES = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])

#: checkMesh's limits (v1912 defaults): skewness 4, non-orthogonality 70 degrees
MAX_SKEWNESS = 4.0
MAX_NON_ORTHOGONALITY = 70.0


@dataclass(frozen=True)
class SolverQuality:
    """What checkMesh would measure on a set of hexahedra.

    Attributes
    ----------
    max_skewness, max_non_orthogonality_deg : the worst values (internal and boundary
        faces for skewness, internal faces for non-orthogonality).
    pyramid_errors : faces whose owner or neighbour pyramid has the wrong sign.
    tet_errors : checkMesh's "face tets" errors: failed checks (up to three a face) of
        the tets of the face's triangles with the owner and neighbour centres.
    worst_skew_cell, worst_non_orthogonal_cell : local cell index of the worst faces' owner.
    """

    max_skewness: float
    max_non_orthogonality_deg: float
    pyramid_errors: int
    worst_skew_cell: int
    worst_non_orthogonal_cell: int
    tet_errors: int = 0

    def passes(self, max_skewness: float = MAX_SKEWNESS,
               max_non_orthogonality: float = MAX_NON_ORTHOGONALITY) -> bool:
        return (self.max_skewness < max_skewness and self.max_non_orthogonality_deg < max_non_orthogonality
                and self.pyramid_errors == 0 and self.tet_errors == 0)


def _face_geometry(points, quads):
    """Centres (F, 3) and area vectors (F, 3) of quads (F, 4), as OpenFOAM computes them."""
    p = points[quads]  # (F, 4, 3)
    mid = p.mean(axis=1)
    a = p
    b = np.roll(p, -1, axis=1)
    tri_n = np.cross(b - a, mid[:, None] - a)  # 2 x area vectors
    tri_c = (a + b + mid[:, None]) / 3.0
    w = np.linalg.norm(tri_n, axis=2)  # OpenFOAM weighs each triangle by mag(n)
    sum_n = tri_n.sum(axis=1)
    wsum = w.sum(axis=1, keepdims=True)
    centre = np.where(wsum > 1e-250, (w[..., None] * tri_c).sum(axis=1) / np.maximum(wsum, 1e-300), mid)
    return centre, 0.5 * sum_n


def _face_tet_errors(points, quads, fc, cc, first, own, nei, b_ids, b_own) -> int:
    """checkMesh's "face tets" count: one error for each failed check of a face.

    The checks (OpenFOAM's ``polyMeshTetDecomposition::checkFaceTets``): the tets
    (face edge, face centre, cell centre) must be negative towards the owner centre
    (every face) and positive towards the neighbour's (internal faces); and the face must
    have a base point whose fan of triangles makes positive tets with the owner centre
    and, for an internal face, with the neighbour centre as well. A quad has two fans
    (its two diagonals).
    """
    p = points[quads]  # (F, 4, 3), outward for the cell the face is listed with
    centre_tri = np.cross(p - fc[:, None], np.roll(p, -1, axis=1) - fc[:, None])  # (F, 4, 3)
    # fan triangles of the two diagonals: (0, 1, 2), (0, 2, 3) and (1, 2, 3), (1, 3, 0)
    fan_tri = np.stack([np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]),
                        np.cross(p[:, 2] - p[:, 1], p[:, 3] - p[:, 1]), np.cross(p[:, 3] - p[:, 1], p[:, 0] - p[:, 1])],
                       axis=1)  # (F, 4, 3)
    fan_base = p[:, [0, 0, 1, 1]]
    tol = 1e-13 * np.linalg.norm(p - fc[:, None], axis=2).max(axis=1) ** 3  # OpenFOAM: quality > 1e-30

    def centre_side(ids, centres):  # 6 x tet volume per face edge, + in front of the face
        return np.einsum("fti,fi->ft", centre_tri[ids], centres - fc[ids])

    def fan_side(ids, centres):  # (F, 2 fans, 2 triangles), + in front
        h = np.einsum("fti,fti->ft", fan_tri[ids], centres[:, None] - fan_base[ids])
        return h.reshape(-1, 2, 2)

    t_in, t_b = tol[first], tol[b_ids]
    errors = np.count_nonzero((centre_side(first, cc[own]) >= -t_in[:, None]).any(axis=1))
    errors += np.count_nonzero((centre_side(b_ids, cc[b_own]) >= -t_b[:, None]).any(axis=1))
    errors += np.count_nonzero((centre_side(first, cc[nei]) <= t_in[:, None]).any(axis=1))
    shared_ok = ((-fan_side(first, cc[own]) > t_in[:, None, None]).all(axis=2)
                 & (fan_side(first, cc[nei]) > t_in[:, None, None]).all(axis=2)).any(axis=1)
    base_ok = (-fan_side(b_ids, cc[b_own]) > t_b[:, None, None]).all(axis=2).any(axis=1)
    return int(errors + np.count_nonzero(~shared_ok) + np.count_nonzero(~base_ok))


def solver_quality(points: np.ndarray, hexahedra: np.ndarray, interface: np.ndarray | None = None) -> SolverQuality:
    """checkMesh's skewness, non-orthogonality and face-pyramid checks on hexahedra.

    Parameters
    ----------
    points : (P, 3) coordinates (any unit).
    hexahedra : (H, 8) node indices, VTK order, right-handed.
    interface : optional (P,) bool, nodes of the sections a part shares with its
        neighbours: an outer face made of them only is an internal face of the whole mesh
        (its skewness needs the neighbour's cell), not a wall, and is left out.

    Returns
    -------
    SolverQuality
    """
    hexahedra = np.asarray(hexahedra, dtype=np.int64)
    n_cells = hexahedra.shape[0]
    if n_cells == 0:
        return SolverQuality(0.0, 0.0, 0, -1, -1)
    quads = hexahedra[:, HEX_FACES].reshape(-1, 4)  # (6H, 4), outward for their cell
    owner_cell = np.repeat(np.arange(n_cells), 6)
    fc, fa = _face_geometry(points, quads)
    # cell centres: volume-weighted pyramid centroids about the mean of the face centres
    mean_pt = fc.reshape(n_cells, 6, 3).mean(axis=1)  # (H, 3)
    apex = np.repeat(mean_pt, 6, axis=0)
    pyr_vol = np.einsum("fi,fi->f", fa, fc - apex) / 3.0
    pyr_c = 0.75 * fc + 0.25 * apex
    vol = np.bincount(owner_cell, weights=pyr_vol, minlength=n_cells)
    cc = np.stack([np.bincount(owner_cell, weights=pyr_vol * pyr_c[:, k], minlength=n_cells)
                   for k in range(3)], axis=1) / np.where(np.abs(vol) > 1e-300, vol, 1.0)[:, None]
    cc = np.where((np.abs(vol) > 1e-300)[:, None], cc, mean_pt)
    # pair the faces: a face seen from its two cells has the same sorted nodes
    key = np.sort(quads, axis=1)
    order = np.lexsort(key.T[::-1])
    sk = key[order]
    same = np.all(sk[1:] == sk[:-1], axis=1)
    first = order[:-1][same]
    second = order[1:][same]
    boundary = np.ones(quads.shape[0], dtype=bool)
    boundary[first] = False
    boundary[second] = False
    own, nei = owner_cell[first], owner_cell[second]
    f_c, f_a = fc[first], fa[first]  # the face as its first cell (the owner here) sees it
    d = cc[nei] - cc[own]
    mag_s = np.linalg.norm(f_a, axis=1)
    mag_d = np.linalg.norm(d, axis=1)
    cos = np.einsum("fi,fi->f", d, f_a) / np.maximum(mag_d * mag_s, 1e-300)
    non_orth = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    def skew(face_ids, f_centre, f_area, d_vec, owner_c, scale):
        cpf = f_centre - owner_c
        sv = cpf - (np.einsum("fi,fi->f", f_area, cpf) /
                    (np.einsum("fi,fi->f", f_area, d_vec) + 1e-300))[:, None] * d_vec
        mag_sv = np.linalg.norm(sv, axis=1)
        sv_hat = sv / (mag_sv[:, None] + 1e-300)
        fd = scale * np.linalg.norm(d_vec, axis=1) + 1e-300
        corners = points[quads[face_ids]] - f_centre[:, None]  # (F, 4, 3)
        fd = np.maximum(fd, np.abs(np.einsum("fci,fi->fc", corners, sv_hat)).max(axis=1))
        return mag_sv / fd

    internal_skew = skew(first, f_c, f_a, d, cc[own], 0.2)
    if interface is not None:
        boundary &= ~np.asarray(interface, dtype=bool)[quads].all(axis=1)
    b_ids = np.flatnonzero(boundary)
    b_c, b_a = fc[b_ids], fa[b_ids]
    b_own = owner_cell[b_ids]
    normal = b_a / (np.linalg.norm(b_a, axis=1, keepdims=True) + 1e-300)
    cpf = b_c - cc[b_own]
    b_d = normal * np.einsum("fi,fi->f", normal, cpf)[:, None]
    boundary_skew = skew(b_ids, b_c, b_a, b_d, cc[b_own], 0.4)
    # face pyramids: positive from the owner, negative from the neighbour
    own_pyr = np.einsum("fi,fi->f", f_a, f_c - cc[own])
    nei_pyr = np.einsum("fi,fi->f", f_a, f_c - cc[nei])
    b_pyr = np.einsum("fi,fi->f", b_a, b_c - cc[b_own])
    errors = int(np.count_nonzero(own_pyr <= 0) + np.count_nonzero(nei_pyr >= 0) + np.count_nonzero(b_pyr <= 0))
    tet_errors = _face_tet_errors(points, quads, fc, cc, first, own, nei, b_ids, b_own)
    all_skew = np.concatenate([internal_skew, boundary_skew])
    skew_cells = np.concatenate([own, b_own])
    k_s = int(np.argmax(all_skew)) if all_skew.size else 0
    k_n = int(np.argmax(non_orth)) if non_orth.size else 0
    return SolverQuality(
        max_skewness=float(all_skew.max()) if all_skew.size else 0.0,
        max_non_orthogonality_deg=float(non_orth.max()) if non_orth.size else 0.0,
        pyramid_errors=errors,
        worst_skew_cell=int(skew_cells[k_s]) if all_skew.size else -1,
        worst_non_orthogonal_cell=int(own[k_n]) if non_orth.size else -1,
        tet_errors=tet_errors)
