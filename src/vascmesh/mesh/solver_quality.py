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


# Vectors are kept as (x, y, z) tuples of (F,) arrays (structure of arrays): numpy's
# element-wise operations on contiguous 1-D arrays are several times faster than einsum and
# short-axis reductions over (F, 4, 3) arrays (a 14 k-cell block's checks: 84 -> 28 ms).
def _sub(a, b):
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def _norm(a):
    return np.sqrt(_dot(a, a))


def _take(v, index):
    return v[0][index], v[1][index], v[2][index]


def _face_geometry(corners):
    """Centres and area vectors of quads with corners ``corners`` (4 vectors of (F,)), as
    OpenFOAM computes them: triangles (edge, mean point), weighted by their areas."""
    mid = tuple((corners[0][i] + corners[1][i] + corners[2][i] + corners[3][i]) / 4.0 for i in range(3))
    sum_n, weighted, wsum = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        n = _cross(_sub(b, a), _sub(mid, a))  # 2 x the triangle's area vector
        w = _norm(n)  # OpenFOAM weighs each triangle by mag(n)
        wsum = wsum + w
        for i in range(3):
            sum_n[i] = sum_n[i] + n[i]
            weighted[i] = weighted[i] + w * ((a[i] + b[i] + mid[i]) / 3.0)
    ok = wsum > 1e-250
    safe = np.maximum(wsum, 1e-300)
    centre = tuple(np.where(ok, weighted[i] / safe, mid[i]) for i in range(3))
    return centre, tuple(0.5 * s for s in sum_n)


def _tet_checks(corners, centre, owner_c, neighbour_c=None):
    """checkMesh's face-tet failures of faces (corners, centre) between cells with centres
    ``owner_c`` and ``neighbour_c`` (None: boundary faces): failed checks per face, 0 to 3.

    The checks (OpenFOAM's ``polyMeshTetDecomposition::checkFaceTets``): the tets (face
    edge, face centre, cell centre) must be negative towards the owner centre (every
    face) and positive towards the neighbour's (internal faces); and the face must have a
    base point whose fan of triangles makes positive tets with the owner centre and, for an
    internal face, with the neighbour centre as well.  A quad has two fans (its two
    diagonals)."""
    rel = [_sub(c, centre) for c in corners]
    reach = [_norm(r) for r in rel]
    tol = 1e-13 * np.maximum(np.maximum(reach[0], reach[1]), np.maximum(reach[2], reach[3])) ** 3
    to_owner = _sub(owner_c, centre)
    to_neighbour = _sub(neighbour_c, centre) if neighbour_c is not None else None
    owner_bad = np.zeros(tol.shape, dtype=bool)
    neighbour_bad = np.zeros(tol.shape, dtype=bool)
    for k in range(4):
        tri = _cross(rel[k], rel[(k + 1) % 4])
        owner_bad |= _dot(tri, to_owner) >= -tol
        if to_neighbour is not None:
            neighbour_bad |= _dot(tri, to_neighbour) <= tol
    p0, p1, p2, p3 = corners
    fan_ok = np.zeros(tol.shape, dtype=bool)
    for base, tris in ((p0, (_cross(_sub(p1, p0), _sub(p2, p0)), _cross(_sub(p2, p0), _sub(p3, p0)))),
                       (p1, (_cross(_sub(p2, p1), _sub(p3, p1)), _cross(_sub(p3, p1), _sub(p0, p1))))):
        ok = np.ones(tol.shape, dtype=bool)
        for tri in tris:
            ok &= -_dot(tri, _sub(owner_c, base)) > tol
            if neighbour_c is not None:
                ok &= _dot(tri, _sub(neighbour_c, base)) > tol
        fan_ok |= ok
    return owner_bad.astype(np.int64) + neighbour_bad + ~fan_ok


def _skewness(corners, centre, area, d, owner_c, scale):
    """checkMesh's face skewness: the distance from the face centre to where the line from
    the owner centre along ``d`` crosses the face, over the larger of ``scale |d|`` and the
    face's extent in that direction."""
    cpf = _sub(centre, owner_c)
    along = _dot(area, cpf) / (_dot(area, d) + 1e-300)
    sv = tuple(cpf[i] - along * d[i] for i in range(3))
    mag_sv = _norm(sv)
    sv_hat = tuple(s / (mag_sv + 1e-300) for s in sv)
    fd = scale * _norm(d) + 1e-300
    for c in corners:
        fd = np.maximum(fd, np.abs(_dot(_sub(c, centre), sv_hat)))
    return mag_sv / fd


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


