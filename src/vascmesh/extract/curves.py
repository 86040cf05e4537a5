"""Point-cloud steps of ROSA after the cuts: Laplacian smoothing, PCA linearity, 1-D MLS.

Tagliasacchi et al. (2009) and Shi, Guo et al. post-process the ROSA points with

- Laplacian smoothing (each point moves to the mean of its neighbours), which
  contracts the scattered points of a joint and leaves a branch's points on
  its axis;
- the PCA linearity ``psi = l1 / (l1 + l2 + l3)`` of each point's neighbourhood
  (l1 >= l2 >= l3, eigenvalues of the neighbourhood covariance): close to 1 on
  a branch, lower where several branches meet (a joint);
- 1-D moving least squares (MLS): a local polynomial fit of the points of a
  branch against arc length, evaluated at the output spacing, which thins and
  smooths the sequence in one step.

All three work on whole arrays: neighbourhoods come from one cKDTree query,
covariances are batched 3x3 eigen-problems, and the MLS fits are batched 3x3
normal equations.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree


def _ball_graph(points, radius):
    """Sparse (P, P) 0/1 matrix of the pairs closer than ``radius`` (per-point radius: the larger of the two)."""
    radius = np.broadcast_to(np.asarray(radius, float), (points.shape[0],))
    tree = cKDTree(points)
    pairs = tree.query_pairs(float(radius.max()), output_type="ndarray")
    if pairs.shape[0]:
        d = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
        pairs = pairs[d <= np.maximum(radius[pairs[:, 0]], radius[pairs[:, 1]])]
    n = points.shape[0]
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    return sparse.csr_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(n, n))


def laplacian_smooth(points, radius, iterations: int = 2, weight: float = 0.5):
    """Umbrella Laplacian smoothing of a point cloud.

    Parameters
    ----------
    points : (P, 3) mm.
    radius : (P,) or scalar, neighbourhood radius in mm.
    iterations, weight : each iteration moves every point ``weight`` of the way to
        the mean of its neighbours (itself included).

    Returns
    -------
    (P, 3) smoothed points, mm.
    """
    p = np.asarray(points, float).copy()
    graph = _ball_graph(p, radius)
    count = np.asarray(graph.sum(axis=1)).ravel()
    for _ in range(iterations):
        p = (1 - weight) * p + weight * (graph @ p) / count[:, None]
    return p


def linearity(points, radius):
    """PCA linearity ``psi = l1 / (l1 + l2 + l3)`` of each point's neighbourhood.

    Parameters
    ----------
    points : (P, 3) mm.
    radius : (P,) or scalar, neighbourhood radius in mm.

    Returns
    -------
    psi : (P,) in [1/3, 1]; 1 for collinear neighbours; 1 also for a point with
        fewer than 3 neighbours (nothing tells it from a branch).
    """
    p = np.asarray(points, float)
    graph = _ball_graph(p, radius).tocoo()
    n = p.shape[0]
    count = np.bincount(graph.row, minlength=n).astype(float)
    mean = np.stack([np.bincount(graph.row, weights=p[graph.col, k], minlength=n) for k in range(3)], 1) / count[:, None]
    d = p[graph.col] - mean[graph.row]
    cov = np.zeros((n, 3, 3))
    np.add.at(cov, graph.row, d[:, :, None] * d[:, None, :])
    eig = np.linalg.eigvalsh(cov)  # ascending
    total = eig.sum(axis=1)
    psi = np.where(total > 0, eig[:, 2] / np.where(total > 0, total, 1.0), 1.0)
    return np.where(count >= 3, psi, 1.0)


def mls_resample(s, values, s_out, bandwidth, degree: int = 2):
    """1-D moving least squares: local polynomial fits of ``values`` against ``s``.

    At every output abscissa ``s_out[j]`` a polynomial of ``degree`` in
    ``(s - s_out[j])`` is fitted to all samples with Gaussian weights
    ``exp(-(s - s_out[j])^2 / bandwidth[j]^2)`` and evaluated at ``s_out[j]``
    (its constant term).  A quadratic reproduces a circle's arc to second
    order, so, unlike Laplacian smoothing, it does not pull a bend inwards.

    Parameters
    ----------
    s : (N,) arc length of the samples along the branch, mm, increasing.
    values : (N, K) what to fit (positions, radius), per sample.
    s_out : (M,) arc lengths to evaluate at, mm.
    bandwidth : (M,) or scalar, Gaussian width in mm.
    degree : polynomial degree (lowered automatically when there are too few samples).

    Returns
    -------
    (M, K) fitted values.
    """
    s = np.asarray(s, float)
    values = np.asarray(values, float).reshape(s.shape[0], -1)
    s_out = np.asarray(s_out, float)
    h = np.broadcast_to(np.asarray(bandwidth, float), s_out.shape)
    degree = int(min(degree, max(s.shape[0] - 1, 0)))
    x = s[None, :] - s_out[:, None]  # (M, N)
    w = np.exp(-(x / h[:, None]) ** 2)
    basis = x[:, :, None] ** np.arange(degree + 1)[None, None, :]  # (M, N, D)
    lhs = np.einsum("mn,mnd,mne->mde", w, basis, basis)
    rhs = np.einsum("mn,mnd,nk->mdk", w, basis, values)
    lhs += 1e-12 * np.trace(lhs, axis1=1, axis2=2)[:, None, None] * np.eye(degree + 1)
    coef = np.linalg.solve(lhs, rhs)
    return coef[:, 0, :]
