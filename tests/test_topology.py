"""Topology of small hand-made networks with known answers, and a random-forest
cross-check against a plain graph walk written independently here."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from vascmesh.errors import EditError
from vascmesh.network import Network


def make(n, edges):
    rng = np.random.default_rng(n)
    return Network(rng.normal(size=(n, 3)), np.ones(n), np.array(edges, dtype=np.int64).reshape(-1, 2))


def paths(topo):
    return sorted(b.tolist() for b in topo.branches)


def test_chain_is_one_branch_whatever_the_edge_order():
    for edges in ([(0, 1), (1, 2), (2, 3), (3, 4)], [(3, 4), (1, 2), (0, 1), (2, 3)]):
        topo = make(5, edges).topology()
        assert paths(topo) == [[0, 1, 2, 3, 4]]
        assert topo.inlets.tolist() == [0] and topo.outlets.tolist() == [4]
        assert topo.furcations.size == 0 and topo.n_trees == 1 and topo.loops == 0
        assert topo.branch_parent.tolist() == [-1]


def test_bifurcation_branches_parents_children():
    topo = make(7, [(0, 1), (1, 2), (2, 3), (3, 4), (2, 5), (5, 6)]).topology()
    assert topo.branch(0).tolist() == [0, 1, 2]
    assert topo.branch(1).tolist() == [2, 3, 4]
    assert topo.branch(2).tolist() == [2, 5, 6]
    assert topo.furcation_degrees() == {"2": 1}
    assert topo.branch_parent.tolist() == [-1, 0, 0]
    assert [c.tolist() for c in topo.branch_children] == [[1, 2], [], []]
    assert topo.downstream_branches(0).tolist() == [0, 1, 2]
    # the furcation point belongs to the branch that ends there
    assert topo.branch_of_point.tolist() == [0, 0, 0, 1, 1, 2, 2]
    assert topo.summary() == {"branches": 3, "furcations": {"2": 1}, "inlets": 1, "outlets": 2,
                              "trees": 1, "loops": 0}


def test_trifurcation_with_single_edge_branches():
    topo = make(5, [(0, 1), (1, 2), (1, 3), (1, 4)]).topology()
    assert topo.furcation_degrees() == {"3": 1}
    assert paths(topo) == [[0, 1], [1, 2], [1, 3], [1, 4]]
    assert topo.outlets.tolist() == [2, 3, 4]
    assert sorted(topo.branch_children[0].tolist()) == [1, 2, 3]


def test_closed_ring_is_one_branch_and_one_loop():
    topo = make(4, [(0, 1), (1, 2), (2, 3), (3, 0)]).topology()
    assert topo.n_branches == 1
    ring = topo.branch(0).tolist()
    assert ring[0] == ring[-1] and sorted(ring[:-1]) == [0, 1, 2, 3]
    assert topo.loops == 1 and topo.n_trees == 1
    assert topo.inlets.size == 0 and topo.outlets.size == 0
    assert topo.branch_parent.tolist() == [-1]  # not its own parent
    assert topo.downstream_branches(0).tolist() == [0]


def test_diamond_loop_has_a_confluence():
    topo = make(4, [(0, 1), (0, 2), (1, 3), (2, 3)]).topology()
    assert topo.loops == 1
    assert topo.confluences.tolist() == [3]
    assert paths(topo) == [[0, 1, 3], [0, 2, 3]]
    assert topo.inlets.tolist() == [0] and topo.outlets.tolist() == [3]


def test_ring_with_tail_and_separate_ring():
    topo = make(5, [(0, 1), (1, 2), (2, 3), (3, 1), (3, 4)]).topology()
    assert topo.loops == 1
    assert paths(topo) == [[0, 1], [1, 2, 3], [3, 1], [3, 4]]
    topo = make(7, [(0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 6)]).topology()
    assert topo.n_trees == 2 and topo.loops == 1 and topo.n_branches == 2
    assert sorted(topo.tree_of_point[[0, 1, 2]].tolist()) == [topo.tree_of_point[0]] * 3


def test_multiple_trees_and_isolated_points():
    topo = make(8, [(0, 1), (1, 2), (3, 4), (4, 5)]).topology()
    assert topo.n_trees == 4  # two chains and the isolated points 6 and 7
    assert topo.inlets.tolist() == [0, 3]  # an isolated point is no inlet
    assert topo.outlets.tolist() == [2, 5]
    assert topo.isolated.tolist() == [6, 7]
    assert topo.branch_of_point[[6, 7]].tolist() == [-1, -1]
    assert len(set(topo.tree_of_point[[0, 3, 6, 7]].tolist())) == 4


def test_empty_and_single_point_networks():
    topo = make(1, []).topology()
    assert topo.n_branches == 0 and topo.branches == [] and topo.n_trees == 1
    assert topo.summary()["inlets"] == 0
    empty = Network(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2))).topology()
    assert empty.n_branches == 0 and empty.n_trees == 0


def test_unknown_branch_raises_edit_error():
    topo = make(3, [(0, 1), (1, 2)]).topology()
    with pytest.raises(EditError, match="branch 5 does not exist"):
        topo.branch(5)
    with pytest.raises(EditError):
        topo.downstream_branches(-1)


def _random_forest(rng, n):
    parent = np.array([-1] + [int(rng.integers(-1, i)) if rng.random() < 0.02 else
                              int(rng.integers(max(0, i - 3), i)) for i in range(1, n)])
    perm = rng.permutation(n)  # shuffle point ids so nothing depends on the order
    inv = np.argsort(perm)
    parent_p = np.where(parent >= 0, inv[np.maximum(parent, 0)], -1)[perm]
    children = np.flatnonzero(parent_p >= 0)
    edges = np.stack([parent_p[children], children], axis=1)
    return edges[rng.permutation(len(edges))]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_forest_matches_a_graph_walk(seed):
    rng = np.random.default_rng(seed)
    n = 600
    edges = _random_forest(rng, n)
    topo = make(n, edges).topology()
    graph = nx.DiGraph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from(edges.tolist())
    key = {v for v in graph if graph.in_degree(v) != 1 or graph.out_degree(v) != 1}
    expected = []
    for k in key:
        for nxt in graph.successors(k):
            path = [k, nxt]
            while path[-1] not in key:
                path.append(next(iter(graph.successors(path[-1]))))
            expected.append(path)
    assert paths(topo) == sorted(expected)
    assert topo.inlets.tolist() == sorted(v for v in graph if graph.in_degree(v) == 0 and graph.out_degree(v) > 0)
    assert topo.outlets.tolist() == sorted(v for v in graph if graph.out_degree(v) == 0 and graph.in_degree(v) > 0)
    assert topo.n_trees == nx.number_weakly_connected_components(graph)
    assert topo.loops == 0
    # parents: the branch that ends where a branch starts
    ends = {tuple(topo.branch(b).tolist())[-1]: b for b in range(topo.n_branches)}
    for b in range(topo.n_branches):
        assert topo.branch_parent[b] == ends.get(int(topo.branch_start[b]), -1)


@pytest.mark.parametrize("seed", [4, 5])
def test_loop_count_matches_networkx_cycle_basis(seed):
    rng = np.random.default_rng(seed)
    n = 300
    edges = _random_forest(rng, n)
    extra = rng.integers(0, n, size=(25, 2))  # chords closing loops, a few self loops / repeats
    edges = np.vstack([edges, extra, edges[:3]])
    topo = make(n, edges).topology()
    simple = nx.Graph()
    simple.add_nodes_from(range(n))
    simple.add_edges_from((int(a), int(b)) for a, b in edges if a != b)
    assert topo.loops == len(nx.cycle_basis(simple))
    assert topo.n_trees == nx.number_connected_components(simple)
    # every edge (self loops and repeats included) lies on exactly one branch
    assert sum(len(b) - 1 for b in topo.branches) == len(edges)
