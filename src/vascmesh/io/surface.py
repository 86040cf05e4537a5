"""Vessel (lumen) surface meshes: STL (ascii and binary), VTP, legacy VTK, PLY, OBJ.

``read_surface(path) -> Surface`` returns the raw polygons of the file as a
triangle list: quads and larger polygons are split into triangles (fan from
their first vertex), so every consumer sees ``faces`` (F, 3).  The original
polygon of each triangle is kept in ``face_polygon`` (F,) for users who need it.

STL is parsed here with numpy (both flavours), so that the raw, unmerged vertex
count (three per facet) is known: ROSA's pre-processing report (Table I of Shi,
Guo et al.) counts vertices before and after merging duplicates.  PLY, OBJ and the
VTK formats (:mod:`vascmesh.io._vtkfile`) are parsed here too, not by VTK's readers,
which crash the process on hostile counts and indices: every count is checked against
the file's length and :mod:`vascmesh.limits` before anything is allocated, and every
vertex index against the vertex count.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vascmesh import limits
from vascmesh.errors import ReadError
from vascmesh.io import _vtkfile
from vascmesh.io._files import read_bytes, read_text
from vascmesh.io.units import TO_MM, surface_units_warning

SURFACE_SUFFIXES = (".stl", ".vtp", ".vtk", ".ply", ".obj")


@dataclass(eq=False)
class Surface:
    """A triangulated surface.

    Attributes
    ----------
    points : (V, 3) float64, vertex coordinates in millimetres.
    faces : (F, 3) int64, triangles (vertex indices); polygons of the file are
        fan-triangulated.
    path : the file it was read from, if any.
    warnings : what the reader repaired or doubts.
    face_polygon : (F,) int64, index of the file polygon each triangle came from.
    """

    points: np.ndarray
    faces: np.ndarray
    path: str | None = None
    warnings: tuple[str, ...] = ()
    face_polygon: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.face_polygon is None:
            self.face_polygon = np.arange(self.faces.shape[0], dtype=np.int64)

    @property
    def n_points(self) -> int:
        return self.points.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]


def _read_stl(path: Path, warnings: list[str]) -> tuple[np.ndarray, np.ndarray]:
    data = read_bytes(path, ReadError)
    if len(data) == 0:
        raise ReadError(path, "empty file")
    if len(data) >= 84:
        n_tri = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
        if 84 + 50 * n_tri == len(data):
            if n_tri == 0:
                raise ReadError(path, "binary STL with no triangles")
            message = limits.exceeds("max_cells", n_tri)
            if message is not None:
                raise ReadError(path, f"{n_tri:,} triangles: {message}")
            record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            tri = np.frombuffer(data, dtype=record, count=n_tri, offset=84)["v"].astype(np.float64)
            points = tri.reshape(-1, 3)
            return points, np.arange(points.shape[0], dtype=np.int64).reshape(-1, 3)
    if len(data) > limits.current().max_text_bytes:
        raise ReadError(path, f"ascii STL of {len(data):,} bytes: "
                              f"{limits.exceeds('max_text_bytes', len(data))}")
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise ReadError(path, "neither a binary STL (size does not match the triangle count) "
                              "nor an ascii STL (does not start with 'solid')")
    return _ascii_stl(path, text, warnings)


def _ascii_stl(path: Path, text: str, warnings: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Parse an ascii STL, checking its structure: every facet has exactly three vertices
    (a facet of 4 and one of 2 must not become two triangles straddling both)."""
    lines = text.splitlines()
    first = [ln.split(None, 1)[0].lower() if ln.strip() else "" for ln in lines]
    kind = np.array([{"facet": 1, "vertex": 2, "endfacet": 3, "endsolid": 4, "solid": 5}.get(w, 0) for w in first],
                    dtype=np.int8)
    vertex_lines = np.flatnonzero(kind == 2)
    if vertex_lines.size == 0:
        raise ReadError(path, "ascii STL with no 'vertex' line")
    rows = [lines[i].split()[1:4] for i in vertex_lines]
    try:
        points = np.array(rows, dtype=np.float64)
    except ValueError:
        for k, row in enumerate(rows):
            try:
                if len(row) != 3:
                    raise ValueError
                [float(v) for v in row]
            except ValueError:
                raise ReadError(path, f"vertex is not three numbers: {' '.join(row)!r}",
                                line=int(vertex_lines[k]) + 1) from None
        raise ReadError(path, "vertex lines are not three numbers") from None
    facet_of_line = np.cumsum(kind == 1) - 1  # facet index each line belongs to
    n_facets = int((kind == 1).sum())
    if int(facet_of_line[vertex_lines[0]]) < 0:
        raise ReadError(path, "'vertex' line before any 'facet'", line=int(vertex_lines[0]) + 1)
    per_facet = np.bincount(facet_of_line[vertex_lines], minlength=n_facets)
    ends = np.bincount(facet_of_line[kind == 3][facet_of_line[kind == 3] >= 0], minlength=n_facets)
    bad = np.flatnonzero(per_facet != 3)
    if bad.size:
        k = int(bad[0])
        line = int(np.flatnonzero(kind == 1)[k]) + 1
        raise ReadError(path, f"facet {k} has {int(per_facet[k])} vertices; STL facets are triangles "
                              f"(3 vertices){' - the file is truncated' if k == n_facets - 1 and ends[k] == 0 else ''}",
                        line=line)
    unclosed = np.flatnonzero(ends[:n_facets] == 0)
    if unclosed.size:
        k = int(unclosed[0])
        line = int(np.flatnonzero(kind == 1)[k]) + 1
        raise ReadError(path, f"facet {k} has no 'endfacet' (the file is truncated or malformed)", line=line)
    if not (kind == 4).any():
        warnings.append("ascii STL without 'endsolid': the file may be truncated")
    return points, np.arange(points.shape[0], dtype=np.int64).reshape(-1, 3)


