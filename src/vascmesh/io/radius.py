"""Radius of centerline points from a lumen surface: the distance from each point to the wall.

VMTK's ``MaximumInscribedSphereRadius`` at a centerline point is the radius of the largest sphere
centred there that stays inside the lumen, i.e. the distance from the point to the nearest point
of the wall.  Centerlines written without a radius (gmsh's ``centerlinesAORTA.vtk`` style: bare
polylines) get it here from the surface they were computed on.

The distance is exact (point-to-triangle, not point-to-vertex): VTK's
``vtkImplicitPolyDataDistance`` builds a static cell locator once and evaluates all points in one
call (``FunctionValue`` over a ``vtkDoubleArray``; ~30 us per point on a 240 k-triangle surface).
Its sign (negative inside) follows the triangles' winding, so the surface is first made
consistently wound and oriented outwards (as the extraction's pre-processing does); points with
a positive distance lie outside the lumen and are reported.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh.errors import ReadError


def _polydata(points: np.ndarray, faces: np.ndarray):
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    polydata = vtkPolyData()
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64), deep=True))
    polydata.SetPoints(pts)
    cells = vtkCellArray()
    offsets = np.arange(0, 3 * faces.shape[0] + 1, 3, dtype=np.int64)
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(faces.reshape(-1), dtype=np.int64), deep=True))
    polydata.SetPolys(cells)
    return polydata


class WallDistance:
    """Signed distance to a triangle surface, its cell locator built once for many calls.

    Parameters
    ----------
    surface_points, surface_faces : the surface, (V, 3) and (F, 3); the sign is negative on the
        side the triangles' normals point away from (inside, for an outward-wound surface).
    """

    def __init__(self, surface_points, surface_faces):
        from vtkmodules.vtkFiltersCore import vtkImplicitPolyDataDistance

        self._distance = vtkImplicitPolyDataDistance()
        self._distance.SetInput(_polydata(surface_points, surface_faces))

    def __call__(self, points) -> np.ndarray:
        """(N,) signed distances of ``points`` (N, 3), in the units of the surface."""
        from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
        from vtkmodules.vtkCommonCore import vtkDoubleArray

        points = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if points.shape[0] == 0:
            return np.zeros(0)
        out = vtkDoubleArray()
        self._distance.FunctionValue(numpy_to_vtk(points, deep=True), out)
        return vtk_to_numpy(out).astype(np.float64).copy()


def signed_wall_distance(points, surface_points, surface_faces) -> np.ndarray:
    """Signed distance from each point to the nearest point of a triangle surface (see :class:`WallDistance`).

    Returns
    -------
    (N,) signed distances, in the units of the inputs (negative inside an outward-wound surface).
    """
    return WallDistance(surface_points, surface_faces)(points)


def _oriented(surface):
    """Points and outward, consistently wound triangles of a surface (duplicates merged)."""
    from vascmesh.extract.preprocess import make_winding_consistent, merge_duplicates

    points, faces = surface.points, surface.faces
    diagonal = float(np.linalg.norm(np.ptp(points, axis=0))) if points.size else 0.0
    points, faces, _ = merge_duplicates(points, faces, 1e-6 * max(diagonal, 1e-300))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    faces, _, _, comp = make_winding_consistent(faces, points.shape[0])
    # each piece outward: positive signed volume of its cone to the piece's centroid
    for piece in np.unique(comp).tolist():
        mine = comp == piece
        centre = points[np.unique(faces[mine])].mean(axis=0)
        p0, p1, p2 = (points[faces[mine, k]] - centre for k in range(3))
        if np.einsum("ij,ij->i", p0, np.cross(p1, p2)).sum() < 0:
            faces[mine] = faces[mine][:, [0, 2, 1]]
    return points, faces


def radius_from_surface(points, surface, what: str = "centerline") -> tuple[np.ndarray, list[str]]:
    """Radius of each point: its distance to the wall of ``surface`` (as VMTK's MaximumInscribedSphereRadius).

    Parameters
    ----------
    points : (N, 3) centerline points, in the surface's units.
    surface : a :class:`vascmesh.io.surface.Surface` (or anything with ``points``, ``faces``
        and ``path``).
    what : how to name the points in warnings.

    Returns
    -------
    radii : (N,) unsigned distances to the wall.
    warnings : a warning when points lie outside the lumen (their "radius" is a distance
        to the wall from outside, not an inscribed sphere).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    surface_points, surface_faces = _oriented(surface)
    signed = signed_wall_distance(points, surface_points, surface_faces)
    warnings = [f"radius from the surface {surface.path or '<surface>'}: distance of each point to its wall"]
    outside = np.flatnonzero(signed > 0)
    if outside.size:
        first = ", ".join(str(int(i)) for i in outside[:5])
        warnings.append(f"{outside.size} {what} point(s) lie outside the surface (points {first}"
                        f"{' ...' if outside.size > 5 else ''}): their radius is the distance to the wall "
                        "from outside; is it the surface the centerline was made from?")
    return np.abs(signed), warnings


def load(surface, units: str = "mm"):
    """A :class:`Surface` from a path (read with ``units``) or a Surface (returned as it is)."""
    from vascmesh.io.surface import Surface, read_surface

    if isinstance(surface, Surface):
        return surface
    if surface is None:
        raise ReadError(None, "no surface given for the radius")
    return read_surface(Path(surface), units=units)
