"""OpenFOAM export: a polyMesh and a complete laminar case (simpleFoam or pimpleFoam).

What checkMesh enforces (../shared/DESIGN.md section 5, checked by breaking
meshes on purpose with v1912) and how this writer meets it:

1. internal faces first, ``owner < neighbour``, sorted by owner then neighbour
   (upper-triangular order); then the boundary faces grouped by patch in the
   order of ``boundary``, whose ``startFace`` / ``nFaces`` chain exactly;
2. each face's vertex order gives a normal from owner to neighbour, outward on
   the boundary: faces are taken from the owner cell's outward hex faces, and
   the cells are checked to be right-handed (VTK order);
3. points in metres (``scale``) at full precision;
4. walls ``type wall``, caps ``type patch``.

Face matching is one sort: every hexahedron face and every boundary quad of the
mesh gets a key (its smallest vertex and the vertex diagonally opposite, exact
when it fits beside the face's index in 64 bits, else a hash checked exactly
afterwards) packed with its index into one uint64, and ``np.sort`` (SIMD, about
5x faster than ``argsort``) brings the copies of each face together: two cell
faces are an internal face, a cell face and a listed quad a boundary face.  The
face lists are then a second sort of (owner, neighbour, local face) words.  A
face is stored as (owner cell, local face) and its vertices are read from the
cell when written, so a 24 M-cell mesh is written in chunks without ever
holding its (F, 4) face array.

ASCII lists are rendered by numpy into fixed-width, right-aligned rows (4-digit
lookup tables, whole chunks at once; OpenFOAM reads any whitespace), not by a
Python loop over rows.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vascmesh.errors import FormatError, MeshError, WriteError
from vascmesh.export import foam_templates as templates
from vascmesh.export.foam_case import CaseOptions, CarreauYasuda, case_files, face_zones_text, plan_case
from vascmesh.io._atomic import commit_dir, new_temp_dir

__all__ = ["CaseOptions", "CarreauYasuda", "PolyMesh", "to_polymesh", "write_polymesh", "write_case",
           "read_case_metadata", "openfoam_environment", "run_openfoam", "quad_area_vectors", "HEX_FACES"]

# Outward faces of a right-handed VTK hexahedron (bottom 0-1-2-3 turns
# counter-clockwise seen from the top 4-5-6-7): the right-hand normal of each
# row points out of the cell.
HEX_FACES = np.array([
    [0, 3, 2, 1],  # bottom
    [4, 5, 6, 7],  # top
    [0, 1, 5, 4],
    [1, 2, 6, 5],
    [2, 3, 7, 6],
    [3, 0, 4, 7],
])

_LABEL_MAX = 2**31 - 1  # Debian's OpenFOAM uses 32-bit labels
_CHUNK = 1 << 18  # cells, faces or rows handled at once (bounded working memory)
_BUCKET_ENTRIES = 1 << 25  # face keys sorted at once (256 MB of uint64)
_DEFAULT_DIGITS = 12  # significant digits of the largest coordinate


@dataclass(eq=False)
class PolyMesh:
    """An OpenFOAM polyMesh (what ``constant/polyMesh`` holds), faces kept by reference.

    A face is the outward face ``HEX_FACES[face_local[f]]`` of its owner cell
    ``owner[f]`` (for an internal face that normal points to the neighbour), so
    its vertices are read from ``cells`` on demand: :attr:`faces` builds the
    whole (F, 4) array, :meth:`face_vertices` any part of it.

    Attributes
    ----------
    points : (P, 3) float64, in the mesh's units (mm; scaled only when written).
    cells : (H, 8) hexahedra (VTK order) indexing ``points``.
    owner : (F,) int32 cell that owns each face: internal faces first (upper-triangular
        order), then the boundary faces of each patch in turn (by owner).
    face_local : (F,) int8 row of :data:`HEX_FACES` giving each face in its owner.
    neighbour : (n_internal,) int32 cell on the other side of each internal face.
    patch_names, patch_types : one per patch, in ``boundary`` order.
    patch_start, patch_size : (n_patches,) first face and number of faces of each patch.
    n_cells : number of cells (hexahedra).
    """

    points: np.ndarray
    cells: np.ndarray
    owner: np.ndarray
    face_local: np.ndarray
    neighbour: np.ndarray
    patch_names: list[str]
    patch_types: list[str]
    patch_start: np.ndarray
    patch_size: np.ndarray
    n_cells: int

    @property
    def n_internal_faces(self) -> int:
        return int(self.neighbour.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.owner.shape[0])

    @property
    def faces(self) -> np.ndarray:
        """(F, 4) int32 vertex labels of every face (built on each access)."""
        return self.face_vertices(slice(None))

    def face_vertices(self, which) -> np.ndarray:
        """(n, 4) int32 vertex labels of the faces ``which`` (a slice or face indices)."""
        return _cell_faces(self.cells, self.owner[which], self.face_local[which])

    def patch_slice(self, name: str) -> slice:
        """Face range of one patch."""
        k = self.patch_names.index(name)
        start = int(self.patch_start[k])
        return slice(start, start + int(self.patch_size[k]))

    def patch_faces(self, name: str) -> np.ndarray:
        """(n, 4) vertex labels of the faces of one patch (outward)."""
        return self.face_vertices(self.patch_slice(name))

    _internal_keys: tuple | None = field(default=None, repr=False)

    def face_area_vectors(self, faces: np.ndarray | None = None) -> np.ndarray:
        """Area vectors (n, 3) of quads (mm^2), as OpenFOAM computes them for a
        non-planar face: the sum of the triangles from the vertex average."""
        return quad_area_vectors(self.points, self.faces if faces is None else faces)

    def cell_faces(self, cell, local) -> np.ndarray:
        """(n, 4) vertices of the outward faces ``HEX_FACES[local]`` of cells ``cell``."""
        return _cell_faces(self.cells, np.asarray(cell), np.asarray(local))

    def internal_face_index(self, quads: np.ndarray) -> np.ndarray:
        """Label of the internal face made of each quad (any start or turning sense), -1
        where it is not an internal face.

        The first call sorts exact keys of all internal faces (8 bytes per face, kept
        with the PolyMesh); later calls are binary searches.
        """
        if self._internal_keys is None:
            n = self.n_internal_faces
            keys = np.empty(n, dtype=np.int64)
            for s in range(0, n, _CHUNK):
                keys[s:s + _CHUNK], _, _ = _quad_keys(self.face_vertices(slice(s, min(n, s + _CHUNK))),
                                                      self.points.shape[0], second=False, turn=False)
            order = np.argsort(keys, kind="stable").astype(np.int32)
            self._internal_keys = (keys[order], order)
        keys, order = self._internal_keys
        quads = np.asarray(quads).reshape(-1, 4)
        k1, _, _ = _quad_keys(quads, self.points.shape[0], second=False, turn=False)
        if keys.size == 0:
            return np.full(k1.shape, -1, dtype=np.int64)
        where = np.minimum(np.searchsorted(keys, k1), keys.size - 1)
        found = keys[where] == k1
        # An exact key names a diagonal; check the other two vertices agree too.
        labels = np.where(found, order[where], -1).astype(np.int64)
        if found.any():
            mine = np.sort(quads[found], axis=1)
            theirs = np.sort(self.face_vertices(labels[found]), axis=1)
            same = np.all(mine == theirs, axis=1)
            idx = np.flatnonzero(found)
            labels[idx[~same]] = -1
        return labels


def quad_area_vectors(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Area vectors (n, 3) of quads ``points[quads]`` (units of points squared): the sum of
    the four triangles from the vertex average, as OpenFOAM does for a non-planar face."""
    corners = points[quads]
    centre = corners.mean(axis=1, keepdims=True)
    nxt = np.roll(corners, -1, axis=1)
    return 0.5 * np.cross(corners - centre, nxt - centre).sum(axis=1)


