"""OpenFOAM export: a polyMesh and a complete steady laminar simpleFoam case.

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

Face extraction is vectorised: the 6 faces of every hexahedron are keyed by
their sorted vertices and sorted once; a key seen twice is an internal face, a
key seen once a boundary face, matched against the mesh's boundary quads.
ASCII text is rendered with numpy (digits of whole arrays at once), not with a
Python loop over rows.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vascmesh.errors import MeshError, WriteError
from vascmesh.export import foam_templates as templates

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
_ROWS_PER_CHUNK = 1 << 19  # rows rendered to text at once (bounded memory)
_DEFAULT_DIGITS = 12  # significant digits of the largest coordinate


@dataclass(eq=False)
class PolyMesh:
    """An OpenFOAM polyMesh as arrays (what ``constant/polyMesh`` holds).

    Attributes
    ----------
    points : (P, 3) float64, in the mesh's units (mm; scaled only when written).
    faces : (F, 4) int64 quads: internal faces first (owner -> neighbour), then the
        boundary faces of each patch in turn (outward).
    owner : (F,) int64 cell that owns each face.
    neighbour : (n_internal,) int64 cell on the other side of each internal face.
    patch_names, patch_types : one per patch, in ``boundary`` order.
    patch_start, patch_size : (n_patches,) first face and number of faces of each patch.
    n_cells : number of cells (hexahedra).
    """

    points: np.ndarray
    faces: np.ndarray
    owner: np.ndarray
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
        return int(self.faces.shape[0])

    def patch_slice(self, name: str) -> slice:
        """Face range of one patch."""
        k = self.patch_names.index(name)
        start = int(self.patch_start[k])
        return slice(start, start + int(self.patch_size[k]))

    def face_area_vectors(self, faces: np.ndarray | None = None) -> np.ndarray:
        """Area vectors (n, 3) of quads (mm^2), as OpenFOAM computes them for a
        non-planar face: the sum of the triangles from the vertex average."""
        faces = self.faces if faces is None else faces
        corners = self.points[faces]
        centre = corners.mean(axis=1, keepdims=True)
        nxt = np.roll(corners, -1, axis=1)
        return 0.5 * np.cross(corners - centre, nxt - centre).sum(axis=1)


def patch_type(name: str) -> str:
    """OpenFOAM patch type of a vascmesh patch: ``wall`` for the wall, ``patch`` for caps."""
    return "wall" if name == "wall" else "patch"


# ----------------------------------------------------------------------------
# HexMesh -> PolyMesh
# ----------------------------------------------------------------------------

def _sorted_columns(quads: np.ndarray):
    """The four vertex columns of each quad in increasing order (a 5-comparator sorting
    network: much faster than ``np.sort(axis=1)`` on rows of 4)."""
    a, b, c, d = (quads[:, j] for j in range(4))
    a, b = np.minimum(a, b), np.maximum(a, b)
    c, d = np.minimum(c, d), np.maximum(c, d)
    a, c = np.minimum(a, c), np.maximum(a, c)
    b, d = np.minimum(b, d), np.maximum(b, d)
    b, c = np.minimum(b, c), np.maximum(b, c)
    return a, b, c, d


def _face_keys(quads: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Two uint64 words that identify a quad whatever its vertex order or start."""
    a, b, c, d = _sorted_columns(np.asarray(quads, dtype=np.int64))
    # Labels are < 2^31, so both words are non-negative int64 viewed as uint64.
    return ((a << 32) | b).view(np.uint64), ((c << 32) | d).view(np.uint64)


