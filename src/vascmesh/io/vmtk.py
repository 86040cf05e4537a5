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
- Parsing and writing are numpy code (:mod:`vascmesh.io._vtkfile`), not VTK's readers
  and writers: those crash the process on hostile counts and offsets, and every count
  here is checked against the file's length and :mod:`vascmesh.limits` first.
- Units: none are stored; the dispatcher :func:`vascmesh.io.read` converts and
  warns about implausible scales (metres, centimetres).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh.errors import ReadError
from vascmesh.io import _vtkfile
from vascmesh.io._atomic import atomic_open
from vascmesh.io._files import read_bytes
from vascmesh.io._parse import check_points
from vascmesh.io.repair import merge_coincident, orient_network, repair_zero_radii
from vascmesh.network import Network

RADIUS_ARRAY = "MaximumInscribedSphereRadius"
FLOW_DIRECTED = "vascmesh_flow_directed"


# ---------------------------------------------------------------------- reading
def _load(path: Path) -> _vtkfile.VtkData:
    """Parse the file (:mod:`vascmesh.io._vtkfile`: every count checked before allocating)."""
    data = read_bytes(path, ReadError)
    if not data.strip():
        raise ReadError(path, "empty file", line=1)
    dataset = _vtkfile.read(path, data, ".vtp" if path.suffix.lower() == ".vtp" else ".vtk")
    if dataset.points.shape[0] == 0:
        raise ReadError(path, "no points in the file")
    return dataset


def _radius_like(name: str | None) -> bool:
    low = (name or "").lower()
    return "radius" in low or "radii" in low


def _one_component(arrays: dict) -> list[tuple[str, np.ndarray]]:
    return [(name, a.reshape(-1)) for name, a in arrays.items() if a.ndim == 1 or a.shape[1] == 1]


def _pick(arrays: dict, name=None):
    one = _one_component(arrays)
    if name is not None:
        return next(((n, a) for n, a in one if n == name), None)
    exact = [(n, a) for n, a in one if n == RADIUS_ARRAY]
    if exact:
        return exact[0]
    return next(((n, a) for n, a in one if _radius_like(n)), None)


def _radius_source(path: Path, dataset, radius_array: str | None):
    """(values, 'point' | 'cell', array name, note) for the radius, by the rules of the module docstring."""
    n_points, n_cells = dataset.points.shape[0], dataset.n_cells
    names = [("point", n) for n in dataset.point_data] + [("cell", n) for n in dataset.cell_data] + \
            [("field", n) for n in dataset.field_data]
    found = _pick(dataset.point_data, radius_array)
    if found is not None:
        return found[1].astype(np.float64), "point", found[0], None
    found = _pick(dataset.cell_data, radius_array)
    if found is not None:
        return found[1].astype(np.float64), "cell", found[0], None
    found = _pick(dataset.field_data, radius_array)
    if found is not None and found[1].shape[0] in (n_points, n_cells):
        where = "point" if found[1].shape[0] == n_points else "cell"
        return found[1].astype(np.float64), where, found[0], None
    one_point = _one_component(dataset.point_data)
    if radius_array is None and len(one_point) == 1:
        name, values = one_point[0]
        note = f"no radius array by name: took the only point array {name!r} as the radius"
        return values.astype(np.float64), "point", name, note
    listed = ", ".join(f"{kind} {name!r}" for kind, name in names) or "none"
    wanted = f"array {radius_array!r}" if radius_array is not None else "radius array"
    raise ReadError(path, f"no {wanted} (expected point data {RADIUS_ARRAY!r} or a name containing "
                          f"'radius'; the file has: {listed}); read it with --radius-from SURFACE (each "
                          "point's radius becomes its distance to the lumen wall) or name the array "
                          "(radius_array=NAME)", element="point data")


def _line_edges(dataset) -> tuple[np.ndarray, np.ndarray]:
    """Edges (E, 2) between consecutive points of every line cell, and the cell of each edge."""
    lines = dataset.lines
    if lines.n == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    connectivity = lines.connectivity
    cell_of = np.repeat(lines.cell_ids, lines.sizes)
    same_cell = cell_of[:-1] == cell_of[1:]
    edges = np.stack([connectivity[:-1][same_cell], connectivity[1:][same_cell]], axis=1)
    return edges, cell_of[:-1][same_cell]


