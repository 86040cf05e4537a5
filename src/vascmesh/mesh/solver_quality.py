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

from vascmesh.mesh.tube import cross

#: the faces of a VTK hexahedron, ordered so their right-hand normals point out of the cell
HEX_FACES = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])

#: checkMesh's limits (v1912 defaults): skewness 4, non-orthogonality 70 degrees
MAX_SKEWNESS = 4.0
MAX_NON_ORTHOGONALITY = 70.0
#: over this checkMesh counts a non-orthogonality error (over MAX_NON_ORTHOGONALITY, only the faces)
NON_ORTHOGONALITY_ERROR = 90.0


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


def _sum4(a):
    """``a.sum(axis=1)`` for an axis of 4 (numpy's reduction over a short axis is slow)."""
    return a[:, 0] + a[:, 1] + a[:, 2] + a[:, 3]


def _any4(a):
    """``a.any(axis=1)`` for an axis of 4."""
    return a[:, 0] | a[:, 1] | a[:, 2] | a[:, 3]


def _norm3(a):
    """``np.linalg.norm(a, axis=-1)`` of (..., 3) vectors."""
    return np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1] + a[..., 2] * a[..., 2])


def _face_geometry(p):
    """Centres (F, 3) and area vectors (F, 3) of quads with corners ``p`` (F, 4, 3), as
    OpenFOAM computes them."""
    mid = _sum4(p) / 4.0
    a = p
    b = np.roll(p, -1, axis=1)
    tri_n = cross(b - a, mid[:, None] - a)  # 2 x area vectors
    tri_c = (a + b + mid[:, None]) / 3.0
    w = _norm3(tri_n)  # OpenFOAM weighs each triangle by mag(n)
    sum_n = _sum4(tri_n)
    wsum = _sum4(w)[:, None]
    centre = np.where(wsum > 1e-250, _sum4(w[..., None] * tri_c) / np.maximum(wsum, 1e-300), mid)
    return centre, 0.5 * sum_n


def _face_tets(p, fc):
    """Per face (corners ``p`` (F, 4, 3), centre ``fc``): the triangles (edge, centre) and the
    fan triangles of its two diagonals (area vectors x 2, (F, 4, 3)), the fans' base
    points and checkMesh's tolerance."""
    centre_tri = cross(p - fc[:, None], np.roll(p, -1, axis=1) - fc[:, None])
    # fan triangles of the two diagonals: (0, 1, 2), (0, 2, 3) and (1, 2, 3), (1, 3, 0)
    fan_tri = np.stack([cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]),
                        cross(p[:, 2] - p[:, 1], p[:, 3] - p[:, 1]), cross(p[:, 3] - p[:, 1], p[:, 0] - p[:, 1])],
                       axis=1)
    reach = _norm3(p - fc[:, None])
    tol = 1e-13 * np.maximum(np.maximum(reach[:, 0], reach[:, 1]), np.maximum(reach[:, 2], reach[:, 3])) ** 3
    return centre_tri, fan_tri, p[:, [0, 0, 1, 1]], tol


def _face_tet_errors(points, quads, fc, cc, first, own, nei, b_ids, b_own) -> int:
    """checkMesh's "face tets" count: one error for each failed check of a face.

    The checks (OpenFOAM's ``polyMeshTetDecomposition::checkFaceTets``): the tets
    (face edge, face centre, cell centre) must be negative towards the owner centre
    (every face) and positive towards the neighbour's (internal faces); and the face must
    have a base point whose fan of triangles makes positive tets with the owner centre
    and, for an internal face, with the neighbour centre as well. A quad has two fans
    (its two diagonals).  Only the faces checked are measured (each internal face once).
    """

    def centre_side(tets, centres, centre):  # 6 x tet volume per face edge, + in front of the face
        return np.einsum("fti,fi->ft", tets[0], centres - centre)

    def fan_side(tets, centres):  # (F, 2 fans, 2 triangles), + in front
        h = np.einsum("fti,fti->ft", tets[1], centres[:, None] - tets[2])
        return h.reshape(-1, 2, 2)

    fi, fb = fc[first], fc[b_ids]
    inner = _face_tets(points[quads[first]], fi)
    outer = _face_tets(points[quads[b_ids]], fb)
    t_in, t_b = inner[3], outer[3]
    errors = np.count_nonzero(_any4(centre_side(inner, cc[own], fi) >= -t_in[:, None]))
    errors += np.count_nonzero(_any4(centre_side(outer, cc[b_own], fb) >= -t_b[:, None]))
    errors += np.count_nonzero(_any4(centre_side(inner, cc[nei], fi) <= t_in[:, None]))
    shared_ok = ((-fan_side(inner, cc[own]) > t_in[:, None, None]).all(axis=2)
                 & (fan_side(inner, cc[nei]) > t_in[:, None, None]).all(axis=2)).any(axis=1)
    base_ok = (-fan_side(outer, cc[b_own]) > t_b[:, None, None]).all(axis=2).any(axis=1)
    return int(errors + np.count_nonzero(~shared_ok) + np.count_nonzero(~base_ok))


