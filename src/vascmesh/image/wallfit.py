"""The mesh wall fitted to the image itself: no segmentation.

Deforming a mesh onto a target surface needs a segmentation, which is the step a
centerline-based mesher wants to skip.  Here the wall is moved to where the image shows
the lumen boundary, section by section, from intensity profiles along rays:

1. **Rays.** Every wall node has a section centre and a radial ray
   (:func:`vascmesh.mesh.deform.wall_rays`: the centroid of its ring of wall nodes, or the
   mean wall normal where there is no clean ring, as at a furcation apex).  The image is
   sampled trilinearly along each ray from the centre to ``1 + search`` times the node's
   distance, at ``samples`` points (one array of W x S world points: one call).
2. **Boundary on each ray** (the lumen is bright: CTA, TOF-MRA).  The profile is smoothed
   lightly and differentiated; the boundary is the *first strong falling edge*: the first
   local minimum of dI/dr beyond 0.3 of the node's distance that is at least half the
   steepest one (a brighter structure further out, bone or another vessel, does not
   capture the ray).  Then

   - ``"half-maximum"`` (default; how radiologists measure a lumen): the crossing of the
     level halfway between the lumen (median over the inner half of the ray up to the
     edge) and the background (10th percentile just outside the edge), nearest the edge,
     interpolated linearly;
   - ``"gradient"``: the edge itself (steepest descent), refined by a parabola.

   A ray is kept when its contrast (lumen - background) exceeds 3 noise deviations (the
   pooled spread of the inner lumen samples) and a quarter of the median contrast.
3. **Section shape** (``section``): ``"free"`` keeps every ray's distance; ``"circle"``
   takes the median of its ring; ``"ellipse"`` fits an ellipse to the ring's boundary
   points in the ring's plane (Halir & Flusser 1998, the numerically stable form of
   Fitzgibbon, Pilu & Fisher's direct least squares, batched over all rings), refitted
   once without points more than 15 % off it, and intersects each ray with it.
4. **Regularisation along the vessel.** The radial displacements u (fitted distance -
   current distance) solve one sparse least-squares problem on the wall's quad graph:
   minimise sum_i w_i (u_i - m_i)^2 + sum_edges (l_e / h_e)^2 (u_i - u_j)^2, the
   discrete form of int w (u - m)^2 + l^2 |grad u|^2 with smoothing length
   l = ``smoothing_radii`` x the local radius along the vessel and ``around_radii`` x
   the radius around it (short: an ellipse survives); rays rejected in step 2 get w = 0
   and take their neighbours' displacement.  Two passes: displacements more than 3
   robust deviations and a tenth of the radius from the first solution are dropped.  Every change is capped at
   ``max_change`` x the node's distance.
5. **Deformation.** The wall's quads with the fitted nodes form a target surface, and
   :func:`vascmesh.mesh.deform.deform_to_surface` moves the wall onto it along the same
   rays, blends the interior nodes and backs off any move that would invert a cell.  Where
   cells would still invert (two walls pushed into each other at a furcation apex), the
   move of the wall nodes around them is halved and the deformation made again (five
   times, then they keep their place), so no valid cell is inverted, nor falls below a
   scaled Jacobian of 0.2 (or half its own, if it was lower).

The report gives, per vessel and furcation, the share of rays that saw the boundary and
the mean section radius before and after.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from vascmesh.errors import ImageError, MeshError

METHODS = ("half-maximum", "gradient")
SECTIONS = ("free", "circle", "ellipse")
#: halvings of the move near cells it would invert, before those wall nodes keep their place
_DAMPING_ATTEMPTS = 5
#: the wall fit keeps every cell's scaled Jacobian above this (or half its own, if lower)
_QUALITY_FLOOR = 0.2


@dataclass(eq=False)
class WallFitReport:
    """What :func:`fit_wall` did.

    Attributes
    ----------
    method, section : the boundary criterion and the section shape used.
    n_wall_nodes : wall nodes of the mesh; n_valid : rays that saw a boundary.
    regions : per vessel / furcation of the mesh: ``kind``, ``id``, ``wall_nodes``,
        ``valid_fraction``, ``radius_before_mm``, ``radius_after_mm`` (mean distance of
        its wall nodes to their section centres), ``mean_change_mm``, ``max_change_mm``,
        ``relative_change`` (mean of after / before - 1).
    mean_change_mm, max_change_mm : over all wall nodes (signed mean, largest magnitude).
    deformation : the :class:`vascmesh.mesh.deform.DeformReport` as a dict.
    seconds : CPU seconds.
    n_damped : wall nodes whose move was reduced because it would have inverted cells.
    """

    method: str
    section: str
    n_wall_nodes: int
    n_valid: int
    regions: list[dict] = field(default_factory=list)
    mean_change_mm: float = 0.0
    max_change_mm: float = 0.0
    deformation: dict = field(default_factory=dict)
    seconds: float = 0.0
    n_damped: int = 0

    def to_dict(self) -> dict:
        return {"method": self.method, "section": self.section, "wall_nodes": self.n_wall_nodes,
                "valid_rays": self.n_valid, "mean_change_mm": self.mean_change_mm,
                "max_change_mm": self.max_change_mm, "damped_nodes": self.n_damped, "regions": self.regions,
                "deformation": self.deformation, "seconds": self.seconds}


# --------------------------------------------------------------------------- profiles
def ray_profiles(image, centres: np.ndarray, rays: np.ndarray, lengths_mm: np.ndarray, samples: int,
                 chunk: int = 4096) -> np.ndarray:
    """Image intensities along rays: (W, samples) at ``centre + q * length * ray``, q uniform
    in [0, 1] (NaN outside the image)."""
    q = np.linspace(0.0, 1.0, samples)
    out = np.empty((centres.shape[0], samples))
    for start in range(0, centres.shape[0], chunk):  # bounded memory: chunk x samples x 3 points
        stop = min(start + chunk, centres.shape[0])
        pts = centres[start:stop, None, :] + (q[None, :, None] * lengths_mm[start:stop, None, None]
                                              * rays[start:stop, None, :])
        out[start:stop] = image.sample(pts)
    return out


def boundary_on_rays(profiles: np.ndarray, q: np.ndarray, current_q: float, method: str = "half-maximum",
                     smoothing: float = 2.0):
    """The lumen boundary on each profile (see the module docstring, step 2).

    Parameters
    ----------
    profiles : (W, S) intensities along the rays, sampled at the fractions ``q`` (S,)
        of each ray's length.
    q : (S,) uniformly spaced sample positions, 0 at the centre.
    current_q : where the current wall sits on every ray (same fraction for all).
    method : ``"half-maximum"`` or ``"gradient"``.
    smoothing : standard deviation, in samples, of the Gaussian smoothing along the profiles
        (the wall fit uses one voxel).

    Returns
    -------
    (boundary (W,) as a fraction of the ray's length, valid (W,) bool, contrast (W,), edge
    width (W,): the standard deviation of the image's blur across the edge, as a fraction
    of the ray's length).
    """
    from scipy.ndimage import gaussian_filter1d

    if method not in METHODS:
        raise ImageError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    W, S = profiles.shape
    rows = np.arange(W)
    index = np.arange(S)[None, :]
    step = q[1] - q[0]
    finite = np.isfinite(profiles).all(axis=1)
    p = gaussian_filter1d(np.where(np.isfinite(profiles), profiles, 0.0), smoothing, axis=1, mode="nearest")
    g = np.gradient(p, q, axis=1)
    inner = q <= 0.3 * current_q
    search = (q >= 0.3 * current_q) & (q <= q[-1] - 2 * step)
    steepest = np.where(search[None, :], g, np.inf).min(axis=1)
    # The first strong falling edge: the first run of samples descending at least half as
    # steeply as the steepest (a brighter structure further out does not capture the ray).
    strong = search[None, :] & (g <= 0.5 * steepest[:, None]) & (steepest[:, None] < 0)
    has_edge = strong.any(axis=1)
    first = np.argmax(strong, axis=1)
    after = (~strong) & (index > first[:, None])
    end = np.where(after.any(axis=1), np.argmax(after, axis=1), S)
    in_run = (index >= first[:, None]) & (index < end[:, None])
    coarse = q[np.clip(np.argmin(np.where(in_run, g, np.inf), axis=1), 0, S - 1)]
    # plateaus: the lumen (inner half up to the edge), the background just outside it
    lumen = _masked_percentile(p, q[None, :] <= 0.5 * coarse[:, None], 50)
    outside = (q[None, :] >= 1.05 * coarse[:, None]) & (q[None, :] <= 1.6 * coarse[:, None])
    background = _masked_percentile(p, outside, 10)
    contrast = lumen - background
    # half-maximum: the crossing of the mid level nearest the edge, interpolated
    level = 0.5 * (lumen + background)
    above = p >= level[:, None]
    window = (q[None, :] >= 0.5 * coarse[:, None]) & (q[None, :] <= 1.6 * coarse[:, None])
    down = above[:, :-1] & ~above[:, 1:] & window[:, :-1]
    dist = np.where(down, np.abs(q[None, :-1] - coarse[:, None]), np.inf)
    j = np.argmin(dist, axis=1)
    has_edge &= np.isfinite(dist[rows, j])
    a, b = p[rows, j], p[rows, j + 1]
    frac = np.clip((a - level) / np.where(a - b == 0, 1, a - b), 0.0, 1.0)
    half = q[j] + frac * step
    # the steepest descent within two sample-smoothings of the crossing, refined by a parabola
    near = np.abs(q[None, :] - half[:, None]) <= max(2.0 * smoothing, 2.0) * step
    k = np.clip(np.argmin(np.where(near, g, np.inf), axis=1), 1, S - 2)
    g0, g1, g2 = g[rows, k - 1], g[rows, k], g[rows, k + 1]
    denom = g0 - 2 * g1 + g2
    offset = np.where(np.abs(denom) > 1e-300, 0.5 * (g0 - g2) / np.where(denom == 0, 1, denom), 0.0)
    steep = q[k] + np.clip(offset, -0.5, 0.5) * step
    boundary = half if method == "half-maximum" else steep
    noise = _noise(profiles, inner)
    typical = np.median(contrast[has_edge & finite]) if (has_edge & finite).any() else 0.0
    valid = finite & has_edge & (contrast > 3.0 * noise) & (contrast > 0.25 * typical)
    # Width of the edge: a Gaussian-blurred step of height C falls at most C / (sigma sqrt(2 pi))
    # per unit length; the smoothing applied above is taken out again.
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma2 = (contrast / (np.abs(g1) * np.sqrt(2.0 * np.pi))) ** 2 - (smoothing * step) ** 2
    sigma = np.sqrt(np.clip(np.nan_to_num(sigma2), 0.0, None))
    return boundary, valid, contrast, sigma


def _masked_percentile(values: np.ndarray, mask: np.ndarray, percentile: float) -> np.ndarray:
    """Row-wise percentile of ``values`` where ``mask`` (NaN for an empty row)."""
    masked = np.where(mask, values, np.nan)
    out = np.full(values.shape[0], np.nan)
    ok = mask.any(axis=1)
    if ok.any():
        out[ok] = np.nanpercentile(masked[ok], percentile, axis=1)
    return out


def _noise(profiles: np.ndarray, inner: np.ndarray) -> float:
    """The image noise: pooled robust spread of the raw inner-lumen samples about each ray's
    median (1.4826 MAD)."""
    x = profiles[:, inner]
    x = x[np.isfinite(x).all(axis=1)]
    if x.size == 0 or x.shape[1] < 2:
        return 0.0
    dev = np.abs(x - np.median(x, axis=1, keepdims=True))
    return float(1.4826 * np.median(dev))


# --------------------------------------------------------------------------- section shapes
def _ring_labels(centres: np.ndarray, on_ring: np.ndarray) -> np.ndarray:
    """Ring id of every wall node (nodes of one ring share their centroid exactly), -1 off rings."""
    label = np.full(centres.shape[0], -1, dtype=np.int64)
    if on_ring.any():
        _, inverse = np.unique(centres[on_ring], axis=0, return_inverse=True)
        label[on_ring] = inverse.ravel()
    return label


def _ring_frames(rays: np.ndarray, label: np.ndarray, n_rings: int):
    """Per ring an orthonormal in-plane basis (e1, e2) from its rays (the plane normal is the
    smallest principal direction of the ray tips)."""
    cov = np.zeros((n_rings, 3, 3))
    np.add.at(cov, label, np.einsum("ni,nj->nij", rays, rays))
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 2], vecs[:, :, 1]  # the two largest: in the plane


def fit_ellipses(points2d: np.ndarray, label: np.ndarray, weight: np.ndarray, n_rings: int):
    """Direct least-squares ellipses of many rings at once (Halir & Flusser 1998).

    Parameters
    ----------
    points2d : (n, 2) boundary points, each in its ring's plane (centre at the origin).
    label : (n,) ring of each point; weight : (n,) 0 / 1 point weights.

    Returns
    -------
    (conics (R, 6) a, b, c, d, e, f of a x^2 + b xy + c y^2 + d x + e y + f = 0, ok (R,) bool).
    """
    x, y = points2d[:, 0], points2d[:, 1]
    D1 = np.column_stack([x * x, x * y, y * y]) * np.sqrt(weight)[:, None]
    D2 = np.column_stack([x, y, np.ones_like(x)]) * np.sqrt(weight)[:, None]
    S1, S2, S3 = (np.zeros((n_rings, 3, 3)) for _ in range(3))
    np.add.at(S1, label, np.einsum("ni,nj->nij", D1, D1))
    np.add.at(S2, label, np.einsum("ni,nj->nij", D1, D2))
    np.add.at(S3, label, np.einsum("ni,nj->nij", D2, D2))
    count = np.bincount(label, weights=weight, minlength=n_rings)
    ok = count >= 6
    S3r = S3 + np.eye(3)[None] * 1e-12 * np.maximum(np.trace(S3, axis1=1, axis2=2), 1e-300)[:, None, None]
    T = -np.linalg.solve(S3r, np.transpose(S2, (0, 2, 1)))
    M = S1 + S2 @ T
    M = np.stack([M[:, 2] / 2.0, -M[:, 1], M[:, 0] / 2.0], axis=1)  # C1^-1 M
    vals, vecs = np.linalg.eig(M)
    vecs = vecs.real
    cond = 4 * vecs[:, 0, :] * vecs[:, 2, :] - vecs[:, 1, :] ** 2  # (R, 3 eigenvectors)
    pick = np.argmax(np.where(cond > 0, 1.0, -np.inf) + 0 * cond, axis=1)
    ok &= (cond > 0).any(axis=1)
    a1 = vecs[np.arange(n_rings), :, pick]
    a2 = np.einsum("rij,rj->ri", T, a1)
    return np.column_stack([a1, a2]), ok


def _ray_conic_distance(conic: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Positive distance from the origin along unit 2-D ``direction`` to the conic (NaN if none)."""
    a, b, c, d, e, f = conic.T
    ux, uy = direction[:, 0], direction[:, 1]
    A = a * ux * ux + b * ux * uy + c * uy * uy
    B = d * ux + e * uy
    disc = B * B - 4 * A * f
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)
        t1, t2 = (-B + root) / (2 * A), (-B - root) / (2 * A)
    t = np.where(t1 > 0, np.where((t2 > 0) & (t2 < t1), t2, t1), np.where(t2 > 0, t2, np.nan))
    return np.where(disc >= 0, t, np.nan)


