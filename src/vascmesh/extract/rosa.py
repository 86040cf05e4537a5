"""Centerline extraction from a lumen surface: ROSA sections on a geodesic Reeb skeleton.

Pipeline (``rosa``):

1. pre-processing (:mod:`vascmesh.extract.preprocess`, Shi, Guo et al.);
2. skeleton connection (:mod:`vascmesh.extract.skeleton`): Reeb graph of the
   geodesic distance from the inlet end, one tree by construction.  Levels every
   two median edges; where that exceeds 1.5 x the smallest radius (of the open
   rims; closed surfaces: of the smallest skeleton loops) the surface is subdivided
   for the skeleton (flat, so unchanged) until there are 1.5 levels per smallest
   radius: on a coarse surface (edges as long as the branches' radii) two outlet
   rims otherwise share a band and a false furcation joins two vessels;
3. every open boundary loop gets exactly one end of the skeleton, which is never
   pruned (an open end is ground truth that a vessel ends there, however short
   the branch); other spurs shorter than 2 radii are pruned; the inlet is the
   largest open end (closed surfaces: the end of largest radius; or the end
   nearest ``inlet``);
4. every branch is resampled every ``spacing`` local radii (the skeleton's loop
   radius, median-filtered, within [0.5, 1] x the branch's median) and each sample
   is moved by ROSA iterations on its cutting plane (:mod:`vascmesh.extract.sections`):
   plane normal = smallest-variance direction of the cut's surface normals,
   position = the section centroid; radius = area-equivalent radius of the cut
   (unbiased by how the mesh spreads its vertices around the ring).  A cut that
   finds no closed section is retried from the plane of the open rim it is near, or
   of the nearest closed section of its branch;
5. a section is trusted as a tube section when its contour is closed, round
   (area radius ~ mean distance), has no lobes (largest inscribed circle at its
   centre: a figure-8 across two daughters has them off-centre, where VMTK's
   inscribed-sphere ridge has already split), its inscribed circle fills it
   (>= 0.75 of the area radius) and the PCA linearity psi of the Laplacian-
   smoothed centres is >= 0.4 (Tagliasacchi's joint test; with one point per
   section it rarely fires: the shape tests do most of the work).  The continuity
   walk (:mod:`vascmesh.extract.walk`) keeps the trusted sections that continue
   each branch's longest continuous run through stenoses and dilations (up to 1.6 x
   in radius per sample), skipping up to two samples but never a lobed, unfilled
   one; skipped samples are cut again with planes interpolated between their
   neighbours; a parent branch's trailing sections wider than 1.4 x its median (an
   aneurysm sac over the junction) are left to the junction;
6. each furcation is placed where the upstream branch's last kept section is (the
   ridge split) when the cuts beyond it show two lobes forming, refined to the
   least-squares point of the incident branches' axis lines (from their round
   sections) when that lies within 0.5 r of it; otherwise (an aneurysm or a bulge
   at the junction took the trunk's last sections) at that point of the converging
   axes when it lies further down the trunk's own axis.  Closed ends lie 0.1 r
   inside the cap, where the last section's axis leaves it;
7. the kept centres of each branch are smoothed by 1-D quadratic MLS (width 1 r;
   a quadratic does not pull bends inwards as Laplacian smoothing does), radii are
   the sections' own; finally no edge leaves the lumen: edges that come within
   0.02 r of the wall (checked against the exact wall distance) are bent inside it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy.sparse import csgraph
from scipy import sparse
from scipy.spatial import cKDTree

from vascmesh.errors import ExtractionError
from vascmesh.network import Network


def _as_surface(surface, units):
    from vascmesh.io.surface import Surface, read_surface

    if isinstance(surface, Surface):
        return surface
    return read_surface(Path(surface), units=units)


def _undirected_paths(n, edges):
    """Adjacency lists of a small undirected graph (skeleton nodes, not surface vertices)."""
    adj = [[] for _ in range(n)]
    for a, b in edges.tolist():
        adj[a].append(b)
        adj[b].append(a)
    return adj


def _chains(adj, keep):
    """Split a tree into chains between nodes of degree != 2: list of node paths."""
    deg = np.array([len(a) for a in adj])
    chains, seen = [], set()
    for start in np.flatnonzero((deg != 2) & keep).tolist():
        for nb in adj[start]:
            if (start, nb) in seen:
                continue
            path = [start, nb]
            while deg[path[-1]] == 2:
                a, b = adj[path[-1]]
                path.append(a if a != path[-2] else b)
            seen.add((path[-1], path[-2]))
            seen.add((start, nb))
            chains.append(path)
    return chains


def _polyline_resample(xyz, r, spacing_r):
    """Points along a polyline every ``spacing_r`` local radii (arc-length interpolation)."""
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return xyz[:1], r[:1]
    # steps of ``spacing_r`` local radii, u(s) = int ds / (spacing_r r(s)) counting the steps; the
    # local radius is the skeleton's loop radius, median-filtered over 4 median radii of arc (single
    # loops near a junction or an oblique end are noisy) and kept within [0.5, 1] x the branch's
    # median (never coarser than the median: the loops of a junction band enclose two vessels)
    med = max(float(np.median(r)), 1e-6)
    window = np.abs(s[:, None] - s[None, :]) <= 2.0 * med
    local = np.array([np.median(r[w]) for w in window]) if s.size <= 2000 else np.full(s.size, med)
    rr = np.clip(local, 0.5 * med, med)
    u = np.concatenate([[0.0], np.cumsum(seg * 0.5 * (1 / rr[1:] + 1 / rr[:-1]))]) / spacing_r
    k = max(int(np.ceil(u[-1])), 1)
    t = np.interp(np.linspace(0, u[-1], k + 1), u, s)
    out = np.stack([np.interp(t, s, xyz[:, j]) for j in range(3)], 1)
    return out, np.interp(t, s, r)


def _tangents(xyz):
    t = np.gradient(xyz, axis=0) if xyz.shape[0] > 1 else np.array([[0, 0, 1.0]])
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)


def _closest_point_to_lines(points, directions, prior, weight):
    """Least-squares point nearest to lines (point, unit direction), pulled towards ``prior``.

    Solves (sum P_i + w I) c = sum P_i p_i + w prior with P_i = I - d_i d_i^T; the
    prior term (the Reeb junction band, ``w`` ~ 1 / r^2) keeps the point in place
    along the directions the lines leave undetermined (branches at a small angle).
    """
    proj = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    return np.linalg.solve(proj.sum(0) + weight * np.eye(3), np.einsum("mij,mj->i", proj, points) + weight * prior)


def rosa(surface, seed: int = 0, inlet=None, units: str = "mm", spacing: float = 0.5,
         spur_radii: float = 2.0, linearity_threshold: float = 0.4, fill_min: float = 0.75,
         lobe_max: float = 1.03,
         report: dict | None = None) -> Network:
    """Extract the centerline network of a vessel surface.

    Parameters
    ----------
    surface : a :class:`vascmesh.io.surface.Surface` or a path to a surface file.
    seed : seed of the only random choice (the start vertex used to find an end of
        a closed surface); the result is deterministic for a given seed.
    inlet : optional (3,) point in mm; the end nearest to it becomes the inlet.
    units : units of the file when ``surface`` is a path.
    spacing : distance between centerline points, in local radii.
    spur_radii : terminal branches shorter than this many radii are removed (not those
        ending at an open boundary loop).
    report : optional dict, filled with the pre-processing report, timings, the level spacing,
        ``subdivisions_for_the_skeleton`` (coarse surfaces), ``furcations_placed_by`` (counts of
        ridge split / ridge split and axes / converging axes / skeleton) and
        ``points_added_to_keep_inside`` (chords bent inside the lumen).

    Returns
    -------
    Network, in mm, one tree, edges from the inlet towards the outlets.

    Raises
    ------
    ReadError : the file cannot be read.
    ExtractionError : the surface is not a usable vessel surface (too small,
        non-manifold, holes in the wall, no tube found).
    """
    from vascmesh.extract.preprocess import preprocess
    from vascmesh.extract.curves import laplacian_smooth, linearity
    from vascmesh.extract.sections import SectionCutter, refine
    from vascmesh.extract.skeleton import geodesic_distance, reeb_skeleton
    from vascmesh.extract.walk import follow_branch, gap_planes

    t0 = time.perf_counter()
    surf = _as_surface(surface, units)
    where = surf.path or "<surface>"
    prep = preprocess(surf)
    rng = np.random.default_rng(seed)
    pts = prep.points
    inlet_xyz = None if inlet is None else np.asarray(inlet, float).reshape(3)

    loops = prep.boundary_loops
    loop_centre = np.array([_loop_centroid(pts[lp]) for lp in loops]).reshape(-1, 3)
    loop_radius = np.array([np.sqrt(_loop_area(pts[lp]) / np.pi) for lp in loops])
    if loops:
        if inlet_xyz is not None:
            k = int(np.argmin(np.linalg.norm(loop_centre - inlet_xyz, axis=1)))
        else:
            k = int(np.argmax(loop_radius))
        sources = loops[k]
    else:
        start = int(rng.integers(pts.shape[0])) if inlet_xyz is None else int(
            np.argmin(np.linalg.norm(pts - inlet_xyz, axis=1)))
        g0 = geodesic_distance(pts, prep.edges, [start])
        sources = [start] if inlet_xyz is not None else [int(np.argmax(np.where(np.isfinite(g0), g0, -1)))]
    g = geodesic_distance(pts, prep.edges, sources)
    if not np.isfinite(g).all():
        raise ExtractionError(f"{where}: the surface is not connected")
    edge_len = np.linalg.norm(pts[prep.edges[:, 1]] - pts[prep.edges[:, 0]], axis=1)
    h = max(2.0 * float(np.median(edge_len)), 0.004 * prep.diagonal_mm)
    sk = reeb_skeleton(pts, prep.faces, prep.edges, g, h)
    # Level spacing from the vessels' radii: on a coarse surface (edges as long as the small
    # branches' radius) two levels per edge put a whole short branch, or two outlet rims, in
    # one band.  The surface is then subdivided (flat, so unchanged) until the levels are
    # _LEVELS_PER_RADIUS per smallest radius (that of the smallest open rim; closed: of the
    # 5 % smallest skeleton loops); sections are still cut on the original surface.
    if loops:
        r_small = float(loop_radius.min())
    else:
        r_small = float(np.percentile(sk.radii[:sk.n_loops], 5)) if sk.n_loops else np.inf
    n_subdivide = 0
    if h > _REFINE_ABOVE * r_small:
        while (2.0 * float(np.median(edge_len)) / 2 ** n_subdivide > r_small / _LEVELS_PER_RADIUS
               and n_subdivide < 3 and prep.faces.shape[0] * 4 ** (n_subdivide + 1) <= _REFINE_MAX_FACES):
            n_subdivide += 1
    if n_subdivide:
        from vascmesh.extract.preprocess import subdivide

        fine_pts, fine_faces, fine_edges = pts, prep.faces, prep.edges
        for _ in range(n_subdivide):
            fine_pts, fine_faces, fine_edges = subdivide(fine_pts, fine_faces, fine_edges)
        g_fine = geodesic_distance(fine_pts, fine_edges, sources)
        h = max(h / 2 ** n_subdivide, 0.004 * prep.diagonal_mm)
        sk = reeb_skeleton(fine_pts, fine_faces, fine_edges, g_fine, h)
        sk.vertex_node = sk.vertex_node[:pts.shape[0]]  # the original vertices keep their ids
    if sk.n_loops < 3:
        raise ExtractionError(f"{where}: no tube found (the surface has {sk.n_loops} iso-contours); "
                              "is it a vessel surface?")

    # --- skeleton tree: loops, ends and junctions; pass-through bands contracted
    n_nodes = sk.positions.shape[0]
    adj = _undirected_paths(n_nodes, sk.edges)
    deg = np.array([len(a) for a in adj])
    is_pass = (sk.kind == 3) & (deg == 2)
    edges = [tuple(adj[b]) for b in np.flatnonzero(is_pass).tolist()]
    edges += [(a, b) for a, b in sk.edges.tolist() if not (is_pass[a] or is_pass[b])]
    edges = np.array(edges, dtype=np.int64).reshape(-1, 2)
    positions = sk.positions.copy()
    radii = sk.radii.copy()
    adj = _undirected_paths(n_nodes, edges)
    keep = ~is_pass & (np.array([len(a) for a in adj]) > 0)
    adj, positions, radii, keep, open_end, extra_end = _attach_open_ends(
        adj, positions, radii, keep, sk.vertex_node, is_pass, _undirected_paths(n_nodes, sk.edges),
        loops, loop_centre, loop_radius)
    n_nodes = len(adj)
    # radius of bands (ends, junctions): that of the nearest loop
    for b in np.flatnonzero(keep & (radii == 0)).tolist():
        radii[b] = max((radii[x] for x in adj[b]), default=h)

    adj = _prune_spurs(adj, positions, radii, keep, spur_radii, protected=open_end, forced=extra_end)
    chains = _chains(adj, keep)
    if not chains:
        raise ExtractionError(f"{where}: no centerline found")

    # --- resample each chain and move every sample with ROSA section iterations
    cutter = SectionCutter(prep)
    samples, owner = [], []
    for c, path in enumerate(chains):
        xyz, r = _polyline_resample(positions[path], np.maximum(radii[path], 1e-6), spacing)
        samples.append((xyz, r))
        owner.append(np.full(xyz.shape[0], c))
    all_xyz = np.concatenate([s[0] for s in samples])
    all_r = np.concatenate([s[1] for s in samples])
    all_t = np.concatenate([_tangents(s[0]) for s in samples])
    owner = np.concatenate(owner)
    sec = refine(cutter, all_xyz, all_t, all_r)
    _retry_failed_cuts(cutter, sec, all_xyz, all_t, all_r, owner, chains, positions, open_end, pts, loops,
                       loop_centre, loop_radius)
    # --- which sections are trustworthy: a branch's tube section, not a joint or an end zone
    valid = sec.valid
    centre = np.where(valid[:, None], np.nan_to_num(sec.centroid), all_xyz)
    round_ = valid & (sec.mean_distance > 0) & (np.abs(sec.radius / np.maximum(sec.mean_distance, 1e-300) - 1) < 0.08)
    stay = valid & (np.linalg.norm(centre - all_xyz, axis=1) < 0.75 * all_r)
    # in-plane inscribed / area-equivalent radius: ~1 on a round section, lower on the
    # figure-8 section that cuts two daughters before they part (VMTK's ridge has split there)
    fill = sec.inscribed / np.maximum(sec.radius, 1e-300)
    psi = np.ones(all_xyz.shape[0])
    if valid.sum() >= 3:
        # Laplacian smoothing, then PCA linearity of the neighbourhood (Tagliasacchi et al. 2009)
        cloud = laplacian_smooth(centre[valid], sec.radius[valid])
        psi[valid] = linearity(cloud, 2.0 * sec.radius[valid])
    lobes = sec.lobe_ratio >= lobe_max
    trusted = round_ & stay & ~lobes & (fill >= fill_min) & (psi >= linearity_threshold)
    barrier = valid & lobes & (fill < fill_min)
    branch = [follow_branch(np.flatnonzero(owner == c)[1:-1], trusted, centre, sec.normal, sec.radius, barrier)
              for c in range(len(chains))]
    # gaps inside a branch (sections skipped by the walk: a bulge ROSA could not orient, a mesh
    # defect): cut again with planes interpolated between the kept sections on either side
    gap = [gap_planes(np.flatnonzero(owner == c)[1:-1], branch[c].kept, centre, sec.normal, sec.radius)
           for c in range(len(chains))]
    gap_ids = np.concatenate([g[0] for g in gap])
    if gap_ids.size:
        again = refine(cutter, np.concatenate([g[1] for g in gap]), np.concatenate([g[2] for g in gap]),
                       np.concatenate([g[3] for g in gap]), iterations=2, fixed_normal=True)
        guess = np.concatenate([g[1] for g in gap])
        guess_r = np.concatenate([g[3] for g in gap])
        ok = (again.valid & (np.abs(again.radius / np.maximum(again.mean_distance, 1e-300) - 1) < 0.08)
              & (again.inscribed >= fill_min * again.radius) & (again.lobe_ratio < lobe_max)
              & (np.linalg.norm(np.nan_to_num(again.centroid) - guess, axis=1) < 0.5 * guess_r))
        for name in ("centroid", "radius", "mean_distance", "normal", "rosa_point", "valid", "inscribed",
                     "lobe_ratio", "aspect"):
            getattr(sec, name)[gap_ids[ok]] = getattr(again, name)[ok]
        centre[gap_ids[ok]] = again.centroid[ok]
        trusted[gap_ids[ok]] = True
        recut = set(gap_ids[ok].tolist())
        for c in range(len(chains)):
            branch[c].kept = sorted(branch[c].kept + [j for j in branch[c].gaps if j in recut])
    chain_trusted = [b.kept for b in branch]
    radius_from_cut = open_end.copy()

    # --- root (inlet end) of the skeleton tree, and each node's hop count from it
    deg = np.array([len(x) for x in adj])
    end_nodes = np.flatnonzero(keep & (deg == 1))

    def end_radius(node):
        for c, path in enumerate(chains):
            if node in (path[0], path[-1]) and chain_trusted[c]:
                j = chain_trusted[c][-1] if path[-1] == node else chain_trusted[c][0]
                return float(sec.radius[j])
        return float(radii[node])

    if inlet_xyz is not None:
        root_node = int(end_nodes[np.argmin(np.linalg.norm(positions[end_nodes] - inlet_xyz, axis=1))])
    elif loops and prep.report.get("open_ends_in_file", 0):
        big = loop_centre[int(np.argmax(loop_radius))]
        root_node = int(end_nodes[np.argmin(np.linalg.norm(positions[end_nodes] - big, axis=1))])
    else:
        root_node = int(end_nodes[np.argmax([end_radius(e) for e in end_nodes.tolist()])])
    rows = [a for a, nb in enumerate(adj) for _ in nb]
    cols = [b for nb in adj for b in nb]
    hops = csgraph.shortest_path(sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_nodes, n_nodes)),
                                 unweighted=True, indices=root_node)

    # --- furcations at the junction centre.  Where the upstream branch's sections stop being
    # tube sections because two lobes form (lobed, elongated or unfilled sections beyond its last
    # kept one), its ridge of inscribed-sphere centres splits (the sphere starts touching the
    # crotch): the furcation is its last kept section centre, refined towards the point where
    # the branches' axes converge when the two agree.  Where the trunk's sections stop for
    # another reason (an aneurysm or a bulge at the junction: the cuts beyond are open, huge or
    # round), the last kept section says nothing about the junction: the furcation is where
    # the branches' axes converge.
    # A bulge at the downstream end of a junction's parent branch (an aneurysm sac over the
    # junction) belongs to the junction, not to the vessel: a dilation inside a branch is followed
    # by the vessel again, this one is not.  Its trailing sections wider than _END_BULGE x the
    # branch's median are dropped.  (A daughter may start with a bulge of its own: the carotid
    # bulb at the origin of the internal carotid.)
    for c, path in enumerate(chains):
        ids = chain_trusted[c]
        if len(ids) < 3:
            continue
        wide = sec.radius[ids] > _END_BULGE * np.median(sec.radius[ids])
        lo, hi = 0, len(ids)
        if deg[path[-1]] >= 3 and hops[path[-2]] < hops[path[-1]]:
            while hi > lo + 1 and wide[hi - 1]:
                hi -= 1
        if deg[path[0]] >= 3 and hops[path[1]] < hops[path[0]]:
            while lo < hi - 1 and wide[lo]:
                lo += 1
        chain_trusted[c] = ids[lo:hi]
    chain_samples = [np.flatnonzero(owner == c) for c in range(len(chains))]
    placement = {"ridge split": 0, "ridge split and axes": 0, "converging axes": 0, "skeleton": 0}
    for node in np.flatnonzero(keep & (deg >= 3)).tolist():
        split = False
        ridge = False
        trunk_axis = None
        for c, path in enumerate(chains):
            if node not in (path[0], path[-1]) or not chain_trusted[c]:
                continue
            towards = path[-1] == node
            neighbour = path[-2] if towards else path[1]
            if not hops[neighbour] < hops[node]:
                continue
            j = chain_trusted[c][-1] if towards else chain_trusted[c][0]
            ids = chain_samples[c]
            beyond = ids[ids > j][:2] if towards else ids[ids < j][::-1][:2]
            split = bool(np.any(sec.valid[beyond] & ((sec.lobe_ratio[beyond] >= lobe_max) | (fill[beyond] < fill_min)
                                                     | (sec.aspect[beyond] > _SPLIT_ASPECT))))
            if np.linalg.norm(centre[j] - positions[node]) < 4.0 * max(radii[node], sec.radius[j]):
                trunk_axis = sec.normal[j] * np.sign(sec.normal[j] @ (positions[node] - centre[j]) + 1e-300)
                positions[node] = centre[j]
                radii[node] = sec.radius[j]
                radius_from_cut[node] = True
                chain_trusted[c].remove(j)
                ridge = True
            else:
                split = False
            break
        # closest point to the incident branches' axis lines, each from its three round kept
        # sections nearest the junction (an elongated section near a junction, e.g. in a carotid
        # bulb, is cut obliquely and its normal is not the vessel's axis)
        p_list, d_list = [], []
        for c, path in enumerate(chains):
            ids = np.asarray(chain_trusted[c], dtype=np.int64)
            if ids.size < 2 or node not in (path[0], path[-1]):
                continue
            round_ids = ids[sec.aspect[ids] <= _LINE_ASPECT]
            if round_ids.size >= 2:
                ids = round_ids
            end = ids[-3:] if path[-1] == node else ids[:3]
            p_list.append(centre[end].mean(0))
            d_list.append(sec.normal[end].mean(0))
        if len(p_list) >= 2:
            d = np.array(d_list)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            guess = _closest_point_to_lines(np.array(p_list), d, positions[node], 1.0 / radii[node] ** 2)
            move = guess - positions[node]
            if trunk_axis is not None and not split:
                # no ridge split seen: the junction lies further down the trunk's own axis (the
                # trunk's last sections were lost to the bulge there), not beside it
                along = float(move @ trunk_axis)
                beside = float(np.linalg.norm(move - along * trunk_axis))
                further = -_LINE_AGREE <= along / radii[node] <= 3.0 and beside <= _LINE_AGREE * radii[node]
            else:
                further = trunk_axis is None and np.linalg.norm(move) < 3.0 * radii[node]
            if further or np.linalg.norm(move) < _LINE_AGREE * radii[node]:
                positions[node] = guess
                placement["ridge split and axes" if split else "converging axes"] += 1
                continue
        placement["ridge split" if ridge else "skeleton"] += 1
    for node in np.flatnonzero(keep & (deg == 1) & ~open_end).tolist():
        # Closed end: the band centroid lies on the cap but off the axis; the end point is
        # where the axis of the last good section leaves the surface (the cap's axial extremity).
        for c, path in enumerate(chains):
            ids = chain_trusted[c]
            if not ids or node not in (path[0], path[-1]):
                continue
            j = ids[-1] if path[-1] == node else ids[0]
            c0, n, rr = centre[j], sec.normal[j], sec.radius[j]
            n = n if np.dot(positions[node] - c0, n) >= 0 else -n
            hit = _ray_hit(pts, prep.faces, c0, n)
            if np.isfinite(hit) and hit < 4 * rr + np.linalg.norm(positions[node] - c0):
                # just inside the cap (the wall itself is no lumen point)
                positions[node] = c0 + max(hit - _CAP_INSET * rr, 0.5 * hit) * n
                radii[node] = rr
                radius_from_cut[node] = True
            break

    # --- assemble: key nodes (ends, furcations) + trustworthy sections of each chain
    out_xyz, out_r, out_edges = [], [], []
    node_index = {}

    def key_point(node):
        if node not in node_index:
            node_index[node] = len(out_xyz)
            out_xyz.append(positions[node].copy())
            out_r.append(float(radii[node]))
        return node_index[node]

    for c, path in enumerate(chains):
        ids = chain_trusted[c]
        xyz, r = _mls_branch(positions[path[0]], centre[ids], positions[path[-1]], sec.radius[ids], spacing)
        prev = key_point(path[0])
        for j in range(xyz.shape[0]):
            out_xyz.append(xyz[j])
            out_r.append(float(r[j]))
            cur = len(out_xyz) - 1
            out_edges.append((prev, cur))
            prev = cur
        out_edges.append((prev, key_point(path[-1])))
    out_xyz = np.array(out_xyz)
    out_r = np.array(out_r)
    for node, i in node_index.items():
        out_xyz[i] = positions[node]
    out_edges = np.array(out_edges, dtype=np.int64)
    # radii of key points never cut (open ends keep their ring's): from the nearest section point
    key_ids = np.array([i for node, i in node_index.items() if not radius_from_cut[node]], dtype=np.int64)
    others = np.setdiff1d(np.arange(out_xyz.shape[0]), np.array(list(node_index.values())))
    if key_ids.size and others.size:
        _, nn = cKDTree(out_xyz[others]).query(out_xyz[key_ids])
        out_r[key_ids] = out_r[others[nn]]

    out_xyz, out_r, out_edges, bridged = _keep_inside(out_xyz, out_r, out_edges, prep)

    # --- orient from the inlet
    root = node_index[root_node]
    n_out = out_xyz.shape[0]
    graph = sparse.coo_matrix((np.ones(out_edges.shape[0]), (out_edges[:, 0], out_edges[:, 1])), shape=(n_out, n_out))
    order, pred = csgraph.breadth_first_order(graph, root, directed=False, return_predecessors=True)
    child = order[1:]
    directed = np.stack([pred[child], child], 1)
    net = Network(out_xyz[order], out_r[order], np.argsort(order)[directed], source=str(where))
    seconds = time.perf_counter() - t0
    if report is not None:
        report.update(prep.report)
        report["seconds"] = seconds
        report["level_spacing_mm"] = h
        report["subdivisions_for_the_skeleton"] = n_subdivide
        report["furcations_placed_by"] = placement
        report["points_added_to_keep_inside"] = bridged
        report["sections"] = int(all_xyz.shape[0])
        report["sections_in_joints_or_ends"] = int(all_xyz.shape[0] - sum(len(x) for x in chain_trusted))
        report["sections_psi_below_threshold"] = int((valid & (psi < linearity_threshold)).sum())
    warnings = tuple(surf.warnings) + tuple(prep.warnings)
    return net.with_warnings(*warnings) if warnings else net


_END_BULGE = 1.4  # x the branch's median radius: wider kept sections at a parent's junction end are the junction's
_CAP_INSET = 0.1  # radii: a closed end's point lies this far inside its cap
_REFINE_ABOVE = 1.5  # level spacing / smallest radius above which the surface is subdivided (cerebral: 1.3)
_LEVELS_PER_RADIUS = 1.5  # levels per smallest radius on a subdivided surface
_REFINE_MAX_FACES = 2_000_000
_LINE_AGREE = 0.5  # radii; measured: Y bifurcation furcation 0.17 r -> 0.04 r from the true one
_SPLIT_ASPECT = 1.3  # a section this elongated just beyond the trunk's last kept one: two lobes are forming
_LINE_ASPECT = 1.15  # sections rounder than this give a branch's axis line at a junction


def _retry_failed_cuts(cutter, sec, xyz, tangent, radius, owner, chains, positions, open_end, points, loops,
                       loop_centre, loop_radius):
    """Cut again, with a better plane, the samples whose first cut found no closed section (in place).

    A cut fails when its plane, tilted by a poor skeleton tangent, crosses an open rim or a
    neighbouring vessel within reach.  On a short branch (a few radii between a junction and its
    rim: arch branches, coarse trees) every sample is near one or the other, and the whole branch
    would be lost.  Near an open rim (within 3 of its radii) the rim's own plane is the vessel's
    section; elsewhere the plane of the nearest closed section of the same chain is.  The retried
    samples run the ROSA iterations from that plane; a retry that finds a closed section replaces
    the failed one.
    """
    from vascmesh.extract.sections import refine

    failed = ~sec.valid
    if not failed.any():
        return
    normal = np.full(xyz.shape, np.nan)
    for c, path in enumerate(chains):
        ids = np.flatnonzero(owner == c)
        for node in (path[0], path[-1]):
            if not open_end[node] or not loops:
                continue
            k = int(np.argmin(np.linalg.norm(loop_centre - positions[node], axis=1)))
            ring = points[loops[k]]
            rim_n = np.linalg.svd(ring - ring.mean(axis=0), full_matrices=False)[2][2]
            near = ids[failed[ids] & (np.linalg.norm(xyz[ids] - loop_centre[k], axis=1) < 3.0 * loop_radius[k])]
            signs = np.sign(tangent[near] @ rim_n + 1e-300)
            normal[near] = np.where(np.isnan(normal[near]), signs[:, None] * rim_n, normal[near])
        ok = ids[sec.valid[ids]]
        todo = ids[failed[ids] & np.isnan(normal[ids, 0])]
        if ok.size and todo.size:
            nearest = ok[np.argmin(np.abs(todo[:, None] - ok[None, :]), axis=1)]
            n = sec.normal[nearest]
            normal[todo] = n * np.sign(np.einsum("ij,ij->i", n, tangent[todo]) + 1e-300)[:, None]
    retry = np.flatnonzero(failed & ~np.isnan(normal[:, 0]))
    if retry.size == 0:
        return
    again = refine(cutter, xyz[retry], normal[retry], radius[retry])
    better = again.valid
    for name in ("centroid", "radius", "mean_distance", "normal", "rosa_point", "valid", "inscribed", "lobe_ratio",
                 "aspect"):
        getattr(sec, name)[retry[better]] = getattr(again, name)[better]


def _keep_inside(xyz, radius, edges, prep, step_r=0.25, clearance_r=0.25, trigger_r=0.02, rounds=6):
    """No straight chord of the centerline leaves the lumen: bend those that do inside it.

    Every edge not covered by the wall-distance balls of its two ends is sampled every ``step_r``
    radii and the samples' signed distances to the wall (:class:`vascmesh.io.radius.WallDistance`,
    negative inside the outward prepared surface) are evaluated in one call.  An edge with a
    sample outside the lumen or closer to the wall than ``trigger_r`` radii is split at its worst
    sample, moved along the distance gradient (central differences) until it lies ``clearance_r``
    radii inside: the chord bent inwards, towards the medial axis, by as few points as it takes
    (the two halves are checked again in the next of ``rounds`` passes).

    Returns the new points, radii (interpolated along the edge), edges and the number of points added.
    """
    from vascmesh.io.radius import WallDistance

    wall = WallDistance(prep.points, prep.faces)
    added = 0
    for _ in range(rounds):
        a, b = xyz[edges[:, 0]], xyz[edges[:, 1]]
        r_edge = 0.5 * (radius[edges[:, 0]] + radius[edges[:, 1]])
        # the ball of radius |d| about a point inside lies inside the lumen: an edge whose end
        # balls cover it (|d_a| + |d_b| >= its length, both inside) needs no samples
        d_end = wall(xyz)
        length = np.linalg.norm(b - a, axis=1)
        covered = (d_end[edges[:, 0]] < 0) & (d_end[edges[:, 1]] < 0) & (
            -(d_end[edges[:, 0]] + d_end[edges[:, 1]]) >= length + 2 * trigger_r * r_edge)
        n = np.where(covered, 1, np.maximum(np.ceil(length / (step_r * np.maximum(r_edge, 1e-300))), 2)).astype(int)
        e = np.repeat(np.arange(edges.shape[0]), n - 1)
        t = (np.arange(e.shape[0]) - np.repeat(np.cumsum(n - 1) - (n - 1), n - 1) + 1) / n[e]
        sample = a[e] + t[:, None] * (b - a)[e]
        sample_r = radius[edges[e, 0]] * (1 - t) + radius[edges[e, 1]] * t
        depth = wall(sample) / sample_r  # > 0: outside
        bad = depth > -trigger_r
        if not bad.any():
            break
        # the worst sample of each bad edge
        order = np.lexsort((-depth[bad], e[bad]))
        cand = np.flatnonzero(bad)[order]
        worst = cand[np.concatenate([[True], e[cand][1:] != e[cand][:-1]])]
        p, pr, pe = sample[worst], sample_r[worst], e[worst]
        for _ in range(6):
            h = 0.05 * pr[:, None]
            probes = np.concatenate([p] + [p + sgn * h * np.eye(3)[k] for k in range(3) for sgn in (1, -1)])
            dist = wall(probes).reshape(7, -1)
            grad = np.stack([(dist[1 + 2 * k] - dist[2 + 2 * k]) / (2 * h[:, 0]) for k in range(3)], 1)
            grad /= np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-300)
            push = np.maximum(dist[0] + clearance_r * pr, 0.0)
            if not (push > 1e-3 * pr).any():
                break
            p = p - push[:, None] * grad
        new_ids = xyz.shape[0] + np.arange(p.shape[0])
        xyz = np.concatenate([xyz, p])
        radius = np.concatenate([radius, pr])
        keep = np.ones(edges.shape[0], dtype=bool)
        keep[pe] = False
        edges = np.concatenate([edges[keep], np.stack([edges[pe, 0], new_ids], 1), np.stack([new_ids, edges[pe, 1]], 1)])
        added += int(p.shape[0])
    return xyz, radius, edges, added


def _mls_branch(start, centres, end, radius, spacing, bandwidth_r=1.0):
    """Interior points of one branch after 1-D MLS smoothing of the centres (quadratic, Gaussian width 1 r).

    The trustworthy section centres are already about ``spacing`` radii apart, so the
    MLS step of Shi, Guo et al. only smooths here (it does not need to thin); the key
    points ``start`` and ``end`` anchor the arc length but are not moved.  The radii are the
    sections' own (area-equivalent, already smooth): a 1 r smoothing flattened a short 70 %
    stenosis' throat radius by 10 % and a dilation's peak by 15 %.
    """
    from vascmesh.extract.curves import mls_resample

    if centres.shape[0] < 3:
        return centres, radius
    xyz = np.concatenate([start[None], centres, end[None]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])[1:-1]
    return mls_resample(s, centres, s, bandwidth_r * radius), radius


def _ray_hit(points, faces, origin, direction):
    """Distance along the ray to the nearest triangle it crosses (Moller-Trumbore, all faces at once)."""
    v0 = points[faces[:, 0]]
    e1 = points[faces[:, 1]] - v0
    e2 = points[faces[:, 2]] - v0
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - v0
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return float(t[hit].min()) if hit.any() else np.inf


def _loop_centroid(ring):
    """Area centroid of a (nearly planar) closed ring: fan of triangles from the vertex mean."""
    c = ring.mean(axis=0)
    a, b = ring - c, np.roll(ring, -1, axis=0) - c
    cr = np.cross(a, b)
    normal = cr.sum(axis=0)
    normal /= max(np.linalg.norm(normal), 1e-300)
    w = cr @ normal
    return c + (w[:, None] * (a + b) / 3.0).sum(axis=0) / max(w.sum(), 1e-300)


def _loop_area(ring):
    c = ring.mean(axis=0)
    cr = np.cross(ring - c, np.roll(ring, -1, axis=0) - c)
    return 0.5 * float(np.linalg.norm(cr.sum(axis=0)))


def _attach_open_ends(adj, positions, radii, keep, vertex_node, is_pass, band_adj, loops, loop_centre, loop_radius):
    """Give every open boundary loop exactly one end node of the skeleton.

    An open end is ground truth that a vessel ends there, so its end is never a
    spur, however short the branch.  The Reeb bands a loop's vertices lie in say
    which skeleton end is its own:

    - an end band touched by this loop only is a candidate; the one holding most
      of the loop's vertices is its end, the others are pieces of the same end
      (an oblique cut crosses several levels, and the geodesic distance along
      the rim can have several maxima) and are pruned whatever their length;
    - a loop left without an end (a branch shorter than one level, ending in a
      junction band, or two ends sharing one band) gets a new end node at its
      centroid, hanging from the band that holds most of its vertices.

    End nodes of open loops are moved to the loop's area centroid with its
    area-equivalent radius.  Returns the updated ``adj, positions, radii, keep``
    and two masks: ``open_end`` (protected ends) and ``extra_end`` (forced spurs).
    """
    adj = [list(a) for a in adj]
    positions = [p for p in positions]
    radii = list(radii)
    keep = list(keep)
    deg = np.array([len(a) for a in adj])
    is_end = np.asarray(keep) & (deg == 1)
    touching = [np.unique(vertex_node[lp], return_counts=True) for lp in loops]
    loops_of_band: dict[int, list[int]] = {}
    for k, (nodes, _) in enumerate(touching):
        for b in nodes[is_end[nodes]].tolist():
            loops_of_band.setdefault(b, []).append(k)
    end_of_loop = [-1] * len(loops)
    owner = {}
    # pass 1: end bands that only this loop touches; pass 2: shared ones, once the others are resolved
    for shared in (False, True):
        for k, (nodes, counts) in enumerate(touching):
            if end_of_loop[k] >= 0:
                continue
            best = -1
            for b, cnt in sorted(zip(nodes.tolist(), counts.tolist()), key=lambda x: -x[1]):
                others = [j for j in loops_of_band.get(b, []) if j != k]
                if b in loops_of_band and b not in owner and (
                        not others or (shared and all(end_of_loop[j] >= 0 for j in others))):
                    best = b
                    break
            if best >= 0:
                end_of_loop[k] = best
                owner[best] = k
    extra = set(b for b in loops_of_band if b not in owner)
    for k, (nodes, counts) in enumerate(touching):
        if end_of_loop[k] >= 0:
            continue
        host = int(nodes[np.argmax(counts)])
        if is_pass[host]:
            # a contracted pass-through band: hang the end from the nearer of its two loops
            ring = band_adj[host]
            host = min(ring, key=lambda x: np.linalg.norm(positions[x] - loop_centre[k]))
        extra.discard(host)
        node = len(adj)
        adj.append([host])
        adj[host].append(node)
        positions.append(loop_centre[k].copy())
        radii.append(0.0)
        keep.append(True)
        end_of_loop[k] = node
    n = len(adj)
    positions = np.array(positions)
    radii = np.array(radii, dtype=float)
    keep = np.array(keep, dtype=bool)
    open_end = np.zeros(n, dtype=bool)
    extra_end = np.zeros(n, dtype=bool)
    for k, node in enumerate(end_of_loop):
        positions[node] = loop_centre[k]
        radii[node] = loop_radius[k]
        open_end[node] = True
    extra_end[list(extra)] = True
    return adj, positions, radii, keep, open_end, extra_end


def _prune_spurs(adj, positions, radii, keep, spur_radii, protected=None, forced=None):
    """Remove terminal chains shorter than ``spur_radii`` radii of the node they hang from (repeat).

    Leaves in ``protected`` (the ends of open boundary loops) are never removed;
    leaves in ``forced`` (extra pieces of an open end) are removed whatever their length.
    """
    adj = [list(a) for a in adj]
    n = len(adj)
    protected = np.zeros(n, dtype=bool) if protected is None else protected
    forced = np.zeros(n, dtype=bool) if forced is None else forced
    for _ in range(50):
        deg = np.array([len(a) for a in adj])
        removed = False
        for leaf in np.flatnonzero(keep & (deg == 1) & ~protected).tolist():
            if len(adj[leaf]) != 1:
                continue
            path = [leaf]
            while True:
                nbrs = [x for x in adj[path[-1]] if len(path) < 2 or x != path[-2]]
                if len(adj[path[-1]]) > 2 or not nbrs or (len(path) > 1 and len(adj[path[-1]]) != 2):
                    break
                path.append(nbrs[0])
            hub = path[-1]
            if len(adj[hub]) < 3:
                continue
            length = float(np.linalg.norm(np.diff(positions[path], axis=0), axis=1).sum())
            if forced[leaf] or length < spur_radii * radii[hub]:
                for a, b in zip(path[:-1], path[1:]):
                    adj[a].remove(b)
                    adj[b].remove(a)
                keep[path[:-1]] = False
                removed = True
        if not removed:
            break
    return adj
