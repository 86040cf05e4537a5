"""The editing API on generated networks with known answers and on BraVa P1 (shared data)."""

from __future__ import annotations

import importlib.util

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import data_file
from vascmesh import edit, geometry
from vascmesh.errors import EditError
from vascmesh.network import Network


# ------------------------------------------------------------------ builders
def y_network(angle1_deg=35.0, angle2_deg=-25.0, n=11, length=10.0, radius=0.5):
    """Parent along +x ending at the origin, two straight daughters in the xy plane."""
    t = np.linspace(0.0, length, n)
    parts = [np.c_[t - length, 0 * t, 0 * t]]
    for a in (angle1_deg, angle2_deg):
        d = np.array([np.cos(np.radians(a)), np.sin(np.radians(a)), 0.0])
        parts.append(t[1:, None] * d)
    pos = np.vstack(parts)
    e = [(i, i + 1) for i in range(n - 1)]
    for k in range(2):
        first = n + k * (n - 1)
        e += [(n - 1, first)] + [(first + i, first + i + 1) for i in range(n - 2)]
    return Network(pos, np.full(len(pos), radius), np.array(e))


def random_tree(seed=0, generations=5, points_per_branch=9):
    """A 3-D binary tree of gently curved branches (no two points coincide)."""
    rng = np.random.default_rng(seed)
    positions, radii, edges = [np.zeros(3)], [2.0], []
    tips = [(0, np.array([1.0, 0.0, 0.0]), 2.0)]  # (end point, direction, radius)
    for g in range(generations):
        new_tips = []
        for tip, direction, r in tips:
            for _ in range(2 if g else 1):
                d = geometry.unit(direction + rng.normal(scale=0.6, size=3))
                bend = geometry.any_perpendicular(d) * rng.normal(scale=0.05)
                prev, p = tip, positions[tip].copy()
                for _k in range(points_per_branch):
                    d = geometry.unit(d + bend)
                    p = p + d * rng.uniform(0.8, 1.2) * 4 * r
                    positions.append(p)
                    radii.append(r * 0.8)
                    edges.append((prev, len(positions) - 1))
                    prev = len(positions) - 1
                new_tips.append((prev, d, r * 0.8))
        tips = new_tips
    return Network(np.array(positions), np.array(radii), np.array(edges))


def to_graph(net):
    g = nx.DiGraph()
    g.add_nodes_from(range(net.n_points))
    g.add_edges_from(net.edges.tolist())
    return g


