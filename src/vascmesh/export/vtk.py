"""VTK writers for HexMesh: XML ``.vtu`` (raw appended binary) and legacy ``.vtk`` (binary).

The XML is written directly rather than through vtkXMLUnstructuredGridWriter:
the arrays go to disk in chunks straight from numpy (no VTK copy of the 200
bytes per hexahedron), which keeps a 25 M-cell write to a few seconds and adds
almost no memory.  VTK and meshio read the files back (tests/test_mesh_export.py).

Cell data of the volume file
----------------------------
``region`` (index in ``mesh.regions``), ``region_kind`` (0 vessel, 1 furcation),
``region_id`` (the model's vessel / furcation id), ``section``,
``scaled_jacobian``.  The boundary goes to ``<stem>_boundary.<suffix>``: its
quads (outward), a ``patch`` cell array (index in ``patch_names``) and the
``mesh_node`` point array (node index in the volume file); in the XML file each
patch name is a one-value field array holding its patch index.

The boundary file also carries the face ids other tools look for: VMTK's
``CellEntityIds`` (wall 1, caps 2, 3, ... in patch order, the convention of
``vmtkmeshgenerator`` and the tools built on it) and SimVascular's ``ModelFaceID``
(the same numbers: SimVascular numbers model faces from 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh.errors import WriteError
from vascmesh.io._atomic import atomic_path

VTK_QUAD = 9
VTK_HEXAHEDRON = 12
REGION_KINDS = {"vessel": 0, "furcation": 1}
_CHUNK_ROWS = 1 << 20

_VTK_TYPES = {np.dtype("float64"): "Float64", np.dtype("float32"): "Float32",
              np.dtype("int64"): "Int64", np.dtype("int32"): "Int32", np.dtype("uint8"): "UInt8"}


def cell_arrays(mesh, scaled_jacobian=None) -> dict[str, np.ndarray]:
    """The per-cell arrays written with a volume mesh (name -> (H,) array)."""
    region = np.asarray(mesh.cell_region)
    kinds = np.array([REGION_KINDS.get(kind, 2) for kind, _ in mesh.regions] or [0], dtype=np.uint8)
    ids = np.array([rid for _, rid in mesh.regions] or [0], dtype=np.int32)
    arrays = {
        "region": region.astype(np.int32, copy=False),
        "region_kind": kinds[region],
        "region_id": ids[region],
        "section": np.asarray(mesh.cell_section).astype(np.int32, copy=False),
    }
    if scaled_jacobian is not None:
        arrays["scaled_jacobian"] = np.asarray(scaled_jacobian, dtype=np.float64)
    return arrays


def entity_ids(patch_names) -> np.ndarray:
    """(n_patches,) int32 face id of each patch: 1 for the wall(s), 2, 3, ... for the other
    patches in patch order (VMTK's ``CellEntityIds``, SimVascular's ``ModelFaceID``)."""
    names = list(patch_names)
    ids = np.empty(len(names), dtype=np.int32)
    walls = np.array([n == "wall" or n.startswith("wall") for n in names], dtype=bool)
    ids[walls] = 1
    ids[~walls] = 2 + np.arange(int((~walls).sum()), dtype=np.int32)
    return ids


def boundary_submesh(mesh):
    """Compact boundary: (points (B, 3), quads (F, 4) into them, mesh_node (B,))."""
    nodes, inverse = np.unique(mesh.boundary_faces, return_inverse=True)
    return mesh.points[nodes], inverse.reshape(-1, 4).astype(np.int64), nodes.astype(np.int64)


# --------------------------------------------------------------------------- XML
class _Appended:
    """Collects arrays for the raw appended block: their XML tags and byte offsets."""

    def __init__(self):
        self.blocks: list[tuple[object, int]] = []  # (array or generator factory, nbytes)
        self.offset = 0

    def add(self, data, nbytes: int) -> int:
        start = self.offset
        self.blocks.append((data, nbytes))
        self.offset += 8 + nbytes  # UInt64 size header, then the bytes
        return start


def _tag(name, dtype, offset, components=1) -> str:
    comp = f' NumberOfComponents="{components}"' if components != 1 else ""
    label = f' Name="{name}"' if name else ""
    return f'<DataArray type="{_VTK_TYPES[np.dtype(dtype)]}"{label}{comp} format="appended" offset="{offset}"/>'


def _index_field(names: list[str]) -> str:
    # One Int32 field array per name holding its index: meshio cannot read VTK
    # String arrays, but reads these as field_data {name: [index]} (its own
    # convention for Gmsh physical names), and VTK shows them as field arrays.
    return "".join(f'<DataArray type="Int32" Name="{name}" NumberOfTuples="1" format="ascii">{k}</DataArray>'
                   for k, name in enumerate(names))


def _write_xml_grid(path: Path, points, cells, cell_type: int, cell_data: dict, point_data: dict,
                    field_names: list[str] | None = None) -> None:
    points = np.ascontiguousarray(points, dtype=np.float64)
    # int32 connectivity (what vascmesh.mesh.build makes below 2**31 nodes) is written as
    # Int32, with Int32 offsets when they fit: no int64 copy of the cells, half the bytes.
    cells = np.ascontiguousarray(cells)
    if cells.dtype not in (np.dtype(np.int32), np.dtype(np.int64)):
        cells = cells.astype(np.int64)
    n_cells, per_cell = cells.shape
    index = np.int32 if cells.dtype == np.int32 and n_cells * per_cell < 2**31 - 1 else np.int64
    appended = _Appended()
    o_points = appended.add(points, points.nbytes)
    o_conn = appended.add(cells, cells.nbytes)
    o_offsets = appended.add(("offsets", n_cells, (per_cell, index)), np.dtype(index).itemsize * n_cells)
    o_types = appended.add(("types", n_cells, cell_type), n_cells)
    cell_tags = [_tag(name, a.dtype, appended.add(np.ascontiguousarray(a), a.nbytes))
                 for name, a in cell_data.items()]
    point_tags = [_tag(name, a.dtype, appended.add(np.ascontiguousarray(a), a.nbytes))
                  for name, a in point_data.items()]
    field = ""
    if field_names:
        field = f"<FieldData>{_index_field(field_names)}</FieldData>"
    scalars = ' Scalars="scaled_jacobian"' if "scaled_jacobian" in cell_data else ""
    header = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
        f"<UnstructuredGrid>{field}\n"
        f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="{n_cells}">\n'
        f"<Points>{_tag('', points.dtype, o_points, 3)}</Points>\n"
        f"<Cells>{_tag('connectivity', cells.dtype, o_conn)}{_tag('offsets', index, o_offsets)}"
        f"{_tag('types', np.uint8, o_types)}</Cells>\n"
        f"<CellData{scalars}>{''.join(cell_tags)}</CellData>\n"
        f"<PointData>{''.join(point_tags)}</PointData>\n"
        "</Piece>\n</UnstructuredGrid>\n"
        '<AppendedData encoding="raw">\n_'
    )
    with open(path, "wb") as handle:
        handle.write(header.encode("ascii"))
        for data, nbytes in appended.blocks:
            handle.write(np.uint64(nbytes).tobytes())
            if isinstance(data, tuple):
                kind, n, value = data
                for start in range(0, n, _CHUNK_ROWS):
                    stop = min(start + _CHUNK_ROWS, n)
                    if kind == "offsets":
                        chunk = np.arange(start + 1, stop + 1, dtype=value[1]) * value[0]
                    else:
                        chunk = np.full(stop - start, value, dtype=np.uint8)
                    handle.write(chunk.tobytes())
            else:
                flat = data.reshape(-1)
                step = _CHUNK_ROWS * 8
                for start in range(0, flat.size, step):
                    handle.write(memoryview(flat[start:start + step]))
        handle.write(b"\n</AppendedData>\n</VTKFile>\n")


def write_vtu(mesh, path, scaled_jacobian=None, boundary: bool = True, **options) -> list[Path]:
    """Write ``mesh`` as VTK XML ``.vtu`` (and its boundary as ``<stem>_boundary.vtu``).

    Parameters
    ----------
    mesh : HexMesh, points in mm (written as they are).
    path : target ``.vtu`` file.
    scaled_jacobian : (H,) values written as the ``scaled_jacobian`` cell array.
    boundary : also write the boundary quads with their ``patch`` array.

    Returns
    -------
    list of Path written (volume first).

    Raises
    ------
    WriteError : unknown option or I/O failure.
    """
    if options:
        raise WriteError(f"{path}: unknown .vtu option(s) {sorted(options)}")

    def grid(target, points, cells, cell_type, cell_data, point_data):
        _write_xml_grid(target, points, cells, cell_type, cell_data, point_data, list(mesh.patch_names))

    return _write_volume_and_boundary(mesh, Path(path), grid, scaled_jacobian, boundary)


def _write_volume_and_boundary(mesh, path: Path, write_grid, scaled_jacobian, boundary: bool) -> list[Path]:
    """Write the boundary quads (``patch`` cell array, ``mesh_node`` point array) to
    ``<stem>_boundary<suffix>`` and the hexahedra to ``path``, each atomically, with
    ``write_grid(target, points, cells, vtk_cell_type, cell_data, point_data)``."""
    from vascmesh.export import boundary_path

    written = []
    try:
        if boundary:
            bpath = boundary_path(path)
            bpoints, bquads, mesh_node = boundary_submesh(mesh)
            patch = np.asarray(mesh.boundary_patch).astype(np.int32)
            ids = entity_ids(mesh.patch_names)[patch]
            with atomic_path(bpath) as tmp:
                write_grid(tmp, bpoints, bquads, VTK_QUAD,
                           {"patch": patch, "CellEntityIds": ids, "ModelFaceID": ids}, {"mesh_node": mesh_node})
            written.append(bpath)
        with atomic_path(path) as tmp:
            write_grid(tmp, mesh.points, mesh.hexahedra, VTK_HEXAHEDRON, cell_arrays(mesh, scaled_jacobian), {})
    except OSError as exc:
        raise WriteError(f"{path}: {exc}") from exc
    return [path] + written


# --------------------------------------------------------------------------- legacy
def _write_legacy_grid(path: Path, points, cells, cell_type: int, cell_data: dict, point_data: dict) -> None:
    # Legacy format 4.2, binary (big-endian, int32 connectivity): the form every
    # VTK, ParaView and meshio version reads.
    points = np.asarray(points, dtype=np.float64)
    cells = np.asarray(cells)
    n_cells, per_cell = cells.shape
    with open(path, "wb") as handle:
        handle.write(b"# vtk DataFile Version 4.2\nvascmesh HexMesh (mm)\nBINARY\nDATASET UNSTRUCTURED_GRID\n")
        handle.write(f"POINTS {len(points)} double\n".encode())
        handle.write(points.astype(">f8").tobytes())
        handle.write(f"\nCELLS {n_cells} {n_cells * (per_cell + 1)}\n".encode())
        for start in range(0, n_cells, _CHUNK_ROWS):
            block = cells[start:start + _CHUNK_ROWS]
            rows = np.empty((len(block), per_cell + 1), dtype=">i4")
            rows[:, 0] = per_cell
            rows[:, 1:] = block
            handle.write(rows.tobytes())
        handle.write(f"\nCELL_TYPES {n_cells}\n".encode())
        handle.write(np.full(n_cells, cell_type, dtype=">i4").tobytes())
        handle.write(b"\n")
        for section, data, n in (("CELL_DATA", cell_data, n_cells), ("POINT_DATA", point_data, len(points))):
            if not data:
                continue
            handle.write(f"{section} {n}\n".encode())
            for name, array in data.items():
                if array.dtype.kind == "f":
                    handle.write(f"SCALARS {name} double 1\nLOOKUP_TABLE default\n".encode())
                    handle.write(np.asarray(array, dtype=">f8").tobytes())
                else:
                    handle.write(f"SCALARS {name} int 1\nLOOKUP_TABLE default\n".encode())
                    handle.write(np.asarray(array, dtype=">i4").tobytes())
                handle.write(b"\n")


def write_legacy(mesh, path, scaled_jacobian=None, boundary: bool = True, **options) -> list[Path]:
    """Write ``mesh`` as legacy binary VTK (and its boundary as ``<stem>_boundary.vtk``).

    Same arrays as :func:`write_vtu`; legacy files have no string field data, so the
    patch names are only in the ``.vtu`` / ``.msh`` outputs (patch k is ``mesh.patch_names[k]``).

    Raises
    ------
    WriteError : unknown option, more than 2**31 nodes, or I/O failure.
    """
    if options:
        raise WriteError(f"{path}: unknown .vtk option(s) {sorted(options)}")
    path = Path(path)
    if mesh.n_points >= 2**31:
        raise WriteError(f"{path}: legacy VTK stores node indices as int32; {mesh.n_points} nodes is too many "
                         "(write .vtu instead)")
    return _write_volume_and_boundary(mesh, Path(path), _write_legacy_grid, scaled_jacobian, boundary)


def to_vtk(mesh, scaled_jacobian=None):
    """The HexMesh as a ``vtkUnstructuredGrid`` (for rendering / pyvista), with the cell arrays."""
    import vtk
    from vtk.util import numpy_support as ns

    grid = vtk.vtkUnstructuredGrid()
    points = vtk.vtkPoints()
    points.SetData(ns.numpy_to_vtk(np.ascontiguousarray(mesh.points, dtype=np.float64), deep=True))
    grid.SetPoints(points)
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 8 * mesh.n_cells + 1, 8, dtype=np.int64)
    cells.SetData(ns.numpy_to_vtk(offsets, deep=True, array_type=vtk.VTK_ID_TYPE),
                  ns.numpy_to_vtk(np.ascontiguousarray(mesh.hexahedra, dtype=np.int64).ravel(), deep=True,
                                  array_type=vtk.VTK_ID_TYPE))
    grid.SetCells(VTK_HEXAHEDRON, cells)
    for name, array in cell_arrays(mesh, scaled_jacobian).items():
        vtk_array = ns.numpy_to_vtk(np.ascontiguousarray(array), deep=True)
        vtk_array.SetName(name)
        grid.GetCellData().AddArray(vtk_array)
    return grid
