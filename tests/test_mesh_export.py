"""Exports re-read by meshio and by VTK (or an independent parser) give the same counts and patches."""

from __future__ import annotations

import meshio
import numpy as np
import pytest
import vtk
from vtk.util import numpy_support as ns

from test_mesh_quality import o_grid_tube
from vascmesh.errors import FormatError, MeshError, WriteError
from vascmesh.export import write_mesh
from vascmesh.io import write as io_write


@pytest.fixture()
def tube():
    return o_grid_tube(nodes=16, radius=1.2, length=4.0, sections=6)


def _vtk_read(path):
    reader = vtk.vtkXMLUnstructuredGridReader() if path.suffix == ".vtu" else vtk.vtkUnstructuredGridReader()
    reader.SetFileName(str(path))
    if path.suffix == ".vtk":
        reader.ReadAllScalarsOn()  # legacy reader keeps only the first SCALARS otherwise
    reader.Update()
    return reader.GetOutput()


def _vtk_cells(grid):
    import pyvista as pv

    return (ns.vtk_to_numpy(grid.GetCells().GetConnectivityArray()).reshape(grid.GetNumberOfCells(), -1),
            np.asarray(pv.wrap(grid).celltypes))


@pytest.mark.parametrize("suffix", [".vtu", ".vtk"])
def test_vtk_formats_reread_by_vtk_and_meshio(tube, tmp_path, suffix):
    path = tmp_path / f"tube{suffix}"
    written = io_write(tube, path)  # through vascmesh.io.write -> export.write_mesh
    boundary = tmp_path / f"tube_boundary{suffix}"
    assert written == [path, boundary]

    grid = _vtk_read(path)
    cells, types = _vtk_cells(grid)
    assert grid.GetNumberOfPoints() == tube.n_points and grid.GetNumberOfCells() == tube.n_cells
    assert (types == 12).all() and np.array_equal(cells, tube.hexahedra)
    np.testing.assert_array_equal(ns.vtk_to_numpy(grid.GetPoints().GetData()), tube.points)
    sj_vtk = ns.vtk_to_numpy(grid.GetCellData().GetArray("scaled_jacobian"))
    assert np.allclose(sj_vtk, tube.quality().scaled_jacobian, atol=1e-15)
    assert np.array_equal(ns.vtk_to_numpy(grid.GetCellData().GetArray("section")), tube.cell_section)

    volume = meshio.read(path)
    assert {c.type: len(c) for c in volume.cells} == {"hexahedron": tube.n_cells}
    assert np.array_equal(volume.cells_dict["hexahedron"], tube.hexahedra)
    assert set(volume.cell_data) >= {"region", "region_kind", "region_id", "section", "scaled_jacobian"}

    bgrid = _vtk_read(boundary)
    bmesh = meshio.read(boundary)
    patch_vtk = ns.vtk_to_numpy(bgrid.GetCellData().GetArray("patch"))
    patch_meshio = bmesh.cell_data["patch"][0]
    expected = tube.patch_face_counts()
    for patch in (patch_vtk, patch_meshio):
        counts = np.bincount(np.ravel(patch), minlength=3)
        assert dict(zip(tube.patch_names, counts.tolist())) == expected == {"wall": 96, "inlet_0": 64, "outlet_0": 64}
    # The boundary quads map back to the volume nodes and keep their outward order.
    mesh_node = np.ravel(bmesh.point_data["mesh_node"])
    assert np.array_equal(mesh_node[bmesh.cells_dict["quad"]], tube.boundary_faces)
    if suffix == ".vtu":
        assert {k: int(v[0]) for k, v in bmesh.field_data.items()} == {"wall": 0, "inlet_0": 1, "outlet_0": 2}
        names = bgrid.GetFieldData()
        assert [names.GetArrayName(i) for i in range(names.GetNumberOfArrays())] == tube.patch_names


def _parse_msh22(path):
    """A minimal independent MSH 2.2 reader: nodes, and elements with their tags."""
    lines = path.read_text().splitlines()
    names = {}
    i = lines.index("$PhysicalNames")
    for line in lines[i + 2:lines.index("$EndPhysicalNames")]:
        dim, tag, name = line.split()
        names[int(tag)] = (int(dim), name.strip('"'))
    i = lines.index("$Nodes")
    nodes = np.array([list(map(float, l.split()))[1:] for l in lines[i + 2:lines.index("$EndNodes")]])
    i = lines.index("$Elements")
    elements = [list(map(int, l.split())) for l in lines[i + 2:lines.index("$EndElements")]]
    return names, nodes, elements


@pytest.mark.parametrize("version", ["2.2", "4.1"])
def test_gmsh_physical_groups_reread_by_meshio(tube, tmp_path, version):
    path = tmp_path / "tube.msh"
    assert write_mesh(tube, path, version=version) == [path]
    assert path.read_text().startswith(f"$MeshFormat\n{version} 0 8\n")
    mesh = meshio.read(path)
    assert np.allclose(mesh.points, tube.points, atol=0, rtol=0)  # 17 digits: exact round trip
    groups = {name: (int(tag), int(dim)) for name, (tag, dim) in
              ((k, v) for k, v in mesh.field_data.items())}
    assert groups == {"wall": (1, 2), "inlet_0": (2, 2), "outlet_0": (3, 2), "fluid": (4, 3)}
    per_group = {}
    for block, physical in zip(mesh.cells, mesh.cell_data["gmsh:physical"]):
        for tag in np.unique(physical):
            per_group[(block.type, int(tag))] = per_group.get((block.type, int(tag)), 0) + int((physical == tag).sum())
    assert per_group == {("quad", 1): 96, ("quad", 2): 64, ("quad", 3): 64, ("hexahedron", 4): tube.n_cells}
    hexes = np.vstack([b.data for b in mesh.cells if b.type == "hexahedron"])
    assert np.array_equal(hexes, tube.hexahedra)
    wall = np.vstack([b.data[p == 1] for b, p in zip(mesh.cells, mesh.cell_data["gmsh:physical"])
                      if b.type == "quad"])
    assert np.array_equal(np.sort(wall, axis=1), np.sort(tube.patch_faces("wall"), axis=1))


