"""svFSI / svMultiPhysics mesh folder (SimVascular's ``mesh-complete`` layout).

::

    FOLDER/
      mesh-complete.mesh.vtu       volume: hexahedra; point GlobalNodeID, cell GlobalElementID, ModelRegionID
      mesh-complete.exterior.vtp   every boundary face
      walls_combined.vtp           the wall faces
      mesh-surfaces/<patch>.vtp    one file per patch (wall.vtp, inlet_0.vtp, outlet_0.vtp, ...)

Arrays (``Int32``: svMultiPhysics reads them as ``vtkIntArray``):

- ``GlobalNodeID`` (points): 1-based node number in the volume mesh; a face file's
  points are the volume's nodes it uses, so node ``GlobalNodeID - 1`` of the volume
  file sits at the same place (svMultiPhysics subtracts 1 on reading, see its
  ``vtk_xml_parser.cpp``);
- ``GlobalElementID`` (cells): 1-based element number; on a face, the volume element
  the face belongs to;
- ``ModelFaceID`` (face cells): the patch's id, 1 for the wall and 2, 3, ... for the
  caps (:func:`vascmesh.export.vtk.entity_ids`); ``ModelRegionID`` (volume cells): 1.

The face quads are the hexahedra's own faces, listed outward (VTK order, as
svMultiPhysics orders hexahedron faces). Coordinates are mesh units (mm) times
``scale``. The faces are taken from :func:`vascmesh.export.openfoam.to_polymesh`, which
also checks that the boundary is closed and outward.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from vascmesh.errors import WriteError

VTK_QUAD = 9
VTK_HEXAHEDRON = 12


def _int_array(values, name: str):
    from vtk.util import numpy_support as ns

    array = ns.numpy_to_vtk(np.ascontiguousarray(values, dtype=np.int32), deep=True)
    array.SetName(name)
    return array


def _points(coordinates):
    import vtk
    from vtk.util import numpy_support as ns

    points = vtk.vtkPoints()
    points.SetData(ns.numpy_to_vtk(np.ascontiguousarray(coordinates, dtype=np.float64), deep=True))
    return points


def _cells(connectivity: np.ndarray):
    import vtk
    from vtk.util import numpy_support as ns

    n, per = connectivity.shape
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, per * n + 1, per, dtype=np.int64)
    cells.SetData(ns.numpy_to_vtk(offsets, deep=True, array_type=vtk.VTK_ID_TYPE),
                  ns.numpy_to_vtk(np.ascontiguousarray(connectivity, dtype=np.int64).ravel(), deep=True,
                                  array_type=vtk.VTK_ID_TYPE))
    return cells


def _write_vtk(writer_class, data, path: Path) -> None:
    writer = writer_class()
    writer.SetFileName(str(path))
    writer.SetInputData(data)
    writer.SetDataModeToAppended()
    writer.EncodeAppendedDataOff()
    writer.SetHeaderTypeToUInt64()
    if writer.Write() != 1:
        raise WriteError(f"{path}: VTK could not write the file")


def _face_polydata(coordinates, quads, elements, face_ids):
    """A vtkPolyData of ``quads`` (global node indices), compacted to the nodes it uses."""
    import vtk

    nodes, local = np.unique(quads, return_inverse=True)
    poly = vtk.vtkPolyData()
    poly.SetPoints(_points(coordinates[nodes]))
    poly.SetPolys(_cells(local.reshape(-1, 4)))
    poly.GetPointData().AddArray(_int_array(nodes + 1, "GlobalNodeID"))
    poly.GetCellData().AddArray(_int_array(elements + 1, "GlobalElementID"))
    poly.GetCellData().AddArray(_int_array(face_ids, "ModelFaceID"))
    return poly


def write(mesh, path, scale: float = 1.0, scaled_jacobian=None, **options) -> list[Path]:
    """Write ``mesh`` as an svFSI / svMultiPhysics ``mesh-complete`` folder ``path``.

    Parameters
    ----------
    mesh : HexMesh (mm).
    path : the folder to create (an existing folder holding a ``mesh-complete.mesh.vtu``
        is replaced; any other non-empty folder is refused).
    scale : factor on the coordinates (mm x scale; 0.1 gives cm, SimVascular's usual unit).
    scaled_jacobian : unused; accepted so that all writers share one signature.

    Returns
    -------
    [folder, volume file, exterior file, wall file, face files...].

    Raises
    ------
    WriteError : unknown option, bad scale, a folder that is not a mesh-complete folder,
        or I/O failure.
    MeshError : as :func:`~vascmesh.export.openfoam.to_polymesh`.
    """
    import vtk

    from vascmesh.export.openfoam import to_polymesh
    from vascmesh.export.vtk import entity_ids

    if options:
        raise WriteError(f"{path}: unknown svFSI option(s) {sorted(options)}")
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0:
        raise WriteError(f"{path}: scale must be positive, got {scale}")
    target = Path(path)
    if not target.parent.exists():
        raise WriteError(f"{target}: folder {target.parent} does not exist")
    if target.exists() and (not target.is_dir() or (any(target.iterdir())
                                                    and not (target / "mesh-complete.mesh.vtu").exists())):
        raise WriteError(f"{target}: exists and is not an svFSI mesh-complete folder; refusing to replace it")
    poly = to_polymesh(mesh)
    coordinates = poly.points * scale
    ids = entity_ids(poly.patch_names)

    grid = vtk.vtkUnstructuredGrid()
    grid.SetPoints(_points(coordinates))
    grid.SetCells(VTK_HEXAHEDRON, _cells(np.asarray(poly.cells)))
    grid.GetPointData().AddArray(_int_array(np.arange(1, coordinates.shape[0] + 1), "GlobalNodeID"))
    grid.GetCellData().AddArray(_int_array(np.arange(1, poly.n_cells + 1), "GlobalElementID"))
    grid.GetCellData().AddArray(_int_array(np.ones(poly.n_cells), "ModelRegionID"))

    boundary = slice(poly.n_internal_faces, poly.n_faces)
    quads = poly.face_vertices(boundary)
    elements = poly.owner[boundary]
    face_patch = np.repeat(np.arange(len(poly.patch_names)), poly.patch_size)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    except OSError as exc:
        raise WriteError(f"{target}: cannot create a temporary folder beside it ({exc})") from exc
    try:
        (tmp / "mesh-surfaces").mkdir()
        names = ["mesh-complete.mesh.vtu", "mesh-complete.exterior.vtp", "walls_combined.vtp"]
        _write_vtk(vtk.vtkXMLUnstructuredGridWriter, grid, tmp / names[0])
        _write_vtk(vtk.vtkXMLPolyDataWriter, _face_polydata(coordinates, quads, elements, ids[face_patch]),
                   tmp / names[1])
        wall = ids[face_patch] == 1
        _write_vtk(vtk.vtkXMLPolyDataWriter,
                   _face_polydata(coordinates, quads[wall], elements[wall], ids[face_patch][wall]), tmp / names[2])
        for k, name in enumerate(poly.patch_names):
            sl = poly.patch_slice(name)
            if sl.stop == sl.start:
                continue
            face = poly.face_vertices(sl)
            _write_vtk(vtk.vtkXMLPolyDataWriter,
                       _face_polydata(coordinates, face, poly.owner[sl], np.full(face.shape[0], ids[k])),
                       tmp / "mesh-surfaces" / f"{name}.vtp")
            names.append(f"mesh-surfaces/{name}.vtp")
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
            target.replace(old / "folder")
            tmp.replace(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.replace(target)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise WriteError(f"{target}: {exc}") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [target] + [target / n for n in names]
