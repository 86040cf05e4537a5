"""Derived topology of a Network: key points, branches, trees and loops.

Everything is computed with array operations (bincount, list ranking by pointer
jumping, scipy's connected components), so the topology of a million-point tree
costs well under a second.

Vocabulary
----------
inlet      a point with no upstream edge and at least one downstream edge.
outlet     a point with no downstream edge and at least one upstream edge.
isolated   a point with no edge at all (neither inlet nor outlet; a tree of its own).
furcation  a point with two or more downstream edges; its degree is that count
           (2: bifurcation, 3: trifurcation, ...).
confluence a point with two or more upstream edges (only in graphs with loops).
key point  any of the above: a point whose in- or out-degree is not exactly 1.
branch     the path of points from a key point to the next key point downstream.
           Branch ids are the order of their first edge in ``network.edges``, so
           they are stable for a given file and under geometric edits.
tree       a weakly connected component.
loops      the cyclomatic number E - N + C of the undirected simple graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from vascmesh.errors import EditError


def _list_rank(pointer: np.ndarray, is_chain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each chain point, the first non-chain point reached by following ``pointer`` and
    the number of steps to it (pointer jumping, O(log L) array passes).

    Chain points whose walk never leaves the chain (rings) keep ``is_chain`` targets.
    """
    n = pointer.shape[0]
    target = np.where(is_chain, pointer, np.arange(n))
    steps = is_chain.astype(np.int64)
    active = np.flatnonzero(is_chain)
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))) + 1)):
        if active.size == 0:
            break
        nxt = target[active]
        moving = is_chain[nxt] & (nxt != active)
        active, nxt = active[moving], nxt[moving]
        steps[active] += steps[nxt]
        target[active] = target[nxt]
    return target, steps


