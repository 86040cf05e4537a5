"""Vessel (lumen) surface meshes: STL (ascii and binary), VTP, legacy VTK, PLY, OBJ.

``read_surface(path) -> Surface`` returns the raw polygons of the file as a
triangle list: quads and larger polygons are split into triangles (fan from
their first vertex), so every consumer sees ``faces`` (F, 3).  The original
polygon of each triangle is kept in ``face_polygon`` (F,) for users who need it.

STL is parsed here with numpy (both flavours), so that the raw, unmerged vertex
count (three per facet) is known: ROSA's pre-processing report (Table I of Shi,
Guo et al.) counts vertices before and after merging duplicates.  The other
formats go through VTK's own readers, which keep the file's point list as is.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vascmesh.errors import ReadError
from vascmesh.io.units import TO_MM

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


def _read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    if len(data) == 0:
        raise ReadError(path, "empty file")
    if len(data) >= 84:
        n_tri = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
        if 84 + 50 * n_tri == len(data):
            if n_tri == 0:
                raise ReadError(path, "binary STL with no triangles")
            record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            tri = np.frombuffer(data, dtype=record, count=n_tri, offset=84)["v"].astype(np.float64)
            points = tri.reshape(-1, 3)
            return points, np.arange(points.shape[0], dtype=np.int64).reshape(-1, 3)
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise ReadError(path, "neither a binary STL (size does not match the triangle count) "
                              "nor an ascii STL (does not start with 'solid')")
    numbers = re.findall(r"^\s*vertex\s+(\S+)\s+(\S+)\s+(\S+)", text, flags=re.MULTILINE | re.IGNORECASE)
    if not numbers:
        raise ReadError(path, "ascii STL with no 'vertex' line")
    try:
        points = np.array(numbers, dtype=np.float64)
    except ValueError:
        for k, row in enumerate(numbers):
            try:
                [float(v) for v in row]
            except ValueError:
                line = _nth_vertex_line(text, k)
                raise ReadError(path, f"vertex is not three numbers: {' '.join(row)!r}", line=line) from None
        raise
    if points.shape[0] % 3:
        raise ReadError(path, f"{points.shape[0]} vertex lines: not a multiple of 3 (facets must be triangles)")
    return points, np.arange(points.shape[0], dtype=np.int64).reshape(-1, 3)


def _nth_vertex_line(text: str, k: int) -> int:
    count = -1
    for number, line in enumerate(text.splitlines(), start=1):
        if line.strip().lower().startswith("vertex"):
            count += 1
            if count == k:
                return number
    return 0


class _VtkErrors:
    """Collects the messages VTK readers emit instead of raising."""

    def __init__(self, reader):
        self.messages: list[str] = []
        reader.AddObserver("ErrorEvent", self)

    def __call__(self, caller, event, calldata=None):
        self.messages.append(str(calldata) if calldata else event)


def _read_vtk_family(path: Path, suffix: str):
    # Only the VTK modules needed: ``import vtk`` loads every module (1.5 s, most of the
    # run time on a 10 k-vertex VTP).
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkPolyData
    from vtkmodules.vtkFiltersGeometry import vtkGeometryFilter

    from vascmesh.io._vtk import captured_vtk_errors

    if suffix == ".vtp":
        from vtkmodules.vtkIOXML import vtkXMLPolyDataReader as reader_type
    elif suffix == ".vtk":
        from vtkmodules.vtkIOLegacy import vtkGenericDataObjectReader as reader_type
    elif suffix == ".ply":
        from vtkmodules.vtkIOPLY import vtkPLYReader as reader_type
    else:
        from vtkmodules.vtkIOGeometry import vtkOBJReader as reader_type
    reader = reader_type()
    if path.stat().st_size == 0:
        raise ReadError(path, "empty file")
    errors = _VtkErrors(reader)
    reader.SetFileName(str(path))
    # VTK reports bad files as messages, not exceptions: collect them without touching
    # the global warning display (turning it off hid other readers' errors)
    with captured_vtk_errors() as (_, sink):
        reader.Update()
        window_text = sink.GetOutput()
    output = reader.GetOutput() if suffix != ".vtk" else reader.GetOutputDataObject(0)
    messages = errors.messages + ([window_text] if window_text and "ERROR" in window_text.upper() else [])
    if messages or output is None:
        first = messages[0].strip().splitlines()[-1] if messages else "no data"
        raise ReadError(path, f"not a readable {suffix[1:].upper()} surface: {first}")
    if not isinstance(output, vtkPolyData):
        geometry = vtkGeometryFilter()
        geometry.SetInputData(output)
        geometry.Update()
        output = geometry.GetOutput()
    if output.GetNumberOfPoints() == 0:
        raise ReadError(path, "no points (empty or unreadable surface)")
    points = vtk_to_numpy(output.GetPoints().GetData()).astype(np.float64)
    polys = output.GetPolys()
    if polys is None or polys.GetNumberOfCells() == 0:
        raise ReadError(path, "no polygons: a surface needs triangles or quads "
                              f"({output.GetNumberOfLines()} lines, {output.GetNumberOfVerts()} vertices found)")
    offsets = vtk_to_numpy(polys.GetOffsetsArray()).astype(np.int64)
    connectivity = vtk_to_numpy(polys.GetConnectivityArray()).astype(np.int64)
    strips = output.GetStrips()
    if strips is not None and strips.GetNumberOfCells():
        raise ReadError(path, "triangle strips are not supported; triangulate the surface first")
    return points, offsets, connectivity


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
    if not path.exists():
        raise ReadError(path, "file does not exist")
    if path.is_dir():
        raise ReadError(path, "is a folder, not a file")
    suffix = path.suffix.lower()
    if suffix not in SURFACE_SUFFIXES:
        raise ReadError(path, f"unknown surface suffix {suffix!r} (known: {', '.join(SURFACE_SUFFIXES)})")
    warnings: list[str] = []
    if suffix == ".stl":
        points, faces = _read_stl(path)
        polygon = None
    else:
        points, offsets, connectivity = _read_vtk_family(path, suffix)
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
    return Surface(points, faces, str(path), tuple(warnings), polygon)
