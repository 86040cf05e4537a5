"""Text formats: the ideal network (with its azimuth column) and vascularmd's node/edge pair."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import vascmesh.io as vio
from conftest import data_file
from vascmesh.errors import ReadError, WriteError
from vascmesh.io.text import child_frame


def same_network(a, b):
    distance, index = cKDTree(b.positions).query(a.positions)
    assert distance.max() <= 1e-9 * np.abs(a.positions).max()
    assert np.unique(index).size == a.n_points == b.n_points
    np.testing.assert_array_equal(b.radii[index], a.radii)
    assert {(int(index[i]), int(index[j])) for i, j in a.edges.tolist()} == set(map(tuple, b.edges.tolist()))
    assert a.topology().summary() == b.topology().summary()


def end_points(net):
    topo = net.topology()
    return net.positions[topo.branch_end]


# ----------------------------------------------------------------- node/edge pair
def test_ica_pair_equals_swc(shared_data):
    swc = vio.read(data_file(shared_data, "centerlines/vascularmd/example_centerline_ICA.swc"))
    for name in ("example_centerline_ICA_nds.txt", "example_centerline_ICA_edg.txt"):
        pair = vio.read(data_file(shared_data, f"centerlines/vascularmd/{name}"))
        assert pair.n_points == 96
        assert pair.topology().n_branches == 5
        assert pair.topology().furcation_degrees() == {"2": 2}
        same_network(swc, pair)  # positions, radii and the flow direction (from the largest-radius end)


def test_pair_inlet_option_and_round_trip(tmp_path):
    positions = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 1, 0], [3, -1, 0]], float)
    (tmp_path / "y_nds.txt").write_text("".join(f"{x}\t{y}\t{z}\t{r}\n" for (x, y, z), r in
                                                zip(positions, [2.0, 1.8, 1.6, 1.0, 0.9])))
    (tmp_path / "y_edg.txt").write_text("0\t1\n2\t1\n2\t3\n4\t2\n")  # undirected, in any order
    net = vio.read(tmp_path / "y_edg.txt")
    assert net.topology().inlets.tolist() == [0]
    assert sorted(net.edges.tolist()) == [[0, 1], [1, 2], [2, 3], [2, 4]]
    from_outlet = vio.read(tmp_path / "y_nds.txt", inlet=3)
    assert from_outlet.topology().inlets.tolist() == [3]
    assert sorted(from_outlet.edges.tolist()) == [[1, 0], [2, 1], [2, 4], [3, 2]]
    assert from_outlet.topology().furcation_degrees() == {"2": 1}  # point 2: towards 1 and 4
    vio.write(net, tmp_path / "copy_nds.txt")
    assert (tmp_path / "copy_edg.txt").exists()
    same_network(net, vio.read(tmp_path / "copy_edg.txt"))
    with pytest.raises(WriteError, match="read-only"):
        vio.write(net, tmp_path / "ideal.txt")


# ------------------------------------------------------------------ ideal network
def planar_end_points(rows):
    """vascularmd's planar convention, computed independently: each branch's absolute
    angle about +z is its parent's plus its own; it starts at its parent's end."""
    angle, end = {}, {}
    for bid, length, _, _, a, parent in rows:
        theta = (angle[parent] if parent >= 0 else 0.0) + np.radians(a)
        start = end[parent] if parent >= 0 else np.zeros(3)
        angle[bid] = theta
        end[bid] = start + length * np.array([np.cos(theta), np.sin(theta), 0.0])
    return end


def test_ideal_model(shared_data):
    path = data_file(shared_data, "centerlines/vascularmd/ideal_model.txt")
    rows = [[float(v) for v in line.split()] for line in path.read_text().splitlines() if line.strip()]
    net = vio.read(path)
    topo = net.topology()
    assert topo.n_branches == 5 and topo.furcation_degrees() == {"2": 2}
    # n_points counts the start point: the root has 25 points, each child adds n_points - 1.
    assert net.n_points == 25 + 24 + 24 + 19 + 19
    expected = planar_end_points(rows)
    got = end_points(net)
    for bid in expected:
        assert np.min(np.linalg.norm(got - expected[bid], axis=1)) < 1e-12
    # Radius uniform per branch, the file's; lengths exact; evenly spaced points.
    assert sorted(np.unique(net.radii).tolist()) == [0.7, 0.8, 1.0, 1.2]
    assert net.length_mm == pytest.approx(10 + 10 + 10 + 6 + 6)
    np.testing.assert_allclose(net.edge_lengths_mm[net.edges[:, 1] < 25], 10 / 24)


def test_ideal_model_branch_angles(shared_data):
    from vascmesh.edit import branch_angles

    path = data_file(shared_data, "centerlines/vascularmd/ideal_model.txt")
    rows = {int(r[0]): r for r in ([float(v) for v in ln.split()] for ln in path.read_text().splitlines() if ln)}
    net = vio.read(path)
    file_angles = sorted(abs(r[4]) for r in rows.values() if r[5] >= 0)
    measured = sorted(a for f in branch_angles(net) for a in f["parent_angles_deg"])
    np.testing.assert_allclose(measured, file_angles, atol=0.5)


def test_examples(examples):
    tube = vio.read(examples / "straight_tube.txt")
    assert tube.topology().n_branches == 1 and tube.n_points == 21
    np.testing.assert_allclose(tube.positions[-1], [20, 0, 0])
    assert tube.length_mm == pytest.approx(20) and (tube.radii == 1.25).all()

    bif = vio.read(examples / "ideal_bifurcation.txt")
    assert bif.topology().furcation_degrees() == {"2": 1}
    ends = end_points(bif)
    assert np.abs(ends[:, 2]).max() == 0  # planar
    assert np.min(np.linalg.norm(ends - [20 + 15 * np.cos(np.radians(35)), 15 * np.sin(np.radians(35)), 0],
                                 axis=1)) < 1e-12


def test_nonplanar_trifurcation(examples):
    net = vio.read(examples / "nonplanar_trifurcation.txt")
    topo = net.topology()
    assert topo.furcation_degrees() == {"3": 1}
    furcation = net.positions[topo.furcations[0]]
    daughters = np.array([net.positions[topo.branch(b)[-1]] - furcation for b in topo.branch_children[0]])
    daughters /= np.linalg.norm(daughters, axis=1)[:, None]
    trunk = np.array([1.0, 0, 0])
    np.testing.assert_allclose(daughters @ trunk, np.cos(np.radians(45)), atol=1e-12)
    # Non-planar: the three daughter directions span 3-D (a planar trifurcation gives det = 0).
    assert abs(np.linalg.det(daughters)) > 0.5
    # 120 degrees apart in azimuth around the trunk.
    radial = daughters - np.outer(daughters @ trunk, trunk)
    radial /= np.linalg.norm(radial, axis=1)[:, None]
    cosines = [radial[i] @ radial[(i + 1) % 3] for i in range(3)]
    np.testing.assert_allclose(cosines, np.cos(np.radians(120)), atol=1e-12)

    from vascmesh.edit import branch_angles
    (furc,) = branch_angles(net)
    np.testing.assert_allclose(furc["parent_angles_deg"], 45.0, atol=0.5)


def test_frame_convention_known_answers(tmp_path):
    x, y, z = np.eye(3)
    # Azimuth 90 from the root frame (p = x, u = y, w = z): straight up, the normal stays y.
    d, u = child_frame(x, y, 90, 90)
    np.testing.assert_allclose(d, z, atol=1e-15)
    np.testing.assert_allclose(u, y, atol=1e-15)
    # Angle 0: the normal spins by the azimuth about the direction.
    d, u = child_frame(x, y, 0, 90)
    np.testing.assert_allclose(d, x, atol=1e-15)
    np.testing.assert_allclose(u, z, atol=1e-15)
    # Planar case: rotation about +z by the angle, normal rotated with it.
    d, u = child_frame(x, y, 30, 0)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    np.testing.assert_allclose(d, [c, s, 0], atol=1e-15)
    np.testing.assert_allclose(u, [-s, c, 0], atol=1e-15)
    # The same through a file, and a grandchild whose frame comes from its parent's.
    path = tmp_path / "frames.txt"
    path.write_text("# id length radius n_points angle parent azimuth\n0 10 1 3 0 -1\n1 4 0.8 3 0 0 90\n"
                    "2 5 0.7 6 90 1 0\n3 5 0.6 2 -90 1\n")
    net = vio.read(path)
    ends = end_points(net)
    # Branch 1 is straight on (a chain with 0) and its normal is now z: the daughters turn to +z and -z.
    np.testing.assert_allclose(sorted(ends.tolist()), sorted([[14, 0, 0], [14, 0, 5], [14, 0, -5]]), atol=1e-12)


def test_parent_order_free_and_azimuth_optional(tmp_path):
    forward = tmp_path / "forward.txt"
    forward.write_text("0 10 1 11 0 -1\n1 5 0.8 6 30 0 0\n2 5 0.8 6 -30 0\n3 3 0.5 4 20 1 45\n")
    backward = tmp_path / "backward.txt"
    backward.write_text("3\t3 0.5 4 20 1 45\n2 5 0.8 6 -30 0\n1 5 0.8 6 30 0\n0 10 1 11 0 -1  # root last\n")
    same_network(vio.read(forward), vio.read(backward))
    with pytest.raises(ReadError, match="inlet"):
        vio.read(forward, inlet=0)
