"""Furcation blocks: the hexahedra between a parent's inlet section and the daughters' outlets.

Construction of a bifurcation (after Decroocq et al., MedIA 2023, section 3.2)
-------------------------------------------------------------------------------
1. The inlet section (the parent at its ``t_end``) is oriented so that its split line,
   the O-grid diameter through wall nodes 0 and N/2 (the core's middle grid line),
   lies across the daughters: ``e2`` points from the second daughter toward the
   first, ``e1 = e2 x n``. Half ``y >= 0`` of the template belongs to the first
   daughter, half ``y <= 0`` to the second.
2. A trunk of sections of the union of the tubes runs from the inlet to the split
   section, where the daughter centrelines, compared at equal arc length from the inlet
   (:func:`_split_parameters`), are ``split_fraction`` mean radii apart.
3. The separation surface is the half O-grid (the template's half ``y > 0``) laid in
   the plane through the split line and ``m`` (the split normal, tilted toward the apex,
   or the bisector of the daughters' directions): a template node at polar (rho, phi)
   goes to ``c + rho D(phi) (cos phi e1 + sin phi m)`` where ``D(phi)`` is where a ray
   from the split centre leaves the furcation surface (the union of the daughter tubes,
   each a union of spheres of the 4-D curve): its boundary is the crease where the
   daughters' walls meet, over the apex -- but never more than ``separation_reach`` of
   the way to an outlet plane (:func:`_separation_limit`; the crease is then rounded off
   inside the lumen).
4. Each daughter's first "section" is the O-grid folded along the split line: its
   half of the split section, and the separation surface as the other half (mirrored
   for the first daughter). Its block is swept from that folded section to the outlet
   section along the daughter's tube: every node is written in tube coordinates (tau of
   the nearest centreline point, X, Y in the tube's rotation-minimizing frame and Z
   along its tangent, in units of the tube radius) at both ends and interpolated in
   between (Z back to 0), so wall nodes stay on the tube and the fold opens gradually.
5. A few placements of the split and of the separation (:data:`CONSTRUCTIONS`) are
   built -- a construction is cheap -- and the first whose cells around the fold all
   reach :data:`CONSTRUCTION_GOOD` (else the best) is kept.
6. The block is then optimised (:func:`optimise_block`, :mod:`vascmesh.mesh.smoothing`):
   a max-min ascent of the corner scaled Jacobians over the block's free nodes (not the
   inlet / outlet sections, shared with the vessels; wall nodes slide on the tubes, the
   crease and the nodes the construction left inside the lumen move freely).

Measured (benchmarks/bench_furcation.py, nodes=48, density=0.25, counts=(4, 4)): BraVa P1,
78 bifurcations, every block valid (before: 9 blocks with 8,065 cells <= 0), 8 blocks
under 0.25 (worst 0.02: thin wall cells at a sharp crease), median 0.47; ICA 0.50 / 0.50.
Those 8 blocks have outlets cut close to the apex: the separation surface must end
inside the lumen, where the daughters' first cells share the 360 deg around its edge.
:func:`vascmesh.mesh.build.build` rebuilds them from a model whose outlets are cut 2-5
radii past the apex at that furcation only (:func:`vascmesh.model.fit.recut_outlets`):
all 8 reach 0.31-0.50, the whole mesh 0.267.

n-furcations (degree >= 3) are built by :mod:`vascmesh.mesh.nfurcation`.

All the blocks' sections are template-ordered node arrays, so a block conforms with
the vessel sweeps by sharing their inlet / outlet sections (no node merging needed).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vascmesh.errors import MeshError
from vascmesh.geometry import any_perpendicular, unit
from vascmesh.mesh.frames import rotate_about, rotation_minimizing_frames, signed_angle

TUBE_SAMPLES = 129
# Where the trunk ends (daughter centrelines this many mean radii apart). With the block
# optimisation (optimise_block), 1.2 gave the best minimum scaled Jacobian on the ICA
# furcations among 0.6, 0.9, 1.2, 1.5 (0.17, 0.44, 0.46-0.52, 0.48).
SPLIT_FRACTION = 1.2
# The separation surface stops at this fraction of the way to the outlet planes
# (:func:`_separation_limit`).
SEPARATION_REACH = 0.6
# Constructions tried by furcation_block, in order, as (split_fraction, separation_reach):
# a greedy cover of the 78 BraVa P1 bifurcations over split_fraction 0.45-1.2 x reach
# 0.25-0.7 (each pair here is the one that brings the most remaining blocks to a minimum
# scaled Jacobian >= 0.3 before optimisation): 1 construction for most blocks, all 5 for
# the ~25 hardest.
# The last three orient the separation plane by the daughters' bisector instead of the
# apex (``separation_bisects``), which saves the blocks where one daughter runs straight on.
CONSTRUCTIONS = ((1.2, 0.7, False), (0.75, 0.7, False), (0.6, 0.5, False), (0.9, 0.7, False),
                 (0.45, 0.25, False), (0.9, 0.7, True), (0.6, 0.5, True), (0.75, 0.35, True))
CONSTRUCTION_GOOD = 0.3
# Constructions are compared on the cells around the fold only (see block_min_quality).
CONSTRUCTION_ROWS = 8


@dataclass(eq=False)
class DaughterSweep:
    """One daughter's part of a furcation block.

    Attributes
    ----------
    vessel : the daughter vessel id (-1 for a virtual vessel inside the block).
    outlet_e1 : (3,) reference vector of the outlet section frame.
    outlet : (n_nodes, 3) outlet section nodes, template order, mm.
    layers : (L - 1, n_nodes, 3) the nodes of the intermediate sections, mm.
    first_inlet : (n_nodes,) bool, template nodes of the folded first section taken from
        the inlet section (the others come from the separation surface).
    first_mirror : whether the separation nodes are addressed through the template's
        mirror (the first daughter) or directly (the second).
    """

    vessel: int
    outlet_e1: np.ndarray
    outlet: np.ndarray
    layers: np.ndarray
    first_inlet: np.ndarray
    first_mirror: bool
    outlet_center: np.ndarray = None
    outlet_normal: np.ndarray = None
    outlet_radius: float = 0.0
    quarters: int = 0


@dataclass(eq=False)
class BifurcationBlock:
    """A bifurcation block (see the module docstring).

    Attributes
    ----------
    inlet_e1 : (3,) reference vector of the inlet section (its split line).
    inlet_normal : (3,) downstream normal of the inlet section.
    inlet : (n_nodes, 3) inlet section nodes, template order, mm.
    separation : (n_nodes, 3) nodes of the separation surface, meaningful only where
        the template has ``y > 0`` (the rest duplicates the inlet's split line).
    daughters : the two DaughterSweeps.
    """

    inlet_e1: np.ndarray
    inlet_normal: np.ndarray
    inlet: np.ndarray
    separation: np.ndarray
    daughters: list[DaughterSweep]
    inlet_center: np.ndarray = None

    @property
    def top_daughters(self) -> list[DaughterSweep]:
        return self.daughters

    def allocate(self, store, inlet_ids=None) -> dict:
        """Give the block's nodes global ids in ``store`` (the inlet's unless given).

        Returns ``{"inlet": ids, "sweeps": [rows per daughter], "outlets": {j: ids}}``, each
        row an (n_nodes,) id array in template order; consecutive rows make hexahedra.
        """
        inlet = store.add(self.inlet) if inlet_ids is None else inlet_ids
        trunk = store.add(self.trunk)
        split = trunk[-1]
        upper_ids = store.add(self.separation_upper)
        separation = split.copy()
        separation[self.upper] = upper_ids
        sweeps, outlets = [[inlet] + list(trunk)], {}
        for j, d in enumerate(self.daughters):
            sep_index = self.mirror if d.first_mirror else np.arange(inlet.size)
            first = np.where(d.first_inlet, split, separation[sep_index])
            mid = store.add(d.layers)
            out = store.add(d.outlet)
            sweeps.append([first] + list(mid) + [out])
            outlets[j] = out
        crease = getattr(self, "crease", None)
        return {"inlet": inlet, "sweeps": sweeps, "outlets": outlets,
                "crease": upper_ids[crease] if crease is not None else np.zeros(0, dtype=np.int64)}


class _Tube:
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
        w = np.cross(tangent, u)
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
        t = np.cross(u, w)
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
        if np.allclose(d_new, d, rtol=0, atol=1e-12):
            break
        d = d_new
    return d


def _tube_path(tube, start, xy, rho, s):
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
    t = np.cross(u, w)
    return c + r[..., None] * (xy_mid[..., :1] * u + xy_mid[..., 1:] * w + z[..., None] * t)


def _sphere_samples(curves, samples: int = 257):
    xyzr = np.concatenate([c.evaluate(np.linspace(0.0, 1.0, samples)) for c in curves], axis=0)
    return xyzr[:, :3], xyzr[:, 3]


class _SubCurve:
    """The part [a, 1] of a Curve4D, reparameterised over [0, 1]."""

    def __init__(self, curve, a: float):
        self.curve, self.a = curve, float(a)

    def evaluate(self, t, derivative: int = 0):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = self.curve.evaluate(self.a + (1 - self.a) * t, derivative)
        return out * (1 - self.a) ** derivative


def _radial_section(center, e1, e2, template, directions_dist):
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


def _separation_limit(split_c, directions, outlets, reach: float) -> np.ndarray:
    """Longest allowed separation ray (K,) mm: ``reach`` x the distance along each ray to
    the nearest outlet plane it crosses.

    Where the daughters leave the union of tubes slowly (nearly parallel daughters, or
    short daughters cut close to the apex by the model), the crease over the apex runs
    past an outlet section: the daughter's sweep then has nodes ahead of its own outlet
    and inverts whole (BraVa P1: 26 of 78 blocks). Stopping the separation surface short
    of the outlets rounds the crease off inside the lumen (an apex smoothing: the
    daughters' first wall rows cut the corner there and reach the tubes again along the
    sweep), and leaves every daughter room to open.
    """
    limit = np.full(directions.shape[0], np.inf)
    for outlet in outlets:
        n_out = unit(np.asarray(outlet.normal, dtype=float))
        ahead = float(np.dot(np.asarray(outlet.center, dtype=float) - split_c, n_out))
        along = directions @ n_out
        crossing = along > 1e-9
        limit[crossing] = np.minimum(limit[crossing], reach * max(ahead, 0.0) / along[crossing])
    return limit


def _arc_parameters(tube, samples: int = 257):
    """Sampled (tau, cumulative arc length mm) of a tube's centreline."""
    tau = np.linspace(0.0, 1.0, samples)
    xyz = tube.evaluate(tau)[:, :3]
    return tau, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))]