# ----------------------------------------------------------------------------- PLY
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PLY (ascii, binary little / big endian): vertex x, y, z and face vertex index lists.

    Every count in the header is checked against the bytes that follow before anything
    is allocated; face indices are checked against the vertex count.
    """
    data = read_bytes(path, ReadError)
    if not data.strip():
        raise ReadError(path, "empty file")
    if not data.startswith(b"ply"):
        raise ReadError(path, "not a PLY file (the first line must be 'ply')", line=1)
    end = data.find(b"end_header", 0, 1 << 20)
    if end < 0:
        raise ReadError(path, "no 'end_header' in the first MiB (truncated or not a PLY file)")
    newline = data.find(b"\n", end)
    body_start = len(data) if newline < 0 else newline + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for number, line in enumerate(header, start=1):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info", "ply"):
            continue
        if words[0] == "format":
            if len(words) < 2 or words[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise ReadError(path, f"unknown PLY format {line.strip()!r}", line=number)
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3:
                raise ReadError(path, f"expected 'element NAME COUNT', found {line.strip()!r}", line=number)
            try:
                count = int(words[2])
            except ValueError:
                raise ReadError(path, f"element count {words[2]!r} is not an integer", line=number) from None
            if count < 0:
                raise ReadError(path, f"negative element count {count}", line=number)
            elements.append((words[1], count, [], number))
        elif words[0] == "property":
            if not elements:
                raise ReadError(path, "property before any element", line=number)
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _PLY_TYPES or words[3] not in _PLY_TYPES:
                    raise ReadError(path, f"unknown PLY type in {line.strip()!r}", line=number)
                elements[-1][2].append((words[4], words[2], words[3]))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], words[1], None))
            else:
                raise ReadError(path, f"malformed property {line.strip()!r}", line=number)
        else:
            raise ReadError(path, f"unknown PLY header line {line.strip()[:60]!r}", line=number)
    if fmt is None:
        raise ReadError(path, "PLY header without a 'format' line")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise ReadError(path, "no 'element vertex'")
    for name, count, _, number in elements:
        message = limits.exceeds("max_points" if name == "vertex" else "max_cells", count)
        if message is not None:
            raise ReadError(path, f"element {name}: {message}", line=number)
    if fmt == "ascii":
        return _ply_ascii(path, data[body_start:], elements)
    return _ply_binary(path, data, body_start, elements, "<" if fmt == "binary_little_endian" else ">")


def _ply_vertex_columns(path, props, number) -> list[int]:
    by_name = [p[0] for p in props]
    for axis in ("x", "y", "z"):
        if axis not in by_name:
            raise ReadError(path, f"element vertex has no property {axis!r}", line=number)
    if any(p[2] is not None for p in props):
        raise ReadError(path, "element vertex with a list property is not supported", line=number)
    return [by_name.index(a) for a in ("x", "y", "z")]


def _ply_face_property(path, props, number) -> int:
    for k, (name, _, item) in enumerate(props):
        if item is not None and name in ("vertex_indices", "vertex_index"):
            return k
    raise ReadError(path, "element face has no 'vertex_indices' list property", line=number)


def _ply_ascii(path, body: bytes, elements):
    lines = body.split(b"\n")
    at = 0
    points = offsets = connectivity = None
    for name, count, props, number in elements:
        if count > len(lines) - at:
            raise ReadError(path, f"element {name}: {count:,} records announced, the file has "
                                  f"{max(len(lines) - at, 0):,} lines left (truncated, or a wrong count)", line=number)
        rows = lines[at:at + count]
        at += count
        if name == "vertex":
            columns = _ply_vertex_columns(path, props, number)
            tokens = b" ".join(rows).split()
            if len(tokens) != count * len(props):
                raise ReadError(path, f"vertex records hold {len(tokens):,} values, expected {count:,} x "
                                      f"{len(props)}", line=number)
            try:
                table = np.array(tokens).astype(np.float64).reshape(count, len(props)) if count else \
                    np.zeros((0, len(props)))
            except ValueError:
                raise ReadError(path, "a vertex value is not a number", line=number) from None
            points = table[:, columns]
        elif name == "face":
            k = _ply_face_property(path, props, number)
            split = [r.split() for r in rows]
            try:
                parsed = [_ascii_face(r, props, k) for r in split]
            except (ValueError, IndexError):
                raise ReadError(path, "a face record is malformed (count and indices must be integers)",
                                line=number) from None
            sizes = np.fromiter((len(f) for f in parsed), dtype=np.int64, count=len(parsed))
            offsets = np.concatenate([[0], np.cumsum(sizes)])
            connectivity = np.fromiter((i for f in parsed for i in f), dtype=np.int64, count=int(offsets[-1]))
    if points is None:
        raise ReadError(path, "no vertex records")
    if offsets is None:
        offsets, connectivity = np.zeros(1, np.int64), np.zeros(0, np.int64)
    return points, offsets, connectivity


def _ascii_face(tokens, props, k) -> list[int]:
    """The vertex indices of one ascii face record (list property ``k``)."""
    at = 0
    out = None
    for j, (_, _, item) in enumerate(props):
        if item is None:
            at += 1
            continue
        n = int(tokens[at])
        if n < 0 or at + 1 + n > len(tokens):
            raise ValueError
        if j == k:
            out = [int(t) for t in tokens[at + 1:at + 1 + n]]
            if any(not -(2**62) < v < 2**62 for v in out):
                raise ValueError("index beyond 64-bit range")
        at += 1 + n
    if at != len(tokens):
        raise ValueError
    return out


def _ply_binary(path, data: bytes, start: int, elements, endian: str):
    at = start
    points = offsets = connectivity = None
    for name, count, props, number in elements:
        scalar = all(p[2] is None for p in props)
        if scalar:
            record = np.dtype([(f"p{j}", endian + _PLY_TYPES[p[1]]) for j, p in enumerate(props)])
            need = count * record.itemsize
            if at + need > len(data):
                raise ReadError(path, f"element {name}: {count:,} records of {record.itemsize} bytes need {need:,} "
                                      f"bytes, {len(data) - at:,} are left (truncated, or a wrong count)",
                                line=number)
            table = np.frombuffer(data, dtype=record, count=count, offset=at)
            at += need
            if name == "vertex":
                columns = _ply_vertex_columns(path, props, number)
                points = np.stack([table[f"p{c}"].astype(np.float64) for c in columns], axis=1) if count else \
                    np.zeros((0, 3))
            continue
        if name == "vertex":
            _ply_vertex_columns(path, props, number)
        k = _ply_face_property(path, props, number) if name == "face" else None
        offsets_e, conn_e, at = _ply_list_records(path, data, at, count, props, k, endian, name, number)
        if name == "face":
            offsets, connectivity = offsets_e, conn_e
    if points is None:
        raise ReadError(path, "no vertex records")
    if offsets is None:
        offsets, connectivity = np.zeros(1, np.int64), np.zeros(0, np.int64)
    return points, offsets, connectivity


def _ply_list_records(path, data, at, count, props, k, endian, name, number):
    """Records of an element with list properties.  Fast path: one list property after
    the scalars, every record with the same length (all triangles / all quads), checked on
    every record; otherwise record by record (each record takes >= 1 byte of the file)."""
    sizes = [np.dtype(_PLY_TYPES[p[1]]).itemsize for p in props]
    lists = [j for j, p in enumerate(props) if p[2] is not None]
    if count > len(data) - at:
        raise ReadError(path, f"element {name}: {count:,} records announced, {len(data) - at:,} bytes are left "
                              "(truncated, or a wrong count)", line=number)
    if count == 0:
        return np.zeros(1, np.int64), np.zeros(0, np.int64), at
    if len(lists) == 1:
        j = lists[0]
        before = sum(sizes[:j])
        after = sum(sizes[j + 1:])
        count_type = np.dtype(endian + _PLY_TYPES[props[j][1]])
        item_type = np.dtype(endian + _PLY_TYPES[props[j][2]])
        if at + before + count_type.itemsize <= len(data):
            n0 = int(np.frombuffer(data, count_type, count=1, offset=at + before)[0])
            stride = before + count_type.itemsize + max(n0, 0) * item_type.itemsize + after
            if n0 >= 0 and at + count * stride <= len(data):
                block = np.frombuffer(data, np.uint8, count=count * stride, offset=at).reshape(count, stride)
                counts = block[:, before:before + count_type.itemsize].copy().view(count_type).reshape(-1)
                if (counts == n0).all():
                    items = block[:, before + count_type.itemsize:stride - after].copy().view(item_type)
                    conn = items.reshape(-1).astype(np.int64)
                    return np.arange(count + 1, dtype=np.int64) * n0, conn, at + count * stride
    offsets, conn = [0], []
    for _ in range(count):  # bounded: each record takes at least one byte (checked above)
        for j, p in enumerate(props):
            if p[2] is None:
                at += sizes[j]
                continue
            count_type = np.dtype(endian + _PLY_TYPES[p[1]])
            item_type = np.dtype(endian + _PLY_TYPES[p[2]])
            if at + count_type.itemsize > len(data):
                raise ReadError(path, f"element {name}: truncated record", line=number)
            n = int(np.frombuffer(data, count_type, count=1, offset=at)[0])
            at += count_type.itemsize
            if n < 0 or at + n * item_type.itemsize > len(data):
                raise ReadError(path, f"element {name}: a list of {n} items runs past the end of the file "
                                      "(truncated, or a wrong count)", line=number)
            if j == k:
                conn.append(np.frombuffer(data, item_type, count=n, offset=at).astype(np.int64))
                offsets.append(offsets[-1] + n)
            at += n * item_type.itemsize
        if at > len(data):
            raise ReadError(path, f"element {name}: truncated record", line=number)
    connectivity = np.concatenate(conn) if conn else np.zeros(0, np.int64)
    return np.asarray(offsets, dtype=np.int64), connectivity, at


# ----------------------------------------------------------------------------- OBJ
def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wavefront OBJ: ``v x y z`` vertices and ``f`` faces (``i``, ``i/t``, ``i//n``, ``i/t/n``;
    negative indices count back from the last vertex).  Texture and normal indices are
    ignored, so one that does not exist cannot matter."""
    text = read_text(path, ReadError)
    lines = text.splitlines()
    heads = [ln.split(None, 1)[0] if ln.strip() else "" for ln in lines]
    v_lines = [i for i, h in enumerate(heads) if h == "v"]
    f_lines = [i for i, h in enumerate(heads) if h == "f"]
    if not v_lines:
        raise ReadError(path, "no vertex ('v') line")
    rows = [lines[i].split()[1:4] for i in v_lines]
    try:
        points = np.array(rows, dtype=np.float64)
        if points.shape != (len(v_lines), 3):
            raise ValueError
    except ValueError:
        k = next(k for k, r in enumerate(rows) if len(r) != 3 or not all(_is_float(t) for t in r))
        raise ReadError(path, f"vertex is not three numbers: {' '.join(rows[k])!r}", line=v_lines[k] + 1) from None
    message = limits.exceeds("max_points", points.shape[0])
    if message is not None:
        raise ReadError(path, message)
    # vertices defined before each face line (relative indices count back from there)
    seen = np.searchsorted(np.asarray(v_lines), np.asarray(f_lines, dtype=np.int64)) if f_lines else np.zeros(0)
    offsets, conn = [0], []
    for k, i in enumerate(f_lines):
        tokens = lines[i].split()[1:]
        try:
            ids = [int(t.split("/", 1)[0]) for t in tokens]
        except ValueError:
            raise ReadError(path, f"face indices are not integers: {lines[i].strip()[:60]!r}", line=i + 1) from None
        for value in ids:
            if value == 0 or value > seen[k] or value < -seen[k]:
                raise ReadError(path, f"face refers to vertex {value}, but {int(seen[k])} vertices are defined "
                                      "before it", line=i + 1)
        conn.extend(v - 1 if v > 0 else int(seen[k]) + v for v in ids)
        offsets.append(offsets[-1] + len(ids))
    return points, np.asarray(offsets, dtype=np.int64), np.asarray(conn, dtype=np.int64)


