"""VMTK / VTK polyline centerlines: shared data acceptance, radius array rules, writers."""

from __future__ import annotations

import numpy as np
import pytest
import vtk
from scipy.spatial import cKDTree
from vtk.util.numpy_support import vtk_to_numpy

import vascmesh.io as vio
from conftest import data_file
from vascmesh.errors import ReadError, WriteError
from vascmesh.network import Network


def vtk_read(path):
    """The file through VTK alone (the independent view of what it holds)."""
    reader = vtk.vtkXMLPolyDataReader() if str(path).endswith(".vtp") else vtk.vtkPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    return reader.GetOutput()


def unit_warnings(net):
    return [w for w in net.warnings if "implausible units" in w]


def test_aorta_shared_trunk_merged(shared_data):
    path = data_file(shared_data, "centerlines/vmtk/aorta-centerline.vtp")
    net = vio.read(path)
    topo = net.topology()
    assert topo.n_trees == 1 and topo.loops == 0
    assert topo.furcation_degrees() == {"2": 1}
    assert topo.n_branches == 3
    assert any("shared trunk" in w for w in net.warnings)
    # Every file point survives, once: the point count is the number of distinct positions.
    polydata = vtk_read(path)
    raw = vtk_to_numpy(polydata.GetPoints().GetData()).astype(float)
    first = vtk_to_numpy(polydata.GetLines().GetConnectivityArray())[0]
    assert net.n_points == np.unique(raw, axis=0).shape[0]
    assert cKDTree(net.positions).query(raw)[0].max() < 1e-5
    # The inlet is the end with the largest radius; both polylines start there in this file.
    assert net.positions[topo.inlets[0]] == pytest.approx(raw[first])
    assert unit_warnings(net) == []


def test_cerebral_seven_bifurcations(shared_data):
    net = vio.read(data_file(shared_data, "centerlines/gmsh/centerlinesCEREBRAL.vtk"))
    topo = net.topology()
    assert topo.n_trees == 1 and topo.loops == 0
    assert topo.furcation_degrees() == {"2": 7}
    assert len(topo.outlets) == 8  # one per polyline of the file
    assert net.radii[topo.inlets[0]] == pytest.approx(net.radii.max())
    assert unit_warnings(net) == []


def test_carotid_in_metres(shared_data):
    path = data_file(shared_data, "centerlines/gmsh/centerlinesCAROTID.vtk")
    as_mm = vio.read(path)
    assert any("metres" in w for w in unit_warnings(as_mm))
    net = vio.read(path, units="m")
    assert unit_warnings(net) == []
    assert 0.9 <= net.radii.min() < 1.0 and 2.5 <= net.radii.max() < 2.6
    np.testing.assert_allclose(net.positions, as_mm.positions * 1000)
    assert net.topology().furcation_degrees() == {"2": 1} and net.topology().n_trees == 1


def test_lima_graft_in_centimetres(shared_data):
    net = vio.read(data_file(shared_data, "centerlines/vmtk/KD_lima_model_2_centerline.vtp"))
    assert any("centimetres" in w for w in unit_warnings(net))
    assert net.topology().n_branches == 1
    assert vio.read(data_file(shared_data, "centerlines/vmtk/KD_lima_model_2_centerline.vtp"),
                    units="cm").radii.max() == pytest.approx(1.460624022339224)


def test_coronary_files(shared_data):
    net = vio.read(data_file(shared_data, "centerlines/coronary/227A_Centreline.vtk"))
    topo = net.topology()
    assert net.n_points == 739 and topo.n_trees == 1
    assert topo.furcation_degrees() == {"2": 3} and len(topo.outlets) == 4
    assert net.positions[topo.inlets[0]].tolist() == [0, 0, 0]
    assert unit_warnings(net) == []

    synthetic = vio.read(data_file(shared_data, "centerlines/coronary/SyntheticBifurcation_1.vtk"))
    topo = synthetic.topology()
    assert topo.furcation_degrees() == {"2": 1}
    assert any("'scalars'" in w for w in synthetic.warnings)  # no radius name: the only array, reported
    assert synthetic.radii.min() == 1.0 and synthetic.radii.max() == 2.0
    furcation = synthetic.positions[topo.furcations[0]]
    trunk = furcation - synthetic.positions[topo.inlets[0]]
    for b in topo.branch_children[0]:
        daughter = synthetic.positions[topo.branch(b)[-1]] - furcation
        cos = trunk @ daughter / np.linalg.norm(trunk) / np.linalg.norm(daughter)
        assert np.degrees(np.arccos(cos)) == pytest.approx(45.0, abs=1e-4)


def test_graph_files_with_cell_radii_and_loops(shared_data):
    path = data_file(shared_data, "centerlines/graphs/one_loop.vtk")
    net = vio.read(path)
    topo = net.topology()
    assert topo.loops == 1
    assert any("1 loop" in w for w in net.warnings)
    # Independent check of the radius mapping: mean of the incident cells' radii, via VTK's cell links.
    polydata = vtk_read(path)
    cell_r = vtk_to_numpy(polydata.GetCellData().GetArray("radius"))
    raw = vtk_to_numpy(polydata.GetPoints().GetData()).astype(float)
    index = cKDTree(net.positions).query(raw)[1]
    ids = vtk.vtkIdList()
    for p in range(0, polydata.GetNumberOfPoints(), 7):
        polydata.GetPointCells(p, ids)
        cells = [ids.GetId(k) for k in range(ids.GetNumberOfIds())]
        assert net.radii[index[p]] == pytest.approx(cell_r[cells].mean(), rel=1e-6)

    capillaries = vio.read(data_file(shared_data, "centerlines/graphs/test_smaller_vasculature.vtk"))  # binary
    assert capillaries.n_points == 912 and capillaries.topology().n_trees == 15
    assert capillaries.topology().loops == 0


