"""Shared helpers of the extraction tests: distances between centerlines, a swept tube surface."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def densify(positions, radii, edges, step=0.05):
    """Points every ``step`` mm along the edges of a centerline, with interpolated radii."""
    a, b = positions[edges[:, 0]], positions[edges[:, 1]]
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(int), 1)
    e = np.repeat(np.arange(edges.shape[0]), n + 1)
    t = np.concatenate([np.linspace(0, 1, k + 1) for k in n])
    p = a[e] * (1 - t[:, None]) + b[e] * t[:, None]
    r = radii[edges[e, 0]] * (1 - t) + radii[edges[e, 1]] * t
    return p, r


def compare(extracted, truth_p, truth_r, truth_edges, trim_ends_r=1.0):
    """Distances / local true radius both ways, coverage, radius errors (interior)."""
    tp, tr = densify(truth_p, truth_r, truth_edges)
    ep, _ = densify(extracted.positions, extracted.radii, extracted.edges)
    d1, i1 = cKDTree(tp).query(extracted.positions)
    ext_to_truth = d1 / tr[i1]
    d2, _ = cKDTree(ep).query(tp)
    truth_to_ext = d2 / tr
    # away from the last radius at each end of the truth
    deg = np.bincount(truth_edges.ravel(), minlength=truth_p.shape[0])
    ends = truth_p[deg == 1]
    de, ie = cKDTree(ends).query(tp)
    interior = de > trim_ends_r * tr
    dxe, _ = cKDTree(ends).query(extracted.positions)
    ext_interior = dxe > 1.5 * tr[i1]
    rel_r = (extracted.radii - tr[i1]) / tr[i1]
    return {
        "ext_mean": ext_to_truth.mean(), "ext_p95": np.percentile(ext_to_truth, 95), "ext_max": ext_to_truth.max(),
        "truth_mean": truth_to_ext[interior].mean(), "truth_p95": np.percentile(truth_to_ext[interior], 95),
        "truth_max": truth_to_ext[interior].max(), "coverage": (truth_to_ext[interior] <= 0.5).mean(),
        "radius_mean_abs": np.abs(rel_r[ext_interior]).mean(), "radius_bias": rel_r[ext_interior].mean(),
        "ext_to_truth": ext_to_truth, "truth_to_ext": truth_to_ext,
    }


def swept_tube(axis_fn, radius_fn, length_samples=240, around=48):
    """A tube surface swept along ``axis_fn(s)``, s in [0, 1], open at both ends.

    Returns points (V, 3), triangles (F, 3), axis points (N, 3), axis radii (N,).
    The frame is rotation-minimising (double reflection), so the rings are exact
    cross-sections of radius ``radius_fn(s)``.
    """
    s = np.linspace(0, 1, length_samples)
    c = np.array([axis_fn(x) for x in s])
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    u = np.cross(t[0], [0.3, 0.1, 1.0])
    u /= np.linalg.norm(u)
    frames = [u]
    for i in range(len(s) - 1):
        v1 = c[i + 1] - c[i]
        uL = frames[-1] - 2 / (v1 @ v1) * (v1 @ frames[-1]) * v1
        tL = t[i] - 2 / (v1 @ v1) * (v1 @ t[i]) * v1
        v2 = t[i + 1] - tL
        frames.append(uL - 2 / max(v2 @ v2, 1e-300) * (v2 @ uL) * v2 if v2 @ v2 > 1e-300 else uL)
    u = np.array(frames)
    w = np.cross(t, u)
    phi = np.linspace(0, 2 * np.pi, around, endpoint=False)
    r = np.array([radius_fn(x) for x in s])
    pts = c[:, None, :] + r[:, None, None] * (np.cos(phi)[None, :, None] * u[:, None, :]
                                               + np.sin(phi)[None, :, None] * w[:, None, :])
    i, j = np.meshgrid(np.arange(len(s) - 1), np.arange(around), indexing="ij")
    a = i * around + j
    b = i * around + (j + 1) % around
    faces = np.concatenate([np.stack([a, b, b + around], -1).reshape(-1, 3),
                            np.stack([a, b + around, a + around], -1).reshape(-1, 3)])
    return pts.reshape(-1, 3), faces, c, r


def write_stl_ascii(path, points, faces):
    with open(path, "w") as f:
        f.write("solid tube\n")
        for tri in points[faces]:
            f.write(" facet normal 0 0 0\n  outer loop\n")
            for p in tri:
                f.write(f"   vertex {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}\n")
            f.write("  endloop\n endfacet\n")
        f.write("endsolid tube\n")


def write_stl_binary(path, points, faces):
    rec = np.zeros(faces.shape[0], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = points[faces]
    with open(path, "wb") as f:
        f.write(b"binary stl".ljust(80, b" "))
        f.write(np.uint32(faces.shape[0]).tobytes())
        f.write(rec.tobytes())