def _is_float(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


# ------------------------------------------------------------------------ VTP / VTK
def _read_vtk_family(path: Path, suffix: str):
    """Polygons of a ``.vtp`` / ``.vtk`` file (parsed by :mod:`vascmesh.io._vtkfile`)."""
    data = read_bytes(path, ReadError)
    if not data.strip():
        raise ReadError(path, "empty file")
    try:
        dataset = _vtkfile.read(path, data, suffix)
    except ReadError as exc:
        raise ReadError(path, f"not a readable {suffix[1:].upper()} surface: {exc.reason}", line=exc.line,
                        element=exc.element) from None
    if dataset.points.shape[0] == 0:
        raise ReadError(path, "no points (empty or unreadable surface)")
    if dataset.strips.n:
        raise ReadError(path, "triangle strips are not supported; triangulate the surface first")
    if dataset.polys.n == 0:
        raise ReadError(path, "no polygons: a surface needs triangles or quads "
                              f"({dataset.lines.n} lines, {dataset.verts.n} vertices found)")
    return dataset.points, dataset.polys.offsets, dataset.polys.connectivity


def _fan_triangulate(path, offsets: np.ndarray, connectivity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polygons (VTK offsets/connectivity) -> triangles (fan from each polygon's first vertex)."""
    sizes = np.diff(offsets)
    if (sizes < 3).any():
        k = int(np.flatnonzero(sizes < 3)[0])
        raise ReadError(path, f"polygon with {int(sizes[k])} vertices", element=f"polygon {k}")
    n_tri = sizes - 2
    polygon = np.repeat(np.arange(sizes.shape[0]), n_tri)
    # position of each triangle within its polygon's fan: 0 .. n-3
    within = np.arange(polygon.shape[0]) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    start = offsets[:-1][polygon]
    faces = np.stack([connectivity[start], connectivity[start + within + 1], connectivity[start + within + 2]], axis=1)
    return faces, polygon


def read_surface(path, units: str = "mm") -> Surface:
    """Read a vessel surface mesh.

    Parameters
    ----------
    path : ``.stl`` (ascii or binary), ``.vtp``, ``.vtk`` (legacy), ``.ply`` or ``.obj``.
    units : length unit of the file (``"mm"``, ``"cm"``, ``"m"``, ``"um"``);
        coordinates are converted to millimetres.

    Returns
    -------
    Surface with triangles (polygons fan-triangulated), in millimetres.  STL
    vertices are not merged (three per facet); merging is the job of
    :func:`vascmesh.extract.preprocess.preprocess`.

    Raises
    ------
    ReadError : missing, empty or malformed file, no polygons, non-finite
        coordinates, or a polygon referring to a missing vertex.
    """
    path = Path(path)
    if units not in TO_MM:
        raise ReadError(path, f"unknown units {units!r} (use one of {', '.join(TO_MM)})")
    suffix = path.suffix.lower()
    if suffix not in SURFACE_SUFFIXES:
        raise ReadError(path, f"unknown surface suffix {suffix!r} (known: {', '.join(SURFACE_SUFFIXES)})")
    warnings: list[str] = []
    if suffix == ".stl":
        points, faces = _read_stl(path, warnings)
        polygon = None
    else:
        if suffix == ".ply":
            points, offsets, connectivity = _read_ply(path)
        elif suffix == ".obj":
            points, offsets, connectivity = _read_obj(path)
        else:
            points, offsets, connectivity = _read_vtk_family(path, suffix)
        if offsets.shape[0] <= 1:
            raise ReadError(path, "no polygons: a surface needs triangles or quads")
        if connectivity.size and (connectivity.max() >= points.shape[0] or connectivity.min() < 0):
            raise ReadError(path, "a polygon refers to a vertex that does not exist")
        faces, polygon = _fan_triangulate(path, offsets, connectivity)
        n_poly = offsets.shape[0] - 1
        if faces.shape[0] != n_poly:
            warnings.append(f"{n_poly} polygons split into {faces.shape[0]} triangles")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise ReadError(path, "non-finite coordinate (NaN or inf)", element=f"vertex {int(np.flatnonzero(bad)[0])}")
    scale = TO_MM[units]
    if scale != 1.0:
        points = points * scale
        warnings.append(f"converted from {units} to mm (x{scale:g})")
    elif faces.size and (doubt := surface_units_warning(points, faces)):
        warnings.append(doubt)
    top = limits.current().max_coordinate_mm
    far = np.abs(points).max(axis=1) > top if points.size else np.zeros(0, bool)
    if far.any():
        k = int(np.flatnonzero(far)[0])
        raise ReadError(path, f"coordinate {np.abs(points[k]).max():.6g} mm is beyond the limit max_coordinate_mm = "
                              f"{top:g} ({limits.how_to_raise('max_coordinate_mm')})", element=f"vertex {k}")
    return Surface(points, faces, str(path), tuple(warnings), polygon)
