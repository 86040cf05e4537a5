"""Penalized B-splines (Eilers & Marx 1996, "P-splines") in 4-D with AIC smoothing.

A vessel is a clamped B-spline C(u) = sum_k B_k(u) P_k, P_k = (x, y, z, r), over a
chord-length parameter u in [0, 1].  The control points minimise

    ||Y - N P||^2 + lambda ||Delta^k P||^2                         (Eilers & Marx, eq. 6)

with N the (m, K) B-spline design matrix, Delta^k the k-th order difference operator
on neighbouring control points, separately for the space coordinates (lambda_s, shared
by x, y, z) and the radius (lambda_r).  Some control points may be fixed (junction
constraints: position and tangent at a furcation make the network C1); the problem is
then solved for the free ones only (elimination of the equality constraints).

lambda is chosen by AIC = m log(SSE / m) + 2 tr(H), H = N_F (G + lambda Q)^-1 N_F^T, for the
radius with Hurvich and Tsai's small-sample correction (AICc, + 2 tr(H) (tr(H) + 1) /
(m - tr(H) - 1), which sparse vessels of 10-20 quantised radii need), searched on a log
scale; the space fit is then held within a tolerance of the data (see aic_search).  The search needs no linear solve per lambda: with the
Demmler-Reinsch basis (the generalized eigenvectors V of Q v = mu G v, V^T G V = I)
the fit and the trace for *every* lambda are diagonal, tr(H) = sum 1 / (1 + lambda mu)
and P(lambda) = V diag(1 / (1 + lambda mu)) V^T (b - lambda e).  That one K x K
eigendecomposition is cheap because K, the number of control points, is small (at
most ``max_control``, 80 by default, against up to thousands of data points) and it
replaces the n_lambda solves of a grid search.  The final fit at the chosen lambda
(and every interactive re-fit) is a banded Cholesky solve (bandwidth = degree).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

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
    # Set by fit_pspline when a curvature bound is asked for: the bound met, the largest
    # curvature x radius of the unbounded fit and how far (in radii) the bound moved
    # the model away from the data (see limit_curvature); None = no bound asked.
    curvature: dict | None = None
    # Set by fit_pspline: which AIC choices sit at an end of their (extended) grid,
    # {"lambda_s" | "lambda_r": ("low" | "high", lambda)}, and whether the radius floor
    # (RADIUS_FLOOR_FRACTION of the smallest data radius) was needed.
    aic_edge: dict = field(default_factory=dict)
    radius_floor_active: bool = False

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


def _normal_pieces(N, D, free_idx, fixed_idx, fixed_val, data, weights=None):
    NF, NC = N[:, free_idx], N[:, fixed_idx]
    DF, DC = D[:, free_idx], D[:, fixed_idx]
    WDF = DF if weights is None else weights[:, None] * DF
    y = data - NC @ fixed_val if fixed_idx.size else data.copy()
    G = NF.T @ NF
    Q = WDF.T @ DF
    b = NF.T @ y
    e = WDF.T @ (DC @ fixed_val) if fixed_idx.size else np.zeros_like(b)
    return NF, G, Q, b, e, y


def _to_banded(A: np.ndarray, bandwidth: int) -> np.ndarray:
    """Upper banded storage of a symmetric matrix for scipy.linalg.solveh_banded."""
    n = A.shape[0]
    ab = np.zeros((bandwidth + 1, n))
    for k in range(bandwidth + 1):  # loop over the few diagonals, not the points
        ab[bandwidth - k, k:] = np.diagonal(A, k)
    return ab


def aic_search(NF, G, Q, b, e, y, n_lambda: int = 49, decades: tuple = (-4.0, 5.0), max_extend: int = 3,
               resolution: float = 0.0, tolerance: np.ndarray | None = None, small_sample: bool = False):
    """Choose lambda by AIC over a log grid; returns (lambda, aic, edf, edge).

    The grid is relative to trace(G) / trace(Q) so it is scale free.  Its floor (1e-4)
    keeps the penalty alive in knot spans that hold no data (sparse files such as BraVa),
    where a vanishing lambda lets control points swing far off at no SSE cost.  When the
    minimum falls on the low end of the grid, the grid is extended by two decades there (at
    most ``max_extend`` times: no new eigen-solve, the shrink factors are re-evaluated);
    ``edge`` is then ``"low"`` if the minimum still sits there, ``"high"`` when it sits on
    the top end (the fit is then the penalty's null space, a straight line: data with no
    resolvable variation), else None; the caller reports it.

    ``resolution`` (mm) is the precision of the data: a residual below it earns no more
    likelihood (the mean squared residual is floored at ``resolution**2`` per column), so
    quantised data (BraVa radii are multiples of a voxel) are not interpolated for an
    ever smaller SSE.

    ``small_sample``: use AICc, AIC's small-sample correction (the radius: its quantised
    values are otherwise interpolated); the space fit keeps plain AIC, where AICc prefers
    the penalty's null space on short vessels, whose clamped parametrisation then misses
    the data along the line.

    ``tolerance`` (m,) mm: a fidelity cap.  When the AIC choice leaves more than 5 % of the
    data points further than their tolerance from the fit (at their own parameter, an
    upper bound of the distance to the curve), lambda is lowered along the grid to the
    largest value that keeps 95 % within it (or the closest fit the grid has).  AIC
    treats a tracer's scatter of half a lumen radius (BraVa) as noise to smooth away, but
    a mesh must sit on the lumen the data show: this is the smoothing-spline tolerance
    criterion of Reinsch (1967) applied on top of AIC.
    """
    m = y.shape[0]
    kf = G.shape[0]
    trq = np.trace(Q)
    if kf == 0 or trq <= 0:
        return 0.0, np.nan, float(kf), None
    scale = np.trace(G) / trq
    # G may be singular when a knot span holds no data; a tiny ridge keeps eigh well posed.
    ridge = 1e-10 * max(np.trace(G) / kf, 1e-300)
    mu, V = linalg.eigh(Q, G + ridge * np.eye(kf))
    mu = np.clip(mu, 0.0, None)
    beta, eta = V.T @ b, V.T @ e
    NV = NF @ V
    floor = (1e-12 * (np.mean(y**2) + 1e-12) + resolution**2) * y.shape[1]
    lo, hi = decades
    step = (hi - lo) / (n_lambda - 1)
    for extension in range(max_extend + 1):
        count = int(round((hi - lo) / step)) + 1
        lambdas = scale * np.logspace(lo, hi, count)
        shrink = 1.0 / (1.0 + lambdas[:, None] * mu[None, :])  # (L, kf)
        coef = (beta[None] - lambdas[:, None, None] * eta[None]) * shrink[:, :, None]
        fitted = np.einsum("mk,lkd->lmd", NV, coef)
        sse = ((fitted - y[None]) ** 2).sum(axis=(1, 2))
        edf = shrink.sum(axis=1)
        aic = m * np.log(sse / m + floor) + 2.0 * edf
        if small_sample:
            # AICc (Hurvich & Tsai 1989): a vessel has ~10-20 data points for up to 14
            # control points (BraVa), where plain AIC picks near-interpolation of
            # quantised radii (lambda at the grid floor).
            slack = m - edf - 1.0
            aic = aic + np.where(slack > 0, 2.0 * edf * (edf + 1.0) / np.maximum(slack, 1e-12), np.inf)
        best = int(np.argmin(aic))
        edge = "low" if best == 0 else "high" if best == count - 1 else None
        if tolerance is not None:
            ratio = np.sqrt(((fitted - y[None]) ** 2).sum(axis=2)) / np.maximum(tolerance, 1e-300)[None]
            q95 = np.percentile(ratio, 95, axis=1)
            if q95[best] > 1.0:
                ok = np.flatnonzero(q95[: best + 1] <= 1.0)
                best = int(ok[-1]) if ok.size else int(np.argmin(q95[: best + 1]))
                edge = None  # the fidelity cap chose, not the end of the grid
        # At the top end the fit is already the penalty's null space (a straight line for
        # order 2): a larger lambda changes nothing, only the low end is extended.
        if edge != "low" or extension == max_extend:
            break
        lo -= 2.0
    return float(lambdas[best]), float(aic[best]), float(edf[best]), edge


def solve_fixed_lambda(G, Q, b, e, lam: float) -> np.ndarray:
    """Free control points at a given lambda: banded Cholesky solve of (G + lam Q) p = b - lam e."""
    kf = G.shape[0]
    if kf == 0:
        return np.zeros((0, b.shape[1]))
    A = G + lam * Q
    # guard empty knot spans; relative to G only (relative to lam Q it would pull every
    # control point toward 0 at large lambda: a 5 % radius bias at lambda ~ 1e10)
    A = A + (1e-12 * max(np.trace(G), 1e-300) / kf) * np.eye(kf)
    return linalg.solveh_banded(_to_banded(A, DEGREE), b - lam * e, check_finite=False)


def fit_pspline(problem: PSplineProblem, lambda_s: float | None = None, lambda_r: float | None = None,
                max_curvature_radius: float | None = None, tolerance_radii: float = 0.25):
    """Fit the control points of ``problem``.

    Parameters
    ----------
    problem : data, knots, penalty order and fixed control points (a NaN coordinate
        in a fixed value leaves that coordinate free).  Its ``curvature`` record is
        set when a curvature bound is asked for.
    lambda_s, lambda_r : smoothing weights for space and radius (dimensionless:
        penalty over data misfit, both in mm^2); None = chosen by AIC.
    max_curvature_radius : upper bound on curvature x model radius along the whole
        vessel (dimensionless, < 1 so the swept tube cannot fold on itself); None = no
        bound.  When meeting it would move the model more than ``tolerance_radii``
        local radii further from a data point than the unbounded fit, the bound is
        relaxed step by step (x 1.1, 1.2, 1.4, 1.6, 1.8, never to 0.95 or more): the data
        themselves bend that tightly.  See :func:`limit_curvature`.
    tolerance_radii : the extra distance to the data, in local radii, that the bound
        may cost beyond the data's own scatter (twice the RMS distance of the data to
        the unbounded fit).

    Returns
    -------
    control_points (K, 4), lambda_s, lambda_r
    """
    K = problem.n_control
    P = np.zeros((K, 4))
    lambdas = [0.0, 0.0]
    problem.curvature = None
    problem.aic_edge = {}
    problem.radius_floor_active = False
    # Radius first: the curvature bound on the space fit is relative to the model radius.
    for slot, cols, lam in ((1, slice(3, 4), lambda_r), (0, slice(0, 3), lambda_s)):
        N, D, free_idx, fixed_idx, fv = _free_split(problem, cols)
        if fixed_idx.size:
            P[fixed_idx, cols] = fv
        NF, G, Q, b, e, y = _normal_pieces(N, D, free_idx, fixed_idx, fv, problem.data[:, cols])
        if lam is None:
            tolerance = FIDELITY_RADII * np.maximum(problem.data[:, 3], 1e-9) if slot == 0 else None
            # the radius is quantised (a voxel) in most files; positions are not
            resolution = _resolution(problem) if slot == 1 else 0.0
            lam, _, _, edge = aic_search(NF, G, Q, b, e, y, resolution=resolution, tolerance=tolerance,
                                         small_sample=slot == 1)
            if edge is not None:
                problem.aic_edge["lambda_s" if slot == 0 else "lambda_r"] = (edge, float(lam))
        P[free_idx, cols] = solve_fixed_lambda(G, Q, b, e, lam)
        if slot == 1:
            P[free_idx, 3] = _positive_radius(problem, NF, D[:, free_idx], D[:, fixed_idx], fv, y, lam,
                                              P[free_idx, 3])
        lambdas[slot] = float(lam)
    if max_curvature_radius is not None and problem.n_control > len(problem.fixed):
        pieces = _free_split(problem, slice(0, 3))
        P, problem.curvature = _bounded_fit(problem, P, lambdas[0], float(max_curvature_radius),
                                            tolerance_radii, pieces)
    return P, lambdas[0], lambdas[1]


#: the space fit keeps 95 % of the data points within this many local radii (see aic_search)
FIDELITY_RADII = 0.2
#: the precision of a centerline, as a fraction of its median radius (see aic_search)
RESOLUTION_RADII = 0.02


def _resolution(problem: PSplineProblem) -> float:
    positive = problem.data[:, 3][problem.data[:, 3] > 0]
    return RESOLUTION_RADII * (float(np.median(positive)) if positive.size else 0.0)


#: the radius control points stay at or above this fraction of the vessel's smallest data
#: radius, so the model radius (a convex combination of them) is positive by construction
RADIUS_FLOOR_FRACTION = 0.5


def _positive_radius(problem: PSplineProblem, NF, DF, DC, fixed_val, y, lam, p_free):
    """The radius control points, re-solved with a lower bound when the free fit dips under
    ``RADIUS_FLOOR_FRACTION`` x the smallest data radius.

    A clamped B-spline lies in the convex hull of its control points, so control points
    >= floor give r(u) >= floor everywhere.  The bounded problem is the same penalized
    least squares ||N p - y||^2 + lam ||D p||^2 as a stacked bounded linear least squares
    (``scipy.optimize.lsq_linear``, K <= 80 unknowns), solved only for the few vessels
    that need it (sparse data beside a thick parent: the free fit overshoots to r < 0).
    """
    positive = problem.data[:, 3][problem.data[:, 3] > 0]
    floor = RADIUS_FLOOR_FRACTION * (float(positive.min()) if positive.size else 1.0)
    p_free = np.asarray(p_free, dtype=float).reshape(-1)
    if p_free.size == 0 or p_free.min() >= floor:
        return p_free
    from scipy.optimize import lsq_linear

    root = np.sqrt(max(float(lam), 0.0))
    A = np.vstack([NF, root * DF])
    rhs = np.concatenate([y.reshape(-1), -root * (DC @ fixed_val).reshape(-1) if DC.size else np.zeros(DF.shape[0])])
    solution = lsq_linear(A, rhs, bounds=(floor, np.inf), method="bvls")
    problem.radius_floor_active = True
    return np.maximum(solution.x, floor)


def _data_distance(problem: PSplineProblem, P: np.ndarray) -> np.ndarray:
    """Distance (m,) from each data point to the spline, over the local model radius, on
    the 16-per-span samples (brute force: m x S is small)."""
    _, B0, _, _ = basis_derivatives(problem.knots, 16)
    curve = B0 @ P
    d2 = ((problem.data[:, None, :3] - curve[None, :, :3]) ** 2).sum(axis=2)
    nearest = np.argmin(d2, axis=1)
    return np.sqrt(d2[np.arange(d2.shape[0]), nearest]) / np.maximum(curve[nearest, 3], 1e-9)


def _bounded_fit(problem, P, lam, max_kr, tolerance_radii, pieces):
    """The curvature-bounded space fit, relaxing the bound only as far as the data need.

    Ladder of bounds (tightest first).  When even the loosest costs more than the
    tolerance, the misfit does not come from the bound's level but from kinks in the
    data (BraVa's back-tracking points): the tightest bound is kept.
    """
    free_kr = float(curvature_radius_product(problem.knots, P, 16)[0].max())
    m = problem.data.shape[0]
    record = {"bound": max_kr, "free_kr": free_kr, "kr": free_kr, "departure_radii": np.zeros(m)}
    if free_kr <= max_kr:
        return P, record
    base = _data_distance(problem, P)
    ladder = [c for c in max_kr * np.array([1.0, 1.1, 1.2, 1.4, 1.6, 1.8]) if c < 0.95] or [max_kr]
    tried = {}

    def attempt(i):
        if i not in tried:
            # aim 2 % under the bound: the samples miss the peaks between them by less
            Pc = limit_curvature(problem, P, lam, 0.98 * ladder[i], pieces)
            departure = np.maximum(_data_distance(problem, Pc) - base, 0.0)
            kr_samples = curvature_radius_product(problem.knots, Pc, 16)[0]
            u = basis_derivatives(problem.knots, 16)[0]
            tried[i] = (Pc, {"bound": float(ladder[i]), "free_kr": free_kr, "kr": float(kr_samples.max()),
                             "departure_radii": departure, "over_bound_t": u[kr_samples > 1.02 * ladder[i]]})
        return tried[i]

    # The bound may move the model by the tolerance plus the data's own scatter about the
    # unbounded fit (twice its RMS, in radii): sparse, noisy files (BraVa) get the room
    # their noise already takes, dense clean ones (the ICA) keep close to their data.
    allowed = tolerance_radii + 2.0 * float(np.sqrt(np.mean(base**2)))

    def within(i):
        record = attempt(i)[1]
        return bool(record["departure_radii"].max() <= allowed and record["over_bound_t"].size == 0)

    if within(0) or len(ladder) == 1:
        return attempt(0)
    if not within(len(ladder) - 1):
        # Not a matter of the bound's level: kinks in the data (BraVa), or a real hairpin
        # tighter than ~ the radius.  Keep the tightest bound and flag the data points
        # left further than allowed and where the bound was not reached (fit() reports
        # those in the swept part).
        Pc, record = attempt(0)
        record["too_far"] = record["departure_radii"] > allowed
        return Pc, record
    i = next(i for i in range(1, len(ladder)) if within(i))
    return attempt(i)


def basis_derivatives(knots: np.ndarray, samples_per_span: int = 8):
    """Sample parameters (S,) and the (S, K) basis matrices of the value, first and second
    derivative there, ``samples_per_span`` per knot span (read-only arrays)."""
    K = knots.shape[0] - DEGREE - 1
    if knots.shape[0] == K + DEGREE + 1 and np.array_equal(knots, clamped_knots(K)):
        return _uniform_basis(K, int(samples_per_span))
    return _basis(knots, samples_per_span)


def _basis(knots: np.ndarray, samples_per_span: int):
    K = knots.shape[0] - DEGREE - 1
    spans = K - DEGREE
    u = np.linspace(0.0, 1.0, spans * samples_per_span + 1)
    eye = BSpline(knots, np.eye(K), DEGREE, extrapolate=False)
    out = (u, eye(u), eye.derivative(1)(u), eye.derivative(2)(u))
    for a in out:
        a.setflags(write=False)
    return out


@functools.lru_cache(maxsize=256)
def _uniform_basis(n_control: int, samples_per_span: int):
    # A memo of a pure function of two integers (the fitted vessels' clamped uniform knots
    # depend only on K), keyed by value and returning read-only arrays: safe to share
    # between models, sessions and threads, unlike the id()-keyed caches it replaces.
    return _basis(clamped_knots(n_control), samples_per_span)


def curvature_radius_product(knots: np.ndarray, control_points: np.ndarray, samples_per_span: int = 8):
    """Curvature x radius (dimensionless) of the spline at ``samples_per_span`` samples per
    knot span, and the (S, K) value basis there."""
    _, B0, B1, B2 = basis_derivatives(knots, samples_per_span)
    d1 = B1 @ control_points[:, :3]
    d2 = B2 @ control_points[:, :3]
    r = np.maximum(B0 @ control_points[:, 3], 0.0)
    speed = np.sqrt(np.einsum("ij,ij->i", d1, d1))
    # the cross product written out: np.cross costs more than the rest on these small arrays
    cx = d1[:, 1] * d2[:, 2] - d1[:, 2] * d2[:, 1]
    cy = d1[:, 2] * d2[:, 0] - d1[:, 0] * d2[:, 2]
    cz = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    kappa = np.sqrt(cx * cx + cy * cy + cz * cz) / np.maximum(speed, 1e-300) ** 3
    return kappa * r, B0


def limit_curvature(problem: PSplineProblem, P: np.ndarray, lam: float, max_kr: float, pieces,
                    max_iterations: int = 60):
    """Bend the space fit no tighter than curvature x radius = ``max_kr``.

    A swept tube of radius r around a centerline of curvature kappa folds on itself where
    kappa r >= 1 (the inner wall's normal offset passes the centre of curvature), so the
    mesher needs kappa r < 1 with a margin.  Sparse data (BraVa: ~2 mm between points for
    0.5 mm radii, turning 30-60 degrees per step near furcations) make the AIC spline
    overshoot between points.

    The bound is the convex constraint |C''(u_s)| <= max_kr |C'(u_s)|^2 / r(u_s) at
    samples u_s (|C''| >= its normal part, so it implies the bound on kappa r); it is met
    by a local penalty sum_s w_s |C''(u_s)|^2 added to the P-spline objective, whose
    weights follow the constraint's Lagrange multipliers: multiplied up where the bound
    is broken, relaxed where it is slack.  Penalising only where the bend is too tight,
    instead of raising lambda for the whole vessel, spreads the bend over the shortest
    stretch that can hold it and keeps the AIC fit elsewhere (a larger global lambda
    does not even work: the bend moves to the clamped ends and tightens there).  The
    system keeps the P-spline's band (bandwidth = degree).

    Returns the control points (the closest to the bound reached if it was not met).
    """
    N, D, free_idx, fixed_idx, fv = pieces
    kr, _ = curvature_radius_product(problem.knots, P, 16)
    if kr.max() <= max_kr:
        return P
    _, B0, B1, B2 = basis_derivatives(problem.knots, 16)
    NF, G, Q, b, e, y = _normal_pieces(N, D, free_idx, fixed_idx, fv, problem.data[:, :3])
    B2F, B2C = B2[:, free_idx], B2[:, fixed_idx]
    c2_fixed = B2C @ fv if fixed_idx.size else np.zeros((B2.shape[0], 3))
    # weight scale: one sample's |C''|^2 on a par with one data point's squared misfit
    seed = np.trace(G) / max(np.trace(B2F.T @ B2F), 1e-300) * B2.shape[0] / max(N.shape[0], 1)
    w = np.zeros(B2.shape[0])
    A0 = G + lam * Q
    rhs0 = b - lam * e
    best = None
    for _ in range(max_iterations):
        ratio = kr / max_kr
        w = np.where(ratio > 1.0, np.maximum(w, 1e-3 * seed) * np.minimum(ratio, 3.0) ** 4,
                     w * np.sqrt(np.maximum(ratio, 0.25)))
        WB = w[:, None] * B2F
        A = A0 + WB.T @ B2F
        rhs = rhs0 - WB.T @ c2_fixed
        P = P.copy()
        P[free_idx, :3] = solve_fixed_lambda(A, np.zeros_like(A), rhs, np.zeros_like(rhs), 0.0)
        kr, _ = curvature_radius_product(problem.knots, P, 16)
        if kr.max() <= max_kr:
            return P
        if best is None or kr.max() < best[0]:
            best = (kr.max(), P)
    return best[1]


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
