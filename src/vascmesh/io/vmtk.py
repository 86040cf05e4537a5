"""VMTK centerlines and other VTK polyline graphs: XML ``.vtp`` and legacy ``.vtk`` (ASCII or binary).

Conventions
-----------
- Geometry: every line or polyline cell is a chain of points; consecutive points of
  a cell are joined by an edge.  Vertex and polygon cells are ignored.  Points that
  no line uses are dropped (reported).
- Radius, first match wins:
  1. the point array named by ``radius_array=``;
  2. a point array ``MaximumInscribedSphereRadius`` (VMTK), then any point array
     whose name contains ``radius`` or ``radii`` (any case: ``Radius``, ``radii``);
     in legacy files it may be stored as ``FIELD`` data inside ``POINT_DATA``
     (gmsh benchmark files) -- VTK's reader exposes it as a point array;
  3. a cell array with such a name (graph files such as vascpy's, one radius per
     edge cell, stored as ``FIELD`` data inside ``CELL_DATA``): every edge takes
     its cell's radius and a point takes the **mean of its incident edges' radii**.
     Inside a cell that is the cell's radius exactly; at a junction it lies between
     the radii that meet there, and no flow direction is needed to compute it
     (the direction is derived from the radii afterwards);
  4. a dataset-level field array with such a name and one value per point or cell;
  5. the only one-component point array, whatever its name (reported).
  Otherwise :class:`ReadError` names the arrays the file has.
- ``vmtkcenterlines`` writes one polyline per inlet -> outlet path, each repeating
  the shared trunk with its own point ids.  Coincident points (closer than 1e-6 x
  radius) are merged back into one (:func:`vascmesh.io.repair.merge_coincident`,
  reported), which also removes zero-length edges.
- Flow direction: VTK polylines carry none, so edges are oriented away from the
  inlet (:func:`vascmesh.io.repair.orient_from_inlets`): the end point with the
  largest radius, or ``inlet`` (an index into the file's points).  Files written by
  vascmesh carry a field array ``vascmesh_flow_directed`` = 1: their polylines run
  downstream and are read as they are.
- Written files: double precision points, one polyline per branch (in the flow
  direction, key points shared between branches, never duplicated), point array
  ``MaximumInscribedSphereRadius`` (mm), cell array ``BranchIds``.  ``.vtp`` is VTK
  XML (binary, appended); ``.vtk`` is legacy binary polydata, file version 4.2,
  which ParaView and VMTK (VTK 8 and 9) both open.
- Units: none are stored; the dispatcher :func:`vascmesh.io.read` converts and
  warns about implausible scales (metres, centimetres).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh.errors import ReadError, WriteError
from vascmesh.io._atomic import atomic_path
from vascmesh.io._vtk import captured_vtk_errors
from vascmesh.io.repair import merge_coincident, orient_network, repair_zero_radii
from vascmesh.network import Network

RADIUS_ARRAY = "MaximumInscribedSphereRadius"
FLOW_DIRECTED = "vascmesh_flow_directed"


# ---------------------------------------------------------------------- reading
def _first_error(messages: list[str]) -> str:
    text = " ".join(messages)
    # VTK messages look like "ERROR: In file.cxx, line 123\nvtkReader (0x..): what is wrong"
    for chunk in text.split("\n"):
        chunk = chunk.strip()
        if chunk.startswith("vtk") and "):" in chunk:
            return chunk.split("):", 1)[1].strip()
    return " ".join(text.split())[:300]


def _load_polydata(path: Path):
    """Read the file with VTK's reader for its suffix; ReadError on any VTK complaint."""
    import vtk

    try:
        size = path.stat().st_size
        with open(path, "rb") as handle:
            head = handle.read(256)
    except OSError as exc:
        raise ReadError(path, f"cannot open: {exc.strerror}") from exc
    if size == 0 or not head.strip():
        raise ReadError(path, "empty file", line=1)
    xml = path.suffix.lower() == ".vtp"
    if xml:
        if not head.lstrip().startswith(b"<"):
            raise ReadError(path, "not a VTK XML file (expected '<?xml' or '<VTKFile')", line=1)
        reader = vtk.vtkXMLPolyDataReader()
    else:
        if not head.startswith(b"# vtk DataFile"):
            raise ReadError(path, "not a legacy VTK file (expected '# vtk DataFile Version' on line 1)", line=1)
        lines = head.split(b"\n")
        if len(lines) < 4:
            raise ReadError(path, "truncated header (needs 4 lines)", line=len(lines))
        dataset = lines[3].strip().upper()
        if not dataset.startswith(b"DATASET"):
            raise ReadError(path, f"expected 'DATASET POLYDATA', found {lines[3].strip().decode(errors='replace')!r}",
                            line=4)
        if dataset.split()[-1:] not in ([b"POLYDATA"], [b"UNSTRUCTURED_GRID"]):
            raise ReadError(path, f"{dataset.decode(errors='replace')}: centerlines must be POLYDATA "
                                  "(or an UNSTRUCTURED_GRID of lines)", line=4)
        reader = vtk.vtkGenericDataObjectReader()
        reader.ReadAllScalarsOn()
        reader.ReadAllFieldsOn()
        reader.ReadAllVectorsOn()
    reader.SetFileName(str(path))
    with captured_vtk_errors() as (messages, sink):
        reader.Update()
        errors = sink.GetOutput()
    output = reader.GetOutput() if xml else reader.GetOutputDataObject(0)
    if errors and "ERROR" in errors.upper():
        raise ReadError(path, f"VTK could not read the file: {_first_error([errors])}")
    if output is None or output.GetNumberOfPoints() == 0:
        raise ReadError(path, "no points in the file")
    if output.IsA("vtkUnstructuredGrid"):
        geometry = vtk.vtkGeometryFilter()
        geometry.SetInputData(output)
        geometry.Update()
        output = geometry.GetOutput()
    return output