#: below this many nodes a face's 4 sorted node ids fit one int64 key (n**4 < 2**62)
_ONE_KEY_NODES = 46340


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
    n = int(hexahedra.max()) + 1 if hexahedra.size else 1
    if n < _ONE_KEY_NODES:  # the sorted nodes packed into one int64: one argsort, not a lexsort
        key = ((a * n + b) * n + c) * n + d
        order = np.argsort(key, kind="stable")
        sk = key[order]
        same = sk[1:] == sk[:-1]
    else:
        order = np.lexsort((d, c, b, a))
        sk = np.stack([a, b, c, d], axis=1)[order]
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
    points = np.asarray(points, dtype=np.float64)
    xyz = tuple(np.ascontiguousarray(points[:, i]) for i in range(3))
    # each internal face is measured once, as its owner lists it (``first``): seen from its
    # neighbour it has the same centre and the opposite area vector
    outer = np.flatnonzero(faces.boundary)
    measured = np.concatenate([first, outer])
    corner_ids = quads[measured].T  # (4, M)
    corners = [_take(xyz, corner_ids[k]) for k in range(4)]
    centres, areas = _face_geometry(corners)
    n_in = first.size
    # cell centres: volume-weighted centroids of the pyramids on the faces, about the mean
    # of the face centres (rows 6c .. 6c + 5 of the face arrays are cell c's faces)
    fc, fa = [], []
    for i in range(3):
        c, a = np.empty(quads.shape[0]), np.empty(quads.shape[0])
        c[measured], a[measured] = centres[i], areas[i]
        c[second], a[second] = centres[i][:n_in], -areas[i][:n_in]
        fc.append(c.reshape(n_cells, 6))
        fa.append(a.reshape(n_cells, 6))
    mean_pt = [sum(c[:, j] for j in range(6)) / 6.0 for c in fc]
    pyr_vol = sum(fa[i] * (fc[i] - mean_pt[i][:, None]) for i in range(3)) / 3.0
    vol = sum(pyr_vol[:, j] for j in range(6))
    solid = np.abs(vol) > 1e-300
    safe = np.where(solid, vol, 1.0)
    cc = []
    for i in range(3):
        weighted = pyr_vol * (0.75 * fc[i] + 0.25 * mean_pt[i][:, None])
        cc.append(np.where(solid, sum(weighted[:, j] for j in range(6)) / safe, mean_pt[i]))
    own, nei = first // 6, second // 6
    own_c, nei_c = _take(cc, own), _take(cc, nei)
    inner = [tuple(v[:n_in] for v in c) for c in corners]
    f_c, f_a = tuple(v[:n_in] for v in centres), tuple(v[:n_in] for v in areas)
    d = _sub(nei_c, own_c)
    cos = _dot(d, f_a) / np.maximum(_norm(d) * _norm(f_a), 1e-300)
    non_orth = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    internal_skew = _skewness(inner, f_c, f_a, d, own_c, 0.2)
    # boundary faces; those made of interface nodes only are internal faces of the whole mesh
    keep = np.ones(outer.size, dtype=bool)
    if interface is not None:
        keep = ~np.asarray(interface, dtype=bool)[quads[outer]].all(axis=1)
    rows = n_in + np.flatnonzero(keep)
    wall = [_take(c, rows) for c in corners]
    b_c, b_a = _take(centres, rows), _take(areas, rows)
    b_own = outer[keep] // 6
    b_own_c = _take(cc, b_own)
    mag_a = _norm(b_a) + 1e-300
    normal = tuple(v / mag_a for v in b_a)
    along = _dot(normal, _sub(b_c, b_own_c))
    boundary_skew = _skewness(wall, b_c, b_a, tuple(along * v for v in normal), b_own_c, 0.4)
    # face pyramids: positive from the owner, negative from the neighbour
    errors = int(np.count_nonzero(_dot(f_a, _sub(f_c, own_c)) <= 0)
                 + np.count_nonzero(_dot(f_a, _sub(f_c, nei_c)) >= 0)
                 + np.count_nonzero(_dot(b_a, _sub(b_c, b_own_c)) <= 0))
    tet_errors = 0
    if tets:
        tet_errors = int(_tet_checks(inner, f_c, own_c, nei_c).sum() + _tet_checks(wall, b_c, b_own_c).sum())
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