def _shape_sections(distance, valid, rays, label, section):
    """Distances replaced by their ring's circle or ellipse (step 3); returns (distance, valid)."""
    if section == "free" or not (label >= 0).any():
        return distance, valid
    on = label >= 0
    n_rings = int(label.max()) + 1
    lab = label[on]
    d, ok = distance[on], valid[on]
    if section == "circle":
        med = np.full(n_rings, np.nan)
        order = np.argsort(lab, kind="stable")
        for r, rows in zip(*_groups(lab[order])):  # per ring; rings are few (one per section)
            sel = order[rows]
            good = sel[ok[sel]]
            if good.size >= 3:
                med[r] = np.median(d[good])
        new = med[lab]
    else:
        e1, e2 = _ring_frames(rays[on], lab, n_rings)
        r2 = np.column_stack([np.einsum("ij,ij->i", rays[on], e1[lab]), np.einsum("ij,ij->i", rays[on], e2[lab])])
        r2 /= np.maximum(np.linalg.norm(r2, axis=1, keepdims=True), 1e-300)
        weight = ok.astype(float)
        for _ in range(2):  # fit, drop points more than 15 % off the ellipse, fit again
            conic, good = fit_ellipses(r2 * d[:, None], lab, weight, n_rings)
            new = _ray_conic_distance(conic[lab], r2)
            new = np.where(good[lab], new, np.nan)
            off = np.abs(d - new) > 0.15 * np.where(np.isfinite(new), new, np.inf)
            weight = (ok & ~off).astype(float)
    out_d, out_v = distance.copy(), valid.copy()
    usable = np.isfinite(new) & (new > 0)
    idx = np.flatnonzero(on)
    out_d[idx[usable]] = new[usable]
    out_v[idx[usable]] = True
    return out_d, out_v


