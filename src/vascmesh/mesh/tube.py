"""Tube geometry shared by the furcation blocks: a tube's sampled frame and coordinates,
ray exits from a union of spheres, sweeps in tube coordinates, radial sections.

A furcation tube is a Curve4D (x, y, z, r over t in [0, 1]); its lumen is the union of the
spheres of radius r(t) centred on the curve.
"""

from __future__ import annotations

import numpy as np

from vascmesh.geometry import unit
from vascmesh.mesh.frames import rotation_minimizing_frames

TUBE_SAMPLES = 129


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of (..., 3) arrays, component by component: the same operations
    (``a1 b2 - a2 b1``, ...) without np.cross's axis handling, which costs more than the
    arithmetic on the blocks' (n, 3) arrays (27 000 calls per whole-brain mesh)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


class TubeFrame:
    """A daughter tube sampled once: centres, radii, tangents and a rotation-minimizing frame."""

    def __init__(self, curve, e1_start: np.ndarray, samples: int = TUBE_SAMPLES):
        self.curve = curve
        self.tau = np.linspace(0.0, 1.0, samples)
        xyzr = curve.evaluate(self.tau)
        self.centers = xyzr[:, :3]
        self.radii = xyzr[:, 3]
        self.tangents = unit(curve.evaluate(self.tau, derivative=1)[:, :3])
        self.u = rotation_minimizing_frames(self.centers[None], self.tangents[None],
                                            np.array([samples]), e1_start[None])[0]
        self.length_mm = float(np.linalg.norm(np.diff(self.centers, axis=0), axis=1).sum())

    def frame(self, tau: np.ndarray):
        """Centre, radius and frame (u, w) at parameters ``tau`` (any shape)."""
        flat = np.clip(np.ravel(tau), 0.0, 1.0)
        xyzr = self.curve.evaluate(flat)
        tangent = unit(self.curve.evaluate(flat, derivative=1)[:, :3])
        u = np.stack([np.interp(flat, self.tau, self.u[:, i]) for i in range(3)], axis=1)
        u = unit(u - np.einsum("ni,ni->n", u, tangent)[:, None] * tangent)
        w = cross(tangent, u)
        shape = np.shape(tau)
        return (xyzr[:, :3].reshape(shape + (3,)), xyzr[:, 3].reshape(shape),
                u.reshape(shape + (3,)), w.reshape(shape + (3,)))

    def coordinates(self, points: np.ndarray) -> np.ndarray:
        """Tube coordinates (tau, X, Y, Z) of points (K, 3): tau of the nearest centreline
        point, X, Y in the tube frame and Z along the tangent there, in units of the tube
        radius, so that ``c + r (X u + Y w + Z t)`` gives the point back exactly.

        Why the nearest point and not the first normal plane through the point: on a
        sharply bent daughter (wide bifurcations of the whole-brain networks turn 60-70
        degrees in 3 radii) points of the separation surface lie ahead of every normal
        plane of the tube, and were sent to the outlet (tau = 1), inverting the whole
        sweep. The nearest point always exists; Z is 0 except before the tube's start
        (points behind its first normal plane) and is taken back to 0 along the sweep.
        """
        # (K, M) squared distances, one coordinate at a time (an inner axis of 3 is slow)
        dist2 = np.zeros((points.shape[0], self.centers.shape[0]))
        for i in range(3):
            rel = points[:, i, None] - self.centers[None, :, i]
            rel *= rel
            dist2 += rel
        m = np.argmin(dist2, axis=1)
        # Refine on the segment pair around the sampled nearest point: the foot of the
        # perpendicular on each chord, clipped to it.
        rows = np.arange(points.shape[0])
        lo = np.clip(m - 1, 0, self.tau.size - 2)
        best_tau = self.tau[m].copy()
        best_d2 = dist2[rows, m]
        for seg in (lo, np.minimum(lo + 1, self.tau.size - 2)):
            a, b = self.centers[seg], self.centers[seg + 1]
            ab = b - a
            f = np.clip(np.einsum("ki,ki->k", points - a, ab) / np.maximum(np.einsum("ki,ki->k", ab, ab), 1e-300),
                        0.0, 1.0)
            d2 = np.einsum("ki,ki->k", points - a - f[:, None] * ab, points - a - f[:, None] * ab)
            better = d2 < best_d2
            best_tau = np.where(better, self.tau[seg] + f * (self.tau[seg + 1] - self.tau[seg]), best_tau)
            best_d2 = np.where(better, d2, best_d2)
        tau = best_tau
        c, r, u, w = self.frame(tau)
        t = cross(u, w)
        d = points - c
        return np.stack([tau, np.einsum("ki,ki->k", d, u) / r, np.einsum("ki,ki->k", d, w) / r,
                         np.einsum("ki,ki->k", d, t) / r], axis=1)


