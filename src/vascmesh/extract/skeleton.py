"""Connection into a curve skeleton: the Reeb graph of the geodesic distance from the inlet.

ROSA (Tagliasacchi et al. 2009) connects its thinned points by proximity, which
can bridge two vessels that touch and leaves gaps at joints.  Here the
connection comes from the surface itself, so the skeleton is one connected tree
by construction: the mesh-graph geodesic distance ``g`` from the inlet end is cut
into iso-contours every ``h`` mm; each closed contour (a *loop*) is a ring
around one vessel, and two loops are joined when the band of surface between
their levels that touches both is connected.  Bands touching three or more loops
are junctions, bands touching one are ends.  Everything is computed on flat
arrays with scipy's sparse graph routines (one Dijkstra, two connected-component
labellings), with no loop over vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from vascmesh.extract._unique import unique


@dataclass(eq=False)
class ReebSkeleton:
    """Skeleton nodes (loops and bands) and their tree edges.

    Attributes
    ----------
    positions : (K, 3) node positions (loop or band centroids), mm.
    radii : (K,) radius estimate (loop perimeter / 2 pi; 0 for bands), mm.
    kind : (K,) 0 loop, 1 end band, 2 junction band, 3 pass-through band.
    edges : (J, 2) undirected node pairs.
    n_loops : number of loop nodes (nodes ``0 .. n_loops - 1``; bands follow).
    vertex_node : (V,) the band node each surface vertex lies in.
    """

    positions: np.ndarray
    radii: np.ndarray
    kind: np.ndarray
    edges: np.ndarray
    n_loops: int
    vertex_node: np.ndarray
    loops_removed_for_cycles: int = 0


def mesh_graph(points, edges):
    """Symmetric sparse graph of the mesh edges weighted by their length (mm)."""
    n = points.shape[0]
    length = np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1)
    length = np.maximum(length, 1e-12)
    g = sparse.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    return g + g.T


def geodesic_distance(points, edges, sources):
    """Mesh-graph (Dijkstra) distance in mm from the nearest of ``sources``."""
    dist = csgraph.dijkstra(mesh_graph(points, edges), directed=False, indices=np.asarray(sources), min_only=True)
    return dist


def reeb_skeleton(points, faces, edges, g, h) -> ReebSkeleton:
    """Reeb graph of the piecewise-linear function ``g`` on the surface, levels every ``h``.

    Parameters
    ----------
    points, faces, edges : the surface (mm), triangles, unique sorted edges.
    g : (V,) geodesic distance from the inlet (mm); must be finite.
    h : level spacing in mm.
    """
    n = points.shape[0]
    t = g / h
    frac = t - np.floor(t)
    t = np.where(frac < 1e-7, t + 2e-7, t)  # no vertex exactly on a level
    band = np.floor(t).astype(np.int64)

    # Oriented edges (lo -> hi in g) and their crossing points, one per level crossed.
    e = edges
    swap = t[e[:, 0]] > t[e[:, 1]]
    lo = np.where(swap, e[:, 1], e[:, 0])
    hi = np.where(swap, e[:, 0], e[:, 1])
    n_cross = band[hi] - band[lo]
    q_edge = np.repeat(np.arange(e.shape[0]), n_cross)
    q_first = np.repeat(np.cumsum(n_cross) - n_cross, n_cross)
    q_step = np.arange(q_edge.shape[0]) - q_first  # 0 .. n_cross-1 along the edge
    q_level = band[lo][q_edge] + 1 + q_step
    w = ((q_level - t[lo][q_edge]) / (t[hi][q_edge] - t[lo][q_edge]))[:, None]
    q_pos = points[lo][q_edge] * (1 - w) + points[hi][q_edge] * w
    n_q = q_edge.shape[0]
    key_stride = int(band.max()) + 2
    q_key = q_edge * key_stride + q_level  # sorted by construction

    # Contour segments: each triangle crossing level k joins its two crossing points.
    tri_edge = _triangle_edges(faces, edges, n)
    tb = band[faces]
    t_lo, t_hi = tb.min(axis=1), tb.max(axis=1)
    n_lv = t_hi - t_lo
    s_tri = np.repeat(np.arange(faces.shape[0]), n_lv)
    s_level = np.repeat(t_lo, n_lv) + 1 + (np.arange(s_tri.shape[0]) - np.repeat(np.cumsum(n_lv) - n_lv, n_lv))
    te = tri_edge[s_tri]  # (S, 3) edge ids
    keys = te * key_stride + s_level[:, None]
    pos = np.searchsorted(q_key, keys)
    pos = np.minimum(pos, n_q - 1)
    hit = q_key[pos] == keys
    # exactly two of the three edges cross a level inside the triangle
    first = np.argmax(hit, axis=1)
    last = 2 - np.argmax(hit[:, ::-1], axis=1)
    seg_a = pos[np.arange(pos.shape[0]), first]
    seg_b = pos[np.arange(pos.shape[0]), last]
    good = hit.sum(axis=1) == 2
    seg_a, seg_b = seg_a[good], seg_b[good]

    loop_graph = sparse.coo_matrix((np.ones(seg_a.shape[0]), (seg_a, seg_b)), shape=(n_q, n_q))
    n_comp, comp_of_q = csgraph.connected_components(loop_graph, directed=False)
    # A contour that reaches an open rim is an arc, not a ring around a vessel: the level cuts the
    # wedge between an oblique rim and the levels.  Its two sides belong to one end band (joined
    # below), and it is no skeleton node (its "radius", length / 2 pi, would be a fraction of the vessel's).
    q_degree = np.bincount(seg_a, minlength=n_q) + np.bincount(seg_b, minlength=n_q)
    is_arc = np.bincount(comp_of_q[q_degree < 2], minlength=n_comp) > 0
    closed_id = np.cumsum(~is_arc) - 1
    n_loops = int((~is_arc).sum())
    on_arc = is_arc[comp_of_q]
    loop_of_q = np.where(on_arc, -1, closed_id[comp_of_q])

    # Bands: vertices, plus a lower and an upper side of every crossing point.
    low = n + np.arange(n_q)
    up = n + n_q + np.arange(n_q)
    same = band[lo] == band[hi]
    rows = [lo[same], ]
    cols = [hi[same], ]
    is_first = q_step == 0
    is_last = q_step == n_cross[q_edge] - 1
    rows += [lo[q_edge[is_first]], up[is_last]]
    cols += [low[is_first], hi[q_edge[is_last]]]
    nxt = np.flatnonzero(~is_last)
    rows.append(up[nxt])
    cols.append(low[nxt + 1])
    rows += [low[seg_a], up[seg_a], low[on_arc]]
    cols += [low[seg_b], up[seg_b], up[on_arc]]
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    total = n + 2 * n_q
    band_graph = sparse.coo_matrix((np.ones(r.shape[0]), (r, c)), shape=(total, total))
    n_bands, band_of = csgraph.connected_components(band_graph, directed=False)

    # Bipartite tree: loops (0..n_loops-1) and bands (n_loops + band id).
    below = band_of[low]
    above = band_of[up]
    # unique (loop, band) pairs through 1-D keys (np.unique(axis=0) sorts rows: 10x slower)
    ring = ~on_arc
    pair_key = unique(np.concatenate([loop_of_q[ring] * n_bands + below[ring],
                                      loop_of_q[ring] * n_bands + above[ring]]))
    pairs = np.stack([pair_key // n_bands, n_loops + pair_key % n_bands], 1)
    n_nodes = n_loops + n_bands

    # Node geometry: loop centroid (segment-length weighted) and perimeter radius.
    on_ring = ~on_arc[seg_a]
    seg_len = np.linalg.norm(q_pos[seg_b[on_ring]] - q_pos[seg_a[on_ring]], axis=1)
    mid = 0.5 * (q_pos[seg_a[on_ring]] + q_pos[seg_b[on_ring]])
    seg_loop = loop_of_q[seg_a[on_ring]]
    perim = np.bincount(seg_loop, weights=seg_len, minlength=n_loops)
    loop_c = np.stack([np.bincount(seg_loop, weights=seg_len * mid[:, k], minlength=n_loops) for k in range(3)],
                      1).astype(float)  # bincount of nothing is int64
    loop_c /= np.maximum(perim, 1e-300)[:, None]
    band_vertex = band_of[:n]
    cnt = np.bincount(band_vertex, minlength=n_bands).astype(float)
    band_c = np.stack([np.bincount(band_vertex, weights=points[:, k], minlength=n_bands) for k in range(3)], 1)
    # bands without vertices (a strip inside long triangles): centroid of their crossing points
    qc = np.bincount(below, minlength=n_bands) + np.bincount(above, minlength=n_bands)
    q_sum = np.stack([np.bincount(below, weights=q_pos[:, k], minlength=n_bands)
                      + np.bincount(above, weights=q_pos[:, k], minlength=n_bands) for k in range(3)], 1)
    empty = cnt == 0
    band_c[empty] = q_sum[empty]
    cnt[empty] = qc[empty]
    band_c /= np.maximum(cnt, 1)[:, None]

    positions = np.concatenate([loop_c, band_c])
    radii = np.concatenate([perim / (2 * np.pi), np.zeros(n_bands)])
    degree = np.bincount(pairs.ravel(), minlength=n_nodes)
    kind = np.zeros(n_nodes, dtype=np.int64)
    band_deg = degree[n_loops:]
    kind[n_loops:] = np.where(band_deg == 1, 1, np.where(band_deg >= 3, 2, 3))
    keep_band = band_deg > 0

    # A tree is needed; a handle in the surface (a loop in the vasculature) gives a cycle.
    graph = sparse.coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n_nodes, n_nodes))
    n_comp, comp = csgraph.connected_components(graph, directed=False)
    removed = 0
    if pairs.shape[0] > n_nodes - n_comp - int((~keep_band).sum()):
        weight = 1.0 + np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
        tree = csgraph.minimum_spanning_tree(sparse.coo_matrix((weight, (pairs[:, 0], pairs[:, 1])),
                                                               shape=(n_nodes, n_nodes)))
        tree = tree.tocoo()
        removed = pairs.shape[0] - tree.nnz
        pairs = np.stack([tree.row, tree.col], 1)
    return ReebSkeleton(positions, radii, kind, pairs.astype(np.int64), n_loops, n_loops + band_vertex, removed)


def _triangle_edges(faces, edges, n):
    """(F, 3) edge ids of each triangle's edges (0-1, 1-2, 2-0)."""
    a = faces
    b = faces[:, [1, 2, 0]]
    key = np.minimum(a, b) * n + np.maximum(a, b)
    edge_key = edges[:, 0] * n + edges[:, 1]
    return np.searchsorted(edge_key, key)
