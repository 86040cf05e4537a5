"""Penalized B-splines (Eilers & Marx 1996, "P-splines") in 4-D with AIC smoothing.

A vessel is a clamped B-spline C(u) = sum_k B_k(u) P_k, P_k = (x, y, z, r), over a
chord-length parameter u in [0, 1].  The control points minimise

    ||Y - N P||^2 + lambda ||Delta^k P||^2                         (Eilers & Marx, eq. 6)

with N the (m, K) B-spline design matrix, Delta^k the k-th order difference operator
on neighbouring control points, separately for the space coordinates (lambda_s, shared
by x, y, z) and the radius (lambda_r).  Some control points may be fixed (junction
constraints: position and tangent at a furcation make the network C1); the problem is
then solved for the free ones only (elimination of the equality constraints).

lambda is chosen by AIC = m log(SSE / m) + 2 tr(H), H = N_F (G + lambda Q)^-1 N_F^T,
searched on a log scale.  The search needs no linear solve per lambda: with the
Demmler-Reinsch basis (the generalized eigenvectors V of Q v = mu G v, V^T G V = I)
the fit and the trace for *every* lambda are diagonal, tr(H) = sum 1 / (1 + lambda mu)
and P(lambda) = V diag(1 / (1 + lambda mu)) V^T (b - lambda e).  That one K x K
eigendecomposition is cheap because K, the number of control points, is small (at
most ``max_control``, 80 by default, against up to thousands of data points) and it
replaces the n_lambda solves of a grid search.  The final fit at the chosen lambda
(and every interactive re-fit) is a banded Cholesky solve (bandwidth = degree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg
from scipy.interpolate import BSpline

from vascmesh.errors import ModelError

DEGREE = 3


def chord_parameter(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Normalised cumulative chord length of ``points`` (m, >=3) and the total chord, mm."""
    step = np.linalg.norm(np.diff(points[:, :3], axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    total = float(cum[-1])
    if total <= 0:
        raise ModelError("a branch has zero length (all its points coincide)")
    return cum / total, total


def clamped_knots(n_control: int, degree: int = DEGREE) -> np.ndarray:
    """Clamped knot vector on [0, 1] with uniform interior knots (Eilers-Marx use equal spacing)."""
    interior = np.linspace(0.0, 1.0, n_control - degree + 1)
    return np.concatenate([np.zeros(degree), interior, np.ones(degree)])


def design_matrix(u: np.ndarray, knots: np.ndarray, degree: int = DEGREE) -> np.ndarray:
    """The (m, K) B-spline basis matrix at parameters ``u`` (dense: K is small)."""
    u = np.clip(u, knots[degree], knots[-degree - 1])
    return BSpline.design_matrix(u, knots, degree).toarray()


def difference_matrix(n_control: int, order: int) -> np.ndarray:
    """The (K - order, K) difference operator Delta^order."""
    return np.diff(np.eye(n_control), n=order, axis=0)


def n_control_points(m: int, ratio: float = 0.6, max_control: int = 80) -> int:
    """Number of control points for ``m`` data points: fewer than the data so AIC is not
    driven to interpolation, at least degree + 1."""
    return int(np.clip(np.ceil(ratio * m) + 2, DEGREE + 1, max_control))


@dataclass
class PSplineProblem:
    """The pieces of one vessel's penalized least-squares problem (kept for re-fits)."""

    u: np.ndarray  # (m,) parameters of the data
    data: np.ndarray  # (m, 4) x, y, z, r
    knots: np.ndarray
    order: int  # difference penalty order (2 or 3)
    fixed: dict  # control point index -> (4,) value

    @property
    def n_control(self) -> int:
        return self.knots.shape[0] - DEGREE - 1


def _free_split(problem: PSplineProblem, cols: slice):
    """Design and difference matrices, and the fixed / free control points for the columns
    ``cols``; a fixed value that is NaN in these columns leaves that control point free."""
    K = problem.n_control
    fixed_idx = np.array([i for i in sorted(problem.fixed)
                          if np.all(np.isfinite(np.asarray(problem.fixed[i], float)[cols]))], dtype=np.int64)
    free_idx = np.setdiff1d(np.arange(K), fixed_idx)
    width = len(range(4)[cols])
    fixed_val = np.array([np.asarray(problem.fixed[i], float)[cols] for i in fixed_idx]).reshape(-1, width)
    N = design_matrix(problem.u, problem.knots)
    D = difference_matrix(K, min(problem.order, K - 1))
    return N, D, free_idx, fixed_idx, fixed_val


def _normal_pieces(N, D, free_idx, fixed_idx, fixed_val, data):
    NF, NC = N[:, free_idx], N[:, fixed_idx]
    DF, DC = D[:, free_idx], D[:, fixed_idx]
    y = data - NC @ fixed_val if fixed_idx.size else data.copy()
    G = NF.T @ NF
    Q = DF.T @ DF
    b = NF.T @ y
    e = DF.T @ (DC @ fixed_val) if fixed_idx.size else np.zeros_like(b)
    return NF, G, Q, b, e, y


def _to_banded(A: np.ndarray, bandwidth: int) -> np.ndarray:
    """Upper banded storage of a symmetric matrix for scipy.linalg.solveh_banded."""
    n = A.shape[0]
    ab = np.zeros((bandwidth + 1, n))
    for k in range(bandwidth + 1):  # loop over the few diagonals, not the points
        ab[bandwidth - k, k:] = np.diagonal(A, k)
    return ab


def aic_search(NF, G, Q, b, e, y, n_lambda: int = 49, decades: tuple = (-4.0, 5.0)):
    """Choose lambda by AIC over a log grid; returns (lambda, aic, edf).

    The grid is relative to trace(G) / trace(Q) so it is scale free.  Its floor (1e-4) keeps
    the penalty alive in knot spans that hold no data (sparse files such as BraVa), where a
    vanishing lambda lets control points swing far off (negative radii) at no SSE cost.
    """
    m = y.shape[0]
    kf = G.shape[0]
    trq = np.trace(Q)
    if kf == 0 or trq <= 0:
        return 0.0, np.nan, float(kf)
    scale = np.trace(G) / trq
    lambdas = scale * np.logspace(decades[0], decades[1], n_lambda)
    # G may be singular when a knot span holds no data; a tiny ridge keeps eigh well posed.
    ridge = 1e-10 * max(np.trace(G) / kf, 1e-300)
    mu, V = linalg.eigh(Q, G + ridge * np.eye(kf))
    mu = np.clip(mu, 0.0, None)
    shrink = 1.0 / (1.0 + lambdas[:, None] * mu[None, :])  # (L, kf)
    beta, eta = V.T @ b, V.T @ e
    coef = (beta[None] - lambdas[:, None, None] * eta[None]) * shrink[:, :, None]
    fitted = np.einsum("mk,lkd->lmd", NF @ V, coef)
    sse = ((fitted - y[None]) ** 2).sum(axis=(1, 2))
    edf = shrink.sum(axis=1)
    floor = 1e-12 * (np.mean(y**2) + 1e-12) * y.shape[1]
    aic = m * np.log(sse / m + floor) + 2.0 * edf
    best = int(np.argmin(aic))
    return float(lambdas[best]), float(aic[best]), float(edf[best])


def solve_fixed_lambda(G, Q, b, e, lam: float) -> np.ndarray:
    """Free control points at a given lambda: banded Cholesky solve of (G + lam Q) p = b - lam e."""
    kf = G.shape[0]
    if kf == 0:
        return np.zeros((0, b.shape[1]))
    A = G + lam * Q
    A = A + (1e-12 * np.trace(A) / kf) * np.eye(kf)  # guard empty knot spans
    return linalg.solveh_banded(_to_banded(A, DEGREE), b - lam * e, check_finite=False)


def fit_pspline(problem: PSplineProblem, lambda_s: float | None = None, lambda_r: float | None = None):
    """Fit the control points of ``problem``.

    Parameters
    ----------
    problem : data, knots, penalty order and fixed control points (a NaN coordinate
        in a fixed value leaves that coordinate free).
    lambda_s, lambda_r : smoothing weights for space and radius (dimensionless:
        penalty over data misfit, both in mm^2); None = chosen by AIC.

    Returns
    -------
    control_points (K, 4), lambda_s, lambda_r
    """
    K = problem.n_control
    P = np.zeros((K, 4))
    lambdas = []
    for cols, lam in ((slice(0, 3), lambda_s), (slice(3, 4), lambda_r)):
        N, D, free_idx, fixed_idx, fv = _free_split(problem, cols)
        if fixed_idx.size:
            P[fixed_idx, cols] = fv
        NF, G, Q, b, e, y = _normal_pieces(N, D, free_idx, fixed_idx, fv, problem.data[:, cols])
        if lam is None:
            lam = aic_search(NF, G, Q, b, e, y)[0]
        P[free_idx, cols] = solve_fixed_lambda(G, Q, b, e, lam)
        lambdas.append(float(lam))
    return P, lambdas[0], lambdas[1]


def start_constraint(knots: np.ndarray, position: np.ndarray, derivative: np.ndarray) -> dict:
    """Fixed control points 0 and 1 giving C(0) = position and C'(0) = derivative (4-D).

    For a clamped spline C'(0) = degree / knots[degree + 1] (P1 - P0).
    """
    h = knots[DEGREE + 1] - knots[1]
    return {0: np.asarray(position, float), 1: np.asarray(position, float) + derivative * h / DEGREE}


def end_constraint(control_points: np.ndarray) -> dict:
    """Keep the last two control points (end position and end tangent) as they are."""
    K = control_points.shape[0]
    return {K - 1: control_points[K - 1].copy(), K - 2: control_points[K - 2].copy()}
