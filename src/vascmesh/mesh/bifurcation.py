"""Bifurcation blocks: the hexahedra between a parent's inlet section and two daughters' outlets.

Construction of a bifurcation (after Decroocq et al., MedIA 2023, section 3.2)
-------------------------------------------------------------------------------
1. The inlet section (the parent at its ``t_end``) is oriented so that its split line,
   the O-grid diameter through wall nodes 0 and N/2 (the core's middle grid line),
   lies across the daughters: ``e2`` points from the second daughter toward the
   first, ``e1 = e2 x n``. Half ``y >= 0`` of the template belongs to the first
   daughter, half ``y <= 0`` to the second.
2. A trunk of sections of the union of the tubes runs from the inlet to the split
   section, where the daughter centrelines, compared at equal arc length from the inlet
   (:func:`split_parameters`), are ``split_fraction`` mean radii apart.
3. The separation surface is the half O-grid (the template's half ``y > 0``) laid in
   the plane through the split line and ``m`` (the split normal, tilted toward the apex,
   or the bisector of the daughters' directions): a template node at polar (rho, phi)
   goes to ``c + rho D(phi) (cos phi e1 + sin phi m)`` where ``D(phi)`` is where a ray
   from the split centre leaves the furcation surface (the union of the daughter tubes,
   each a union of spheres of the 4-D curve): its boundary is the crease where the
   daughters' walls meet, over the apex -- but never more than ``separation_reach`` of
   the way to an outlet plane (:func:`separation_limit`; the crease is then rounded off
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

from dataclasses import dataclass

import numpy as np

from vascmesh.errors import MeshError
from vascmesh.geometry import any_perpendicular, unit
from vascmesh.mesh.blocks import block_quality
from vascmesh.mesh.frames import rotate_about, signed_angle
from vascmesh.mesh.tube import SubCurve, TubeFrame, radial_section, ray_exit, sphere_samples, tube_path

# Where the trunk ends (daughter centrelines this many mean radii apart). With the block
# optimisation (optimise_block), 1.2 gave the best minimum scaled Jacobian on the ICA
# furcations among 0.6, 0.9, 1.2, 1.5 (0.17, 0.44, 0.46-0.52, 0.48).
SPLIT_FRACTION = 1.2

# The trunk has at least this many rows of cells, whatever the density.  Its sections go
# from the inlet circle to the split section, the union of two tubes 1.2 mean radii
# apart: the same change of shape in every block, made in one row at density 1.  Over one
# row that change warps the faces between the O-grid's inner rings, whose cells are
# thin, beyond what checkMesh's face-tet test accepts (BraVa BG0019 at --nodes 16
# --density 1: 2150 face-tet errors, all in furcation blocks, none in vessels).  On 12
# of its blocks a minimum of 1, 3, 4, 5, 6, 8 rows left 219, 125, 41, 7, 5, 4 errors at
# the same minimum scaled Jacobian; at the defaults the ICA and the ideal bifurcation
# are meshed as before (their trunks have more rows).
TRUNK_MIN_ROWS = 6

# The separation surface stops at this fraction of the way to the outlet planes
# (:func:`separation_limit`).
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

# Constructions are compared on the cells around the fold only (see block_quality).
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
    inlet_center : (3,) mm.
    trunk : (T, n_nodes, 3) the trunk sections after the inlet, the last one is the split section.
    tubes : the two tubes the block was built along.
    upper : (n_nodes,) bool, the template nodes with ``y > 0`` (the separation's own nodes).
    separation_upper : the separation's own nodes (``separation[upper]``, the array the
        block's node store holds and the optimisation writes back into).
    crease : bool over the separation's own nodes: those on the wall (the crease over the apex).
    mirror, quarter_turn : the template's node permutations (mirror y -> -y, quarter turn).
    construction : (split_fraction, separation_reach, separation_bisects) used.
    """

    inlet_e1: np.ndarray
    inlet_normal: np.ndarray
    inlet: np.ndarray
    separation: np.ndarray
    daughters: list[DaughterSweep]
    inlet_center: np.ndarray
    trunk: np.ndarray
    tubes: list
    upper: np.ndarray
    separation_upper: np.ndarray
    crease: np.ndarray
    mirror: np.ndarray
    quarter_turn: np.ndarray
    construction: tuple = ()

    def all_tubes(self) -> list:
        """The tubes this block's wall lies on."""
        return list(self.tubes)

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


def separation_limit(split_c, directions, outlets, reach: float) -> np.ndarray:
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