@dataclass(frozen=True, eq=False)
class HexFaces:
    """The faces of a set of hexahedra, paired: what depends on the connectivity alone
    (:func:`hex_faces`), reusable while only the nodes move.

    Attributes
    ----------
    quads : (6H, 4) each cell's faces, outward for it (rows 6c .. 6c + 5 are cell c's).
    first, second : the internal faces as their owner and as their neighbour list them.
    boundary : (6H,) bool, the faces no other cell shares.
    """

    quads: np.ndarray
    first: np.ndarray
    second: np.ndarray
    boundary: np.ndarray


def hex_faces(hexahedra: np.ndarray) -> HexFaces:
    """The paired faces of ``hexahedra`` (H, 8), VTK order: a face seen from its two cells
    has the same sorted nodes."""
    hexahedra = np.asarray(hexahedra, dtype=np.int64)
    quads = hexahedra[:, HEX_FACES].reshape(-1, 4)
    # the 4 nodes of each face sorted by a sorting network (np.sort of short rows is slow)
    a, b, c, d = quads[:, 0], quads[:, 1], quads[:, 2], quads[:, 3]
    a, b = np.minimum(a, b), np.maximum(a, b)
    c, d = np.minimum(c, d), np.maximum(c, d)
    a, c = np.minimum(a, c), np.maximum(a, c)
    b, d = np.minimum(b, d), np.maximum(b, d)
    b, c = np.minimum(b, c), np.maximum(b, c)
    key = np.stack([a, b, c, d], axis=1)
    order = np.lexsort((d, c, b, a))
    sk = key[order]
    eq = sk[1:] == sk[:-1]
    same = eq[:, 0] & eq[:, 1] & eq[:, 2] & eq[:, 3]
    first = order[:-1][same]
    second = order[1:][same]
    boundary = np.ones(quads.shape[0], dtype=bool)
    boundary[first] = False
    boundary[second] = False
    return HexFaces(quads, first, second, boundary)


