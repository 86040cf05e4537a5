"""Batched planar cross-sections of a surface, with ROSA's plane-normal update.

For each query (a centre ``q`` and a plane normal ``n``) the surface is cut by the
plane; the closed contour that winds around ``q`` is the vessel's cross-section
(a plane can cut two vessels: the other contour does not wind around ``q``).
From it come

- the section centroid and the area-equivalent radius ``sqrt(A / pi)``: the
  area of the polygon is independent of how the mesh vertices are spread around
  the ring, whereas the mean distance to the cut points (the paper's estimator)
  is biased towards the side with more vertices and by facetting;
- ROSA's plane-normal update (Tagliasacchi et al. 2009, eq. 2): the eigenvector
  of the smallest eigenvalue of the covariance of the surface normals along the
  cut, since on a tube all normals are perpendicular to the axis;
- ROSA's position (eq. 3): the point closest, in least squares, to the normal
  lines of the cut facets (a 3x3 closed-form solve per section);
- the in-plane inscribed radius about the centroid (distance to the nearest
  contour segment), which tells a tube's section from one across a joint.

All sections are computed together: candidate triangles come from one cKDTree
query over points spread along each triangle (so long slivers stay local, see
``SectionCutter._index_triangles``), contours are found with one connected-component
labelling, per-query sums are reductions over contiguous runs, and the
eigen-problems and 3x3 solves are batched.  ``refine`` cuts again only the
sections that have not converged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from vascmesh.extract._unique import unique


@dataclass(eq=False)
class Sections:
    centroid: np.ndarray  # (Q, 3) mm
    radius: np.ndarray  # (Q,) area-equivalent radius, mm
    mean_distance: np.ndarray  # (Q,) mean distance of the contour to the centroid, mm
    normal: np.ndarray  # (Q, 3) ROSA plane normal (smallest-eigenvalue eigenvector)
    rosa_point: np.ndarray  # (Q, 3) least-squares point of the normal lines
    valid: np.ndarray  # (Q,) a closed contour winds around the centre
    inscribed: np.ndarray = None  # (Q,) in-plane distance from the centroid to the contour, mm
    lobe_ratio: np.ndarray = None  # (Q,) largest off-centre inscribed circle / the centre's (> 1: lobes)
    aspect: np.ndarray = None  # (Q,) in-plane elongation of the contour (long / short inertia axis, 1: circle)


class SectionCutter:
    """Cuts a prepared surface by many planes at once (see the module docstring)."""

    def __init__(self, prepared):
        self.points = prepared.points
        self.faces = prepared.faces
        self.face_normals = prepared.face_normals
        self._index_triangles()
        n = self.points.shape[0]
        a, b = self.faces, self.faces[:, [1, 2, 0]]
        key = np.minimum(a, b) * n + np.maximum(a, b)
        uniq, inv = np.unique(key.ravel(), return_inverse=True)
        self.tri_edge = inv.reshape(-1, 3)
        self.n_edges = uniq.shape[0]

    def _index_triangles(self):
        """Search points along every triangle, so that a plane-cut search stays local.

        A triangle's points all lie within ``|AB| / 2`` of its spine, the segment from
        the midpoint of its shortest edge AB to the opposite corner (each point is
        ``(1 - t) Q + t C`` with Q on AB).  Samples every ``spacing`` along the spine
        therefore cover the triangle within ``|AB| / 2 + spacing / 2``.  Decimated and
        synthetic meshes have slivers spanning a whole vessel: indexed by their
        centroid alone they would make every query search a ball as long as the sliver.
        """
        tri = self.points[self.faces]
        edge_len = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # edge k: corner k -> k+1
        shortest = np.argmin(edge_len, axis=1)
        rows = np.arange(tri.shape[0])
        a, b = tri[rows, shortest], tri[rows, (shortest + 1) % 3]
        c = tri[rows, (shortest + 2) % 3]
        m = 0.5 * (a + b)
        spine = np.linalg.norm(c - m, axis=1)
        # spacing: twice the median edge, coarser if the slivers would need > ~4 samples per face
        spacing = max(2.0 * float(np.median(edge_len)), spine.sum() / (4.0 * tri.shape[0]), 1e-12)
        # one sample at the middle of each of n_s equal pieces of the spine
        n_s = np.maximum(np.ceil(spine / spacing).astype(np.int64), 1)
        tri_id = np.repeat(rows, n_s)
        first = np.repeat(np.cumsum(n_s) - n_s, n_s)
        t = (np.arange(tri_id.shape[0]) - first + 0.5) / n_s[tri_id]
        self.sample_xyz = m[tri_id] + t[:, None] * (c - m)[tri_id]
        self.sample_tri = tri_id
        self.sample_single = (n_s == 1)[tri_id]
        self.sample_cover = (0.5 * edge_len[rows, shortest] + 0.5 * spine / n_s)[tri_id] * (1 + 1e-9) + 1e-12
        # the few samples of large well-shaped triangles (long shortest edge) are tested against every query
        # (at most ~1000 of them: each costs a test per query)
        limit = max(3.0 * float(np.percentile(self.sample_cover, 90)), spacing,
                    float(np.sort(self.sample_cover)[max(self.sample_cover.shape[0] - 1000, 0)]))
        self.big = np.flatnonzero(self.sample_cover > limit)
        self.small = np.flatnonzero(self.sample_cover <= limit)
        self.max_cover = float(self.sample_cover[self.small].max())
        self.tree = cKDTree(self.sample_xyz[self.small])

    def _near_samples(self, centres, radius):
        """(query, sample) pairs closer than each query's ``radius``, as two flat arrays.

        Queries are grouped by radius (within a factor 1.25) and each group is matched
        with one tree-to-tree search, which returns arrays rather than a Python list per
        query.
        """
        n_q = centres.shape[0]
        if n_q == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        group = np.floor(np.log(np.maximum(radius, 1e-300) / radius.max()) / np.log(1.25)).astype(np.int64)
        qids, samples = [], []
        for g in np.unique(group).tolist():
            members = np.flatnonzero(group == g)
            hits = cKDTree(centres[members]).sparse_distance_matrix(
                self.tree, float(radius[members].max()), output_type="ndarray")
            q = members[hits["i"]]
            ok = hits["v"] <= radius[q]
            qids.append(q[ok])
            samples.append(hits["j"][ok].astype(np.int64))
        return np.concatenate(qids), np.concatenate(samples)

    def cut(self, centres, normals, reach) -> Sections:
        """Cross-sections at ``centres`` (Q, 3) with plane ``normals`` (Q, 3), contours within ``reach`` (Q,) mm."""
        centres = np.asarray(centres, float).reshape(-1, 3)
        normals = np.asarray(normals, float).reshape(-1, 3)
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        n_q = centres.shape[0]
        reach = np.broadcast_to(np.asarray(reach, float), (n_q,))
        out = Sections(np.full((n_q, 3), np.nan), np.zeros(n_q), np.zeros(n_q), normals.copy(),
                       np.full((n_q, 3), np.nan), np.zeros(n_q, dtype=bool), np.zeros(n_q), np.zeros(n_q),
                       np.zeros(n_q))
        qid, sample = self._near_samples(centres, reach + self.max_cover)
        if sample.size == 0 and self.big.size == 0:
            return out
        sample = self.small[sample]
        if self.big.size:
            sample = np.concatenate([sample, np.tile(self.big, n_q)])
            qid = np.concatenate([qid, np.repeat(np.arange(n_q), self.big.size)])
        # the triangle may cross the plane within reach only if the sample is that close to both
        rel = self.sample_xyz[sample] - centres[qid]
        cover = self.sample_cover[sample]
        close = ((np.abs(np.einsum("ij,ij->i", rel, normals[qid])) <= cover)
                 & (np.einsum("ij,ij->i", rel, rel) <= (reach[qid] + cover) ** 2))
        sample, qid = sample[close], qid[close]
        # a long triangle has several samples near a query: keep each (query, triangle) pair once
        single = self.sample_single[sample]
        pair = unique(qid[~single] * self.faces.shape[0] + self.sample_tri[sample[~single]])
        tri = np.concatenate([self.sample_tri[sample[single]], pair % self.faces.shape[0]])
        qid = np.concatenate([qid[single], pair // self.faces.shape[0]])
        corners = self.points[self.faces[tri]]  # (M, 3, 3)
        d = np.einsum("mkj,mj->mk", corners - centres[qid][:, None, :], normals[qid])
        d = np.where(d == 0, 1e-12, d)
        s = d > 0
        crossing = s.any(axis=1) & ~s.all(axis=1)
        tri, qid, corners, d, s = tri[crossing], qid[crossing], corners[crossing], d[crossing], s[crossing]
        nxt = [1, 2, 0]
        change = s != s[:, nxt]  # edge k: corner k -> corner k+1 changes side; exactly two per triangle
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(change, d / np.where(change, d - d[:, nxt], 1.0), 0.0)
        edge_pts = corners + w[:, :, None] * (corners[:, nxt] - corners)
        first = np.argmax(change, axis=1)
        last = 2 - np.argmax(change[:, ::-1], axis=1)
        rows = np.arange(tri.shape[0])
        pa, pb = edge_pts[rows, first], edge_pts[rows, last]
        ka, kb = self.tri_edge[tri, first], self.tri_edge[tri, last]
        fn = self.face_normals[tri]
        # Orient each segment along n x n_face (counter-clockwise about n for an outward surface).
        flip = np.einsum("ij,ij->i", pb - pa, np.cross(normals[qid], fn)) < 0
        pa, pb = np.where(flip[:, None], pb, pa), np.where(flip[:, None], pa, pb)
        mid = 0.5 * (pa + pb)
        near = np.linalg.norm(mid - centres[qid], axis=1) <= reach[qid]
        # contour components: segments joined through the mesh edge they share (per query)
        key_a = qid * self.n_edges + ka
        key_b = qid * self.n_edges + kb
        keys, inv = np.unique(np.concatenate([key_a, key_b]), return_inverse=True)
        m = tri.shape[0]
        na, nb = inv[:m], inv[m:]
        graph = sparse.coo_matrix((np.ones(m), (na, nb)), shape=(keys.shape[0], keys.shape[0]))
        n_comp, comp_of_key = csgraph.connected_components(graph, directed=False)
        comp = comp_of_key[na]
        key_use = np.bincount(np.concatenate([na, nb]), minlength=keys.shape[0])
        open_key = key_use != 2
        comp_open = np.bincount(comp_of_key[open_key], minlength=n_comp) > 0
        comp_far = np.bincount(comp[~near], minlength=n_comp) > 0
        ra, rb = pa - centres[qid], pb - centres[qid]
        cr = np.cross(ra, rb)
        area2 = np.einsum("ij,ij->i", cr, normals[qid])
        angle = np.arctan2(area2, np.einsum("ij,ij->i", ra, rb))
        winding = np.bincount(comp, weights=angle, minlength=n_comp) / (2 * np.pi)
        area = 0.5 * np.bincount(comp, weights=area2, minlength=n_comp)
        comp_q = np.zeros(n_comp, dtype=np.int64)
        comp_q[comp] = qid
        ok = (np.abs(winding - 1) < 0.25) & ~comp_open & ~comp_far & (area > 0)
        # the enclosing contour of each query (the smallest if several)
        cand = np.flatnonzero(ok)
        if cand.size == 0:
            return out
        order = np.lexsort((area[cand], comp_q[cand]))
        cand = cand[order]
        _, first_of_q = np.unique(comp_q[cand], return_index=True)
        chosen = cand[first_of_q]
        chosen_q = comp_q[chosen]
        pick = np.full(n_comp, False)
        pick[chosen] = True
        sel = pick[comp]
        # the chosen contours' segments, grouped by query: per-query sums and minima are then
        # ufunc.reduceat over contiguous runs (much faster than ufunc.at on (M, 3, 3) arrays)
        sel = np.flatnonzero(sel)
        sel = sel[np.argsort(qid[sel], kind="stable")]
        q_sel = qid[sel]
        run_start = np.flatnonzero(np.r_[True, q_sel[1:] != q_sel[:-1]])
        run_q = q_sel[run_start]

        def per_query_sum(values):
            total = np.zeros((n_q,) + values.shape[1:])
            total[run_q] = np.add.reduceat(values, run_start, axis=0)
            return total

        def per_query_min(values):
            low = np.full(n_q, np.inf)
            low[run_q] = np.minimum.reduceat(values, run_start)
            return low

        # polygon centroid from the fan of triangles (q, a, b), signed areas
        tri_area = 0.5 * area2[sel]
        tri_c = centres[q_sel] + (ra[sel] + rb[sel]) / 3.0
        csum = np.stack([np.bincount(q_sel, weights=tri_area * tri_c[:, k], minlength=n_q) for k in range(3)], 1)
        a_q = np.bincount(q_sel, weights=tri_area, minlength=n_q)
        valid = np.zeros(n_q, dtype=bool)
        valid[chosen_q] = True
        centroid = np.where(valid[:, None], csum / np.where(a_q == 0, 1, a_q)[:, None], np.nan)
        seg_len = np.linalg.norm(pb[sel] - pa[sel], axis=1)
        length = np.bincount(q_sel, weights=seg_len, minlength=n_q)
        dist = np.linalg.norm(mid[sel] - centroid[q_sel], axis=1)
        mean_distance = np.bincount(q_sel, weights=seg_len * dist, minlength=n_q) / np.maximum(length, 1e-300)
        # ROSA plane normal: smallest-eigenvalue eigenvector of sum w n n^T (eq. 2)
        f = fn[sel]
        # centred (a variance, as in Tagliasacchi et al.): where the radius changes along the vessel
        # the wall normals lie on a cone about the axis, whose mean is along the axis; uncentred,
        # the axis stops being the smallest-eigenvalue direction once |dr/ds| > 0.7
        # (a short dilation or stenosis), centred it stays the direction of no spread
        f_sum = per_query_sum(f * seg_len[:, None])
        cov = (per_query_sum(f[:, :, None] * f[:, None, :] * seg_len[:, None, None])
               - f_sum[:, :, None] * f_sum[:, None, :] / np.maximum(length, 1e-300)[:, None, None])
        cov[~valid] = np.eye(3)
        _, vec = np.linalg.eigh(cov)
        new_n = vec[:, :, 0]
        new_n *= np.sign(np.einsum("ij,ij->i", new_n, normals) + 1e-300)[:, None]
        new_n = np.where(valid[:, None], new_n, normals)
        # ROSA position: argmin sum w |(I - n n^T)(c - x)|^2 over the facets' normal lines (eq. 3)
        proj = (np.eye(3)[None] - f[:, :, None] * f[:, None, :]) * seg_len[:, None, None]
        lhs = per_query_sum(proj)
        rhs = per_query_sum(np.einsum("mij,mj->mi", proj, mid[sel]))
        lhs[~valid] = np.eye(3)
        rosa_point = np.linalg.solve(lhs, rhs[:, :, None])[:, :, 0]
        rosa_point[~valid] = np.nan
        # Largest circle about the centroid inside the contour: distance to the nearest segment.
        # About the radius on a round section; much less on the figure-8 section cut across two
        # daughters before they part (the centroid then sits in the waist).
        ca = centroid[q_sel]
        ab = pb[sel] - pa[sel]
        t = np.clip(np.einsum("ij,ij->i", ca - pa[sel], ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
        gap = np.linalg.norm(pa[sel] + t[:, None] * ab - ca, axis=1)
        inscribed = per_query_min(gap)
        out.inscribed = np.where(valid, inscribed, 0.0)
        # Lobes: a figure-8 section (two daughters before they part) has larger inscribed
        # circles off its centre, along its long axis; an ellipse has its largest at the centre.
        w = seg_len[:, None] * (mid[sel] - ca)
        spread = per_query_sum(w[:, :, None] * (mid[sel] - ca)[:, None, :])
        spread[~valid] = np.eye(3)
        spread_val, spread_vec = np.linalg.eigh(spread)
        long_axis = spread_vec[:, :, 2]
        # in-plane elongation of the contour (1 on a circle; grows as a junction's section forms two lobes)
        out.aspect = np.where(valid, np.sqrt(np.maximum(spread_val[:, 2], 0) / np.maximum(spread_val[:, 1], 1e-300)), 0.0)
        radius_q = np.sqrt(np.abs(a_q) / np.pi)
        best = np.zeros(n_q)
        pa_sel = pa[sel]
        ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
        axis_step = radius_q[q_sel][:, None] * long_axis[q_sel]
        for t in (-0.6, -0.4, -0.2, 0.2, 0.4, 0.6):
            probe = ca + t * axis_step
            tt = np.clip(np.einsum("ij,ij->i", probe - pa_sel, ab) / ab2, 0, 1)
            gap_t = per_query_min(np.linalg.norm(pa_sel + tt[:, None] * ab - probe, axis=1))
            best = np.maximum(best, np.where(valid, gap_t, 0.0))
        out.lobe_ratio = np.where(valid, best / np.maximum(out.inscribed, 1e-300), 0.0)
        out.centroid = centroid
        out.radius = np.sqrt(np.abs(a_q) / np.pi)
        out.mean_distance = mean_distance
        out.normal = new_n
        out.rosa_point = rosa_point
        out.valid = valid
        return out


def refine(cutter: SectionCutter, centres, normals, radius_guess, iterations: int = 3,
           tolerance: float = 1e-3, fixed_normal: bool = False) -> Sections:
    """Iterate cut -> centroid, ROSA normal; the section converges to one perpendicular to the axis.

    Parameters
    ----------
    cutter : the surface's :class:`SectionCutter`.
    centres, normals : (Q, 3) starting points (mm) and plane normals.
    radius_guess : (Q,) radius estimate, mm (contours are searched within 2.5 of it).
    iterations : number of updates of the centre and the plane.
    tolerance : a section whose update moves its centre and radius by less than this
        fraction of its radius, and tilts its plane by less than this many radians,
        has converged: it is not cut again (its last cut is the final one).
    fixed_normal : keep the planes' normals (only the centre moves to the section centroid);
        the returned ``normal`` is then the given one.

    Returns
    -------
    Sections at the converged planes.
    """
    c = np.asarray(centres, float).copy()
    n = np.asarray(normals, float).copy()
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r = np.asarray(radius_guess, float).copy()
    result = cutter.cut(c, n, 2.5 * r)
    for _ in range(iterations):
        moved = result.valid
        new_c = np.where(moved[:, None], result.centroid, c)
        new_n = n if fixed_normal else np.where(moved[:, None], result.normal, n)
        new_r = np.where(moved, result.radius, r)
        scale = np.maximum(new_r, 1e-300)
        active = moved & ((np.linalg.norm(new_c - c, axis=1) > tolerance * scale)
                          | (np.abs(new_r - r) > tolerance * scale)
                          | (np.abs(np.einsum("ij,ij->i", new_n, n)) < np.cos(tolerance)))
        c, n, r = new_c, new_n, new_r
        if not active.any():
            break
        again = cutter.cut(c[active], n[active], 2.5 * r[active])
        for name in ("centroid", "radius", "mean_distance", "normal", "rosa_point", "valid", "inscribed",
                     "lobe_ratio", "aspect"):
            getattr(result, name)[active] = getattr(again, name)
    if fixed_normal:
        result.normal = n
    return result