@pytest.fixture(scope="module")
def p1(shared_data):
    from vascmesh.io import read

    return read(data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc"))


# ------------------------------------------------------------------ rotation
@pytest.mark.parametrize("which", ["generated", "p1"])
def test_rotate_then_rotate_back_restores_every_point(which, request):
    net = random_tree(3) if which == "generated" else request.getfixturevalue("p1")
    topo = net.topology()
    rng = np.random.default_rng(5)
    inner = np.flatnonzero(topo.branch_parent >= 0)
    for b in rng.choice(inner, size=6, replace=False).tolist():
        a = float(rng.uniform(-120, 120))
        axis = rng.normal(size=3) if b % 2 else None
        once = edit.rotate_branch(net, b, axis, a)
        assert np.abs(once.network.positions - net.positions).max() > 1e-3  # it did move
        back = edit.rotate_branch(once.network, b, axis if axis is not None else
                                  edit.default_rotation_axis(net, b), -a)
        assert np.abs(back.network.positions - net.positions).max() < 1e-9
        np.testing.assert_array_equal(back.network.radii, net.radii)


@pytest.mark.parametrize("which", ["generated", "p1"])
def test_rotation_about_daughters_normal_changes_their_angle_by_exactly_a(which, request):
    net = random_tree(4) if which == "generated" else request.getfixturevalue("p1")
    topo = net.topology()
    records = {r["furcation"]: r for r in edit.branch_angles(net)}
    checked = 0
    for rec in list(records.values())[:12]:
        if rec["degree"] != 2 or rec["parent_branch"] < 0:
            continue
        b, sibling = rec["daughter_branches"]
        before = rec["daughter_angles_deg"][0]
        if before < 20:
            continue
        f = rec["furcation"]
        # Daughter directions exactly as branch_angles measures them (one diameter downstream).
        arc = edit._BranchArcLength(net, topo)
        d, _ = edit._one_diameter_vectors(net, topo, arc, np.array([b, sibling]))
        axis = np.cross(d[0], d[1])  # rotating b about b x s by +a turns it towards s
        a = min(15.0, before / 2)
        result = edit.rotate_branch(net, b, axis, a)
        after = {r["furcation"]: r for r in edit.branch_angles(result.network)}
        assert after[f]["daughter_angles_deg"][0] == pytest.approx(before - a, abs=1e-9)
        result = edit.rotate_branch(net, b, -axis, a)
        after_open = {r["furcation"]: r for r in edit.branch_angles(result.network)}[f]
        assert after_open["daughter_angles_deg"][0] == pytest.approx(min(before + a, 360 - before - a), abs=1e-9)
        # Downstream furcations keep their angles (rigid motion) and upstream points stay put.
        down = set(topo.downstream_branches(b).tolist())
        for g, r in after.items():
            if r["parent_branch"] in down:
                np.testing.assert_allclose(r["daughter_angles_deg"], records[g]["daughter_angles_deg"], atol=1e-9)
        moved = result.changed_points
        still = np.setdiff1d(np.arange(net.n_points), moved)
        np.testing.assert_array_equal(result.network.positions[still], net.positions[still])
        checked += 1
    assert checked >= 2


def test_default_axis_opens_the_angle_to_the_parent_by_a():
    net = y_network(35.0, -25.0)
    before = edit.branch_angles(net)[0]
    assert before["parent_angles_deg"] == pytest.approx([35.0, 25.0], abs=1e-9)
    after = edit.branch_angles(edit.rotate_branch(net, 1, angle_deg=10.0).network)[0]
    assert after["parent_angles_deg"] == pytest.approx([45.0, 25.0], abs=1e-9)
    assert after["daughter_angles_deg"] == pytest.approx([70.0], abs=1e-9)
    np.testing.assert_allclose(edit.default_rotation_axis(net, 1), [0, 0, 1], atol=1e-12)


def test_rotate_moves_exactly_the_downstream_points():
    net = random_tree(2)
    topo = net.topology()
    g = to_graph(net)
    b = int(np.flatnonzero(topo.branch_parent >= 0)[0])
    result = edit.rotate_branch(net, b, [0, 0, 1], 30.0)
    first = int(topo.branch(b)[1])
    expected = {first} | nx.descendants(g, first)
    assert set(result.changed_points.tolist()) == expected
    assert result.network.topology() is net.topology()  # geometric edit: branch ids kept
    assert not result.topology_changed


# -------------------------------------------------------------------- removal
@pytest.mark.parametrize("which", ["generated", "p1"])
def test_remove_branch_removes_exactly_the_downstream_subtree(which, request):
    net = random_tree(6) if which == "generated" else request.getfixturevalue("p1")
    topo = net.topology()
    g = to_graph(net)
    rng = np.random.default_rng(1)
    for b in rng.choice(np.flatnonzero(topo.branch_parent >= 0), size=5, replace=False).tolist():
        first = int(topo.branch(b)[1])
        subtree = {first} | nx.descendants(g, first)
        result = edit.remove_branch(net, b)
        assert set(result.removed_points.tolist()) == subtree
        new = result.network
        assert new.n_points == net.n_points - len(subtree)
        kept = np.setdiff1d(np.arange(net.n_points), sorted(subtree))
        np.testing.assert_array_equal(new.positions, net.positions[kept])
        expected_edges = {(u, v) for u, v in g.edges if u not in subtree and v not in subtree}
        mapped = {tuple(e) for e in result.old_to_new[net.edges].tolist() if min(e) >= 0}
        assert {(int(result.old_to_new[u]), int(result.old_to_new[v])) for u, v in expected_edges} == mapped
        assert {tuple(e) for e in new.edges.tolist()} == mapped
        # The parent furcation loses one daughter: a bifurcation disappears.
        start = int(topo.branch_start[b])
        assert new.topology().out_degree[result.old_to_new[start]] == topo.out_degree[start] - 1


def test_remove_branch_merges_parent_and_remaining_daughter():
    net = y_network()
    result = edit.remove_branch(net, 1)
    topo = result.network.topology()
    assert topo.n_branches == 1 and topo.furcations.size == 0
    assert topo.branch(0).size == 21  # parent (11 points) + the other daughter (10)
    assert result.topology_changed


def test_remove_whole_network_is_refused():
    with pytest.raises(EditError, match="whole network"):
        edit.remove_branch(y_network(), 0)


# ----------------------------------------------------------------------- crop
@pytest.mark.parametrize("which", ["generated", "p1"])
def test_crop_keeps_branches_and_their_paths_to_the_inlet(which, request):
    net = random_tree(7) if which == "generated" else request.getfixturevalue("p1")
    topo = net.topology()
    g = to_graph(net)
    outlets_branches = np.flatnonzero(topo.out_degree[topo.branch_end] == 0)
    chosen = outlets_branches[[0, len(outlets_branches) // 2]].tolist()
    expected = set()
    for b in chosen:
        end = int(topo.branch_end[b])
        expected |= {end} | nx.ancestors(g, end)
    result = edit.crop(net, chosen)
    new = result.network
    assert new.n_points == len(expected)
    np.testing.assert_array_equal(new.positions, net.positions[sorted(expected)])
    assert new.topology().outlets.size == 2
    assert new.topology().furcations.size == 1  # the two paths split once


# ------------------------------------------------------------------- resample
def test_resample_straight_branches_uniform_and_radius_interpolated():
    net = y_network(40.0, -30.0, n=6, length=10.0)
    radii = net.radii.copy()
    radii[:6] = np.linspace(2.0, 1.0, 6)  # parent radius falls linearly with arc length
    net = net.replace(radii=radii)
    result = edit.resample(net, 0.3)
    new = result.network
    topo = new.topology()
    assert topo.summary() == net.topology().summary()
    n_seg = round(10.0 / 0.3)  # 33 segments of 10/33 mm on every branch
    for b in range(topo.n_branches):
        seg = geometry.norm(np.diff(new.positions[topo.branch(b)], axis=0))
        assert seg.size == n_seg
        np.testing.assert_allclose(seg, 10.0 / n_seg, rtol=1e-12)
    parent = topo.branch(0)
    x = new.positions[parent, 0]  # -10 .. 0
    np.testing.assert_allclose(new.radii[parent], 2.0 - (x + 10.0) / 10.0, rtol=1e-12)
    assert new.length_mm == pytest.approx(net.length_mm, rel=1e-12)
    # key points kept: the furcation and the ends are still there, at the same place
    for old in (0, 5, 15, 10):
        assert result.old_to_new[old] >= 0
        np.testing.assert_array_equal(new.positions[result.old_to_new[old]], net.positions[old])


def test_resample_p1_keeps_topology(p1):
    result = edit.resample(p1, 0.5)
    new = result.network
    assert new.topology().summary() == p1.topology().summary()
    old_topo, new_topo = p1.topology(), new.topology()
    # same branches in the same order: their end points map onto each other
    np.testing.assert_array_equal(result.old_to_new[old_topo.branch_end], new_topo.branch_end)
    seg = new.edge_lengths_mm
    long_branches = new_topo.branch_of_point[new.edges[:, 1]]
    assert new.length_mm <= p1.length_mm * (1 + 1e-12)  # chords never lengthen a polyline
    assert new.length_mm > 0.97 * p1.length_mm
    assert np.median(seg) == pytest.approx(0.5, rel=0.2)
    assert long_branches.min() >= 0


# --------------------------------------------------------- point and radius edits
def test_move_point_and_set_radius_report_the_point_and_keep_topology():
    net = y_network()
    moved = edit.move_point(net, 3, [1.0, 2.0, 3.0])
    assert moved.changed_points.tolist() == [3]
    np.testing.assert_array_equal(moved.network.positions[3], [1, 2, 3])
    assert moved.network.topology() is net.topology()
    assert net.positions[3].tolist() != [1.0, 2.0, 3.0]  # the input is untouched
    resized = edit.set_radius(net, 4, 0.75)
    assert resized.network.radii[4] == 0.75 and resized.changed_points.tolist() == [4]


def test_scale_branch_radius_scales_the_branch_not_its_furcation_point():
    net = y_network(radius=0.5)
    topo = net.topology()
    result = edit.scale_branch_radius(net, 1, 1.5)
    own = topo.branch(1)[1:]
    np.testing.assert_allclose(result.network.radii[own], 0.75)
    np.testing.assert_array_equal(np.sort(result.changed_points), np.sort(own))
    others = np.setdiff1d(np.arange(net.n_points), own)
    np.testing.assert_array_equal(result.network.radii[others], 0.5)


@pytest.mark.parametrize("call", [
    lambda n: edit.move_point(n, n.n_points, [0, 0, 0]),
    lambda n: edit.move_point(n, -1, [0, 0, 0]),
    lambda n: edit.move_point(n, 1.5, [0, 0, 0]),
    lambda n: edit.move_point(n, 0, [0, np.nan, 0]),
    lambda n: edit.set_radius(n, 0, 0.0),
    lambda n: edit.set_radius(n, 0, "x"),
    lambda n: edit.scale_branch_radius(n, 3, 2.0),
    lambda n: edit.scale_branch_radius(n, 0, -1.0),
    lambda n: edit.remove_branch(n, 99),
    lambda n: edit.remove_branch(n, []),
    lambda n: edit.crop(n, [0, 7]),
    lambda n: edit.rotate_branch(n, 1, [0, 0, 1], None),
    lambda n: edit.rotate_branch(n, 1, [0, 0, 0], 10.0),
    lambda n: edit.rotate_branch(n, True, [0, 0, 1], 10.0),
    lambda n: edit.resample(n, 0.0),
])
def test_invalid_ids_and_values_raise_edit_error(call):
    with pytest.raises(EditError):
        call(y_network())


def test_rotation_without_parent_or_plane_needs_an_axis():
    straight = Network(np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)], np.ones(5), [[i, i + 1] for i in range(4)])
    with pytest.raises(EditError, match="give the rotation axis"):
        edit.rotate_branch(straight, 0, None, 10.0)


# -------------------------------------------------------------- branch angles
def test_branch_angles_of_a_generated_trifurcation():
    # parent along +x; daughters at 30 deg from it, 120 deg apart around it
    length = 10.0
    t = np.linspace(0, length, 6)
    parts = [np.c_[t - length, 0 * t, 0 * t]]
    dirs = []
    for phi in (0.0, 120.0, 240.0):
        p = np.radians(phi)
        dirs.append([np.cos(np.radians(30)), np.sin(np.radians(30)) * np.cos(p), np.sin(np.radians(30)) * np.sin(p)])
        parts.append(t[1:, None] * np.array(dirs[-1]))
    pos = np.vstack(parts)
    edges = [(i, i + 1) for i in range(5)]
    for k in range(3):
        first = 6 + 5 * k
        edges += [(5, first)] + [(first + i, first + i + 1) for i in range(4)]
    net = Network(pos, np.full(len(pos), 0.4), np.array(edges))
    (rec,) = edit.branch_angles(net)
    assert rec["degree"] == 3 and rec["parent_branch"] == 0
    assert rec["parent_angles_deg"] == pytest.approx([30.0] * 3, abs=1e-9)
    expected_pair = float(geometry.angle_between_deg(dirs[0], dirs[1]))
    assert len(rec["daughter_pairs"]) == 3
    assert rec["daughter_angles_deg"] == pytest.approx([expected_pair] * 3, abs=1e-9)
    assert sorted(map(sorted, rec["daughter_pairs"])) == [[1, 2], [1, 3], [2, 3]]


def test_branch_angles_measured_one_diameter_downstream():
    # A daughter that bends: straight at 20 deg for 2 mm, then turns to 60 deg.
    # With radius 0.5 (diameter 1) the measured direction is the first, straight part.
    net = y_network(20.0, -40.0, n=3, length=2.0)
    tip = net.positions[4] + 5 * np.array([np.cos(np.radians(60)), np.sin(np.radians(60)), 0])
    net = Network(np.vstack([net.positions, tip]), np.r_[net.radii, 0.5], np.vstack([net.edges, [[4, 7]]]))
    assert net.topology().branch(1).tolist() == [2, 3, 4, 7]
    rec = edit.branch_angles(net)[0]
    assert rec["parent_angles_deg"][0] == pytest.approx(20.0, abs=1e-9)
    assert rec["daughter_angles_deg"][0] == pytest.approx(60.0, abs=1e-9)


def test_branch_angles_of_the_ideal_model_file(shared_data):
    if importlib.util.find_spec("vascmesh.io.text") is None:
        pytest.skip("the ideal-network reader (vascmesh.io.text) is not there yet")
    from vascmesh.io import read

    path = data_file(shared_data, "centerlines/vascularmd/ideal_model.txt")
    net = read(path)
    assert net.topology().n_branches == 5
    rows = np.loadtxt(path)
    angle = {int(r[0]): r[4] for r in rows}
    parent = {int(r[0]): int(r[5]) for r in rows}
    records = edit.branch_angles(net)
    assert len(records) == 2
    for rec in records:
        # Match branches to file rows by their parent-relative angle (the ids need not agree).
        measured = sorted(rec["parent_angles_deg"])
        groups = {}
        for k, p in parent.items():
            if p >= 0:
                groups.setdefault(p, []).append(k)
        candidates = [sorted(abs(angle[k]) for k in ks) for ks in groups.values()]
        best = min(candidates, key=lambda c: np.abs(np.subtract(c, measured)).max())
        assert np.abs(np.subtract(best, measured)).max() < 0.5
        ks = next(ks for ks in groups.values() if sorted(abs(angle[k]) for k in ks) == best)
        assert rec["daughter_angles_deg"][0] == pytest.approx(abs(angle[ks[0]] - angle[ks[1]]), abs=0.5)


# -------------------------------------------------------------------- history
EDITS = st.sampled_from(["move", "radius", "scale", "rotate", "remove", "crop", "resample"])


def _apply_random(history, kind, rng):
    net = history.current
    topo = net.topology()
    inner = np.flatnonzero(topo.branch_parent >= 0)
    try:
        if kind == "move":
            history.apply(edit.move_point, int(rng.integers(net.n_points)), rng.normal(size=3))
        elif kind == "radius":
            history.apply(edit.set_radius, int(rng.integers(net.n_points)), float(rng.uniform(0.1, 2)))
        elif kind == "scale":
            history.apply(edit.scale_branch_radius, int(rng.integers(topo.n_branches)), 1.3)
        elif kind == "rotate" and inner.size:
            history.apply(edit.rotate_branch, int(rng.choice(inner)), None, float(rng.uniform(-40, 40)))
        elif kind == "remove" and inner.size:
            history.apply(edit.remove_branch, int(rng.choice(inner)))
        elif kind == "crop":
            history.apply(edit.crop, [int(rng.integers(topo.n_branches))])
        elif kind == "resample":
            history.apply(edit.resample, float(rng.uniform(2.0, 6.0)))
    except EditError:
        pass  # e.g. a rotation with no defined plane; the history must be unchanged


@settings(max_examples=25, deadline=None)
@given(kinds=st.lists(EDITS, min_size=1, max_size=8), seed=st.integers(0, 10_000))
def test_undo_after_any_sequence_restores_exactly(kinds, seed):
    original = random_tree(seed % 5, generations=4)
    history = edit.History(original)
    rng = np.random.default_rng(seed)
    states = [original]
    for kind in kinds:
        before = history.current
        _apply_random(history, kind, rng)
        if history.current is not before:
            states.append(history.current)
    final = history.current
    for expected in reversed(states[:-1]):
        result = history.undo()
        assert result.network.identical(expected) and history.current.identical(expected)
    assert history.current.identical(original)
    assert not history.can_undo
    with pytest.raises(EditError):
        history.undo()
    for expected in states[1:]:
        assert history.redo().network.identical(expected)
    assert history.current.identical(final)


def test_undo_result_tells_what_to_redraw():
    history = edit.History(y_network())
    removed = history.apply(edit.remove_branch, 1)
    back = history.undo()
    assert back.topology_changed
    np.testing.assert_array_equal(back.changed_points, removed.removed_points)
    assert back.old_to_new.shape == (removed.network.n_points,)
    # every surviving point maps back to where it was
    survivors = np.flatnonzero(removed.old_to_new >= 0)
    np.testing.assert_array_equal(back.old_to_new[removed.old_to_new[survivors]], survivors)
    # a new edit after an undo drops the redo branch
    history.apply(edit.set_radius, 0, 3.0)
    assert not history.can_redo and len(history.descriptions) == 1


def test_history_on_p1_undo_restores_exactly(p1):
    history = edit.History(p1)
    topo = p1.topology()
    inner = np.flatnonzero(topo.branch_parent >= 0)
    history.apply(edit.rotate_branch, int(inner[3]), None, 25.0)
    history.apply(edit.remove_branch, int(inner[10]))
    history.apply(edit.resample, 1.0)
    history.apply(edit.crop, [0, 5])
    while history.can_undo:
        history.undo()
    assert history.current.identical(p1)