def read(path, inlet: int | None = None, radius_array: str | None = None, merge_rel_tol: float = 1e-6,
         radius_from=None) -> Network:
    """Read VMTK centerlines (or any VTK polyline graph) from a ``.vtp`` or legacy ``.vtk`` file.

    Parameters
    ----------
    path : the ``.vtp`` (VTK XML PolyData) or ``.vtk`` (legacy, ASCII or binary) file.
    inlet : index (0-based, into the file's points) of the inlet point; default: the
        end point with the largest radius in each tree.
    radius_array : name of the radius array (default: see the module docstring).
    merge_rel_tol : points closer than ``merge_rel_tol`` x radius (in the file's
        length unit) are merged into one (the repeated VMTK trunk).
    radius_from : optional callable ``positions -> (radii, warnings)`` giving the radius of
        the file's points (:func:`vascmesh.io.radius.radius_from_surface`); used instead of
        any radius array (centerlines stored as bare polylines).

    Returns
    -------
    Network with edges oriented downstream, in the file's length unit.

    Raises
    ------
    ReadError : empty, truncated or non-VTK file, no line cells, no radius array,
        NaN/inf coordinates or radii, negative radius; the message names the
        point, cell or array at fault.
    """
    path = Path(path)
    dataset = _load(path)
    positions = dataset.points
    n = positions.shape[0]
    bad = np.flatnonzero(~np.isfinite(positions).all(axis=1))
    if bad.size:
        raise ReadError(path, f"coordinates are not finite (NaN or inf): {positions[bad[0]].tolist()}",
                        element=f"point {int(bad[0])}")
    check_points(path, positions, None)
    edges, edge_cell = _line_edges(dataset)
    if edges.shape[0] == 0:
        raise ReadError(path, "no line or polyline cell with two points or more", element="LINES")
    if radius_from is not None:
        values, warnings = radius_from(positions)
        values, warnings, where, name = np.asarray(values, np.float64), list(warnings), "point", "wall distance"
    else:
        values, where, name, note = _radius_source(path, dataset, radius_array)
        warnings = [note] if note else []
    count = n if where == "point" else dataset.n_cells
    if values.shape[0] != count:
        raise ReadError(path, f"{values.shape[0]} values for {count} {where}s", element=f"{where} array {name!r}")
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise ReadError(path, f"radius is not finite: {values[bad[0]]}", element=f"{where} {int(bad[0])} ({name})")
    bad = np.flatnonzero(values < 0)
    if bad.size:
        raise ReadError(path, f"negative radius {values[bad[0]]:g}", element=f"{where} {int(bad[0])} ({name})")
    check_points(path, np.zeros((values.shape[0], 3)), values, element=f"{where} ({name})")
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
    if dataset.lines.n > 1:
        what += " (a shared trunk repeated once per centerline, as vmtkcenterlines writes)"
    flow_directed = dataset.field_data.get(FLOW_DIRECTED)
    keep_direction = (flow_directed is not None and inlet is None and flow_directed.size > 0
                      and float(flow_directed.reshape(-1)[0]) == 1)
    # Undirected polylines are oriented after merging, so a loop the merge closes is
    # reported (and oriented from the inlet); a flow-directed file must stay a valid flow.
    network = merge_coincident(network, rel_tol=merge_rel_tol, what=what,
                               on_loop="raise" if keep_direction else "warn", path=path)
    if keep_direction:
        if _every_piece_has_an_inlet(network):
            return network
        network = network.with_warnings(f"the file is marked {FLOW_DIRECTED} but its polylines run in a "
                                        "circle (no inlet): oriented from the largest-radius end instead")
    return orient_network(network, inlet_xyz, path)


def _every_piece_has_an_inlet(network: Network) -> bool:
    """True when every connected piece has a point without an upstream edge (no flow in a circle)."""
    from scipy import sparse
    from scipy.sparse import csgraph

    n, e = network.n_points, network.edges
    graph = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    count, piece = csgraph.connected_components(graph, directed=False)
    has_inlet = np.zeros(count, dtype=bool)
    has_inlet[piece[np.bincount(e[:, 1], minlength=n) == 0]] = True
    return bool(has_inlet.all())


# ---------------------------------------------------------------------- writing
def write(network: Network, path) -> None:
    """Write ``network`` as VTK polylines, one per branch, with a ``MaximumInscribedSphereRadius`` point array.

    Parameters
    ----------
    network : the network (mm).
    path : ``.vtp`` (VTK XML, binary appended) or ``.vtk`` (legacy binary, version 4.2).

    Raises
    ------
    WriteError : the folder does not exist, or the file cannot be written (read-only
        folder, full disk).
    """
    path = Path(path)
    topo = network.topology()
    lines = (np.asarray(topo.branch_offsets, dtype=np.int64), np.asarray(topo.branch_points, dtype=np.int64))
    point_data = {RADIUS_ARRAY: np.asarray(network.radii, dtype=np.float64)}
    cell_data = {"BranchIds": np.arange(topo.n_branches, dtype=np.int32)}
    field_data = {FLOW_DIRECTED: np.ones(1, dtype=np.int32)}
    with atomic_open(path, "wb") as handle:
        if path.suffix.lower() == ".vtp":
            _vtkfile.write_vtp(handle, network.positions, lines=lines, point_data=point_data, cell_data=cell_data,
                               field_data=field_data)
        else:
            # Version 4.2 (not VTK 9's default 5.1) so that older VMTK / ParaView builds open it.
            _vtkfile.write_legacy(handle, network.positions, lines=lines, point_data=point_data,
                                  cell_data=cell_data, field_data=field_data)
