"""SWC acceptance on the shared BraVa / vascularmd files, and round trips SWC -> VTP -> SWC, SWC -> SWC."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import vascmesh.io as vio
from conftest import data_file
from vascmesh.network import Network


def matching(a: Network, b: Network, rel_tol: float = 1e-9) -> np.ndarray:
    """Index in ``b`` of each point of ``a`` (same position within rel_tol of the extent); asserts a bijection."""
    scale = float(np.abs(a.positions).max()) or 1.0
    distance, index = cKDTree(b.positions).query(a.positions)
    assert distance.max() <= rel_tol * scale
    assert np.unique(index).size == a.n_points == b.n_points
    return index


def assert_same_network(a: Network, b: Network) -> None:
    """Same points (1e-9 relative), same radii, same directed edges, same topology summary."""
    index = matching(a, b)
    np.testing.assert_allclose(b.radii[index], a.radii, rtol=1e-12, atol=0)
    mapped = {(int(index[i]), int(index[j])) for i, j in a.edges.tolist()}
    assert mapped == set(map(tuple, b.edges.tolist()))
    assert a.topology().summary() == b.topology().summary()


def test_brava_p1_counts(shared_data):
    net = vio.read(data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc"))
    topo = net.topology()
    assert net.n_points == 2541
    assert topo.n_branches == 157
    assert topo.furcation_degrees() == {"2": 78}
    assert len(topo.inlets) == 1 and len(topo.outlets) == 79
    assert topo.n_trees == 1 and topo.loops == 0
    assert net.warnings == ()  # a clean mm file: no repair, no units doubt


def test_bg0002_cng_zero_radius_repaired_and_reported(shared_data):
    path = data_file(shared_data, "centerlines/brava/BG0002.CNG.swc")
    net = vio.read(path)
    zero_lines = [k for k, line in enumerate(path.read_text().splitlines(), start=1)
                  if line.strip() and not line.startswith("#") and float(line.split()[5]) == 0]
    assert len(zero_lines) == 1
    note = [w for w in net.warnings if "radius 0" in w]
    assert len(note) == 1 and f"line {zero_lines[0]}" in note[0]
    assert (net.radii > 0).all()
    assert net.topology().furcation_degrees() == {"2": 105}
    # The repaired radius is the mean of the neighbours' radii in the file.
    raw = vio.read(path, repair=False)
    k = int(np.flatnonzero(raw.radii == 0)[0])
    neighbours = np.concatenate([raw.edges[raw.edges[:, 0] == k, 1], raw.edges[raw.edges[:, 1] == k, 0]])
    assert net.radii[k] == pytest.approx(raw.radii[neighbours].mean())


def test_bg0002_records_duplicates_merged(shared_data):
    net = vio.read(data_file(shared_data, "centerlines/brava/BG0002records.swc"))
    topo = net.topology()
    assert net.n_points == 3407
    assert topo.furcation_degrees() == {"2": 106}
    assert len(topo.outlets) == 107 and len(topo.inlets) == 1
    assert len(cKDTree(net.positions).query_pairs(1e-6)) == 0
    assert net.edge_lengths_mm.min() > 0
    assert any("coincident" in w for w in net.warnings)


def test_mixed_whitespace(shared_data):
    net = vio.read(data_file(shared_data, "centerlines/brava/test_mixed_whitespace.swc"))
    assert net.n_points == 5
    np.testing.assert_allclose(net.positions[2], [120, -116.6, 106])
    np.testing.assert_allclose(net.radii, [3.1, 2.79, 2.17, 2.257, 1.80788235294])
    assert net.topology().furcation_degrees() == {"2": 1}  # point 3 has children 4 and 5


def test_zero_based_ids_and_comments(tmp_path):
    path = tmp_path / "zero.swc"
    path.write_text("# comment\n0 1 0 0 0 1.0 -1\n\n1 3 1 0 0 0.9 0  # trailing comment\n2\t3\t1 1 0 0.8\t1\n")
    net = vio.read(path)
    assert net.n_points == 3 and net.edges.tolist() == [[0, 1], [1, 2]]
    np.testing.assert_allclose(net.radii, [1.0, 0.9, 0.8])


@pytest.mark.parametrize("middle", [".vtp", ".vtk"])
def test_round_trip_swc_vtk_swc(shared_data, tmp_path, middle):
    original = vio.read(data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc"))
    vio.write(original, tmp_path / f"p1{middle}")
    through = vio.read(tmp_path / f"p1{middle}")
    assert_same_network(original, through)
    vio.write(through, tmp_path / "back.swc")
    back = vio.read(tmp_path / "back.swc")
    assert_same_network(original, back)


def test_round_trip_swc_swc(shared_data, tmp_path):
    for name in ("centerlines/vascularmd/P1_whole_brain_BraVa.swc", "centerlines/brava/BG0002records.swc"):
        original = vio.read(data_file(shared_data, name))
        vio.write(original, tmp_path / "again.swc")
        assert_same_network(original, vio.read(tmp_path / "again.swc"))


def test_round_trip_generated_tree_exact(tmp_path):
    # A random binary tree with positions spread over 6 orders of magnitude: %.17g keeps them exact.
    rng = np.random.default_rng(7)
    n = 400
    parent = np.array([-1] + [int(rng.integers(0, i)) for i in range(1, n)])
    positions = rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-3, 3, size=(n, 1))
    net = Network(positions, rng.uniform(0.1, 3, n), np.stack([parent[1:], np.arange(1, n)], axis=1))
    vio.write(net, tmp_path / "t.swc")
    vio.write(vio.read(tmp_path / "t.swc"), tmp_path / "t.vtp")
    back = vio.read(tmp_path / "t.vtp")
    index = matching(net, back, rel_tol=0)
    np.testing.assert_array_equal(back.positions[index], net.positions)
    np.testing.assert_array_equal(back.radii[index], net.radii)
    assert_same_network(net, back)


def test_writing_a_directed_ring_is_refused_not_a_hang(tmp_path):
    """A closed ring (every point one edge in, one out) has no root: SWC cannot hold it."""
    from vascmesh.errors import WriteError

    ring = Network(np.eye(3) * 5.0, np.ones(3), np.array([[0, 1], [1, 2], [2, 0]]))
    with pytest.raises(WriteError, match="cycle"):
        vio.write(ring, tmp_path / "ring.swc")
    assert not (tmp_path / "ring.swc").exists()
