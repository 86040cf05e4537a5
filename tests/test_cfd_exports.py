"""Solver formats read back by independent readers: svFSI / svMultiPhysics mesh-complete
(meshio and VTK), Fluent (meshio, and OpenFOAM's fluentMeshToFoam + checkMesh), VMTK /
SimVascular face ids in the VTU boundary, Gmsh coordinates scaled with a unit note
(meshio, gmshToFoam)."""

from __future__ import annotations

import re

import meshio
import numpy as np
import pytest

from _openfoam import check_mesh, require_openfoam
from _tubes import tube_mesh
from vascmesh.errors import WriteError
from vascmesh.export import openfoam, write_mesh


@pytest.fixture(scope="module")
def mesh():
    return tube_mesh(radius_mm=1.25, length_mm=6.0, n_circ=16, n_rings=2, n_axial=6, axis=(0.2, 1.0, 0.4))


def read_vtp(path):
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()
    polys = vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 4)
    arrays = {name: poly.GetPointData().GetArray(name) for name in ("GlobalNodeID",)}
    arrays.update({name: poly.GetCellData().GetArray(name) for name in ("GlobalElementID", "ModelFaceID")})
    assert all(a is not None for a in arrays.values()), path
    for a in arrays.values():
        assert a.GetDataTypeAsString() == "int"  # svMultiPhysics reads them as vtkIntArray
    return (vtk_to_numpy(poly.GetPoints().GetData()), polys,
            {k: vtk_to_numpy(v).astype(np.int64) for k, v in arrays.items()})


def test_svfsi_mesh_complete_read_back(tmp_path, mesh):
    folder = tmp_path / "mesh-complete"
    written = write_mesh(mesh, folder, format="svfsi")
    assert folder in written
    volume = meshio.read(folder / "mesh-complete.mesh.vtu")
    assert volume.cells_dict["hexahedron"].shape == (mesh.n_cells, 8)
    assert np.array_equal(volume.point_data["GlobalNodeID"], np.arange(1, mesh.n_points + 1))
    assert np.array_equal(volume.cell_data["GlobalElementID"][0], np.arange(1, mesh.n_cells + 1))
    hexes = volume.cells_dict["hexahedron"]
    counts = mesh.patch_face_counts()
    expected_ids = {"wall": 1, "inlet_0": 2, "outlet_0": 3}
    seen = 0
    for name, face_id in expected_ids.items():
        points, quads, arrays = read_vtp(folder / "mesh-surfaces" / f"{name}.vtp")
        assert quads.shape[0] == counts[name]
        assert np.all(arrays["ModelFaceID"] == face_id)
        node = arrays["GlobalNodeID"] - 1
        assert np.allclose(volume.points[node], points, atol=0)  # same nodes, same places
        # each face is a face of the element GlobalElementID names, and points out of it
        element = hexes[arrays["GlobalElementID"] - 1]
        face_nodes = node[quads]
        assert all(set(f) <= set(e) for f, e in zip(face_nodes, element))
        s = openfoam.quad_area_vectors(volume.points, face_nodes)
        outward = volume.points[face_nodes].mean(axis=1) - volume.points[element].mean(axis=1)
        assert np.all(np.einsum("ij,ij->i", s, outward) > 0)
        seen += quads.shape[0]
    _, quads, arrays = read_vtp(folder / "mesh-complete.exterior.vtp")
    assert quads.shape[0] == seen == sum(counts.values())
    assert sorted(np.unique(arrays["ModelFaceID"])) == [1, 2, 3]
    _, quads, arrays = read_vtp(folder / "walls_combined.vtp")
    assert quads.shape[0] == counts["wall"] and np.all(arrays["ModelFaceID"] == 1)
    # A second write replaces the folder; a foreign folder is refused.
    write_mesh(mesh, folder, format="svfsi")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(WriteError, match="not an svFSI"):
        write_mesh(mesh, tmp_path / "mine", format="svfsi")


def test_vtu_boundary_has_vmtk_and_simvascular_ids(tmp_path, mesh):
    write_mesh(mesh, tmp_path / "m.vtu")
    boundary = meshio.read(tmp_path / "m_boundary.vtu")
    patch = boundary.cell_data["patch"][0]
    ids = boundary.cell_data["CellEntityIds"][0]
    assert np.array_equal(ids, np.array([1, 2, 3])[patch])  # wall 1, caps 2+
    assert np.array_equal(boundary.cell_data["ModelFaceID"][0], ids)


def parse_fluent_faces(text: str) -> dict[int, np.ndarray]:
    """Face sections ``(13 (zone first last bc type)( n1 n2 n3 n4 c0 c1 ...))`` -> zone: (n, 6) ints."""
    out = {}
    for m in re.finditer(r"\(13 \(([0-9a-f]+) ([0-9a-f]+) ([0-9a-f]+) ([0-9a-f]+) ([0-9a-f]+)\)\(\n(.*?)\)\)",
                         text, flags=re.S):
        rows = np.array([int(v, 16) for v in m.group(6).split()], dtype=np.int64).reshape(-1, 6)
        assert rows.shape[0] == int(m.group(3), 16) - int(m.group(2), 16) + 1
        out[int(m.group(1), 16)] = rows
    return out