def _groups(sorted_labels: np.ndarray):
    """(group values, slices) of runs in a sorted label array."""
    if sorted_labels.size == 0:
        return [], []
    starts = np.flatnonzero(np.r_[True, sorted_labels[1:] != sorted_labels[:-1]])
    ends = np.r_[starts[1:], sorted_labels.size]
    return sorted_labels[starts].tolist(), [slice(a, b) for a, b in zip(starts, ends)]


# --------------------------------------------------------------------------- regularisation
def _wall_graph(mesh, wall_nodes: np.ndarray):
    """Unique edges (E, 2) of the wall quads, in local wall-node indices."""
    faces = np.asarray(mesh.patch_faces("wall"))
    local = np.searchsorted(wall_nodes, faces)
    edges = np.concatenate([local[:, [0, 1]], local[:, [1, 2]], local[:, [2, 3]], local[:, [3, 0]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def _wall_curvature(points: np.ndarray, normals: np.ndarray, edges: np.ndarray, around: np.ndarray) -> np.ndarray:
    """Sum of the two principal curvatures (1/mm, > 0 convex) at every wall node, from the
    second difference of the normal offset of its two neighbours around its ring and its two
    along the vessel: f'' = 2 (f1 / h1 + f2 / h2) / (h1 + h2), kappa = -f''; 0 for a direction
    in which a node lacks two neighbours."""
    n = points.shape[0]
    total = np.zeros(n)
    for kind in (around, ~around):
        e = edges[kind]
        a, b = np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]]  # node, neighbour
        d = points[b] - points[a]
        f = np.einsum("ij,ij->i", d, normals[a])
        h = np.linalg.norm(d - f[:, None] * normals[a], axis=1)
        count = np.bincount(a, minlength=n)
        s1 = np.bincount(a, f / np.maximum(h, 1e-12), minlength=n)
        s2 = np.bincount(a, h, minlength=n)
        total += np.where(count == 2, -2.0 * s1 / np.maximum(s2, 1e-12), 0.0)
    return total


def regularise(target: np.ndarray, weight: np.ndarray, edges: np.ndarray, edge_weight: np.ndarray,
               ridge: float = 1e-6) -> np.ndarray:
    """Solve min sum w (u - target)^2 + sum_e k_e (u_i - u_j)^2 + ridge |u|^2 (sparse SPD)."""
    n = target.size
    i, j = edges[:, 0], edges[:, 1]
    lap = sparse.coo_matrix((np.concatenate([-edge_weight, -edge_weight]), (np.r_[i, j], np.r_[j, i])),
                            shape=(n, n)).tocsr()
    degree = -np.asarray(lap.sum(axis=1)).ravel()
    A = lap + sparse.diags(degree + weight + ridge)
    return spsolve(A.tocsc(), weight * np.nan_to_num(target))


# --------------------------------------------------------------------------- the fit
def fit_wall(mesh, image, method: str = "half-maximum", section: str = "free", smoothing_radii: float = 0.1,
             around_radii: float = 0.15, max_change: float = 0.5, search: float = 1.0, samples: int = 128,
             curvature_correction: bool = True):
    """Move the wall of ``mesh`` to the lumen boundary the image shows (module docstring).

    Parameters
    ----------
    mesh : HexMesh (mm, RAS: the image's world coordinates).
    image : :class:`vascmesh.image.Image`, or a path (NIfTI / MetaImage / NRRD).
    method : ``"half-maximum"`` (default) or ``"gradient"``.
    section : ``"free"`` (every ray), ``"circle"`` or ``"ellipse"`` (per ring of wall nodes).
    smoothing_radii, around_radii : smoothing lengths along and around the vessel, in local
        radii (>= 0).
    max_change : largest move of a wall node, as a fraction of its distance to its centre.
    search : rays run to ``1 + search`` times the current wall distance.
    samples : samples per ray.
    curvature_correction : move each boundary out by sigma^2 / (2 r), the offset of the
        half-maximum of a blurred convex lumen (sigma measured on the ray's own edge).

    Returns
    -------
    (HexMesh, WallFitReport): the new mesh (same connectivity, patches and regions, every
    cell that was valid still valid) and what changed, per vessel / furcation.

    Raises
    ------
    ImageError : unknown method or section, bad parameters, or no ray inside the image.
    MeshError : the mesh has no wall patch.
    """
    from vascmesh.mesh.deform import deform_to_surface, wall_rays

    start = time.process_time()
    if section not in SECTIONS:
        raise ImageError(f"section must be one of {', '.join(SECTIONS)}, got {section!r}")
    if method not in METHODS:
        raise ImageError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    for name, value in (("smoothing_radii", smoothing_radii), ("around_radii", around_radii)):
        if not (np.isfinite(value) and value >= 0):
            raise ImageError(f"{name} must be a finite number >= 0, got {value}")
    if not 0 < max_change < 1 or not 0 < search <= 4 or not 16 <= int(samples) <= 4096:
        raise ImageError(f"need 0 < max_change < 1, 0 < search <= 4 and 16 <= samples <= 4096 "
                         f"(got {max_change}, {search}, {samples})")
    if not hasattr(image, "sample"):
        from vascmesh.image import load

        image = load(image)
    wall_nodes, centres, rays, on_ring = wall_rays(mesh)
    points = np.asarray(mesh.points, dtype=np.float64)[wall_nodes]
    current = np.einsum("ij,ij->i", points - centres, rays)
    if (current <= 0).any():
        raise MeshError(f"{int((current <= 0).sum())} wall node(s) lie behind their section centre")
    reach = (1.0 + search) * current
    profiles = ray_profiles(image, centres, rays, reach, int(samples))
    q = np.linspace(0.0, 1.0, int(samples))
    # profiles smoothed over one voxel (the samples are a fraction of a voxel apart)
    step = float(np.median(reach)) / (int(samples) - 1)
    smoothing = float(np.clip(float(np.min(image.spacing_mm)) / step, 1.0, 0.1 * int(samples)))
    boundary, valid, _, sigma = boundary_on_rays(profiles, q, 1.0 / (1.0 + search), method, smoothing)
    if not np.isfinite(profiles).all(axis=1).any():
        raise ImageError(f"{getattr(image, 'path', None) or '<image>'}: no wall ray lies inside the image "
                         "(is the mesh in the image's world coordinates, RAS mm?)")
    valid &= on_ring  # a fallback ray (no clean ring: a furcation apex) has no reliable centre
    distance = boundary * reach
    # The half-maximum (and the steepest point) of a lumen blurred by a Gaussian of width
    # sigma lies sigma^2 H inside its wall, H the mean curvature (first order in sigma H:
    # the blur averages in more background than lumen on a convex wall); sigma is the
    # image's, the median over the rays of their edges' widths.  First with the section's
    # curvature 1 / r, then (below) with both curvatures of the fitted wall.
    blur = float(np.median((sigma * reach)[valid])) if curvature_correction and valid.any() else 0.0
    first_shift = 0.5 * blur**2 / np.maximum(distance, 1e-12)
    distance = distance + first_shift
    label = _ring_labels(centres, on_ring)
    distance, valid = _shape_sections(distance, valid, rays, label, section)

    # regularised displacement along the wall graph (step 4)
    edges = _wall_graph(mesh, wall_nodes)
    length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    around = (label[edges[:, 0]] >= 0) & (label[edges[:, 0]] == label[edges[:, 1]])
    scale = np.where(around, around_radii, smoothing_radii) * 0.5 * (current[edges[:, 0]] + current[edges[:, 1]])
    edge_weight = (scale / np.maximum(length, 1e-12)) ** 2
    wanted = np.clip(distance - current, -max_change * current, max_change * current)
    weight = valid.astype(float)
    u = regularise(wanted, weight, edges, edge_weight)
    if weight.sum() > 10:
        # gross outliers only (a ray caught by a neighbouring structure): further than 3 robust
        # deviations and than a tenth of the radius from the smooth wall
        spread = 1.4826 * np.median(np.abs(wanted - u)[valid])
        weight = (valid & (np.abs(wanted - u) <= np.maximum(3.0 * spread, 0.1 * current))).astype(float)
        u = regularise(wanted, weight, edges, edge_weight)
    if blur > 0:
        # the blur correction with the fitted wall's own curvatures (around and along), smoothed
        # over half a radius: a narrowing's waist is concave along the vessel
        fitted = centres + (current + u)[:, None] * rays
        kappa = _wall_curvature(fitted, rays, edges, around)
        smooth = (0.5 * 0.5 * (current[edges[:, 0]] + current[edges[:, 1]]) / np.maximum(length, 1e-12)) ** 2
        kappa = regularise(kappa, np.ones_like(kappa), edges, smooth)
        radius = current + u
        u = u + 0.5 * blur**2 * (np.clip(kappa, -2.0 / radius, 2.0 / radius) - 1.0 / radius)
    u = np.clip(u, -max_change * current, max_change * current)

    # deform the mesh onto the fitted wall (step 5); where a move would still invert cells
    # (two walls pushed into each other at a furcation apex), the wall moves less there
    faces = np.searchsorted(wall_nodes, np.asarray(mesh.patch_faces("wall")))
    triangles = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    damping = np.ones(wall_nodes.size)
    sj_before = mesh.scaled_jacobian()
    # a cell counts as spoilt below a quality floor: scaled Jacobian 0.2, or half its own
    floor = np.where(sj_before > 0, np.minimum(_QUALITY_FLOOR, 0.5 * sj_before), -np.inf)
    tree = cKDTree(points)
    for attempt in range(_DAMPING_ATTEMPTS + 1):
        step_u = u * damping
        target = centres + (current + step_u)[:, None] * rays
        new_mesh, deformation = deform_to_surface(mesh, (target, triangles),
                                                  max_distance_mm=float(np.abs(step_u).max()) * 1.01 + 1e-6)
        broken = np.flatnonzero(new_mesh.scaled_jacobian() < floor)
        if broken.size == 0:
            break
        _, near = tree.query(np.asarray(mesh.points)[np.unique(np.asarray(mesh.hexahedra)[broken])],
                             k=min(8, wall_nodes.size))
        hit = np.zeros(wall_nodes.size, dtype=bool)
        hit[np.unique(near)] = True
        hit[edges[hit[edges[:, 0]], 1]] = True  # and their wall neighbours
        hit[edges[hit[edges[:, 1]], 0]] = True
        damping[hit] = 0.0 if attempt >= _DAMPING_ATTEMPTS - 1 else 0.5 * damping[hit]
    moved = np.einsum("ij,ij->i", np.asarray(new_mesh.points)[wall_nodes] - centres, rays) - current
    report = WallFitReport(method, section, int(wall_nodes.size), int(valid.sum()),
                           regions=_region_report(mesh, wall_nodes, current, moved, valid),
                           mean_change_mm=float(moved.mean()), max_change_mm=float(np.abs(moved).max()),
                           deformation=deformation.to_dict(), seconds=time.process_time() - start,
                           n_damped=int(np.count_nonzero(damping < 1)))
    return new_mesh, report


def _region_report(mesh, wall_nodes, current, moved, valid) -> list[dict]:
    """Per mesh region (vessel / furcation): the wall's change."""
    region_of_node = np.full(mesh.n_points, -1, dtype=np.int64)
    region_of_node[np.asarray(mesh.hexahedra).ravel()] = np.repeat(np.asarray(mesh.cell_region), 8)
    region = region_of_node[wall_nodes]
    out = []
    for rid, (kind, ident) in enumerate(mesh.regions):
        sel = region == rid
        if not sel.any():
            continue
        before, change = current[sel], moved[sel]
        out.append({"kind": kind, "id": int(ident), "wall_nodes": int(sel.sum()),
                    "valid_fraction": float(valid[sel].mean()),
                    "radius_before_mm": float(before.mean()), "radius_after_mm": float((before + change).mean()),
                    "mean_change_mm": float(change.mean()), "max_change_mm": float(np.abs(change).max()),
                    "relative_change": float(np.mean(change / before))})
    return out


def boundary_distance(mesh, image, threshold: float, search: float = 1.0, samples: int = 256) -> np.ndarray:
    """Signed distance (mm) from every wall node to the ``threshold`` iso-contour of the image
    along its ray (> 0: the contour lies outside the wall), NaN where the ray sees no
    crossing: how far a wall sits from a thresholded lumen (e.g. Otsu's).

    The crossing is the first fall below ``threshold`` going out from the section centre.
    """
    from vascmesh.mesh.deform import wall_rays

    wall_nodes, centres, rays, _ = wall_rays(mesh)
    points = np.asarray(mesh.points, dtype=np.float64)[wall_nodes]
    current = np.einsum("ij,ij->i", points - centres, rays)
    reach = (1.0 + search) * current
    p = ray_profiles(image, centres, rays, reach, samples)
    q = np.linspace(0.0, 1.0, samples)
    above = p >= threshold
    down = above[:, :-1] & ~above[:, 1:]
    has = down.any(axis=1) & above[:, 0]
    j = np.argmax(down, axis=1)
    rows = np.arange(p.shape[0])
    a, b = p[rows, j], p[rows, j + 1]
    frac = np.clip((a - threshold) / np.where(a - b == 0, 1, a - b), 0.0, 1.0)
    crossing = (q[j] + frac * (q[1] - q[0])) * reach
    return np.where(has, crossing - current, np.nan)


__all__ = ["METHODS", "SECTIONS", "WallFitReport", "boundary_distance", "boundary_on_rays", "fit_ellipses",
           "fit_wall", "ray_profiles", "regularise"]