def _radius_like(name: str | None) -> bool:
    low = (name or "").lower()
    return "radius" in low or "radii" in low


def _arrays(data) -> list:
    out = []
    for i in range(data.GetNumberOfArrays()):
        array = data.GetAbstractArray(i)
        if array is not None and array.IsA("vtkDataArray"):
            out.append(array)
    return out


def _pick(arrays, name=None):
    one = [a for a in arrays if a.GetNumberOfComponents() == 1]
    if name is not None:
        return next((a for a in one if a.GetName() == name), None)
    exact = [a for a in one if a.GetName() == RADIUS_ARRAY]
    if exact:
        return exact[0]
    return next((a for a in one if _radius_like(a.GetName())), None)


def _radius_source(path: Path, polydata, radius_array: str | None):
    """(values, 'point' | 'cell', array name, note) for the radius, by the rules of the module docstring."""
    from vtk.util.numpy_support import vtk_to_numpy

    point_arrays = _arrays(polydata.GetPointData())
    cell_arrays = _arrays(polydata.GetCellData())
    field_arrays = _arrays(polydata.GetFieldData())
    n_points, n_cells = polydata.GetNumberOfPoints(), polydata.GetNumberOfCells()
    names = [("point", a.GetName()) for a in point_arrays] + [("cell", a.GetName()) for a in cell_arrays] + \
            [("field", a.GetName()) for a in field_arrays]
    for name in ([radius_array] if radius_array is not None else [None]):
        array = _pick(point_arrays, name)
        if array is not None:
            return vtk_to_numpy(array).astype(np.float64), "point", array.GetName(), None
        array = _pick(cell_arrays, name)
        if array is not None:
            return vtk_to_numpy(array).astype(np.float64), "cell", array.GetName(), None
        array = _pick(field_arrays, name)
        if array is not None and array.GetNumberOfTuples() in (n_points, n_cells):
            where = "point" if array.GetNumberOfTuples() == n_points else "cell"
            return vtk_to_numpy(array).astype(np.float64), where, array.GetName(), None
    one_point = [a for a in point_arrays if a.GetNumberOfComponents() == 1]
    if radius_array is None and len(one_point) == 1:
        array = one_point[0]
        note = f"no radius array by name: took the only point array {array.GetName()!r} as the radius"
        return vtk_to_numpy(array).astype(np.float64), "point", array.GetName(), note
    listed = ", ".join(f"{kind} {name!r}" for kind, name in names) or "none"
    wanted = f"array {radius_array!r}" if radius_array is not None else "a radius array"
    raise ReadError(path, f"no {wanted} (expected point data {RADIUS_ARRAY!r} or a name containing "
                          f"'radius'; the file has: {listed}); pass radius_array=NAME",
                    element="point data")


