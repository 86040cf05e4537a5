"""Safe repairs shared by the readers, each reported as a warning on the Network.

- :func:`merge_coincident`: points closer than a tolerance are one point (BraVa
  ``records`` files repeat every furcation point; ``vmtkcenterlines`` repeats the
  shared trunk once per outlet).  Zero-length edges disappear with them.
- :func:`repair_zero_radii`: a radius of 0 becomes the mean of its neighbours'.
- :func:`orient_from_inlets`: undirected edges are directed away from the inlet of
  each tree (the end point with the largest radius unless one is named).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from vascmesh.errors import ReadError
from vascmesh.network import Network


def merge_coincident(network: Network, rel_tol: float = 1e-6, abs_tol: float = 1e-9,
                     what: str = "coincident points", on_loop: str = "raise", path=None,
                     lines: np.ndarray | None = None) -> Network:
    """Merge points closer than ``min`` of their tolerances ``max(abs_tol, rel_tol * radius)`` into one.

    The kept point is the lowest index of each group (the upstream one in file
    order) with its radius; edges are remapped, self-loops and duplicate edges
    dropped.  Returns the network unchanged when nothing coincides.

    Exact duplicates are collapsed first (``np.unique``); the remaining candidates are
    found per power-of-two band of tolerance, so one huge radius cannot widen the
    search for every point, and the candidate count is checked (``count_neighbors``)
    before any pair list is built: a file of 10^5 points within each other's
    tolerance is refused instead of producing 10^10 pairs.

    Parameters
    ----------
    on_loop : what to do when merging joins two points of the same connected piece
        that no edge joins, i.e. closes a loop the file does not have: ``"raise"``
        (a ReadError naming the points; for directed formats such as SWC, where the
        merged network would be a directed cycle without inlet) or ``"warn"`` (merge
        and report the loop; the caller orients undirected edges afterwards).
    path, lines : the file and the 1-based line of each point, for the messages.

    Raises
    ------
    ReadError : too many near-coincident points, or (``on_loop="raise"``) a merge
        that closes a loop.
    """
    pos = network.positions
    n = network.n_points
    if n < 2:
        return network
    tol = np.maximum(abs_tol, rel_tol * network.radii)
    # 1. exact duplicates: one group each, tolerance the largest of its members'
    unique, inverse = np.unique(pos, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    m = unique.shape[0]
    group_tol = np.zeros(m)
    np.maximum.at(group_tol, inverse, tol)
    # 2. distinct positions within tolerance, band by band
    pairs = [np.zeros((0, 2), np.int64)]
    if m > 1:
        tree = cKDTree(unique)
        band = np.floor(np.log2(group_tol)).astype(np.int64)
        budget = 32 * m + 1_000_000
        for level in np.unique(band):  # at most ~60 bands (tolerances are powers of two apart)
            members = np.flatnonzero(band == level)
            radius = float(2.0 ** (level + 1))
            sub = cKDTree(unique[members])
            candidates = int(sub.count_neighbors(tree, radius)) - members.size
            if candidates > budget:
                raise ReadError(path, f"{candidates:,} pairs of points lie within the merge tolerance "
                                      f"({radius:.3g}) of each other: too many near-coincident points to merge "
                                      "(a degenerate file)")
            found = sub.sparse_distance_matrix(tree, radius, output_type="ndarray")
            i = members[found["i"]]
            j = found["j"].astype(np.int64)
            keep = (i != j) & (found["v"] <= np.minimum(group_tol[i], group_tol[j]))
            pairs.append(np.stack([i[keep], j[keep]], axis=1))
    pairs = np.concatenate(pairs)
    if m == n and pairs.size == 0:
        return network
    graph = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, group_label = csgraph.connected_components(graph, directed=False)
    label = group_label[inverse]
    # Representative: the smallest index in each group; new indices in order of representatives.
    rep = np.full(label.max() + 1, n, dtype=np.int64)
    np.minimum.at(rep, label, np.arange(n))
    keep = np.zeros(n, dtype=bool)
    keep[rep] = True
    new_index = np.cumsum(keep) - 1
    old_to_new = new_index[rep[label]]
    edges = old_to_new[network.edges]
    edges = edges[edges[:, 0] != edges[:, 1]]
    edges = _unique_rows(edges)
    merged = n - int(keep.sum())
    tol_shown = float(tol[~keep].max()) if merged else float(tol.max())
    message = f"merged {merged} {what} (closer than {tol_shown:.3g} mm) into their twins"
    closed = _cycle_rank(edges, int(keep.sum())) - _cycle_rank(network.edges, n)
    # a loop that the merge shrinks to one edge stays as a -> b and b -> a: a directed cycle too
    m_new = int(keep.sum())
    forward = edges[:, 0] * m_new + edges[:, 1]
    closed = max(closed, int(np.isin(edges[:, 1] * m_new + edges[:, 0], forward).sum()) // 2)
    if closed > 0:
        a, b = _loop_pair(network, label)
        name = (lambda k: f"line {int(lines[k])}") if lines is not None else (lambda k: f"point {k}")
        detail = (f"{name(a)} and {name(b)} coincide but no edge joins them: merging them closes "
                  f"{closed} loop(s)")
        if on_loop == "raise":
            raise ReadError(path, f"{detail}, which the file does not have (its flow would have no inlet); "
                                  "move one of the points or read with repair=False")
        message += f"; {detail}"
    return Network(pos[keep], network.radii[keep], edges, network.warnings + (message,), network.source,
                   network.file_ids[keep], network.id_name)


def _cycle_rank(edges: np.ndarray, n: int) -> int:
    """Independent cycles of the simple undirected graph: E - N + components."""
    und = _unique_rows(np.sort(edges, axis=1)) if edges.size else edges.reshape(0, 2)
    und = und[und[:, 0] != und[:, 1]]
    graph = sparse.coo_matrix((np.ones(len(und)), (und[:, 0], und[:, 1])), shape=(n, n))
    components, _ = csgraph.connected_components(graph, directed=False)
    return int(len(und) - n + components)


def _loop_pair(network: Network, label: np.ndarray) -> tuple[int, int]:
    """Two points of one merge group that lie in the same piece of the file and share no edge."""
    n = network.n_points
    e = network.edges
    graph = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, piece = csgraph.connected_components(graph, directed=False)
    order = np.lexsort((np.arange(n), piece, label))
    same = (label[order][1:] == label[order][:-1]) & (piece[order][1:] == piece[order][:-1])
    adjacent = {(int(a), int(b)) for a, b in np.sort(e, axis=1)} if e.shape[0] < 1_000_000 else set()
    for k in np.flatnonzero(same)[:1000]:
        a, b = sorted((int(order[k]), int(order[k + 1])))
        if (a, b) not in adjacent:
            return a, b
    k = int(np.flatnonzero(same)[0]) if same.any() else 0
    return int(order[k]), int(order[min(k + 1, n - 1)])


def _unique_rows(edges: np.ndarray) -> np.ndarray:
    if edges.size == 0:
        return edges.reshape(0, 2)
    _, first = np.unique(edges, axis=0, return_index=True)
    return edges[np.sort(first)]


def repair_zero_radii(network: Network, lines: np.ndarray | None = None, path=None) -> Network:
    """Replace radii equal to 0 by the mean of the neighbours' non-zero radii.

    ``lines`` (N,) gives the file line of each point for the warning.
    """
    zero = np.flatnonzero(network.radii == 0)
    if zero.size == 0:
        return network
    radii = network.radii.copy()
    e = network.edges
    good = radii > 0
    sums = np.zeros(network.n_points)
    counts = np.zeros(network.n_points)
    for a, b in ((0, 1), (1, 0)):
        ok = good[e[:, b]]
        np.add.at(sums, e[ok, a], radii[e[ok, b]])
        np.add.at(counts, e[ok, a], 1)
    fallback = float(np.median(radii[good])) if good.any() else 1.0
    radii[zero] = np.where(counts[zero] > 0, sums[zero] / np.maximum(counts[zero], 1), fallback)
    where = [f"line {int(lines[i])}" if lines is not None else f"point {int(i)}" for i in zero[:10]]
    more = f" and {zero.size - 10} more" if zero.size > 10 else ""
    message = (f"radius 0 at {', '.join(where)}{more}: replaced by the mean of the neighbours' radii "
               f"({', '.join(f'{radii[i]:.4g}' for i in zero[:10])} mm)")
    return network.replace(radii=radii, warnings=network.warnings + (message,))


def orient_from_inlets(positions: np.ndarray, radii: np.ndarray, undirected: np.ndarray,
                       inlet: int | None = None) -> tuple[np.ndarray, list[str]]:
    """Direct undirected edges (E, 2) downstream, breadth first from each tree's inlet.

    The inlet of a tree is ``inlet`` when it lies in that tree, else its end point
    (degree 1) with the largest radius (its point with the largest radius when the
    tree has no end point).  Edges that close a loop point from the point nearer
    the inlet (in edges) to the farther one.  Returns the directed edges and notes.
    """
    n = positions.shape[0]
    notes: list[str] = []
    if undirected.size == 0:
        return undirected.reshape(0, 2).astype(np.int64), notes
    und = _unique_rows(np.sort(undirected, axis=1))
    und = und[und[:, 0] != und[:, 1]]
    graph = sparse.coo_matrix((np.ones(len(und)), (und[:, 0], und[:, 1])), shape=(n, n)).tocsr()
    graph = graph + graph.T
    n_trees, label = csgraph.connected_components(graph, directed=False)
    degree = np.diff(graph.indptr)
    # Inlet per tree: largest-radius end point; ties broken by lowest index.
    score = np.where(degree == 1, radii, -np.inf)
    score = np.where(degree == 0, -np.inf, score)
    order = np.lexsort((np.arange(n), -score, label))
    first_in_tree = order[np.r_[True, label[order][1:] != label[order][:-1]]]
    roots = first_in_tree.copy()
    no_end = ~np.isfinite(score[roots])
    if no_end.any():
        for t in np.flatnonzero(no_end):
            members = np.flatnonzero(label == label[roots[t]])
            roots[t] = members[np.argmax(radii[members])]
    if inlet is not None:
        if not 0 <= inlet < n:
            raise ValueError(f"inlet {inlet} is not a point of the network (0..{n - 1})")
        roots[label[roots] == label[inlet]] = inlet
    # Breadth-first depth from the roots (one virtual source joined to every root).
    source = n
    to_roots = sparse.coo_matrix((np.ones(len(roots)), (np.zeros(len(roots)), roots)), shape=(1, n))
    aug = sparse.bmat([[graph, sparse.coo_matrix((n, 1))], [to_roots, sparse.coo_matrix((1, 1))]], format="csr")
    depth = csgraph.shortest_path(aug, indices=source, unweighted=True, directed=True)[:n]
    a, b = und[:, 0], und[:, 1]
    forward = (depth[a] < depth[b]) | ((depth[a] == depth[b]) & (a < b))
    edges = np.where(forward[:, None], und, und[:, ::-1])
    # Keep the downstream point's order so branch ids follow the file order.
    edges = edges[np.argsort(edges[:, 1], kind="stable")]
    return edges.astype(np.int64), notes


def orient_network(network: Network, inlet_xyz=None, source=None) -> Network:
    """Direct a freshly read undirected network from its inlets and report its loops.

    The inlet is the point nearest ``inlet_xyz`` (mm) when given, else each tree's
    largest-radius end point (:func:`orient_from_inlets`).
    """
    inlet_index = None
    if inlet_xyz is not None:
        inlet_index = int(cKDTree(network.positions).query(np.asarray(inlet_xyz, dtype=float))[1])
    directed, notes = orient_from_inlets(network.positions, network.radii, network.edges, inlet_index)
    out = Network(network.positions, network.radii, directed, network.warnings + tuple(notes),
                  network.source if source is None else str(source), network.point_ids, network.id_name)
    return with_loop_warning(out)


def with_loop_warning(network: Network) -> Network:
    """The network, with a warning naming its loop count when it is not a forest."""
    loops = network.topology().loops
    if loops:
        network = network.with_warnings(f"{loops} loop(s) (independent cycles): the graph is not a tree")
    return network


def forest_depths(parent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth (number of ancestors) of each item of a forest given by ``parent`` (-1 at
    roots), by pointer jumping in O(N log depth); and the items whose ancestor chain
    never reaches a root (they lie on or below a cycle)."""
    n = len(parent)
    anc = np.where(parent >= 0, parent, np.arange(n))
    depth = (parent >= 0).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 2):
        depth = depth + depth[anc]
        anc = anc[anc]
    cyclic = np.flatnonzero(parent[anc] >= 0)
    return depth, cyclic