def ray_exit(origin: np.ndarray, directions: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance along each ray from ``origin`` to where it leaves a union of spheres.

    The exit of the connected part containing the origin: starting at 0, jump to the
    farthest exit of the spheres that contain the current point until it stops
    moving (a ray that leaves the surface and re-enters farther is cut at the first exit).

    Parameters
    ----------
    origin : (3,) mm. directions : (K, 3) unit vectors. centers : (S, 3) mm; radii (S,) mm.

    Returns
    -------
    (K,) distances in mm (0 where the origin lies outside every sphere).
    """
    rel = centers - origin  # (S, 3)
    b = directions @ rel.T  # (K, S) projection of the centre on the ray
    c = np.einsum("si,si->s", rel, rel) - radii ** 2
    disc = b ** 2 - c[None]
    hit = disc >= 0
    root = np.sqrt(np.where(hit, disc, 0.0))
    t_in = np.where(hit, b - root, np.inf)
    t_out = np.where(hit, b + root, -np.inf)
    d = np.zeros(directions.shape[0])
    for _ in range(200):
        inside = (t_in <= d[:, None] + 1e-12) & (t_out >= d[:, None])
        d_new = np.where(inside, t_out, -np.inf).max(axis=1)
        d_new = np.maximum(d_new, d)
        # np.allclose(d_new, d, rtol=0, atol=1e-12) for these finite distances, without its
        # general-case cost (half of this function's time on a whole-brain network)
        if (np.abs(d_new - d) <= 1e-12).all():
            break
        d = d_new
    return d


def tube_path(tube, start, xy, rho, s):
    """Nodes at schedule values ``s`` (L, K) along the tube-coordinate paths from
    ``start`` (K, 4: tau, X, Y, Z) to (1, template xy, 0): tau, X, Y linear, the
    tangential offset Z taken back to 0 quadratically (it only exists near the fold)."""
    tau = (1 - s) * start[None, :, 0] + s
    xy_mid = (1 - s)[..., None] * start[None, :, 1:3] + s[..., None] * xy[None]
    # Polar blend of the radius so that wall nodes sweep round the tube instead of
    # cutting chords; weight by the template radius (1 at the wall, 0 at the centre).
    rho0 = np.linalg.norm(start[:, 1:3], axis=1)
    rho_polar = (1 - s) * rho0[None] + s * rho[None]
    rho_cart = np.linalg.norm(xy_mid, axis=2)
    safe = np.where(rho_cart > 1e-12, rho_cart, 1.0)
    factor = np.where(rho_cart > 1e-12, rho_polar / safe, 1.0)
    factor = 1 + (factor - 1) * np.clip(rho, 0, 1)[None]
    xy_mid = xy_mid * factor[..., None]
    z = (1 - s) ** 2 * start[None, :, 3]
    c, r, u, w = tube.frame(tau)
    t = cross(u, w)
    return c + r[..., None] * (xy_mid[..., :1] * u + xy_mid[..., 1:] * w + z[..., None] * t)


def sphere_samples(curves, samples: int = 257):
    xyzr = np.concatenate([c.evaluate(np.linspace(0.0, 1.0, samples)) for c in curves], axis=0)
    return xyzr[:, :3], xyzr[:, 3]


class SubCurve:
    """The part [a, 1] of a Curve4D, reparameterised over [0, 1]."""

    def __init__(self, curve, a: float):
        self.curve, self.a = curve, float(a)

    def evaluate(self, t, derivative: int = 0):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = self.curve.evaluate(self.a + (1 - self.a) * t, derivative)
        return out * (1 - self.a) ** derivative


def radial_section(center, e1, e2, template, directions_dist):
    """Template nodes placed by rays: a node at polar (rho, phi) goes to
    ``center + rho D(phi) (cos phi e1 + sin phi e2)``, D interpolated periodically
    between the wall nodes' distances ``directions_dist`` (N,)."""
    xy = template.xy
    rho = np.linalg.norm(xy, axis=1)
    phi = np.arctan2(xy[:, 1], xy[:, 0]) % (2 * np.pi)
    n = template.nodes
    wall_phi = 2 * np.pi * np.arange(n + 1) / n
    dist = np.interp(phi, wall_phi, np.concatenate([directions_dist, directions_dist[:1]]))
    return center + (rho * dist)[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