def _line_edges(polydata) -> tuple[np.ndarray, np.ndarray]:
    """Edges (E, 2) between consecutive points of every line cell, and the cell of each edge."""
    from vtk.util.numpy_support import vtk_to_numpy

    lines = polydata.GetLines()
    if lines is None or lines.GetNumberOfCells() == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    offsets = vtk_to_numpy(lines.GetOffsetsArray()).astype(np.int64)
    connectivity = vtk_to_numpy(lines.GetConnectivityArray()).astype(np.int64)
    sizes = np.diff(offsets)
    cell_of = np.repeat(np.arange(len(sizes)), sizes)
    same_cell = cell_of[:-1] == cell_of[1:]
    edges = np.stack([connectivity[:-1][same_cell], connectivity[1:][same_cell]], axis=1)
    # Line cells come after vertex cells in a polydata's cell numbering.
    first_line = polydata.GetNumberOfVerts()
    return edges, cell_of[:-1][same_cell] + first_line


def read(path, inlet: int | None = None, radius_array: str | None = None, merge_rel_tol: float = 1e-6) -> Network:
    """Read VMTK centerlines (or any VTK polyline graph) from a ``.vtp`` or legacy ``.vtk`` file.

    Parameters
    ----------
    path : the ``.vtp`` (VTK XML PolyData) or ``.vtk`` (legacy, ASCII or binary) file.
    inlet : index (0-based, into the file's points) of the inlet point; default: the
        end point with the largest radius in each tree.
    radius_array : name of the radius array (default: see the module docstring).
    merge_rel_tol : points closer than ``merge_rel_tol`` x radius (in the file's
        length unit) are merged into one (the repeated VMTK trunk).

    Returns
    -------
    Network with edges oriented downstream, in the file's length unit.

    Raises
    ------
    ReadError : empty, truncated or non-VTK file, no line cells, no radius array,
        NaN/inf coordinates or radii, negative radius; the message names the
        point, cell or array at fault.
    """
    from vtk.util.numpy_support import vtk_to_numpy

    path = Path(path)
    polydata = _load_polydata(path)
    positions = vtk_to_numpy(polydata.GetPoints().GetData()).astype(np.float64).reshape(-1, 3)
    n = positions.shape[0]
    bad = np.flatnonzero(~np.isfinite(positions).all(axis=1))
    if bad.size:
        raise ReadError(path, f"coordinates are not finite (NaN or inf): {positions[bad[0]].tolist()}",
                        element=f"point {int(bad[0])}")
    edges, edge_cell = _line_edges(polydata)
    if edges.shape[0] == 0:
        raise ReadError(path, "no line or polyline cell with two points or more", element="LINES")
    values, where, name, note = _radius_source(path, polydata, radius_array)
    warnings = [note] if note else []
    count = n if where == "point" else polydata.GetNumberOfCells()
    if values.shape[0] != count:
        raise ReadError(path, f"{values.shape[0]} values for {count} {where}s", element=f"{where} array {name!r}")
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise ReadError(path, f"radius is not finite: {values[bad[0]]}", element=f"{where} {int(bad[0])} ({name})")
    bad = np.flatnonzero(values < 0)
    if bad.size:
        raise ReadError(path, f"negative radius {values[bad[0]]:g}", element=f"{where} {int(bad[0])} ({name})")
    if where == "point":
        radii = values
    else:
        # One radius per edge cell: a point takes the mean of its incident edges' radii.
        edge_r = values[edge_cell]
        sums = np.bincount(edges.ravel(), weights=np.repeat(edge_r, 2), minlength=n)
        counts = np.bincount(edges.ravel(), minlength=n)
        radii = sums / np.maximum(counts, 1)
        warnings.append(f"radius given per edge cell ({name!r}): each point takes the mean of its edges' radii")

    used = np.zeros(n, dtype=bool)
    used[edges.ravel()] = True
    inlet_xyz = None
    if inlet is not None:
        if not 0 <= int(inlet) < n:
            raise ReadError(path, f"inlet {inlet} is not a point of the file (0..{n - 1})", element="inlet")
        if not used[inlet]:
            raise ReadError(path, f"inlet {inlet} lies on no line cell", element=f"point {int(inlet)}")
        inlet_xyz = positions[int(inlet)]
    network = Network(positions, radii, edges, tuple(warnings), str(path))
    if not used.all():
        network, _ = network.subnetwork(used)
        network = network.with_warnings(f"dropped {int((~used).sum())} points that no line cell uses")
    network = repair_zero_radii(network, None, path)
    what = "coincident points"
    if polydata.GetNumberOfLines() > 1:
        what += " (a shared trunk repeated once per centerline, as vmtkcenterlines writes)"
    network = merge_coincident(network, rel_tol=merge_rel_tol, what=what)

    flow_directed = polydata.GetFieldData().GetArray(FLOW_DIRECTED)
    if flow_directed is not None and inlet is None and flow_directed.GetValue(0) == 1:
        return network
    return orient_network(network, inlet_xyz, path)