def _void_keys(k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
    """Both key words as one 16-byte value per face (for set operations)."""
    return np.ascontiguousarray(np.stack([k1, k2], axis=1)).view("V16").ravel()


def _sort_keys(k1: np.ndarray, k2: np.ndarray):
    """An order that puts equal (k1, k2) keys next to each other, and the sorted keys.

    One argsort of a 64-bit mix of both words (about 5x faster than a two-key
    lexsort); a collision of the mix between different faces that end up
    adjacent is detected and answered with the exact lexsort.
    """
    with np.errstate(over="ignore"):
        mixed = k1 * np.uint64(0x9E3779B97F4A7C15) + (k2 ^ (k2 >> np.uint64(29)))
    order = np.argsort(mixed)
    m = mixed[order]
    k1s, k2s = k1[order], k2[order]
    same_key = (k1s[1:] == k1s[:-1]) & (k2s[1:] == k2s[:-1])
    if np.any((m[1:] == m[:-1]) & ~same_key):
        order = np.lexsort((k2, k1))
        k1s, k2s = k1[order], k2[order]
        same_key = (k1s[1:] == k1s[:-1]) & (k2s[1:] == k2s[:-1])
    return order, same_key


# Signs of the 8 corners in the centre Jacobian (sums of +side minus -side nodes
# along xi, eta, zeta of a VTK hexahedron).
_CENTRE_AXES = np.array([
    [-1, 1, 1, -1, -1, 1, 1, -1],
    [-1, -1, 1, 1, -1, -1, 1, 1],
    [-1, -1, -1, -1, 1, 1, 1, 1],
], dtype=np.float64)


def _check_right_handed(mesh) -> None:
    """Refuse left-handed or flat cells: their faces would all point inward."""
    points = np.asarray(mesh.points, dtype=np.float64)
    hexes = np.asarray(mesh.hexahedra)
    bad = []
    for start in range(0, hexes.shape[0], 1 << 18):
        corners = points[hexes[start:start + (1 << 18)]]
        axes = np.einsum("ak,nkj->naj", _CENTRE_AXES, corners)
        det = np.einsum("nj,nj->n", axes[:, 0], np.cross(axes[:, 1], axes[:, 2]))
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
    mesh : HexMesh (points in mm, right-handed VTK hexahedra, outward boundary quads
        with patch ids).

    Returns
    -------
    PolyMesh with internal faces in upper-triangular order and the boundary faces
    grouped by patch in ``mesh.patch_names`` order. Points not used by any cell are
    dropped (checkMesh reports them as errors).

    Raises
    ------
    MeshError
        Inverted cells; a face shared by more than two cells; boundary quads of the
        mesh that are not on the boundary of the cells, or cell faces on the
        boundary that no patch lists; boundary quads not oriented outward.
    WriteError
        More cells, faces or points than 32-bit labels hold.
    """
    hexes = np.asarray(mesh.hexahedra, dtype=np.int64)
    points = np.asarray(mesh.points, dtype=np.float64)
    n_cells = hexes.shape[0]
    if hexes.ndim != 2 or hexes.shape[1] != 8:
        raise MeshError(f"hexahedra must be (H, 8), got {hexes.shape}")
    if n_cells == 0:
        raise MeshError("the mesh has no cells")
    if hexes.min() < 0 or hexes.max() >= points.shape[0]:
        raise MeshError("hexahedra refer to points that do not exist")
    if 6 * n_cells > _LABEL_MAX or points.shape[0] > _LABEL_MAX:
        raise WriteError(f"{n_cells} cells / {points.shape[0]} points exceed OpenFOAM's 32-bit labels")
    _check_right_handed(mesh)

    # Drop unused points, renumbering in their original order.
    used = np.zeros(points.shape[0], dtype=bool)
    used[hexes.ravel()] = True
    boundary_quads = np.asarray(mesh.boundary_faces, dtype=np.int64).reshape(-1, 4)
    boundary_patch = np.asarray(mesh.boundary_patch, dtype=np.int64)
    if not used.all():
        new_index = np.cumsum(used) - 1
        points = points[used]
        hexes = new_index[hexes]
        if boundary_quads.size and not used[boundary_quads].all():
            raise MeshError("boundary quads use points that belong to no cell")
        boundary_quads = new_index[boundary_quads]

    n_points = points.shape[0]
    faces = hexes[:, HEX_FACES].reshape(-1, 4)  # (6H, 4), outward from their cell
    cells = np.repeat(np.arange(n_cells, dtype=np.int64), 6)
    k1, k2 = _face_keys(faces, n_points)
    order, same = _sort_keys(k1, k2)
    if np.any(same[1:] & same[:-1]):
        i = int(np.flatnonzero(same[1:] & same[:-1])[0]) + 1
        shared = np.unique(cells[order[i - 1:i + 2]])
        raise MeshError(f"a face is shared by more than two cells (cells {shared.tolist()}): "
                        "the mesh is not conforming")
    first = np.flatnonzero(same)  # sorted position of the first copy of each internal face
    a, b = order[first], order[first + 1]
    a_owns = cells[a] < cells[b]
    if np.any(cells[a] == cells[b]):
        raise MeshError(f"cell {int(cells[a][cells[a] == cells[b]][0])} has two identical faces")
    own_face = np.where(a_owns, a, b)  # owner's outward face points to the neighbour
    int_owner = cells[own_face]
    int_neighbour = np.where(a_owns, cells[b], cells[a])
    tri = np.argsort(int_owner * n_cells + int_neighbour)  # upper-triangular order
    int_faces = faces[own_face[tri]]
    int_owner = int_owner[tri]
    int_neighbour = int_neighbour[tri]

    single = np.ones(order.shape[0], dtype=bool)
    single[first] = False
    single[first + 1] = False
    bnd = order[single]  # cell faces on the boundary
    bk1, bk2 = k1[bnd], k2[bnd]

    # Match the mesh's boundary quads (and their patches) to the boundary cell faces.
    n_patches = len(mesh.patch_names)
    if boundary_quads.shape[0] != boundary_patch.shape[0]:
        raise MeshError("boundary_faces and boundary_patch differ in length")
    if boundary_patch.size and (boundary_patch.min() < 0 or boundary_patch.max() >= n_patches):
        raise MeshError("boundary_patch refers to a patch that patch_names does not list")
    mk1, mk2 = _face_keys(boundary_quads, n_points)
    cell_order = np.lexsort((bk2, bk1))
    mesh_order = np.lexsort((mk2, mk1))
    if (bnd.shape[0] != boundary_quads.shape[0]
            or np.any(bk1[cell_order] != mk1[mesh_order]) or np.any(bk2[cell_order] != mk2[mesh_order])):
        cell_keys = _void_keys(bk1, bk2)
        mesh_keys = _void_keys(mk1, mk2)
        unlisted = int((~np.isin(cell_keys, mesh_keys)).sum())
        not_boundary = int((~np.isin(mesh_keys, cell_keys)).sum())
        raise MeshError(f"the mesh lists {boundary_quads.shape[0]} boundary quads but its cells have "
                        f"{bnd.shape[0]} boundary faces: {unlisted} cell faces on the boundary are in "
                        f"no patch, {not_boundary} listed quads are not on the boundary (or are listed "
                        "twice)")
    # Positions aligned: bnd[cell_order[i]] is the same face as boundary_quads[mesh_order[i]].
    face_cell = faces[bnd[cell_order]]
    quad_mesh = boundary_quads[mesh_order]
    # Same orientation iff the mesh quad's second vertex follows its first in the cell face.
    pos = np.argmax(face_cell == quad_mesh[:, :1], axis=1)
    follows = face_cell[np.arange(pos.shape[0]), (pos + 1) % 4] == quad_mesh[:, 1]
    if not follows.all():
        raise MeshError(f"{int((~follows).sum())} boundary quads are not oriented outward "
                        "(their right-hand normal points into the cell)")
    b_faces = face_cell
    b_owner = cells[bnd[cell_order]]
    b_patch = boundary_patch[mesh_order]
    group = np.lexsort((b_owner, b_patch))
    b_faces, b_owner, b_patch = b_faces[group], b_owner[group], b_patch[group]
    patch_size = np.bincount(b_patch, minlength=n_patches).astype(np.int64)
    n_internal = int_faces.shape[0]
    patch_start = n_internal + np.concatenate([[0], np.cumsum(patch_size)[:-1]]).astype(np.int64)

    return PolyMesh(points=points,
                    faces=np.concatenate([int_faces, b_faces]),
                    owner=np.concatenate([int_owner, b_owner]),
                    neighbour=int_neighbour,
                    patch_names=list(mesh.patch_names),
                    patch_types=[patch_type(n) for n in mesh.patch_names],
                    patch_start=patch_start,
                    patch_size=patch_size,
                    n_cells=n_cells)


# ----------------------------------------------------------------------------
# Vectorised text rendering
# ----------------------------------------------------------------------------

_POW10 = 10 ** np.arange(19, dtype=np.uint64)


def _uint_columns(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Digits of non-negative integers, right-aligned: chars (n, W) uint8 and a keep mask."""
    top = int(values.max()) if values.size else 0
    # 32-bit division is several times faster than 64-bit; labels always fit.
    work = values.astype(np.uint32 if top < 2**32 else np.uint64)
    width = max(1, len(str(top)))
    chars = np.empty((values.shape[0], width), dtype=np.uint8)
    keep = np.empty((values.shape[0], width), dtype=bool)
    ten = work.dtype.type(10)
    for j in range(width):  # one pass per digit position, whole arrays at once
        col = width - 1 - j
        keep[:, col] = (work > 0) if j else True
        quotient = work // ten
        chars[:, col] = (work - quotient * ten).astype(np.uint8) + ord("0")
        work = quotient
    return chars, keep


def _fraction_columns(values: np.ndarray, decimals: int) -> tuple[np.ndarray, np.ndarray]:
    """Fractional digits (n, decimals) of integers in [0, 10^decimals), trailing zeros masked."""
    values = values.astype(np.uint64)
    chars = np.empty((values.shape[0], decimals), dtype=np.uint8)
    keep = np.empty((values.shape[0], decimals), dtype=bool)
    for j in range(decimals):
        below = _POW10[decimals - 1 - j]
        chars[:, j] = (values // below % np.uint64(10)).astype(np.uint8) + ord("0")
        keep[:, j] = values % (below * np.uint64(10)) != 0
    return chars, keep


def _literal(text: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    raw = np.frombuffer(text.encode(), dtype=np.uint8)
    return np.broadcast_to(raw, (n, raw.size)), np.ones((n, raw.size), dtype=bool)


def _join(pieces) -> bytes:
    width = sum(c.shape[1] for c, _ in pieces)
    n = pieces[0][0].shape[0]
    chars = np.empty((n, width), dtype=np.uint8)
    keep = np.empty((n, width), dtype=bool)
    col = 0
    for c, k in pieces:
        chars[:, col:col + c.shape[1]] = c
        keep[:, col:col + c.shape[1]] = k
        col += c.shape[1]
    return chars[keep].tobytes()


def _label_rows(rows: np.ndarray, prefix: str = "", suffix: str = "\n") -> bytes:
    """Rows of labels as text: ``prefix a b c suffix`` per row."""
    rows = rows.reshape(rows.shape[0], -1)
    pieces = [_literal(prefix, rows.shape[0])] if prefix else []
    for j in range(rows.shape[1]):
        if j:
            pieces.append(_literal(" ", rows.shape[0]))
        pieces.append(_uint_columns(rows[:, j]))
    pieces.append(_literal(suffix, rows.shape[0]))
    return _join(pieces)


def _vector_rows(rows: np.ndarray, decimals: int) -> bytes:
    """Rows ``(x y z)`` in fixed point with ``decimals`` digits, trailing zeros dropped."""
    n = rows.shape[0]
    scale = 10.0 ** decimals
    pieces = [_literal("(", n)]
    for j in range(rows.shape[1]):
        if j:
            pieces.append(_literal(" ", n))
        q = np.rint(np.abs(rows[:, j]) * scale).astype(np.uint64)
        whole = q // np.uint64(10 ** decimals)
        frac = q % np.uint64(10 ** decimals)
        minus = np.full((n, 1), ord("-"), dtype=np.uint8)
        pieces.append((minus, ((rows[:, j] < 0) & (q > 0))[:, None]))
        pieces.append(_uint_columns(whole))
        pieces.append((np.full((n, 1), ord("."), dtype=np.uint8), (frac > 0)[:, None]))
        pieces.append(_fraction_columns(frac, decimals))
    pieces.append(_literal(")\n", n))
    return _join(pieces)


def _decimals_for(values: np.ndarray, digits: int) -> int:
    """Decimals giving ``digits`` significant digits on the largest |value|."""
    top = float(np.abs(values).max()) if values.size else 1.0
    if top == 0.0:
        return digits
    decimals = digits - 1 - int(np.floor(np.log10(top)))
    # Keep |value| * 10^decimals well inside uint64.
    return int(np.clip(decimals, 0, 17 - max(0, int(np.floor(np.log10(top))) + 1)))


def _write_list(handle, count: int, render, rows: np.ndarray) -> None:
    handle.write(f"{count}\n(\n".encode())
    for start in range(0, rows.shape[0], _ROWS_PER_CHUNK):
        handle.write(render(rows[start:start + _ROWS_PER_CHUNK]))
    handle.write(b")\n")


def _write_binary_list(handle, array: np.ndarray, count: int | None = None) -> None:
    count = array.shape[0] if count is None else count
    handle.write(f"{count}\n(".encode())
    handle.write(np.ascontiguousarray(array).tobytes())
    handle.write(b")\n")


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("vascmesh")
    except Exception:  # noqa: BLE001 - a source checkout without metadata
        return "dev"


def write_polymesh(mesh, directory, scale: float = 1e-3, binary: bool = False,
                   digits: int = _DEFAULT_DIGITS) -> PolyMesh:
    """Write ``constant/polyMesh`` (points, faces, owner, neighbour, boundary) of a case.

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
    points_m = poly.points * scale
    note = (f"nPoints:{poly.points.shape[0]}  nCells:{poly.n_cells}  nFaces:{poly.n_faces}  "
            f"nInternalFaces:{poly.n_internal_faces}")
    decimals = _decimals_for(points_m, digits)
    try:
        with atomic_open(folder / "points", "wb") as f:
            f.write(templates.header("points", "vectorField", where, version, binary).encode())
            if binary:
                _write_binary_list(f, points_m.astype("<f8"))
            else:
                _write_list(f, points_m.shape[0], lambda r: _vector_rows(r, decimals), points_m)
        with atomic_open(folder / "faces", "wb") as f:
            if binary:
                # Binary faces are a faceCompactList: offsets, then the vertex labels.
                f.write(templates.header("faces", "faceCompactList", where, version, True).encode())
                offsets = (4 * np.arange(poly.n_faces + 1)).astype("<i4")
                _write_binary_list(f, offsets)
                f.write(b"\n")
                _write_binary_list(f, poly.faces.astype("<i4").ravel())
            else:
                f.write(templates.header("faces", "faceList", where, version).encode())
                _write_list(f, poly.n_faces, lambda r: _label_rows(r, "4(", ")\n"), poly.faces)
        for name, array in (("owner", poly.owner), ("neighbour", poly.neighbour)):
            with atomic_open(folder / name, "wb") as f:
                f.write(templates.header(name, "labelList", where, version, binary, note).encode())
                if binary:
                    _write_binary_list(f, array.astype("<i4"))
                else:
                    _write_list(f, array.shape[0], _label_rows, array)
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

def _per_patch(value, names: list[str], what: str) -> dict[str, float]:
    """A scalar, a sequence (one per inlet) or a mapping by inlet name -> {name: value}."""
    if isinstance(value, dict):
        missing = [n for n in names if n not in value]
        if missing:
            raise WriteError(f"{what}: no value for inlet(s) {missing} (given {sorted(value)})")
        out = {n: float(value[n]) for n in names}
    elif np.ndim(value) == 0:
        out = {n: float(value) for n in names}
    else:
        values = list(np.asarray(value, dtype=float).ravel())
        if len(values) != len(names):
            raise WriteError(f"{what}: {len(values)} values for {len(names)} inlets {names}")
        out = dict(zip(names, values))
    bad = {n: v for n, v in out.items() if not np.isfinite(v) or v <= 0}
    if bad:
        raise WriteError(f"{what} must be positive and finite, got {bad}")
    return out


def inlet_velocities(poly: PolyMesh, name: str, flow_rate_m3s: float, profile: str,
                     scale: float = 1e-3) -> np.ndarray:
    """Face velocities (n, 3) in m/s on one inlet patch carrying ``flow_rate_m3s`` into the domain.

    The direction is the patch's mean inward normal. ``plug``: uniform speed
    Q / A. ``parabolic``: Poiseuille's 1 - (d / R)^2 with d the distance of each
    face centre from the area-weighted cap centre in the cap plane and R the
    largest rim distance, rescaled so the discrete flux sum(u . S) is exactly Q.
    """
    faces = poly.faces[poly.patch_slice(name)]
    if faces.shape[0] == 0:
        raise WriteError(f"inlet patch {name} has no faces")
    area_vectors = poly.face_area_vectors(faces) * scale**2  # m^2, outward
    areas = np.linalg.norm(area_vectors, axis=1)
    mean_normal = area_vectors.sum(axis=0)
    mean_normal /= np.linalg.norm(mean_normal)
    inward = -mean_normal
    if profile == "plug":
        speed = np.ones(faces.shape[0])
    elif profile == "parabolic":
        corners = poly.points[faces] * scale
        face_centres = corners.mean(axis=1)
        centre = (face_centres * areas[:, None]).sum(axis=0) / areas.sum()

        def in_plane(v):
            v = v - centre
            return v - np.outer(v @ mean_normal, mean_normal)

        rim = np.linalg.norm(in_plane(corners.reshape(-1, 3)), axis=1).max()
        d = np.linalg.norm(in_plane(face_centres), axis=1)
        speed = np.clip(1.0 - (d / rim) ** 2, 0.0, None)
    else:
        raise WriteError(f"unknown inlet profile {profile!r} (use 'parabolic' or 'plug')")
    flux_per_unit = float((speed[:, None] * inward[None, :] * -area_vectors).sum())  # sum u.(-S)
    speed *= flow_rate_m3s / flux_per_unit
    return speed[:, None] * inward[None, :]


def _vector_field_entry(values: np.ndarray) -> str:
    rows = "\n".join(f"({x:.10g} {y:.10g} {z:.10g})" for x, y, z in values)
    return f"nonuniform List<vector>\n{values.shape[0]}\n(\n{rows}\n)"


def _replace_case(tmp: Path, target: Path) -> None:
    """Put the finished case in place of ``target``, which may hold an older case."""
    if not target.exists():
        os.replace(tmp, target)
        return
    if not target.is_dir():
        raise WriteError(f"{target}: exists and is not a folder")
    entries = list(target.iterdir())
    if entries and not ((target / "system" / "controlDict").exists()
                        or (target / "constant" / "polyMesh").exists()):
        raise WriteError(f"{target}: folder exists, is not empty and is not an OpenFOAM case; "
                         "refusing to replace it")
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
    os.replace(target, old / "case")
    os.replace(tmp, target)
    shutil.rmtree(old, ignore_errors=True)


def write_case(mesh, directory, inlet_velocity=0.2, flow_rate=None, profile: str = "parabolic",
               viscosity: float = 3.3e-6, density: float = 1060.0, scale: float = 1e-3,
               binary: bool = False, end_time: int = 2000, p_residual: float = 1e-5,
               u_residual: float = 1e-6, non_orthogonal_correctors: int = 0,
               digits: int = _DEFAULT_DIGITS) -> PolyMesh:
    """Write a complete OpenFOAM (v1912) case for a steady laminar simpleFoam run.

    The case holds ``constant/polyMesh``, ``0/U`` (inlets: ``plug`` or
    ``parabolic`` velocity from a mean velocity or a flow rate, as a nonuniform
    list; wall noSlip; outlets zeroGradient), ``0/p`` (kinematic pressure p/rho:
    outlets fixedValue 0, others zeroGradient), ``constant/transportProperties``
    (Newtonian), ``constant/turbulenceProperties`` (laminar),
    ``system/{controlDict,fvSchemes,fvSolution}`` and a README. The case is
    written in a temporary folder beside ``directory`` and renamed into place, so
    a failure leaves no half case.

    Parameters
    ----------
    mesh : HexMesh, points in mm (or another unit, see ``scale``).
    directory : the case folder to create (an existing case there is replaced).
    inlet_velocity : mean inlet velocity, m/s: one value, one per inlet (patch
        order) or a mapping ``{"inlet_0": ...}``. Ignored when ``flow_rate`` is given.
    flow_rate : volumetric flow rate per inlet, m^3/s (same forms), or None.
    profile : ``"parabolic"`` or ``"plug"``.
    viscosity : kinematic viscosity nu, m^2/s (blood: 3.3e-6).
    density : kg/m^3, recorded in transportProperties and the README (simpleFoam's
        pressure is p / rho).
    scale : factor from mesh units to metres.
    binary : polyMesh lists in binary (the fields stay ASCII).
    end_time : most SIMPLE iterations; the residual controls usually stop earlier.
    p_residual, u_residual : initial residuals at which SIMPLE counts as converged.
    non_orthogonal_correctors : SIMPLE non-orthogonal corrector loops (1 for very
        skewed meshes).
    digits : significant digits of the coordinates (ASCII).

    Returns
    -------
    The PolyMesh written.

    Raises
    ------
    WriteError
        The folder cannot be written, or exists and is not an OpenFOAM case; bad
        inlet values; a mesh without inlet or outlet patches.
    MeshError
        As :func:`to_polymesh`.
    """
    target = Path(directory)
    if not target.parent.exists():
        raise WriteError(f"{target}: folder {target.parent} does not exist")
    poly = to_polymesh(mesh)
    inlets = [n for n in poly.patch_names if n.startswith("inlet")]
    outlets = [n for n in poly.patch_names if n.startswith("outlet")]
    if not inlets or not outlets:
        raise WriteError(f"{target}: the mesh needs inlet and outlet patches, has {poly.patch_names}")
    empty = [n for n in inlets + outlets if poly.patch_size[poly.patch_names.index(n)] == 0]
    if empty:
        raise WriteError(f"{target}: patches {empty} have no faces")

    if flow_rate is not None:
        rates = _per_patch(flow_rate, inlets, "flow_rate")
    else:
        speeds = _per_patch(inlet_velocity, inlets, "inlet_velocity")
        rates = {}
        for name in inlets:
            area_m2 = np.linalg.norm(poly.face_area_vectors(poly.faces[poly.patch_slice(name)]),
                                     axis=1).sum() * scale**2
            rates[name] = speeds[name] * area_m2
    version = _version()

    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    except OSError as exc:
        raise WriteError(f"{target}: cannot create a temporary folder beside it ({exc})") from exc
    try:
        write_polymesh(poly, tmp, scale=scale, binary=binary, digits=digits)
        for sub in ("0", "system"):
            (tmp / sub).mkdir()

        def put(relative: str, cls: str, body: str) -> None:
            location, name = relative.rsplit("/", 1)
            (tmp / relative).write_text(templates.header(name, cls, location, version) + body)

        u_patches, p_patches = [], []
        for name, kind in zip(poly.patch_names, poly.patch_types):
            if name in rates:
                values = inlet_velocities(poly, name, rates[name], profile, scale)
                u_patches.append(f"    {name}\n    {{\n        type            fixedValue;\n"
                                 f"        value           {_vector_field_entry(values)};\n    }}")
                p_patches.append(f"    {name}\n    {{\n        type            zeroGradient;\n    }}")
            elif name in outlets:
                u_patches.append(f"    {name}\n    {{\n        type            zeroGradient;\n    }}")
                p_patches.append(f"    {name}\n    {{\n        type            fixedValue;\n"
                                 "        value           uniform 0;\n    }")
            else:
                u_patches.append(f"    {name}\n    {{\n        type            noSlip;\n    }}")
                p_patches.append(f"    {name}\n    {{\n        type            zeroGradient;\n    }}")
        put("0/U", "volVectorField", "dimensions      [0 1 -1 0 0 0 0];\n\n"
            "internalField   uniform (0 0 0);\n\nboundaryField\n{\n" + "\n".join(u_patches) + "\n}\n")
        put("0/p", "volScalarField", "// Kinematic pressure p / rho, m2/s2.\n"
            "dimensions      [0 2 -2 0 0 0 0];\n\n"
            "internalField   uniform 0;\n\nboundaryField\n{\n" + "\n".join(p_patches) + "\n}\n")
        put("constant/transportProperties", "dictionary",
            templates.transport_properties(viscosity, density))
        put("constant/turbulenceProperties", "dictionary", templates.TURBULENCE_PROPERTIES)
        put("system/controlDict", "dictionary", templates.control_dict(int(end_time), 10))
        put("system/fvSchemes", "dictionary", templates.FV_SCHEMES)
        put("system/fvSolution", "dictionary",
            templates.fv_solution(p_residual, u_residual, int(non_orthogonal_correctors)))
        rate_lines = "\n".join(
            f"- {n}: Q = {q:.6g} m3/s ({q * 6e7:.4g} mL/min), {profile} profile" for n, q in rates.items())
        counts = "\n".join(f"- {n} ({k}): {int(s)} faces" for n, k, s in
                           zip(poly.patch_names, poly.patch_types, poly.patch_size))
        (tmp / "README.md").write_text(f"""\
# OpenFOAM case written by vascmesh {version}

Made with `vascmesh.export.openfoam.write_case` (or `vascmesh mesh ... --openfoam`)
from a structured hexahedral vascmesh mesh: {poly.n_cells} hexahedra, {poly.points.shape[0]} points,
{poly.n_faces} faces ({poly.n_internal_faces} internal).

Units: SI. Points in metres (mesh units x {scale:g}); velocity m/s; `p` is the
kinematic pressure p/rho in m2/s2 (multiply by rho = {density:g} kg/m3 for Pa);
kinematic viscosity nu = {viscosity:g} m2/s (Newtonian).

Patches (boundary order):
{counts}

Boundary conditions: inlets fixed velocity (nonuniform list); wall noSlip;
outlets zeroGradient velocity and p = 0; p zeroGradient elsewhere.
{rate_lines}

Solver: steady laminar simpleFoam (SIMPLEC), GAMG for p; it stops when the
initial residuals fall below p {p_residual:g}, U {u_residual:g} (or after {int(end_time)} iterations).
Run, with Debian's OpenFOAM v1912:

    export WM_PROJECT_DIR=/usr/share/openfoam
    checkMesh -case . && simpleFoam -case .
""")
        _replace_case(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return poly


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