def patch_type(name: str) -> str:
    """OpenFOAM patch type of a vascmesh patch: ``wall`` for the wall, ``patch`` for caps."""
    return "wall" if name == "wall" else "patch"


# ----------------------------------------------------------------------------
# HexMesh -> PolyMesh
# ----------------------------------------------------------------------------

def _cell_faces(cells: np.ndarray, cell: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(n, 4) int32 vertices of the outward faces ``HEX_FACES[local]`` of ``cells[cell]``."""
    flat = cells.reshape(-1)  # one gather from the flat connectivity
    index = (np.asarray(cell, dtype=np.int64) * 8)[:, None] + HEX_FACES[local]
    return flat[index].astype(np.int32, copy=False)


def _quad_keys(quads, n_points: int, second: bool = True, turn: bool = True):
    """Exact keys of quads, whatever their starting vertex or turning sense.

    A quad is known by its two diagonals: ``k1 = lo * P + hi`` for the diagonal
    holding its smallest vertex ``lo`` (``hi`` the vertex opposite), ``k2`` the same
    for the other diagonal. ``turns`` is True when the vertex after ``lo`` is the
    smaller end of the other diagonal: a face seen from its two cells turns both
    ways, a boundary quad listed outward turns like its cell's face.

    ``quads`` is an (n, 4) array or its four columns. Returns ``(k1, k2, turns)``
    (int64, int64, bool), ``k2`` / ``turns`` None when not asked for.
    """
    a, b, c, d = (quads[:, j] for j in range(4)) if isinstance(quads, np.ndarray) else quads
    lo0, hi0 = np.minimum(a, c), np.maximum(a, c)
    lo1, hi1 = np.minimum(b, d), np.maximum(b, d)
    first = lo0 < lo1
    lo = np.where(first, lo0, lo1)
    p = np.int64(n_points)
    k1 = lo.astype(np.int64) * p + np.where(first, hi0, hi1)
    k2 = turns = None
    if second or turn:
        other_lo = np.where(first, lo1, lo0)
    if second:
        k2 = other_lo.astype(np.int64) * p + np.where(first, hi1, hi0)
    if turn:
        # vertex after lo: a->b, c->d, b->c, d->a
        after = np.where(first, np.where(lo == a, b, d), np.where(lo == b, c, a))
        turns = after == other_lo
    return k1, k2, turns


class _FaceSource:
    """Face ``f`` < 6H is face ``f % 6`` of cell ``f // 6``; ``f`` >= 6H is boundary quad ``f - 6H``.

    Sort words are ``key << (index_bits + 1) | turn << index_bits | f``: equal keys
    come together, the two turning senses of one face apart by their turn bit.
    """

    def __init__(self, cells, boundary_quads, n_points):
        self.cells = cells
        self.quads = boundary_quads
        self.n_points = n_points
        self.n_cell_faces = 6 * cells.shape[0]
        self.n_total = self.n_cell_faces + boundary_quads.shape[0]
        self.index_bits = max(1, int(self.n_total - 1).bit_length())
        self.key_bits = 63 - self.index_bits
        # The exact key lo * P + hi when it fits beside the index and turn bit, else a
        # hash of both diagonals (P = 24.7 M points, 145 M faces: 50 + 28 + 1 > 64 bits).
        self.exact = n_points * n_points <= (1 << self.key_bits)

    def vertices(self, ids: np.ndarray) -> np.ndarray:
        """(n, 4) vertices of faces ``ids``."""
        is_cell = ids < self.n_cell_faces
        if is_cell.all():
            cell, local = np.divmod(ids, 6)
            return _cell_faces(self.cells, cell, local)
        out = np.empty((ids.shape[0], 4), dtype=np.int32)
        cell, local = np.divmod(ids[is_cell], 6)
        out[is_cell] = _cell_faces(self.cells, cell, local)
        out[~is_cell] = self.quads[ids[~is_cell] - self.n_cell_faces]
        return out

    def chunks(self):
        """(ids, columns a, b, c, d) of every face: each local face of a block of
        cells, then blocks of boundary quads."""
        n_cells = self.cells.shape[0]
        step = max(1, _CHUNK // 6)
        for start in range(0, n_cells, step):
            rows = self.cells[start:start + step]
            base = 6 * np.arange(start, start + rows.shape[0], dtype=np.uint64)
            for local, corners in enumerate(HEX_FACES):
                yield base + np.uint64(local), [rows[:, k] for k in corners]
        for start in range(0, self.quads.shape[0], _CHUNK):
            quads = self.quads[start:start + _CHUNK]
            ids = np.arange(self.n_cell_faces + start, self.n_cell_faces + start + quads.shape[0],
                            dtype=np.uint64)
            yield ids, [quads[:, k] for k in range(4)]

    def words(self, ids, columns) -> np.ndarray:
        k1, k2, turn = _quad_keys(columns, self.n_points, second=not self.exact)
        if self.exact:
            key = k1.view(np.uint64)
        else:
            with np.errstate(over="ignore"):
                key = (k1.view(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
                       ^ k2.view(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F))
                key ^= key >> np.uint64(31)
                key *= np.uint64(0xD6E8FEB86659FD93)
            key >>= np.uint64(64 - self.key_bits)
        return (key << np.uint64(self.index_bits + 1)) | (turn.astype(np.uint64) << np.uint64(self.index_bits)) | ids


def _match_faces(source: _FaceSource) -> "_Pairs":
    """Pair the copies of each face: one in-place ``np.sort`` of the packed words of all
    cell faces and listed quads.

    In a consistent mesh every face occurs exactly twice (two cells, or a cell and its
    listed quad), so a run of two equal keys is a face; runs of one are faces that
    lack their other copy; longer runs (a face in three cells, or different faces
    whose hashed keys collide) are resolved with exact keys. Boundary pairs are also
    compared exactly (cheap: the boundary is a small part of the faces).

    Raises MeshError for a face shared by more than two cells.
    """
    packed = np.empty(source.n_total, dtype=np.uint64)
    filled = 0
    for ids, columns in source.chunks():  # filled in place: no second copy of the words
        packed[filled:filled + ids.shape[0]] = source.words(ids, columns)
        filled += ids.shape[0]
    packed.sort()
    out = _Pairs(source.n_total)
    start = 0
    key_shift = np.uint64(source.index_bits + 1)
    while start < packed.shape[0]:
        stop = min(packed.shape[0], start + _CHUNK)
        if stop < packed.shape[0]:  # end the slice on a change of key: runs stay whole
            key_stop = packed[stop] >> key_shift
            back = int(np.searchsorted(packed[start:stop] >> key_shift, key_stop))
            if back > 0:
                stop = start + back
            else:  # one run longer than a slice: take all of it
                stop = start + int(np.searchsorted(packed[start:] >> key_shift, key_stop, side="right"))
        _pair_sorted(source, packed[start:stop], out)
        start = stop
    del packed
    if out.suspects:
        _pair_exact(source, np.concatenate(out.suspects), out)
    return out


def _pair_sorted(source, words, out) -> None:
    """Pairs in one slice of the sorted words."""
    key = words >> np.uint64(source.index_bits + 1)
    ids = (words & np.uint64((1 << source.index_bits) - 1)).astype(np.int64)
    turn = ((words >> np.uint64(source.index_bits)) & np.uint64(1)).astype(bool)
    n = key.shape[0]
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(key[1:], key[:-1], out=new[1:])
    run_start = np.flatnonzero(new)
    run_length = np.diff(np.append(run_start, n))
    out.singles.append(ids[run_start[run_length == 1]].astype(np.int32))
    two = run_start[run_length == 2]
    # Within a run the order is by turn, then id: put the lower id first.
    a, b = ids[two], ids[two + 1]
    ta, tb = turn[two], turn[two + 1]
    swap = a > b
    i, j = np.where(swap, b, a), np.where(swap, a, b)
    boundary = (i < source.n_cell_faces) & (j >= source.n_cell_faces)
    if boundary.any():
        # A listed quad must be exactly its cell's face: compared exactly (the boundary is
        # a small part of the faces). Internal pairs need no check: a face of a consistent
        # mesh occurs exactly twice, so two different faces whose keys collide make a run
        # of four (resolved exactly below), never a run of two.
        check = boundary
        k1i, k2i, _ = _quad_keys(source.vertices(i[check]), source.n_points, turn=False)
        k1j, k2j, _ = _quad_keys(source.vertices(j[check]), source.n_points, turn=False)
        differ = np.zeros(i.shape[0], dtype=bool)
        differ[check] = (k1i != k1j) | (k2i != k2j)
        if differ.any():
            out.suspects.append(np.concatenate([i[differ], j[differ]]))
            keep = ~differ
            i, j, ta, tb, boundary = i[keep], j[keep], ta[keep], tb[keep], boundary[keep]
    out.add_pairs(source, i, j, ta == tb, boundary)
    long_runs = run_length > 2
    if long_runs.any():
        starts, lengths = run_start[long_runs], run_length[long_runs]
        members = np.repeat(starts, lengths) + (np.arange(lengths.sum())
                                                - np.repeat(np.cumsum(lengths) - lengths, lengths))
        out.suspects.append(ids[members])


class _Pairs:
    """What face matching found: (i, j) pairs of face ids (i < j, int32, in preallocated
    arrays: at most one pair per two faces), single ids, and the counts of faces turning
    the wrong way."""

    def __init__(self, n_total: int):
        self._i = np.empty(n_total // 2 + 1, dtype=np.int32)
        self._j = np.empty(n_total // 2 + 1, dtype=np.int32)
        self.n = 0
        self.singles, self.suspects = [], []
        self.bad_internal = 0
        self.bad_boundary = 0

    @property
    def i(self) -> np.ndarray:
        return self._i[:self.n]

    @property
    def j(self) -> np.ndarray:
        return self._j[:self.n]

    def add_pairs(self, source, i, j, same_turn, boundary) -> None:
        # The two cells of an internal face see it turning opposite ways (else they
        # disagree on their orientation); a listed boundary quad turns like its cell's
        # outward face.
        internal = j < source.n_cell_faces
        self.bad_internal += int((internal & same_turn).sum())
        self.bad_boundary += int((boundary & ~same_turn).sum())
        if self.n + i.shape[0] > self._i.shape[0]:  # only when faces occur more than twice
            raise MeshError("more face pairs than faces allow: a face is shared by more than two cells")
        self._i[self.n:self.n + i.shape[0]] = i
        self._j[self.n:self.n + i.shape[0]] = j
        self.n += i.shape[0]

    def singles_array(self) -> np.ndarray:
        return np.concatenate(self.singles) if self.singles else np.empty(0, dtype=np.int32)


def _pair_exact(source, ids, out) -> None:
    """Pair the faces ``ids`` by their exact keys (long runs and collided hashes)."""
    ids = np.unique(ids)
    k1, k2, turn = _quad_keys(source.vertices(ids), source.n_points)
    order = np.lexsort((ids, k2, k1))
    ids, k1, k2, turn = ids[order], k1[order], k2[order], turn[order]
    new = np.concatenate([[True], (k1[1:] != k1[:-1]) | (k2[1:] != k2[:-1])])
    run_start = np.flatnonzero(new)
    run_length = np.diff(np.append(run_start, ids.shape[0]))
    if np.any(run_length > 2):
        first = run_start[run_length > 2][0]
        _raise_shared(source, ids[first:first + 3])
    out.singles.append(ids[run_start[run_length == 1]].astype(np.int32))
    two = run_start[run_length == 2]
    i, j = ids[two], ids[two + 1]
    boundary = (i < source.n_cell_faces) & (j >= source.n_cell_faces)
    out.add_pairs(source, i, j, turn[two] == turn[two + 1], boundary)


def _raise_shared(source, ids) -> None:
    cells = sorted({int(f // 6) for f in ids if f < source.n_cell_faces})
    raise MeshError(f"a face is shared by more than two cells (cells {cells}): the mesh is not conforming")


# Signs of the 8 corners in the centre Jacobian (sums of +side minus -side nodes
# along xi, eta, zeta of a VTK hexahedron).
_CENTRE_AXES = np.array([
    [-1, 1, 1, -1, -1, 1, 1, -1],
    [-1, -1, 1, 1, -1, -1, 1, 1],
    [-1, -1, -1, -1, 1, 1, 1, 1],
], dtype=np.float64)


_CENTRE_SIDES = [(np.flatnonzero(row > 0), np.flatnonzero(row < 0)) for row in _CENTRE_AXES]


def _check_right_handed(points, hexes, mesh) -> None:
    """Refuse left-handed or flat cells: their faces would all point inward."""
    bad = []
    for start in range(0, hexes.shape[0], 1 << 16):
        rows_t = hexes[start:start + (1 << 16)].T
        # Corners as (3, 8, n): every coordinate of every corner a contiguous row.
        c = np.stack([points[:, k][rows_t] for k in range(3)])
        # Centre Jacobian columns d x / d(xi, eta, zeta), (3, n) each: +side minus -side
        # corner sums (plain adds: a threaded BLAS product on tiny matrices spins on a busy
        # machine).
        j0, j1, j2 = ((c[:, p0] + c[:, p1]) + (c[:, p2] + c[:, p3])
                      - ((c[:, m0] + c[:, m1]) + (c[:, m2] + c[:, m3]))
                      for (p0, p1, p2, p3), (m0, m1, m2, m3) in _CENTRE_SIDES)
        det = (j0[0] * (j1[1] * j2[2] - j1[2] * j2[1]) - j0[1] * (j1[0] * j2[2] - j1[2] * j2[0])
               + j0[2] * (j1[0] * j2[1] - j1[1] * j2[0]))
        bad.append(start + np.flatnonzero(~(det > 0)))
    bad = np.concatenate(bad) if bad else np.empty(0, dtype=np.int64)
    if bad.size:
        regions = sorted({tuple(mesh.regions[r]) for r in np.asarray(mesh.cell_region)[bad]}) \
            if len(mesh.regions) else []
        raise MeshError(f"{bad.size} hexahedra are inverted or flat at their centre (first: cell "
                        f"{int(bad[0])}); OpenFOAM needs right-handed VTK-ordered cells", regions)


def to_polymesh(mesh) -> PolyMesh:
    """Convert a :class:`~vascmesh.mesh.hexmesh.HexMesh` into OpenFOAM's face-based form.

    Parameters
    ----------
    mesh : HexMesh (points in mm, right-handed VTK hexahedra as int32 or int64,
        outward boundary quads with patch ids).

    Returns
    -------
    PolyMesh with internal faces in upper-triangular order and the boundary faces
    grouped by patch in ``mesh.patch_names`` order (by owner within a patch). Points
    not used by any cell are dropped (checkMesh reports them as errors). The mesh's
    hexahedra are referenced, not copied (unless points are dropped).

    Raises
    ------
    MeshError
        Inverted cells; a face shared by more than two cells; boundary quads of the
        mesh that are not on the boundary of the cells, or cell faces on the
        boundary that no patch lists; boundary quads not oriented outward.
    WriteError
        More cells, faces or points than 32-bit labels hold.
    """
    hexes = np.asarray(mesh.hexahedra)
    points = np.asarray(mesh.points, dtype=np.float64)
    if hexes.ndim != 2 or hexes.shape[1] != 8 or not np.issubdtype(hexes.dtype, np.integer):
        raise MeshError(f"hexahedra must be (H, 8) integers, got {hexes.shape} {hexes.dtype}")
    n_cells = hexes.shape[0]
    if n_cells == 0:
        raise MeshError("the mesh has no cells")
    if hexes.min() < 0 or hexes.max() >= points.shape[0]:
        raise MeshError("hexahedra refer to points that do not exist")
    boundary_quads = np.asarray(mesh.boundary_faces).reshape(-1, 4)
    boundary_patch = np.asarray(mesh.boundary_patch, dtype=np.int64)
    if 6 * n_cells + boundary_quads.shape[0] > _LABEL_MAX or points.shape[0] > _LABEL_MAX:
        raise WriteError(f"{n_cells} cells / {points.shape[0]} points exceed OpenFOAM's 32-bit labels")
    _check_right_handed(points, hexes, mesh)

    # Drop unused points, renumbering in their original order.
    used = np.zeros(points.shape[0], dtype=bool)
    for start in range(0, n_cells, _CHUNK):
        used[hexes[start:start + _CHUNK].ravel()] = True
    if not used.all():
        new_index = (np.cumsum(used) - 1).astype(np.int32)
        points = points[used]
        hexes = new_index[hexes]
        if boundary_quads.size and not used[boundary_quads].all():
            raise MeshError("boundary quads use points that belong to no cell")
        boundary_quads = new_index[boundary_quads]

    n_patches = len(mesh.patch_names)
    if boundary_quads.shape[0] != boundary_patch.shape[0]:
        raise MeshError("boundary_faces and boundary_patch differ in length")
    if boundary_patch.size and (boundary_patch.min() < 0 or boundary_patch.max() >= n_patches):
        raise MeshError("boundary_patch refers to a patch that patch_names does not list")
    if boundary_quads.size and (boundary_quads.min() < 0 or boundary_quads.max() >= points.shape[0]):
        raise MeshError("boundary quads refer to points that do not exist")

    source = _FaceSource(hexes, boundary_quads, points.shape[0])
    found = _match_faces(source)
    n_cf = source.n_cell_faces
    pair_i, pair_j, single = found.i, found.j, found.singles_array()

    # Pairs: two cell faces = internal face; a cell face and a listed quad = boundary face.
    n_pairs = pair_i.shape[0]
    n_internal = int(np.count_nonzero(pair_j < n_cf))
    n_listed_twice = int(np.count_nonzero(pair_i >= n_cf))
    lonely_cell = int((single < n_cf).sum())
    not_boundary = int((single >= n_cf).sum()) + 2 * n_listed_twice
    if lonely_cell or not_boundary:
        n_boundary = lonely_cell + n_pairs - n_internal - n_listed_twice
        raise MeshError(f"the mesh lists {boundary_quads.shape[0]} boundary quads but its cells have "
                        f"{n_boundary} boundary faces: {lonely_cell} cell faces on the boundary are in "
                        f"no patch, {not_boundary} listed quads are not on the boundary (or are listed "
                        "twice)")
    if found.bad_boundary:
        raise MeshError(f"{found.bad_boundary} boundary quads are not oriented outward "
                        "(their right-hand normal points into the cell)")
    if found.bad_internal:
        raise MeshError(f"{found.bad_internal} internal faces are ordered the same way by both their "
                        "cells (the cells are not consistently oriented)")
    owner = np.empty(n_pairs, dtype=np.int32)
    face_local = np.empty(n_pairs, dtype=np.int8)
    neighbour = np.empty(n_internal, dtype=np.int32)
    cell_bits = max(1, int(n_cells - 1).bit_length())
    # i < j, so cell(i) <= cell(j): i is the owner's copy. One sort of (owner, neighbour,
    # local face) words gives upper-triangular order; (patch, owner, local face) words
    # group the boundary.
    internal_words = np.empty(n_internal, dtype=np.uint64)
    boundary_words = np.empty(n_pairs - n_internal, dtype=np.uint64)
    patch_size = np.zeros(n_patches, dtype=np.int64)
    hi_shift, mid_shift = np.uint64(cell_bits + 3), np.uint64(3)
    n_int = n_bnd = 0
    for s in range(0, n_pairs, _CHUNK):
        i, j = pair_i[s:s + _CHUNK].astype(np.int64), pair_j[s:s + _CHUNK].astype(np.int64)
        cell, local = np.divmod(i, 6)
        inner = j < n_cf
        if np.any(cell[inner] == j[inner] // 6):
            raise MeshError(f"cell {int(cell[inner][cell[inner] == j[inner] // 6][0])} has two identical faces")
        w = (cell.astype(np.uint64) << mid_shift) | local.astype(np.uint64)  # (owner, local face)
        w_int = ((cell[inner].astype(np.uint64) << hi_shift) | ((j[inner] // 6).astype(np.uint64) << mid_shift)
                 | local[inner].astype(np.uint64))
        patch = boundary_patch[j[~inner] - n_cf]
        w_bnd = (patch.astype(np.uint64) << hi_shift) | w[~inner]
        internal_words[n_int:n_int + w_int.shape[0]] = w_int
        boundary_words[n_bnd:n_bnd + w_bnd.shape[0]] = w_bnd
        patch_size += np.bincount(patch, minlength=n_patches)
        n_int += w_int.shape[0]
        n_bnd += w_bnd.shape[0]
    del found, pair_i, pair_j
    _decode_sorted(internal_words, cell_bits, owner[:n_internal], face_local[:n_internal], neighbour)
    del internal_words
    _decode_sorted(boundary_words, cell_bits, None, face_local[n_internal:], owner[n_internal:])
    patch_start = n_internal + np.concatenate([[0], np.cumsum(patch_size)[:-1]]).astype(np.int64)
    return PolyMesh(points=points, cells=hexes, owner=owner, face_local=face_local,
                    neighbour=neighbour, patch_names=list(mesh.patch_names),
                    patch_types=[patch_type(n) for n in mesh.patch_names],
                    patch_start=patch_start, patch_size=patch_size, n_cells=n_cells)


def _decode_sorted(words, cell_bits, first_out, local_out, second_out) -> None:
    """Sort ``words`` = first << (cell_bits + 3) | second << 3 | local in place and write
    the fields in that order (``first_out`` may be None)."""
    words.sort()
    low_mask = np.uint64((1 << cell_bits) - 1)
    for s in range(0, words.shape[0], _CHUNK):
        w = words[s:s + _CHUNK]
        if first_out is not None:
            first_out[s:s + _CHUNK] = w >> np.uint64(cell_bits + 3)
        second_out[s:s + _CHUNK] = (w >> np.uint64(3)) & low_mask
        local_out[s:s + _CHUNK] = w & np.uint64(7)


# ----------------------------------------------------------------------------
# Vectorised text rendering: fixed-width rows built in uint8 buffers
# ----------------------------------------------------------------------------

def _digit_words(pad: str) -> np.ndarray:
    """(10000,) uint32 whose bytes are the 4 characters of 0..9999, zero- or space-padded."""
    text = "".join(f"{v:04d}" if pad == "0" else f"{v:4d}" for v in range(10000))
    return np.frombuffer(text.encode(), dtype=np.uint8).view(np.uint32).copy()


_ZERO4 = _digit_words("0")
_LEAD4 = _digit_words(" ")
# One look-up per group of 4 digits: entry g + 10000 * (more digits to the left) of
# _LOW_GROUP is the lowest group ("   0" for zero); of _HIGH_GROUP a higher group,
# all spaces when the number has no digits there.
_LOW_GROUP = np.concatenate([_LEAD4, _ZERO4])
_HIGH_GROUP = np.concatenate([_LEAD4, _ZERO4])
_HIGH_GROUP[0] = np.frombuffer(b"    ", dtype=np.uint8).view(np.uint32)[0]
_POW10 = 10 ** np.arange(20, dtype=np.uint64)


def _uint_chars(values: np.ndarray, width: int) -> np.ndarray:
    """(n, width) uint8: integers 0 <= v < 2^32 right-aligned in ``width`` characters
    (space-padded), four digits per table look-up."""
    v = np.asarray(values).astype(np.uint32, copy=False)
    n_groups = max(1, -(-width // 4))
    words = np.empty((v.shape[0], n_groups), dtype=np.uint32)
    ten_thousand = np.uint32(10000)
    for k in range(n_groups):  # group k: digits 4k .. 4k+3 from the right
        quotient = v // ten_thousand
        index = (v - quotient * ten_thousand) + (quotient > 0) * ten_thousand
        words[:, -1 - k] = (_LOW_GROUP if k == 0 else _HIGH_GROUP)[index]
        v = quotient
    return words.view(np.uint8).reshape(words.shape[0], 4 * n_groups)[:, 4 * n_groups - width:]


def _fraction_chars(values: np.ndarray, decimals: int) -> np.ndarray:
    """(n, decimals) uint8: zero-padded digits of integers 0 <= v < 10^decimals (<= 16)."""
    n_groups = -(-decimals // 4)
    v = values * _POW10[4 * n_groups - decimals]  # left-aligned in whole groups of 4
    # Two 32-bit halves of 8 digits: 32-bit division is several times faster.
    high = v // np.uint64(10**8)
    halves = [(v - high * np.uint64(10**8)).astype(np.uint32), high.astype(np.uint32)]
    words = np.empty((values.shape[0], n_groups), dtype=np.uint32)
    ten_thousand = np.uint32(10000)
    for k in range(n_groups):
        half = halves[k // 2]
        if k % 2 == 0:
            quotient = half // ten_thousand
            words[:, -1 - k] = _ZERO4[half - quotient * ten_thousand]
        else:
            words[:, -1 - k] = _ZERO4[quotient]
    return words.view(np.uint8).reshape(values.shape[0], 4 * n_groups)[:, :decimals]


def _label_width(values: np.ndarray) -> int:
    return len(str(int(values.max()))) if values.size else 1


def _label_rows(rows: np.ndarray, prefix: str = "", suffix: str = "\n", width: int | None = None) -> memoryview:
    """Rows of labels as text (ASCII bytes), ``prefix a b c suffix`` per row, each label
    right-aligned in ``width`` characters (default: the widest)."""
    rows = rows.reshape(rows.shape[0], -1)
    n, m = rows.shape
    width = _label_width(rows) if width is None else width
    pre, suf = prefix.encode(), suffix.encode()
    # Row: prefix, then m blocks of (label, one separator) whose last separator is the
    # suffix's first character, then the rest of the suffix.
    row_len = len(pre) + m * (width + 1) + len(suf) - 1
    out = np.empty((n, row_len), dtype=np.uint8)
    if pre:
        out[:, :len(pre)] = np.frombuffer(pre, dtype=np.uint8)
    blocks = out[:, len(pre):len(pre) + m * (width + 1)].reshape(n, m, width + 1)
    blocks[:, :, :width] = _uint_chars(rows.reshape(-1), width).reshape(n, m, width)
    separators = np.full(m, ord(" "), dtype=np.uint8)
    separators[-1] = suf[0]
    blocks[:, :, width] = separators
    out[:, len(pre) + m * (width + 1):] = np.frombuffer(suf[1:], dtype=np.uint8)
    return memoryview(out).cast("B")  # written as is: no copy into a bytes object


def _vector_rows(rows: np.ndarray, decimals: int, whole_width: int | None = None) -> memoryview:
    """Rows ``(x y z)`` (ASCII bytes) in fixed point with ``decimals`` digits (1..16),
    right-aligned."""
    n, m = rows.shape
    values = rows.reshape(-1)
    q = np.rint(np.abs(values) * 10.0 ** decimals).astype(np.uint64)
    whole = q // _POW10[decimals]
    frac = q - whole * _POW10[decimals]
    if whole_width is None:
        whole_width = _label_width(whole)
    field = 1 + whole_width + 1 + decimals  # sign slot, whole digits, '.', decimals
    out = np.empty((n, 1 + m * (field + 1) + 1), dtype=np.uint8)
    out[:, 0] = ord("(")
    blocks = out[:, 1:1 + m * (field + 1)].reshape(n, m, field + 1)  # a view
    blocks[:, :, 0] = ord(" ")
    blocks[:, :, 1:1 + whole_width] = _uint_chars(whole, whole_width).reshape(n, m, whole_width)
    blocks[:, :, 1 + whole_width] = ord(".")
    blocks[:, :, 2 + whole_width:field] = _fraction_chars(frac, decimals).reshape(n, m, decimals)
    separators = np.full(m, ord(" "), dtype=np.uint8)
    separators[-1] = ord(")")
    blocks[:, :, field] = separators
    out[:, -1] = ord("\n")
    neg = np.flatnonzero((values < 0) & (q > 0))
    if neg.size:  # the sign goes just before the first digit
        n_digits = 1 + (whole[neg][:, None] >= _POW10[1:whole_width][None, :]).sum(axis=1)
        blocks[neg // m, neg % m, whole_width - n_digits] = ord("-")
    return memoryview(out).cast("B")  # written as is: no copy into a bytes object


def _decimals_for(values: np.ndarray, digits: int) -> int:
    """Decimals giving ``digits`` significant digits on the largest |value| (1..16)."""
    top = float(np.abs(values).max()) if values.size else 1.0
    if top == 0.0:
        return min(digits, 16)
    magnitude = int(np.floor(np.log10(top)))
    # Keep |value| * 10^decimals well inside uint64.
    return int(np.clip(digits - 1 - magnitude, 1, min(16, 17 - max(0, magnitude + 1))))


def _write_binary(handle, array: np.ndarray) -> None:
    handle.write(memoryview(np.ascontiguousarray(array)).cast("B"))


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("vascmesh")
    except Exception:  # noqa: BLE001 - a source checkout without metadata
        return "dev"


def write_polymesh(mesh, directory, scale: float = 1e-3, binary: bool = False,
                   digits: int = _DEFAULT_DIGITS) -> PolyMesh:
    """Write ``constant/polyMesh`` (points, faces, owner, neighbour, boundary) of a case.

    The lists are written in chunks (bounded working memory whatever the mesh size),
    each file through a temporary file renamed into place.

    Parameters
    ----------
    mesh : HexMesh (mm) or an already converted :class:`PolyMesh`.
    directory : the case folder; ``constant/polyMesh`` is created inside it.
    scale : factor from mesh units to metres (1e-3 for mm).
    binary : write the lists in OpenFOAM's binary format (32-bit labels, double
        scalars) instead of ASCII.
    digits : significant digits of the largest coordinate in ASCII (fixed point:
        12 digits give 0.1 nm on a 20 cm network, finer than ``%.10g``).

    Returns
    -------
    The PolyMesh written (points still in mesh units).

    Raises
    ------
    MeshError, WriteError
        As :func:`to_polymesh`; a file that cannot be written.
    """
    poly = mesh if isinstance(mesh, PolyMesh) else to_polymesh(mesh)
    folder = Path(directory) / "constant" / "polyMesh"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WriteError(f"{folder}: cannot create the folder ({exc.strerror})") from exc
    from vascmesh.io._atomic import atomic_open

    version = _version()
    where = "constant/polyMesh"
    n_points, n_faces = poly.points.shape[0], poly.n_faces
    note = (f"nPoints:{n_points}  nCells:{poly.n_cells}  nFaces:{n_faces}  "
            f"nInternalFaces:{poly.n_internal_faces}")
    top_m = float(np.abs(poly.points).max()) * scale
    decimals = _decimals_for(np.array([top_m]), digits)
    whole_width = len(str(int(np.rint(top_m * 10.0 ** decimals)) // 10 ** decimals))
    label_width = len(str(max(n_points - 1, 0)))
    cell_width = len(str(max(poly.n_cells - 1, 0)))

    def chunks(n):
        return ((s, min(n, s + _CHUNK)) for s in range(0, n, _CHUNK))

    def open_list(f, count):
        f.write(f"{count}\n(".encode() if binary else f"{count}\n(\n".encode())

    try:
        with atomic_open(folder / "points", "wb") as f:
            f.write(templates.header("points", "vectorField", where, version, binary).encode())
            open_list(f, n_points)
            for s, e in chunks(n_points):
                rows = poly.points[s:e] * scale
                f.write(memoryview(rows.astype("<f8", copy=False)).cast("B") if binary
                        else _vector_rows(rows, decimals, whole_width))
            f.write(b")\n")
        with atomic_open(folder / "faces", "wb") as f:
            if binary:
                # Binary faces are a faceCompactList: offsets, then the vertex labels.
                f.write(templates.header("faces", "faceCompactList", where, version, True).encode())
                open_list(f, n_faces + 1)
                for s, e in chunks(n_faces + 1):
                    _write_binary(f, (4 * np.arange(s, e, dtype=np.int64)).astype("<i4"))
                f.write(b")\n\n")
                open_list(f, 4 * n_faces)
                for s, e in chunks(n_faces):
                    _write_binary(f, poly.face_vertices(slice(s, e)).astype("<i4", copy=False))
            else:
                f.write(templates.header("faces", "faceList", where, version).encode())
                open_list(f, n_faces)
                for s, e in chunks(n_faces):
                    f.write(_label_rows(poly.face_vertices(slice(s, e)), "4(", ")\n", label_width))
            f.write(b")\n")
        for name, array in (("owner", poly.owner), ("neighbour", poly.neighbour)):
            with atomic_open(folder / name, "wb") as f:
                f.write(templates.header(name, "labelList", where, version, binary, note).encode())
                open_list(f, array.shape[0])
                for s, e in chunks(array.shape[0]):
                    f.write(memoryview(array[s:e].astype("<i4", copy=False)).cast("B") if binary
                            else _label_rows(array[s:e], width=cell_width))
                f.write(b")\n")
        with atomic_open(folder / "boundary", "w") as f:
            f.write(templates.header("boundary", "polyBoundaryMesh", where, version))
            f.write(f"{len(poly.patch_names)}\n(\n")
            for name, kind, start, size in zip(poly.patch_names, poly.patch_types,
                                               poly.patch_start, poly.patch_size):
                groups = "        inGroups        1(wall);\n" if kind == "wall" else ""
                f.write(f"    {name}\n    {{\n        type            {kind};\n{groups}"
                        f"        nFaces          {int(size)};\n        startFace       {int(start)};\n"
                        "    }\n")
            f.write(")\n")
    except OSError as exc:
        raise WriteError(f"{folder}: cannot write the polyMesh ({exc})") from exc
    return poly


# ----------------------------------------------------------------------------
# Boundary conditions and the case
# ----------------------------------------------------------------------------

def _replace_case(tmp: Path, target: Path) -> None:
    """Put the finished case in place of ``target``, which may hold an older case."""
    if not target.exists():
        commit_dir(tmp, target)
        return
    if not target.is_dir():
        raise WriteError(f"{target}: exists and is not a folder")
    entries = list(target.iterdir())
    if entries and not ((target / "system" / "controlDict").exists()
                        or (target / "constant" / "polyMesh").exists()):
        raise WriteError(f"{target}: folder exists, is not empty and is not an OpenFOAM case; "
                         "refusing to replace it")
    commit_dir(tmp, target)  # swapped in now, or with the command's other outputs (io._atomic)


def write_case(mesh, directory, options: CaseOptions | None = None, **overrides) -> PolyMesh:
    """Write a complete OpenFOAM (v1912) case: steady simpleFoam or pulsatile pimpleFoam.

    The case holds ``constant/polyMesh`` (with ``faceZones`` for the anatomical sections
    of flow extensions), ``0/U``, ``0/p`` (kinematic p/rho), ``constant/transportProperties``
    (Newtonian or Carreau-Yasuda), ``constant/turbulenceProperties`` (laminar),
    ``system/{controlDict,fvSchemes,fvSolution}`` with function objects (patch-averaged
    pressure and flow rate of every patch, wall shear stress), ``constant/boundaryData``
    for pulsatile inlets, a README and ``vascmesh.json`` (what ``vascmesh report``
    reads). See :mod:`vascmesh.export.foam_case` for the boundary conditions and the
    schemes. The case is written in a temporary folder beside ``directory`` and renamed
    into place, so a failure leaves no half case.

    Parameters
    ----------
    mesh : HexMesh, points in mm (or another unit, see ``CaseOptions.scale``).
    directory : the case folder to create (an existing case there is replaced).
    options : :class:`~vascmesh.export.foam_case.CaseOptions` (default: steady, parabolic
        0.2 m/s mean inflow, p = 0 outlets, Newtonian blood).
    **overrides : CaseOptions fields replacing those of ``options`` (e.g.
        ``flow_rate=2e-7``, ``profile="plug"``, ``iterations=300``).

    Returns
    -------
    The PolyMesh written.

    Raises
    ------
    WriteError
        The folder cannot be written, or exists and is not an OpenFOAM case; bad options
        or inlet values; a mesh without inlet or outlet patches.
    MeshError
        As :func:`to_polymesh`.
    """
    options = (options or CaseOptions()).with_overrides(**overrides) if overrides else (options or CaseOptions())
    target = Path(directory)
    if not target.parent.exists():
        raise WriteError(f"{target}: folder {target.parent} does not exist")
    poly = to_polymesh(mesh)
    try:
        plan = plan_case(poly, options)
    except WriteError as exc:
        raise WriteError(f"{target}: {exc}") from None
    version = _version()
    files = case_files(plan, version)
    zones = face_zones_text(plan, version)

    try:
        tmp = new_temp_dir(target)  # mode from the umask; a vascmesh temporary, cleaned if killed
    except OSError as exc:
        raise WriteError(f"{target}: cannot create a temporary folder beside it ({exc})") from exc
    try:
        write_polymesh(poly, tmp, scale=options.scale, binary=options.binary, digits=options.digits)
        if zones is not None:
            (tmp / "constant/polyMesh/faceZones").write_text(zones)
        for relative, text in files.items():
            path = tmp / relative
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        _replace_case(tmp, target)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise WriteError(f"{target}: cannot write the case ({exc})") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return poly


def read_case_metadata(case) -> dict:
    """The ``vascmesh.json`` of a case written by :func:`write_case`.

    Raises
    ------
    FormatError
        The case has no (readable) ``vascmesh.json``.
    """
    import json

    path = Path(case) / "vascmesh.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise FormatError(f"{path}: not a vascmesh case ({exc})") from exc


# ----------------------------------------------------------------------------
# Running OpenFOAM (validation)
# ----------------------------------------------------------------------------

def openfoam_environment() -> dict[str, str] | None:
    """The environment to run OpenFOAM's utilities, or None when it is not installed.

    Debian's package puts the binaries in /usr/bin and its ``etc`` in
    /usr/share/openfoam; the utilities need ``WM_PROJECT_DIR`` to find
    ``etc/controlDict``. An environment that already has ``WM_PROJECT_DIR`` (a
    sourced ``etc/bashrc``) is kept as it is.
    """
    env = dict(os.environ)
    path = env.get("PATH", "")
    exe = shutil.which("checkMesh", path=path)
    if exe is None:
        for candidate in ("/usr/bin", "/usr/lib/openfoam/openfoam1912/platforms/linux64GccDPInt32Opt/bin"):
            if os.access(os.path.join(candidate, "checkMesh"), os.X_OK):
                env["PATH"] = candidate + os.pathsep + path
                exe = os.path.join(candidate, "checkMesh")
                break
    if exe is None:
        return None
    if not env.get("WM_PROJECT_DIR"):
        prefix = Path(exe).resolve().parent.parent
        for candidate in (prefix / "share" / "openfoam", Path("/usr/share/openfoam"), prefix):
            if (candidate / "etc" / "controlDict").exists():
                env["WM_PROJECT_DIR"] = str(candidate)
                break
        else:
            return None
    return env


def run_openfoam(utility: str, case, *args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    """Run one OpenFOAM utility on a case (serial); returns the completed process
    (stdout and stderr as text).

    Raises
    ------
    WriteError
        OpenFOAM is not installed (see ``make openfoam``).
    """
    env = openfoam_environment()
    if env is None:
        raise WriteError("OpenFOAM is not installed (run `make openfoam`)")
    with contextlib.suppress(KeyError):
        env.pop("FOAM_SIGFPE")
    return subprocess.run([utility, "-case", str(case), *args], capture_output=True, text=True,
                          env=env, timeout=timeout, check=False)