def _split_parameters(tubes, fraction: float):
    """Tube parameters (one per tube) and arc length mm where the two daughter
    centrelines, compared at equal arc length from the inlet, are ``fraction`` x their
    mean radius apart: there the trunk of the block ends and the daughters fold apart.

    Equal arc length, not equal tube parameter: a daughter cut 11 radii downstream and
    one cut 4 radii downstream have very different parameters at the same place, and a
    common parameter put the long daughter's sweep start several radii past the split
    section (its first cells folded back over it: BraVa P1 furcations 13, 31, 63).
    """
    (ta, la), (tb, lb) = _arc_parameters(tubes[0]), _arc_parameters(tubes[1])
    length = min(la[-1], lb[-1])
    arc = np.linspace(0.0, length, 257)
    tau_a, tau_b = np.interp(arc, la, ta), np.interp(arc, lb, tb)
    a, b = tubes[0].evaluate(tau_a), tubes[1].evaluate(tau_b)
    gap = np.linalg.norm(a[:, :3] - b[:, :3], axis=1) / (0.5 * (a[:, 3] + b[:, 3]))
    reached = np.flatnonzero(gap >= fraction)
    split_arc = 0.5 * length if reached.size == 0 else min(arc[reached[0]], 0.7 * length)
    split_arc = max(split_arc, 1e-6 * length)
    return (np.array([np.interp(split_arc, la, ta), np.interp(split_arc, lb, tb)]),
            (la, ta), (lb, tb), float(split_arc))