def test_inlet_option(shared_data):
    path = data_file(shared_data, "centerlines/vmtk/aorta-centerline.vtp")
    polydata = vtk_read(path)
    raw = vtk_to_numpy(polydata.GetPoints().GetData()).astype(float)
    # The last point of the first polyline (an outlet in flow terms).
    outlet = int(vtk_to_numpy(polydata.GetLines().GetConnectivityArray())[polydata.GetLines().GetCellSize(0) - 1])
    net = vio.read(path, inlet=outlet)
    topo = net.topology()
    assert len(topo.inlets) == 1
    assert net.positions[topo.inlets[0]] == pytest.approx(raw[outlet])
    assert topo.furcation_degrees() == {"2": 1} and len(topo.outlets) == 2
    with pytest.raises(ReadError, match="inlet 5000"):
        vio.read(path, inlet=5000)


def y_network():
    positions = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 1, 0], [3, -1, 0.5]], float)
    radii = np.array([1.0, 0.95, 0.9, 0.6, 0.5])
    return Network(positions, radii, np.array([[0, 1], [1, 2], [2, 3], [2, 4]]))


@pytest.mark.parametrize("suffix", [".vtp", ".vtk"])
def test_written_file_is_what_vtk_sees(tmp_path, suffix):
    net = y_network()
    path = tmp_path / f"y{suffix}"
    vio.write(net, path)
    polydata = vtk_read(path)
    assert polydata.GetNumberOfPoints() == 5
    assert polydata.GetNumberOfLines() == 3  # one polyline per branch, key points shared
    np.testing.assert_array_equal(vtk_to_numpy(polydata.GetPoints().GetData()), net.positions)
    radius = polydata.GetPointData().GetArray("MaximumInscribedSphereRadius")
    np.testing.assert_array_equal(vtk_to_numpy(radius), net.radii)
    lines = polydata.GetLines()
    assert vtk_to_numpy(lines.GetConnectivityArray()).tolist() == [0, 1, 2, 2, 3, 2, 4]
    if suffix == ".vtk":
        assert path.read_bytes().startswith(b"# vtk DataFile Version 4.2")
    # Read back: same edges, in the written (flow) direction even though the inlet
    # would also be the largest-radius end here.
    back = vio.read(path)
    assert back.edges.tolist() == net.edges.tolist()
    assert not list(tmp_path.glob(".y*"))  # no temporary file left


def test_flow_direction_kept_for_vascmesh_files(tmp_path):
    # Inlet with the smallest radius: only the written flow marker keeps the direction.
    net = y_network().replace(radii=np.array([0.3, 0.4, 0.5, 0.9, 1.0]))
    vio.write(net, tmp_path / "flow.vtp")
    assert vio.read(tmp_path / "flow.vtp").edges.tolist() == net.edges.tolist()
    reoriented = vio.read(tmp_path / "flow.vtp", inlet=4)
    assert reoriented.topology().inlets.tolist() == [4]


def test_write_errors(tmp_path):
    with pytest.raises(WriteError, match="does not exist"):
        vio.write(y_network(), tmp_path / "missing" / "y.vtp")


def test_polyline_radius_named_radius_and_unused_points(tmp_path):
    # A plain VTK file with a 'Radius' array and an unused point: found by name, point dropped.
    path = tmp_path / "plain.vtk"
    path.write_text("# vtk DataFile Version 3.0\nplain\nASCII\nDATASET POLYDATA\nPOINTS 4 double\n"
                    "0 0 0 1 0 0 2 0 0 9 9 9\nLINES 1 4\n3 0 1 2\nPOINT_DATA 4\nSCALARS Radius double 1\n"
                    "LOOKUP_TABLE default\n1.5 1.4 1.3 7\n")
    net = vio.read(path)
    assert net.n_points == 3 and net.radii.tolist() == [1.5, 1.4, 1.3]
    assert net.edges.tolist() == [[0, 1], [1, 2]]
    assert any("dropped 1 points" in w for w in net.warnings)


MM_FILES = ["vascularmd/P1_whole_brain_BraVa.swc", "vascularmd/example_centerline_ICA.swc",
            "vascularmd/example_centerline_ICA_nds.txt", "vascularmd/ideal_model.txt", "brava/BG0002.CNG.swc",
            "vmtk/aorta-centerline.vtp", "gmsh/centerlinesCEREBRAL.vtk", "coronary/227A_Centreline.vtk",
            "graphs/vascusynth_tree.gxl.xml", "graphs/one_loop.vtk"]


@pytest.mark.parametrize("name", MM_FILES)
def test_mm_files_raise_no_unit_doubt(shared_data, name):
    assert unit_warnings(vio.read(data_file(shared_data, f"centerlines/{name}"))) == []