def test_gmsh_22_by_an_independent_parser(tube, tmp_path):
    path = tmp_path / "tube.msh"
    write_mesh(tube, path)
    names, nodes, elements = _parse_msh22(path)
    assert names == {1: (2, "wall"), 2: (2, "inlet_0"), 3: (2, "outlet_0"), 4: (3, "fluid")}
    np.testing.assert_array_equal(nodes, tube.points)
    types = np.array([e[1] for e in elements])
    physical = np.array([e[3] for e in elements])
    assert (types == 3).sum() == len(tube.boundary_faces) and (types == 5).sum() == tube.n_cells
    assert np.bincount(physical[types == 3]).tolist() == [0, 96, 64, 64]
    hexes = np.array([e[5:] for e in elements if e[1] == 5]) - 1
    assert np.array_equal(hexes, tube.hexahedra)


@pytest.mark.parametrize("suffix", [".stl", ".vtp"])
def test_wall_surface_open_and_capped(tube, tmp_path, suffix):
    import pyvista as pv

    open_path, capped_path = tmp_path / f"wall{suffix}", tmp_path / f"closed{suffix}"
    write_mesh(tube, open_path)
    write_mesh(tube, capped_path, caps=True)
    wall, closed = pv.read(open_path), pv.read(capped_path)
    factor = 2 if suffix == ".stl" else 1  # STL holds triangles
    assert wall.n_cells == 96 * factor and closed.n_cells == 224 * factor
    # The capped surface is closed and outward: its volume is the polygonal tube's.
    polygon_area = 16 / 2 * 1.2**2 * np.sin(2 * np.pi / 16)
    assert closed.volume == pytest.approx(polygon_area * 4.0, rel=1e-6)
    assert closed.extract_feature_edges(boundary_edges=True, feature_edges=False,
                                        manifold_edges=False, non_manifold_edges=False).n_cells == 0
    assert wall.extract_feature_edges(boundary_edges=True, feature_edges=False,
                                      manifold_edges=False, non_manifold_edges=False).n_cells == 32
    normals = closed.compute_normals(cell_normals=True, point_normals=False, auto_orient_normals=False)
    centres = closed.cell_centers().points
    cell_normals = normals.cell_data["Normals"]
    on_wall = (centres[:, 2] > 1e-9) & (centres[:, 2] < 4.0 - 1e-9)
    assert (np.einsum("ij,ij->i", cell_normals[on_wall, :2], centres[on_wall, :2]) > 0).all()
    assert (cell_normals[centres[:, 2] < 1e-9, 2] < -0.999).all()  # inlet cap faces upstream
    assert (cell_normals[centres[:, 2] > 4.0 - 1e-9, 2] > 0.999).all()
    if suffix == ".stl":
        assert meshio.read(open_path).cells_dict["triangle"].shape == (192, 3)


def test_writers_refuse_inverted_cells_and_leave_no_file(tube, tmp_path):
    tube.hexahedra[5] = tube.hexahedra[5][[4, 5, 6, 7, 0, 1, 2, 3]]  # mirror one cell
    for name in ["bad.vtu", "bad.vtk", "bad.msh", "bad.stl", "bad.vtp"]:
        with pytest.raises(MeshError, match=r"1 cells of scaled Jacobian <= 0.*vessel 0: 1 cells") as info:
            write_mesh(tube, tmp_path / name)
        assert info.value.regions == [("vessel", 0)]
    assert list(tmp_path.iterdir()) == []  # nothing written, not even temporary files
    write_mesh(tube, tmp_path / "bad.vtu", allow_invalid=True)
    grid = _vtk_read(tmp_path / "bad.vtu")
    assert ns.vtk_to_numpy(grid.GetCellData().GetArray("scaled_jacobian"))[5] < 0


def test_bad_requests_raise_clear_errors(tube, tmp_path):
    with pytest.raises(FormatError, match="unknown mesh suffix '.obj'"):
        write_mesh(tube, tmp_path / "x.obj")
    with pytest.raises(WriteError, match="unsupported Gmsh version '3.0'"):
        write_mesh(tube, tmp_path / "x.msh", version="3.0")
    with pytest.raises(WriteError, match="does not exist"):
        write_mesh(tube, tmp_path / "missing" / "x.vtu")
    with pytest.raises(WriteError, match="unknown .vtu option"):
        write_mesh(tube, tmp_path / "x.vtu", colour="red")
    assert not any(tmp_path.iterdir())


def test_failed_write_leaves_no_half_file(tube, tmp_path, monkeypatch):
    import vascmesh.export.gmsh as gmsh

    def broken(handle, rows, fmt):
        handle.write("partial")
        raise OSError("disk full")

    monkeypatch.setattr(gmsh, "_write_rows", broken)
    with pytest.raises(WriteError, match="disk full"):
        write_mesh(tube, tmp_path / "x.msh")
    assert not any(tmp_path.iterdir())
