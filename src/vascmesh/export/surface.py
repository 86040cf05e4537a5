"""The wall surface of a HexMesh as STL (binary, triangulated) or VTP (quads with a ``patch`` array).

``caps=True`` adds the inlet / outlet patches so that the surface is closed
(watertight when the mesh is conforming); otherwise only the ``wall`` patch is
written, the open-ended lumen surface CFD pre-processors expect.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh.errors import WriteError
from vascmesh.io._atomic import atomic_path

_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])


def surface_faces(mesh, caps: bool = False):
    """The boundary quads of the surface: (faces (F, 4), patch (F,)), outward.

    Parameters
    ----------
    mesh : HexMesh.
    caps : include the inlet / outlet patches, not only ``wall``.
    """
    faces = np.asarray(mesh.boundary_faces)
    patch = np.asarray(mesh.boundary_patch)
    if caps:
        return faces, patch
    if "wall" not in mesh.patch_names:
        raise WriteError("the mesh has no 'wall' patch")
    keep = patch == mesh.patch_names.index("wall")
    return faces[keep], patch[keep]


def triangulate_quads(quads: np.ndarray) -> np.ndarray:
    """Split quads (a, b, c, d) into triangles (a, b, c) and (a, c, d), same orientation."""
    quads = np.asarray(quads)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def write_stl(mesh, path, caps: bool = False) -> list[Path]:
    """Write the wall (and caps) as a binary STL in mm, triangles outward."""
    faces, _ = surface_faces(mesh, caps)
    triangles = triangulate_quads(faces)
    vertices = mesh.points[triangles]  # (T, 3, 3)
    normal = np.cross(vertices[:, 1] - vertices[:, 0], vertices[:, 2] - vertices[:, 0])
    norm = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, norm, out=np.zeros_like(normal), where=norm > 0)
    records = np.zeros(len(triangles), dtype=_STL_RECORD)
    records["normal"] = normal
    records["vertices"] = vertices
    header = b"vascmesh wall surface (mm)".ljust(80, b" ")
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        handle.write(header)
        handle.write(np.uint32(len(records)).tobytes())
        handle.write(records.tobytes())
    return [Path(path)]


def to_polydata(mesh, caps: bool = False):
    """The surface as a ``vtkPolyData`` of quads with ``patch`` cell data and ``mesh_node`` point data."""
    import vtk
    from vtk.util import numpy_support as ns

    faces, patch = surface_faces(mesh, caps)
    nodes, inverse = np.unique(faces, return_inverse=True)
    quads = inverse.reshape(-1, 4).astype(np.int64)
    polydata = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    points.SetData(ns.numpy_to_vtk(np.ascontiguousarray(mesh.points[nodes], dtype=np.float64), deep=True))
    polydata.SetPoints(points)
    cells = vtk.vtkCellArray()
    cells.SetData(ns.numpy_to_vtk(np.arange(0, 4 * len(quads) + 1, 4, dtype=np.int64), deep=True,
                                  array_type=vtk.VTK_ID_TYPE),
                  ns.numpy_to_vtk(quads.ravel(), deep=True, array_type=vtk.VTK_ID_TYPE))
    polydata.SetPolys(cells)
    patch_array = ns.numpy_to_vtk(patch.astype(np.int32), deep=True)
    patch_array.SetName("patch")
    polydata.GetCellData().AddArray(patch_array)
    node_array = ns.numpy_to_vtk(nodes.astype(np.int64), deep=True)
    node_array.SetName("mesh_node")
    polydata.GetPointData().AddArray(node_array)
    for k, name in enumerate(mesh.patch_names):  # names as one-value field arrays (see export.vtk)
        field = vtk.vtkIntArray()
        field.SetName(name)
        field.InsertNextValue(k)
        polydata.GetFieldData().AddArray(field)
    return polydata


def write_vtp(mesh, path, caps: bool = False) -> list[Path]:
    """Write the wall (and caps) as VTK XML PolyData (binary appended) in mm."""
    import vtk

    polydata = to_polydata(mesh, caps)
    with atomic_path(path) as tmp:
        writer = vtk.vtkXMLPolyDataWriter()
        writer.SetFileName(str(tmp))
        writer.SetInputData(polydata)
        writer.SetDataModeToAppended()
        writer.SetCompressorTypeToNone()
        if writer.Write() != 1:
            raise WriteError(f"{path}: VTK could not write the surface")
    return [Path(path)]


def write_surface(mesh, path, caps: bool = False, scaled_jacobian=None, **options) -> list[Path]:
    """Write the wall surface; the suffix picks STL or VTP.

    Parameters
    ----------
    mesh : HexMesh.
    path : ``.stl`` or ``.vtp`` target.
    caps : also write the inlet / outlet caps (closed surface).
    scaled_jacobian : unused (accepted for a common writer signature).

    Returns
    -------
    [path].

    Raises
    ------
    WriteError : unknown suffix or option, no wall patch, I/O failure.
    """
    if options:
        raise WriteError(f"{path}: unknown surface option(s) {sorted(options)}")
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".stl":
            return write_stl(mesh, path, caps)
        if suffix == ".vtp":
            return write_vtp(mesh, path, caps)
    except OSError as exc:
        raise WriteError(f"{path}: {exc}") from exc
    raise WriteError(f"{path}: a surface is written as .stl or .vtp, not {suffix!r}")