# ---------------------------------------------------------------------- writing
def _to_polydata(network: Network):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    topo = network.topology()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(network.positions, dtype=np.float64), deep=True))
    cells = vtk.vtkCellArray()
    offsets = numpy_to_vtkIdTypeArray(np.ascontiguousarray(topo.branch_offsets, dtype=np.int64), deep=True)
    connectivity = numpy_to_vtkIdTypeArray(np.ascontiguousarray(topo.branch_points, dtype=np.int64), deep=True)
    cells.SetData(offsets, connectivity)
    polydata = vtk.vtkPolyData()
    polydata.SetPoints(points)
    polydata.SetLines(cells)
    radius = numpy_to_vtk(np.ascontiguousarray(network.radii, dtype=np.float64), deep=True)
    radius.SetName(RADIUS_ARRAY)
    polydata.GetPointData().AddArray(radius)
    polydata.GetPointData().SetActiveScalars(RADIUS_ARRAY)
    branch_ids = numpy_to_vtk(np.arange(topo.n_branches, dtype=np.int32), deep=True)
    branch_ids.SetName("BranchIds")
    polydata.GetCellData().AddArray(branch_ids)
    marker = vtk.vtkIntArray()
    marker.SetName(FLOW_DIRECTED)
    marker.InsertNextValue(1)
    polydata.GetFieldData().AddArray(marker)
    return polydata


def write(network: Network, path) -> None:
    """Write ``network`` as VTK polylines, one per branch, with a ``MaximumInscribedSphereRadius`` point array.

    Parameters
    ----------
    network : the network (mm).
    path : ``.vtp`` (VTK XML, binary appended) or ``.vtk`` (legacy binary, version 4.2).

    Raises
    ------
    WriteError : the folder does not exist or VTK fails to write.
    """
    import vtk

    path = Path(path)
    polydata = _to_polydata(network)
    if path.suffix.lower() == ".vtp":
        writer = vtk.vtkXMLPolyDataWriter()
        writer.SetDataModeToAppended()
    else:
        writer = vtk.vtkPolyDataWriter()
        writer.SetFileTypeToBinary()
        # Version 4.2 (not VTK 9's default 5.1) so that older VMTK / ParaView builds open it.
        writer.SetFileVersion(42)
    writer.SetInputData(polydata)
    with atomic_path(path) as tmp:
        writer.SetFileName(str(tmp))
        with captured_vtk_errors() as (_, sink):
            ok = writer.Write()
            errors = sink.GetOutput()
        if ok != 1 or (errors and "ERROR" in errors.upper()):
            raise WriteError(f"{path}: VTK could not write the file: {_first_error([errors or ''])}")
