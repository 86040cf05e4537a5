"""Vessel graphs: VesselGraph CSV pairs (loops) and VascuSynth GXL trees."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

import vascmesh.io as vio
from conftest import data_file
from vascmesh.errors import WriteError


def test_vesselgraph_csv_loops_reported(shared_data):
    vertices = data_file(shared_data, "centerlines/graphs/vertices.csv")
    edges = data_file(shared_data, "centerlines/graphs/edges.csv")
    net = vio.read(vertices)
    topo = net.topology()
    # Independent count of the cycles with networkx on the raw tables.
    v = np.genfromtxt(vertices, delimiter=";", names=True)
    e = np.genfromtxt(edges, delimiter=";", names=True)
    graph = nx.Graph()
    graph.add_nodes_from(v["id"].astype(int))
    graph.add_edges_from(zip(e["node1id"].astype(int), e["node2id"].astype(int)))
    graph.remove_edges_from(list(nx.selfloop_edges(graph)))
    graph.remove_nodes_from([n for n, d in graph.degree() if d == 0])
    cycles = graph.number_of_edges() - graph.number_of_nodes() + nx.number_connected_components(graph)
    assert topo.loops == cycles > 0
    assert topo.n_trees == nx.number_connected_components(graph)
    assert net.n_points == graph.number_of_nodes()
    assert any(f"{cycles} loop" in w for w in net.warnings)
    # Reading the edge table finds the vertex table: the same network.
    other = vio.read(edges)
    assert other.identical(net)
    # Point radius = mean of the incident edges' avgRadiusAvg, checked on a few vertices.
    index = {int(i): k for k, i in enumerate(v["id"].astype(int))}
    for node in list(graph.nodes)[::400]:
        rows = (e["node1id"] == node) | (e["node2id"] == node)
        point = int(np.flatnonzero((net.positions == np.array([v["pos_x"][index[node]], v["pos_y"][index[node]],
                                                                 v["pos_z"][index[node]]])).all(axis=1))[0])
        assert net.radii[point] == pytest.approx(e["avgRadiusAvg"][rows].mean())


def test_csv_small_known_graph(tmp_path):
    # A square loop with a tail, one isolated vertex, a self-loop and a parallel edge.
    (tmp_path / "g_vertices.csv").write_text(
        "id;pos_x;pos_y;pos_z;degree\n10;0;0;0;1\n11;1;0;0;3\n12;2;0;0;2\n13;2;1;0;2\n14;1;1;0;2\n15;9;9;9;0\n")
    (tmp_path / "g_edges.csv").write_text(
        "id;node1id;node2id;avgRadiusAvg\n0;10;11;3.0\n1;11;12;2.0\n2;12;13;2.0\n3;13;14;2.0\n4;14;11;1.0\n"
        "5;13;13;5.0\n6;12;11;2.0\n")
    net = vio.read(tmp_path / "g_vertices.csv", voxel_size_mm=0.5)
    topo = net.topology()
    assert net.n_points == 5 and topo.loops == 1 and topo.n_trees == 1
    assert topo.inlets.tolist() == [0]  # the only end point, largest radius
    np.testing.assert_allclose(net.radii, np.array([3.0, 2.0, 2.0, 2.0, 1.5]) * 0.5)
    np.testing.assert_allclose(net.positions[1], [0.5, 0, 0])
    joined = " ".join(net.warnings)
    assert "1 self-loop" in joined and "1 parallel" in joined and "1 isolated" in joined and "1 loop" in joined
    from_inlet = vio.read(tmp_path / "g_edges.csv", inlet=13)
    assert from_inlet.positions[from_inlet.topology().inlets].tolist() == [[2, 1, 0]]


def test_vascusynth_tree(shared_data):
    path = data_file(shared_data, "centerlines/graphs/vascusynth_tree.gxl.xml")
    net = vio.read(path)
    topo = net.topology()
    assert net.n_points == 2000
    assert topo.n_trees == 1 and topo.loops == 0
    assert len(topo.inlets) == 1
    assert net.positions[topo.inlets[0]].tolist() == [0, 50, 50]  # node n0, the 'root node'
    assert topo.furcation_degrees() == {"2": 999} and len(topo.outlets) == 1000
    assert any("voxels" in w for w in net.warnings)
    # Node radius = radius of the segment ending at it; the root takes its segment's.
    assert net.radii[topo.inlets[0]] == pytest.approx(0.112294)
    text = path.read_text()
    assert net.radii[np.flatnonzero((net.positions == [1.68946, 50.7626, 49.6849]).all(axis=1))[0]] == \
        pytest.approx(0.112294)  # n72, the end of e72 (from n0)
    assert "<float>0.106688</float>" in text
    assert net.radii[np.flatnonzero((net.positions == [5.98278, 52.8272, 48.7189]).all(axis=1))[0]] == \
        pytest.approx(0.106688)  # n16, the end of e16
    # VascuSynth radii are in VOXEL_WIDTH's unit (its parameter file's 0.04 for this tree):
    # positions scale, radii stay, and the hint that named the option is gone.
    assert any("median segment is" in w and "--voxel-size" in w for w in net.warnings)
    scaled = vio.read(path, voxel_size=0.04, units="cm")
    np.testing.assert_allclose(scaled.positions, net.positions * 0.4)
    np.testing.assert_allclose(scaled.radii, net.radii * 10.0)
    assert not any("median segment is" in w for w in scaled.warnings)
    assert scaled.radii.max() == pytest.approx(1.12294)  # the root: 1.1 mm in a 40 mm box


def test_gxl_written_here(tmp_path):
    path = tmp_path / "small.gxl"
    path.write_text("""<gxl><graph id="g" edgemode="directed">
  <node id="a"><attr name=" position"><tup><float>0</float><float>0</float><float>0</float></tup></attr></node>
  <node id="b"><attr name=" position"><tup><float>4</float><float>0</float><float>0</float></tup></attr></node>
  <node id="c"><attr name=" position"><tup><float>6</float><float>1</float><float>0</float></tup></attr></node>
  <node id="d"><attr name=" position"><tup><float>6</float><float>-1</float><float>0</float></tup></attr></node>
  <edge id="e1" from="a" to="b"><attr name=" radius"><float>1.0</float></attr></edge>
  <edge id="e2" from="b" to="c"><attr name=" radius"><float>0.7</float></attr></edge>
  <edge id="e3" from="b" to="d"><attr name=" radius"><float>0.6</float></attr></edge>
</graph></gxl>""")
    net = vio.read(path)
    assert net.edges.tolist() == [[0, 1], [1, 2], [1, 3]]
    np.testing.assert_allclose(net.radii, [1.0, 1.0, 0.7, 0.6])
    with pytest.raises(WriteError, match="read-only"):
        vio.write(net, tmp_path / "out.gxl")