def bifurcation_block(inlet, outlets, tubes, vessels, template, density: float,
                      layer_factor: float = 1.0, separation_scale: float = 1.0,
                      apex=None, split_fraction: float = SPLIT_FRACTION,
                      outlet_e1=None, separation_reach: float = SEPARATION_REACH,
                      separation_bisects: bool = False) -> BifurcationBlock:
    """Build the hex block of a bifurcation.

    Parameters
    ----------
    inlet : Section (centre mm, downstream normal, radius mm) shared with the parent.
    outlets : two Sections, one per daughter.
    tubes : two Curve4D from the inlet centre to each outlet centre.
    vessels : the two daughter vessel ids (-1 for a virtual one).
    template : the SectionTemplate.
    density : longitudinal density (a section every density x radius).
    layer_factor : multiplies the number of layers of the daughters' sweeps (repair).
    separation_scale : scales the separation surface's height (< 1 shortens the cut).
    apex : optional apex point (3,) to orient the separation plane.
    split_fraction : the trunk (sections of the union of the tubes, before the split)
        ends where the daughter centrelines are this many mean radii apart; the
        separation surface then spans only the last part up to the apex, so the
        daughters' cells leave it at a steep angle.
    outlet_e1 : optional pair of reference vectors (or None) for the daughters' outlet
        sections: the outlet frame is then that vector turned by the quarter turn
        nearest to the tube's rotation-minimizing frame (``DaughterSweep.quarters``), and
        the remaining twist (at most 45 degrees) is spread along the daughter's sweep
        (used between the successive blocks of an n-furcation).

    Returns
    -------
    BifurcationBlock

    Raises
    ------
    MeshError : degenerate geometry (daughters not separated across the inlet).
    """
    xy = template.xy
    c0 = np.asarray(inlet.center, dtype=float)
    n0 = unit(np.asarray(inlet.normal, dtype=float))
    r0 = float(inlet.radius)
    # Spread direction: from daughter 2 toward daughter 1, seen in the inlet plane, by
    # the tubes' mid points (robust when the outlets bend back).
    mids = [t.evaluate(np.array([0.5]))[0, :3] for t in tubes]
    spread = mids[0] - mids[1]
    spread = spread - np.dot(spread, n0) * n0
    if np.linalg.norm(spread) < 1e-9 * max(r0, 1e-9):
        spread = any_perpendicular(n0)
    e2 = unit(spread)
    e1 = np.cross(e2, n0)
    inlet_pts = c0 + r0 * (xy[:, :1] * e1 + xy[:, 1:] * e2)
    centers, radii = _sphere_samples(tubes)

    # Trunk: sections of the union of the tubes along their mean centreline.
    tau_split, (la, ta), (lb, tb), split_arc = _split_parameters(tubes, split_fraction)
    a_t, b_t = tubes[0].evaluate(tau_split[:1]), tubes[1].evaluate(tau_split[1:])
    trunk_len = float(np.linalg.norm(0.5 * (a_t[0, :3] + b_t[0, :3]) - c0))
    n_trunk = max(1, int(round(trunk_len / (density * r0))))
    arc_k = split_arc * np.arange(1, n_trunk + 1) / n_trunk
    tau_ka, tau_kb = np.interp(arc_k, la, ta), np.interp(arc_k, lb, tb)
    tau_ka[-1], tau_kb[-1] = tau_split
    pa, pb = tubes[0].evaluate(tau_ka), tubes[1].evaluate(tau_kb)
    da, db = unit(tubes[0].evaluate(tau_ka, 1)[:, :3]), unit(tubes[1].evaluate(tau_kb, 1)[:, :3])
    trunk_c = 0.5 * (pa[:, :3] + pb[:, :3])
    trunk_n = unit(da + db)
    wall_angle = 2 * np.pi * np.arange(template.nodes) / template.nodes
    trunk = []
    for k in range(n_trunk):
        ek1 = unit(e1 - np.dot(e1, trunk_n[k]) * trunk_n[k])
        ek2 = np.cross(trunk_n[k], ek1)
        dirs = np.cos(wall_angle)[:, None] * ek1 + np.sin(wall_angle)[:, None] * ek2
        dist = ray_exit(trunk_c[k], dirs, centers, radii)
        trunk.append(_radial_section(trunk_c[k], ek1, ek2, template, dist))
    split_c, split_n = trunk_c[-1], trunk_n[-1]
    s1 = unit(e1 - np.dot(e1, split_n) * split_n)
    s2 = np.cross(split_n, s1)
    split_pts = trunk[-1]
    r_split0 = float(np.linalg.norm(split_pts[template.wall[0]] - split_c))
    r_split1 = float(np.linalg.norm(split_pts[template.wall[template.nodes // 2]] - split_c))

    # Separation plane: through the split line (s1) and the split section's normal,
    # tilted toward the apex when one is given (asymmetric daughters).
    m = split_n
    if separation_bisects:
        # The plane bisecting the daughters' directions past the split (not their
        # tangents at the split, still nearly parallel there): when one daughter runs
        # straight on and the other branches off, a plane along the trunk is seen edge-on
        # by the straight daughter and its first cells are flat (BraVa P1 furcation 74).
        far = [unit(tubes[j].evaluate(np.array([0.5 * (1.0 + tau_split[j])]))[0, :3] - split_c) for j in (0, 1)]
        bisector = far[0] + far[1]
        bisector = bisector - np.dot(bisector, s1) * s1
        if np.linalg.norm(bisector) > 1e-9 and np.dot(unit(bisector), split_n) > 0:
            m = unit(bisector)
    elif apex is not None:
        up = np.asarray(apex, dtype=float) - split_c
        up = up - np.dot(up, s1) * s1
        if np.linalg.norm(up) > 0 and np.dot(unit(up), split_n) > np.cos(np.radians(35)):
            m = unit(up)
    upper = xy[:, 1] > 1e-12
    rho = np.linalg.norm(xy, axis=1)
    phi = np.arctan2(xy[:, 1], xy[:, 0])
    wall_phi = phi[template.wall]
    wall_up = xy[template.wall, 1] > 1e-12
    dirs = np.cos(wall_phi[wall_up])[:, None] * s1 + np.sin(wall_phi[wall_up])[:, None] * m
    d_wall = ray_exit(split_c, dirs, centers, radii)
    if np.any(d_wall < 0.5 * min(r_split0, r_split1)):
        raise MeshError("furcation: the separation surface does not reach out of the split section "
                        "(daughter tubes too thin there)")
    d_wall = np.minimum(d_wall, _separation_limit(split_c, dirs, outlets, separation_reach))
    phis = np.concatenate([[0.0], wall_phi[wall_up], [np.pi]])
    ds = np.concatenate([[r_split0], d_wall, [r_split1]])
    order = np.argsort(phis)
    dist = np.interp(np.clip(phi, 0, np.pi), phis[order], ds[order])
    base = np.interp(np.clip(phi, 0, np.pi), [0, np.pi], [r_split0, r_split1])
    dist = base + separation_scale * (dist - base)
    separation = split_pts.copy()
    separation[upper] = split_c + (rho * dist)[upper, None] * (np.cos(phi)[upper, None] * s1
                                                               + np.sin(phi)[upper, None] * m)

    daughters = []
    for j, sign in enumerate((1.0, -1.0)):
        tube = _Tube(_SubCurve(tubes[j], tau_split[j]), s1)
        first_inlet = sign * xy[:, 1] >= -1e-12
        sep_index = template.mirror if sign > 0 else np.arange(template.n_nodes)
        first = np.where(first_inlet[:, None], split_pts, separation[sep_index])
        start = tube.coordinates(first)
        n_out = unit(np.asarray(outlets[j].normal, dtype=float))
        u1 = tube.u[-1] - np.dot(tube.u[-1], n_out) * n_out
        e1_out = unit(u1)
        target_xy, quarters = xy, 0
        if outlet_e1 is not None and outlet_e1[j] is not None:
            # Twist: the prescribed frame up to a quarter turn (a relabelling of the
            # template), the rest as a rotation of the sweep's target coordinates.
            psi = float(signed_angle(e1_out, unit(np.asarray(outlet_e1[j], dtype=float)), n_out))
            quarters = int(np.round(psi / (np.pi / 2)))
            rest = psi - quarters * np.pi / 2
            e1_out = rotate_about(e1_out, n_out, rest)
            cos_r, sin_r = np.cos(rest), np.sin(rest)
            target_xy = np.c_[cos_r * xy[:, 0] - sin_r * xy[:, 1], sin_r * xy[:, 0] + cos_r * xy[:, 1]]
        outlet_pts = (np.asarray(outlets[j].center, dtype=float)
                      + float(outlets[j].radius) * (xy[:, :1] * e1_out + xy[:, 1:] * np.cross(n_out, e1_out)))
        r_mean = float(np.mean(tube.radii))
        n_layers = max(3, int(np.ceil(layer_factor * tube.length_mm / (density * r_mean))))
        s = np.linspace(0.0, 1.0, n_layers + 1)[1:-1][:, None]
        layers = _tube_path(tube, start, target_xy, rho, np.broadcast_to(s, (s.shape[0], xy.shape[0])))
        daughters.append(DaughterSweep(vessel=int(vessels[j]), outlet_e1=e1_out, outlet=outlet_pts,
                                       layers=layers, first_inlet=first_inlet, first_mirror=sign > 0,
                                       outlet_center=np.asarray(outlets[j].center, dtype=float),
                                       outlet_normal=n_out, outlet_radius=float(outlets[j].radius),
                                       quarters=quarters % 4))
    block = BifurcationBlock(inlet_e1=e1, inlet_normal=n0, inlet=inlet_pts, separation=separation,
                             daughters=daughters, inlet_center=c0)
    block.trunk = np.stack(trunk)
    block.tubes = list(tubes)
    block.upper = upper
    block.separation_upper = separation[upper]
    # the separation surface's wall nodes (the crease over the apex), in separation_upper order
    block.crease = np.isin(np.flatnonzero(upper), template.wall)
    block.mirror = template.mirror
    return block


def _nfurcation(inlet, outlets, tubes, vessels, template, density, apex=None, **options):
    """Bifurcation block, or an n-furcation block (:mod:`vascmesh.mesh.nfurcation`)."""
    if len(tubes) == 2:
        block = bifurcation_block(inlet, outlets, tubes, vessels, template, density, apex=apex, **options)
        block.quarter_turn = template.quarter_turn
        return block
    from vascmesh.mesh.nfurcation import nfurcation_block
    return nfurcation_block(inlet, outlets, tubes, vessels, template, density, **options)


def furcation_block(inlet, outlets, tubes, vessels, template, density: float, apex=None, **options):
    """The block of a furcation (see the module docstring).

    Parameters are those of :func:`bifurcation_block` (``options``: layer_factor,
    separation_scale, split_fraction, and ``optimise`` (default True): run
    :func:`optimise_block`); ``outlets``, ``tubes`` and ``vessels`` have one entry per
    daughter, in the model's order.

    Returns
    -------
    a block with ``inlet_e1``, ``inlet_normal``, ``inlet_center``, ``top_daughters`` (one
    DaughterSweep per real daughter, in order) and ``allocate(store)``.

    Raises
    ------
    MeshError : fewer than 2 daughters, or degenerate geometry.
    """
    degree = len(tubes)
    if degree < 2:
        raise MeshError(f"furcation at inlet centre {np.round(np.asarray(inlet.center), 3).tolist()} has "
                        f"{degree} daughter(s): a furcation needs at least 2")
    optimise = options.pop("optimise", True)
    if degree == 2 and not {"split_fraction", "separation_reach", "separation_bisects"} & set(options):
        block = _best_construction(inlet, outlets, tubes, vessels, template, density, apex, options)
    else:
        block = _nfurcation(inlet, outlets, tubes, vessels, template, density,
                            apex=apex if degree == 2 else None, **options)
    if optimise:
        optimise_furcation_block(block, tubes, template)
    return block


def optimise_furcation_block(block, tubes, template) -> None:
    """Optimise, in place, a block built by :func:`furcation_block` with
    ``optimise=False`` (the same nodes as building it with ``optimise=True``, without
    constructing it again): :func:`optimise_block` with the wall held on the union of
    spheres sampled along ``tubes`` and the tubes of its sub-blocks."""
    centers, radii = _sphere_samples(_all_tubes(block, tubes))
    optimise_block(block, template, centers, radii)


def block_min_quality(block, template, fold_rows: int | None = None) -> tuple[int, float]:
    """(number of cells with scaled Jacobian <= 0, minimum scaled Jacobian) of a block.

    ``fold_rows``: only the cells of the last ``fold_rows`` section pairs of the trunk and
    the first ``fold_rows`` of each daughter sweep (around the fold, where a bifurcation
    block's poor cells are; the rest is swept along single tubes); None: all cells.
    """
    from vascmesh.mesh.quality import swept_scaled_jacobian

    store = _LocalStore()
    ids = block.allocate(store)
    pts = store.points()
    n_bad, min_quality = 0, np.inf
    for k, sweep in enumerate(ids["sweeps"]):
        rows = np.stack(sweep)
        if fold_rows is not None:
            rows = rows[-fold_rows - 1:] if k == 0 else rows[:fold_rows + 1]
        cell = swept_scaled_jacobian(pts[rows], template.quads)
        n_bad += int((cell <= 0).sum())
        min_quality = min(min_quality, float(cell.min()))
    return n_bad, min_quality


def _best_construction(inlet, outlets, tubes, vessels, template, density, apex, options):
    """The bifurcation block of the first of :data:`CONSTRUCTIONS` whose cells all reach
    :data:`CONSTRUCTION_GOOD`, else the best one tried (fewest inverted cells, then
    highest minimum). A construction costs ~0.03 s, the optimisation 3-30 times more, so
    the placement of the split and of the separation surface is chosen first."""
    key = (id(inlet), tuple(id(t) for t in tubes), id(template), float(density),
           tuple(sorted((k, repr(v)) for k, v in options.items())))
    remembered = _CHOSEN.get(key)
    if remembered is not None and remembered[0] is inlet:
        split_fraction, separation_reach, separation_bisects = remembered[1]
        return _nfurcation(inlet, outlets, tubes, vessels, template, density, apex=apex,
                           split_fraction=split_fraction, separation_reach=separation_reach,
                           separation_bisects=separation_bisects, **options)
    best, best_key, chosen = None, None, None
    for split_fraction, separation_reach, separation_bisects in CONSTRUCTIONS:
        try:
            block = _nfurcation(inlet, outlets, tubes, vessels, template, density, apex=apex,
                                split_fraction=split_fraction, separation_reach=separation_reach,
                                separation_bisects=separation_bisects, **options)
        except MeshError:
            continue
        n_bad, min_quality = block_min_quality(block, template, fold_rows=CONSTRUCTION_ROWS)
        if best_key is None or (n_bad, -min_quality) < best_key:
            best, best_key = block, (n_bad, -min_quality)
            chosen = (split_fraction, separation_reach, separation_bisects)
        if n_bad == 0 and min_quality >= CONSTRUCTION_GOOD:
            break
    if best is None:
        return _nfurcation(inlet, outlets, tubes, vessels, template, density, apex=apex, **options)
    if len(_CHOSEN) >= 1024:
        _CHOSEN.clear()
    # the inlet Section itself is kept with the choice, so its id cannot be reused
    _CHOSEN[key] = (inlet, chosen)
    return best


# The construction chosen for a furcation, by identity of its inlet section, tubes and
# template: a caller that ranks the unoptimised block and then builds it optimised (as
# mesh.build does) pays for the search once.
_CHOSEN: dict = {}


def _all_tubes(block, tubes):
    """The real tubes and those of every sub-block (virtual group tubes, group tubes)."""
    found = list(tubes)
    stack = [block]
    while stack:
        b = stack.pop()
        if hasattr(b, "children"):  # an n-furcation block (vascmesh.mesh.nfurcation)
            found.extend(getattr(b.first, "tubes", []))
            stack.extend(c for c in b.children if c is not None)
        else:
            found.extend(getattr(b, "tubes", []))
    return found


class _LocalStore:
    """A node store like build's, that remembers the arrays it was given so that new
    coordinates can be written back into them (in place)."""

    def __init__(self):
        self.arrays: list[np.ndarray] = []
        self.count = 0

    def add(self, xyz: np.ndarray) -> np.ndarray:
        n = int(np.prod(xyz.shape[:-1]))
        ids = np.arange(self.count, self.count + n, dtype=np.int64).reshape(xyz.shape[:-1])
        self.arrays.append(xyz)
        self.count += n
        return ids

    def points(self) -> np.ndarray:
        return np.concatenate([a.reshape(-1, 3) for a in self.arrays], axis=0)

    def write_back(self, points: np.ndarray) -> None:
        start = 0
        for a in self.arrays:
            n = int(np.prod(a.shape[:-1]))
            a[...] = points[start:start + n].reshape(a.shape)
            start += n


def block_cells(block, template):
    """The block's own node store, hexahedra (local ids), fixed and wall node masks.

    Returns
    -------
    (store, hexahedra (H, 8), fixed (P,) bool, wall (P,) bool): the fixed nodes are the
    inlet and outlet sections (shared with the vessels); the wall nodes those of the
    template's wall in every row.
    """
    store = _LocalStore()
    ids = block.allocate(store)
    quads = template.quads
    hexes, wall = [], np.zeros(store.count, dtype=bool)
    for sweep in ids["sweeps"]:
        rows = np.stack(sweep)
        wall[rows[:, template.wall].ravel()] = True
        hexes.append(np.concatenate([rows[:-1][:, quads], rows[1:][:, quads]], axis=2).reshape(-1, 8))
    # The crease (the separation surface's boundary, where the daughters' walls meet)
    # is not held on the tubes: the wedge there makes the daughters' first wall cells
    # thin, and letting the optimisation round it off is what lifts them (an apex
    # smoothing; the crease is a line of the surface, so it stays within a fraction of a
    # cell of it).
    wall[np.asarray(ids.get("crease", []), dtype=np.int64)] = False
    fixed = np.zeros(store.count, dtype=bool)
    fixed[ids["inlet"]] = True
    for out in ids["outlets"].values():
        fixed[out] = True
    return store, np.concatenate(hexes), fixed, wall


def optimise_block(block, template, centers: np.ndarray, radii: np.ndarray, **options) -> None:
    """Raise the worst scaled Jacobians of a block in place (see
    :func:`vascmesh.mesh.smoothing.optimise_hexahedra`); wall nodes stay on the union of
    spheres ``centers`` (S, 3) mm, ``radii`` (S,) mm (the furcation surface)."""
    from vascmesh.mesh.smoothing import optimise_hexahedra, sphere_projector

    store, hexes, fixed, wall = block_cells(block, template)
    pts = store.points()
    new = optimise_hexahedra(pts, hexes, fixed, wall=wall, project=sphere_projector(centers, radii), **options)
    store.write_back(new)