@dataclass(eq=False)
class Topology:
    """Key points and branches of a network (see the module docstring for the vocabulary).

    Attributes
    ----------
    in_degree, out_degree : (N,) int arrays.
    branch_points, branch_offsets : CSR storage of the branches' point paths:
        branch ``b`` is ``branch_points[branch_offsets[b]:branch_offsets[b + 1]]``,
        from its upstream key point to its downstream key point.
    tree_of_point : (N,) int, the tree (connected component) of each point.
    n_trees, loops : counts.
    """

    n_points: int
    in_degree: np.ndarray
    out_degree: np.ndarray
    branch_points: np.ndarray
    branch_offsets: np.ndarray
    tree_of_point: np.ndarray
    n_trees: int
    loops: int

    # --------------------------------------------------------------- building
    @classmethod
    def of(cls, network) -> "Topology":
        n = network.n_points
        edges = network.edges
        src, dst = edges[:, 0], edges[:, 1]
        in_degree = np.bincount(dst, minlength=n)
        out_degree = np.bincount(src, minlength=n)
        is_key = (in_degree != 1) | (out_degree != 1)

        # Chains: points with exactly one edge in and one out; their unique neighbours.
        succ = np.full(n, -1, dtype=np.int64)
        pred = np.full(n, -1, dtype=np.int64)
        one_out = out_degree[src] == 1
        succ[src[one_out]] = dst[one_out]
        one_in = in_degree[dst] == 1
        pred[dst[one_in]] = src[one_in]

        while True:
            is_chain = ~is_key
            tail_target, _ = _list_rank(np.where(is_chain, succ, -1), is_chain)
            ring = is_chain & is_chain[tail_target]
            if not ring.any():
                break
            # A closed ring of chain points (no key point on it): cut it at its lowest index.
            label = csgraph.connected_components(
                sparse.coo_matrix((np.ones(len(src)), (src, dst)), shape=(n, n)), directed=False
            )[1]
            ring_points = np.flatnonzero(ring)
            first = np.unique(label[ring_points], return_index=True)[1]
            is_key = is_key.copy()
            is_key[ring_points[first]] = True

        is_chain = ~is_key
        _, rank = _list_rank(np.where(is_chain, pred, -1), is_chain)
        # rank[v]: steps from chain point v up to the key point its chain starts at.

        starts = np.flatnonzero(is_key[src])  # edges leaving a key point begin branches
        first_point = dst[starts]
        n_branches = starts.shape[0]
        # Branch of each chain point: the branch whose first point starts its chain.
        head_branch = np.full(n, -1, dtype=np.int64)
        chain_first = is_chain[first_point]
        head_branch[first_point[chain_first]] = np.flatnonzero(chain_first)
        chain_pts = np.flatnonzero(is_chain)
        first_of = _chain_first(pred, is_chain, chain_pts)
        branch_of_chain = head_branch[first_of]

        lengths = np.ones(n_branches, dtype=np.int64) + 1  # the two key ends
        np.add.at(lengths, branch_of_chain, 1)
        offsets = np.zeros(n_branches + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        points = np.empty(offsets[-1], dtype=np.int64)
        points[offsets[:-1]] = src[starts]
        # Chain point at rank k (1-based) sits at offset + k.
        points[offsets[branch_of_chain] + rank[chain_pts]] = chain_pts
        # End key point: successor of the last chain point, or the start edge's target.
        last_slot = offsets[1:] - 1
        end = first_point.copy()
        if chain_pts.size:
            is_last = ~is_chain[succ[chain_pts]]
            last_pts = chain_pts[is_last]
            end[branch_of_chain[is_last]] = succ[last_pts]
        points[last_slot] = end

        graph = sparse.coo_matrix((np.ones(len(src)), (src, dst)), shape=(n, n)).tocsr()
        n_trees, tree_of_point = csgraph.connected_components(graph, directed=False)
        # Distinct undirected non-self edges, counted through one sorted int64 key per edge:
        # 1M edges take ~15 ms, against ~0.8 s for np.unique(..., axis=0) on the rows (and
        # for numpy 2.4's hash-based 1-D np.unique).
        lo, hi = np.minimum(src, dst), np.maximum(src, dst)
        proper = lo != hi
        key = np.sort(lo[proper] * np.int64(max(n, 1)) + hi[proper])
        n_undirected = int(key.size and 1 + np.count_nonzero(key[1:] != key[:-1]))
        loops = int(n_undirected - n + n_trees)
        return cls(n, in_degree, out_degree, points, offsets, tree_of_point, int(n_trees), loops)

    # ------------------------------------------------------------ key points
    @cached_property
    def inlets(self) -> np.ndarray:
        """Points with no upstream edge and one downstream edge or more (sorted indices)."""
        return np.flatnonzero((self.in_degree == 0) & (self.out_degree > 0))

    @cached_property
    def isolated(self) -> np.ndarray:
        """Points with no edge at all."""
        return np.flatnonzero((self.in_degree == 0) & (self.out_degree == 0))

    @cached_property
    def outlets(self) -> np.ndarray:
        """Points with no downstream edge and one upstream edge or more."""
        return np.flatnonzero((self.out_degree == 0) & (self.in_degree > 0))

    @cached_property
    def furcations(self) -> np.ndarray:
        """Points with two or more downstream edges."""
        return np.flatnonzero(self.out_degree >= 2)

    @cached_property
    def confluences(self) -> np.ndarray:
        """Points with two or more upstream edges (present only where the data has loops)."""
        return np.flatnonzero(self.in_degree >= 2)

    def furcation_degrees(self) -> dict[str, int]:
        """Count of furcations per degree, keys as strings: e.g. ``{"2": 78, "3": 1}``."""
        deg, count = np.unique(self.out_degree[self.furcations], return_counts=True)
        return {str(int(d)): int(c) for d, c in zip(deg, count)}

    # -------------------------------------------------------------- branches
    @property
    def n_branches(self) -> int:
        return self.branch_offsets.shape[0] - 1

    def branch(self, b: int) -> np.ndarray:
        """Point indices of branch ``b``, upstream key point first."""
        if not 0 <= b < self.n_branches:
            raise EditError(f"branch {b} does not exist (the network has {self.n_branches})")
        return self.branch_points[self.branch_offsets[b] : self.branch_offsets[b + 1]]

    @property
    def branches(self) -> list[np.ndarray]:
        """All branches as point-index arrays."""
        if self.n_branches == 0:
            return []
        return np.split(self.branch_points, self.branch_offsets[1:-1])

    @cached_property
    def branch_start(self) -> np.ndarray:
        return self.branch_points[self.branch_offsets[:-1]]

    @cached_property
    def branch_end(self) -> np.ndarray:
        return self.branch_points[self.branch_offsets[1:] - 1]

    @cached_property
    def branch_parent(self) -> np.ndarray:
        """(B,) the branch that ends where each branch starts; -1 at inlets, at ambiguous
        confluences, and for a closed ring (which would otherwise be its own parent)."""
        ending_at = np.full(self.n_points, -1, dtype=np.int64)
        single = self.in_degree[self.branch_end] == 1
        ending_at[self.branch_end[single]] = np.flatnonzero(single)
        parent = ending_at[self.branch_start]
        parent[parent == np.arange(self.n_branches)] = -1
        return parent

    @cached_property
    def branch_children(self) -> list[np.ndarray]:
        """For each branch, the branches that start at its downstream end."""
        starting_at = np.argsort(self.branch_start, kind="stable")
        sorted_starts = self.branch_start[starting_at]
        lo = np.searchsorted(sorted_starts, self.branch_end, side="left")
        hi = np.searchsorted(sorted_starts, self.branch_end, side="right")
        return [starting_at[a:b] for a, b in zip(lo, hi)]

    def downstream_branches(self, b: int) -> np.ndarray:
        """Branch ``b`` and every branch downstream of it (depth-first order)."""
        self.branch(b)
        children = self.branch_children
        order, stack, seen = [], [b], set()
        while stack:
            c = stack.pop()
            if c in seen:
                continue
            seen.add(c)
            order.append(c)
            stack.extend(reversed(children[c].tolist()))
        return np.array(order, dtype=np.int64)

    @cached_property
    def branch_of_point(self) -> np.ndarray:
        """(N,) the branch a point lies inside; for key points, the branch that ends there
        (or, at inlets, the first branch that starts there); -1 for isolated points."""
        out = np.full(self.n_points, -1, dtype=np.int64)
        bid = np.repeat(np.arange(self.n_branches), np.diff(self.branch_offsets))
        out[self.branch_points[::-1]] = bid[::-1]
        return out

    def summary(self) -> dict:
        return {
            "branches": self.n_branches,
            "furcations": self.furcation_degrees(),
            "inlets": int(self.inlets.size),
            "outlets": int(self.outlets.size),
            "trees": self.n_trees,
            "loops": self.loops,
        }


def _chain_first(pred: np.ndarray, is_chain: np.ndarray, chain_pts: np.ndarray) -> np.ndarray:
    """For each chain point, the first chain point of its chain (the one whose
    predecessor is a key point), by pointer jumping along ``pred``."""
    n = pred.shape[0]
    pointer = np.arange(n)
    ok = is_chain.copy()
    ok[chain_pts] = is_chain[pred[chain_pts]]  # predecessor is still inside the chain
    pointer[ok] = pred[ok]
    active = np.flatnonzero(ok)
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))) + 1)):
        if active.size == 0:
            break
        nxt = pointer[active]
        moving = pointer[nxt] != nxt
        active, nxt = active[moving], nxt[moving]
        pointer[active] = pointer[nxt]
    return pointer[chain_pts]