def solver_quality(points: np.ndarray, hexahedra: np.ndarray, interface: np.ndarray | None = None,
                   faces: HexFaces | None = None, tets: bool = True) -> SolverQuality:
    """checkMesh's skewness, non-orthogonality and face-pyramid checks on hexahedra.

    Parameters
    ----------
    points : (P, 3) coordinates (any unit).
    hexahedra : (H, 8) node indices, VTK order, right-handed.
    interface : optional (P,) bool, nodes of the sections a part shares with its
        neighbours: an outer face made of them only is an internal face of the whole mesh
        (its skewness needs the neighbour's cell), not a wall, and is left out.
    faces : :func:`hex_faces` of ``hexahedra`` when already known (the nodes moved since).
    tets : count the face-tet errors (False: ``tet_errors`` is 0, a third of the time saved).

    Returns
    -------
    SolverQuality
    """
    n_cells = int(np.shape(hexahedra)[0])
    if n_cells == 0:
        return SolverQuality(0.0, 0.0, 0, -1, -1)
    faces = faces if faces is not None else hex_faces(hexahedra)
    quads, first, second = faces.quads, faces.first, faces.second
    owner_cell = np.repeat(np.arange(n_cells), 6)
    # each internal face is measured once, as its owner lists it: seen from its neighbour
    # it has the same centre and the opposite area vector
    measured = np.concatenate([first, np.flatnonzero(faces.boundary)])
    centres, areas = _face_geometry(points[quads[measured]])
    fc = np.empty((quads.shape[0], 3))
    fa = np.empty((quads.shape[0], 3))
    fc[measured], fa[measured] = centres, areas
    fc[second], fa[second] = centres[:first.size], -areas[:first.size]
    # cell centres: volume-weighted pyramid centroids about the mean of the face centres
    mean_pt = fc.reshape(n_cells, 6, 3).mean(axis=1)  # (H, 3)
    apex = np.repeat(mean_pt, 6, axis=0)
    pyr_vol = np.einsum("fi,fi->f", fa, fc - apex) / 3.0
    pyr_c = 0.75 * fc + 0.25 * apex
    vol = np.bincount(owner_cell, weights=pyr_vol, minlength=n_cells)
    cc = np.stack([np.bincount(owner_cell, weights=pyr_vol * pyr_c[:, k], minlength=n_cells)
                   for k in range(3)], axis=1) / np.where(np.abs(vol) > 1e-300, vol, 1.0)[:, None]
    cc = np.where((np.abs(vol) > 1e-300)[:, None], cc, mean_pt)
    boundary = faces.boundary.copy()
    own, nei = owner_cell[first], owner_cell[second]
    f_c, f_a = fc[first], fa[first]  # the face as its first cell (the owner here) sees it
    d = cc[nei] - cc[own]
    mag_s = _norm3(f_a)
    mag_d = _norm3(d)
    cos = np.einsum("fi,fi->f", d, f_a) / np.maximum(mag_d * mag_s, 1e-300)
    non_orth = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    def skew(face_ids, f_centre, f_area, d_vec, owner_c, scale):
        cpf = f_centre - owner_c
        sv = cpf - (np.einsum("fi,fi->f", f_area, cpf) /
                    (np.einsum("fi,fi->f", f_area, d_vec) + 1e-300))[:, None] * d_vec
        mag_sv = _norm3(sv)
        sv_hat = sv / (mag_sv[:, None] + 1e-300)
        fd = scale * _norm3(d_vec) + 1e-300
        corners = points[quads[face_ids]] - f_centre[:, None]  # (F, 4, 3)
        extent = np.abs(np.einsum("fci,fi->fc", corners, sv_hat))
        fd = np.maximum(fd, np.maximum(np.maximum(extent[:, 0], extent[:, 1]), np.maximum(extent[:, 2], extent[:, 3])))
        return mag_sv / fd

    internal_skew = skew(first, f_c, f_a, d, cc[own], 0.2)
    if interface is not None:
        boundary &= ~np.asarray(interface, dtype=bool)[quads].all(axis=1)
    b_ids = np.flatnonzero(boundary)
    b_c, b_a = fc[b_ids], fa[b_ids]
    b_own = owner_cell[b_ids]
    normal = b_a / (_norm3(b_a)[:, None] + 1e-300)
    cpf = b_c - cc[b_own]
    b_d = normal * np.einsum("fi,fi->f", normal, cpf)[:, None]
    boundary_skew = skew(b_ids, b_c, b_a, b_d, cc[b_own], 0.4)
    # face pyramids: positive from the owner, negative from the neighbour
    own_pyr = np.einsum("fi,fi->f", f_a, f_c - cc[own])
    nei_pyr = np.einsum("fi,fi->f", f_a, f_c - cc[nei])
    b_pyr = np.einsum("fi,fi->f", b_a, b_c - cc[b_own])
    errors = int(np.count_nonzero(own_pyr <= 0) + np.count_nonzero(nei_pyr >= 0) + np.count_nonzero(b_pyr <= 0))
    tet_errors = _face_tet_errors(points, quads, fc, cc, first, own, nei, b_ids, b_own) if tets else 0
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