def arc_parameters(tube, samples: int = 257):
    """Sampled (tau, cumulative arc length mm) of a tube's centreline."""
    tau = np.linspace(0.0, 1.0, samples)
    xyz = tube.evaluate(tau)[:, :3]
    return tau, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))]


def split_parameters(tubes, fraction: float):
    """Tube parameters (one per tube) and arc length mm where the two daughter
    centrelines, compared at equal arc length from the inlet, are ``fraction`` x their
    mean radius apart: there the trunk of the block ends and the daughters fold apart.

    Equal arc length, not equal tube parameter: a daughter cut 11 radii downstream and
    one cut 4 radii downstream have very different parameters at the same place, and a
    common parameter put the long daughter's sweep start several radii past the split
    section (its first cells folded back over it: BraVa P1 furcations 13, 31, 63).
    """
    (ta, la), (tb, lb) = arc_parameters(tubes[0]), arc_parameters(tubes[1])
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
                      separation_bisects: bool = False, trunk_min_rows: int = TRUNK_MIN_ROWS) -> BifurcationBlock:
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
    trunk_min_rows : the trunk has at least this many rows (:data:`TRUNK_MIN_ROWS`; 1:
        the density's count alone, a repair variant).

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
    centers, radii = sphere_samples(tubes)

    # Trunk: sections of the union of the tubes along their mean centreline.
    tau_split, (la, ta), (lb, tb), split_arc = split_parameters(tubes, split_fraction)
    a_t, b_t = tubes[0].evaluate(tau_split[:1]), tubes[1].evaluate(tau_split[1:])
    trunk_len = float(np.linalg.norm(0.5 * (a_t[0, :3] + b_t[0, :3]) - c0))
    n_trunk = max(int(trunk_min_rows), 1, int(round(trunk_len / (density * r0))))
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
        trunk.append(radial_section(trunk_c[k], ek1, ek2, template, dist))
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
    d_wall = np.minimum(d_wall, separation_limit(split_c, dirs, outlets, separation_reach))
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
        tube = TubeFrame(SubCurve(tubes[j], tau_split[j]), s1)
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
        layers = tube_path(tube, start, target_xy, rho, np.broadcast_to(s, (s.shape[0], xy.shape[0])))
        daughters.append(DaughterSweep(vessel=int(vessels[j]), outlet_e1=e1_out, outlet=outlet_pts,
                                       layers=layers, first_inlet=first_inlet, first_mirror=sign > 0,
                                       outlet_center=np.asarray(outlets[j].center, dtype=float),
                                       outlet_normal=n_out, outlet_radius=float(outlets[j].radius),
                                       quarters=quarters % 4))
    # the separation surface's wall nodes (the crease over the apex), in separation_upper order
    return BifurcationBlock(inlet_e1=e1, inlet_normal=n0, inlet=inlet_pts, separation=separation,
                            daughters=daughters, inlet_center=c0, trunk=np.stack(trunk), tubes=list(tubes),
                            upper=upper, separation_upper=separation[upper],
                            crease=np.isin(np.flatnonzero(upper), template.wall),
                            mirror=template.mirror, quarter_turn=template.quarter_turn,
                            construction=(float(split_fraction), float(separation_reach), bool(separation_bisects)))


def best_construction(inlet, outlets, tubes, vessels, template, density, apex, options):
    """The bifurcation block of the first of :data:`CONSTRUCTIONS` whose cells around the fold
    all reach :data:`CONSTRUCTION_GOOD`, else the best one tried (fewest inverted cells, then
    highest minimum). A construction costs ~0.03 s, the optimisation 3-30 times more, so
    the placement of the split and of the separation surface is chosen first; the block
    records its choice (``construction``)."""
    best, best_key = None, None
    for split_fraction, separation_reach, separation_bisects in CONSTRUCTIONS:
        try:
            block = bifurcation_block(inlet, outlets, tubes, vessels, template, density, apex=apex,
                                      split_fraction=split_fraction, separation_reach=separation_reach,
                                      separation_bisects=separation_bisects, **options)
        except MeshError:
            continue
        n_bad, min_quality = block_quality(block, template, fold_rows=CONSTRUCTION_ROWS)
        if best_key is None or (n_bad, -min_quality) < best_key:
            best, best_key = block, (n_bad, -min_quality)
        if n_bad == 0 and min_quality >= CONSTRUCTION_GOOD:
            break
    if best is None:
        return bifurcation_block(inlet, outlets, tubes, vessels, template, density, apex=apex, **options)
    return best