def test_fluent_mesh_read_back_by_meshio(tmp_path, mesh):
    path = tmp_path / "tube.msh"
    write_mesh(mesh, path, format="fluent")
    read = meshio.read(path, file_format="ansys")
    assert np.allclose(read.points, mesh.points * 1e-3, rtol=0, atol=1e-15)  # metres
    blocks = [c.data.shape[0] for c in read.cells]
    poly = openfoam.to_polymesh(mesh)
    assert blocks == [poly.n_internal_faces] + [int(n) for n in poly.patch_size]
    # Every face names its cells; the node order's normal points into c0.
    faces = parse_fluent_faces(path.read_text())
    centres = mesh.points[mesh.hexahedra].mean(axis=1)
    for zone, rows in faces.items():
        quads, c0 = rows[:, :4] - 1, rows[:, 4] - 1
        s = openfoam.quad_area_vectors(mesh.points, quads)
        into = centres[c0] - mesh.points[quads].mean(axis=1)
        assert np.all(np.einsum("ij,ij->i", s, into) > 0), zone
        assert np.all((rows[:, 5] == 0) == (zone != 3))  # c1 = 0 only on boundary zones
    names = re.findall(r"\(45 \((\d+) ([\w-]+) ([\w-]+)\)\(\)\)", path.read_text())
    assert ("4", "wall", "wall") in names and ("5", "velocity-inlet", "inlet_0") in names
    assert ("6", "pressure-outlet", "outlet_0") in names


@pytest.mark.openfoam
def test_fluent_mesh_converts_with_fluentmeshtofoam(tmp_path, mesh):
    foam = require_openfoam()
    write_mesh(mesh, tmp_path / "tube.msh", format="fluent")
    openfoam.write_case(mesh, tmp_path / "ref")
    case = tmp_path / "fl"
    (case / "system").mkdir(parents=True)
    for name in ("controlDict", "fvSchemes", "fvSolution"):
        (case / "system" / name).write_text((tmp_path / "ref/system" / name).read_text())
    run = foam("fluentMeshToFoam", case, str(tmp_path / "tube.msh"), timeout=120)
    assert run.returncode == 0, (run.stdout + run.stderr)[-2000:]
    log = check_mesh(case, "-allGeometry", "-allTopology")
    assert f"hexahedra:     {mesh.n_cells}" in log
    ref = check_mesh(tmp_path / "ref")
    volume = float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", log).group(1))
    assert volume == pytest.approx(float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", ref).group(1)), rel=1e-9)
    boundary = (case / "constant/polyMesh/boundary").read_text()
    for name, kind, n in (("wall", "wall", 96), ("inlet_0", "patch", 48), ("outlet_0", "patch", 48)):
        assert re.search(rf"{name}\s*\{{\s*type\s+{kind};[^}}]*nFaces\s+{n};", boundary), name


def test_gmsh_scale_and_unit_note(tmp_path, mesh):
    for version in ("2.2", "4.1"):
        path = tmp_path / f"m{version}.msh"
        write_mesh(mesh, path, version=version, scale=1e-3)
        text = path.read_text()
        assert "$Comments\nvascmesh: coordinates in metres" in text
        read = meshio.read(path)
        assert np.allclose(read.points, mesh.points * 1e-3, rtol=1e-15, atol=0)
    write_mesh(mesh, tmp_path / "mm.msh")
    note = (tmp_path / "mm.msh").read_text().split("$EndComments")[0]
    assert "millimetres" in note and "transformPoints -scale '(0.001 0.001 0.001)'" in note
    with pytest.raises(WriteError, match="scale"):
        write_mesh(mesh, tmp_path / "bad.msh", scale=0.0)


@pytest.mark.openfoam
def test_gmsh_metres_need_no_transform(tmp_path, mesh):
    """With scale 1e-3, gmshToFoam's case has our case's volume in m3 (no transformPoints)."""
    foam = require_openfoam()
    write_mesh(mesh, tmp_path / "tube.msh", scale=1e-3)
    openfoam.write_case(mesh, tmp_path / "ref")
    case = tmp_path / "gm"
    (case / "system").mkdir(parents=True)
    for name in ("controlDict", "fvSchemes", "fvSolution"):
        (case / "system" / name).write_text((tmp_path / "ref/system" / name).read_text())
    run = foam("gmshToFoam", case, str(tmp_path / "tube.msh"), timeout=120)
    assert run.returncode == 0, (run.stdout + run.stderr)[-2000:]
    log = check_mesh(case)
    ref = check_mesh(tmp_path / "ref")
    volume = float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", log).group(1))
    assert volume == pytest.approx(float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", ref).group(1)), rel=1e-9)
