"""n-furcation blocks (degree >= 3): the hexahedra of a furcation with three or more daughters.

:mod:`vascmesh.mesh.bifurcation` builds the bifurcation blocks, this module the blocks of
degree >= 3 (:func:`geometric_block` dispatches on the degree). Two constructions; for a
trifurcation both are built and the one with fewer inverted cells, then the higher minimum
scaled Jacobian, is kept (:func:`vascmesh.mesh.blocks.block_quality`).

Sector block (:func:`sector_block`, option (a) of the issue: non-planar trifurcations and the
merged close bifurcations). Decomposing a trifurcation whose daughters leave together (three
daughters 120 degrees apart) into two successive bifurcations leaves the second block no room:
the group's members separate where the first block's separation ends, ~1-1.5 radii before their
outlets, and hundreds of cells invert whatever the virtual tube's length. The sector block
splits the trunk once, three ways. The split lines must be grid lines of the O-grid (a fold
through a cell inverts it), so the template is cut along its core's middle lines: daughter
``h`` gets the half ``y >= 0``, daughters ``p`` and ``q`` the quarters ``x <= 0, y <= 0`` and
``x >= 0, y <= 0``. Separation 1 (h | p, q) is the template half ``y > 0`` standing on the
diameter, in two quarter planes through the axis; separation 2 (p | q) is the half ``x > 0``
standing on the bent line made of the split radius toward the p-q crease and separation 1's
mid line; the three meet on the axis at the triple point. Each daughter's first section is
its part of the split section plus its two separation pieces (mirrored where needed), a full
template, swept to its outlet in its tube's coordinates. The physical sectors are the
daughters' azimuths (120 degrees each on the stress network) while the template's are
180 / 90 / 90: the trunk sections between the inlet (shared with the parent, regular) and the
split section warp their angles gradually (a smooth ramp), and the separation half-planes
stand at the creases (the notch of the union of tubes between two daughters at the split).
Wall nodes of the sweeps are moved back onto their tube (the interpolation in tube
coordinates leaves crease nodes up to 0.3 radius off it) unless that costs the sweep's
minimum scaled Jacobian more than a fifth.

Decomposition (:func:`_decomposed_block`, for planar trifurcations, where a daughter runs
along the trunk axis and sectors around the axis do not exist, and for degree >= 4): the
daughters are split into two groups at the widest angular gap (:func:`daughter_groups`); a
group of several daughters continues along a virtual tube (the mean of its tubes) to a
section where a second block (recursively) separates them, its tubes cubic Hermite curves
from that section to the members' outlets. The twist between blocks is a quarter-turn
relabelling plus a spread remainder. It needs room: the model cuts a planar n-furcation's
outlets 3 radii past the apexes (``nfurcation_outlet_cut_radii``, option (b)), and several
clearances for the end of the virtual tube are tried (:data:`GROUP_CLEARANCES`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from vascmesh.errors import MeshError
from vascmesh.geometry import any_perpendicular, unit
from vascmesh.mesh.bifurcation import (TRUNK_MIN_ROWS, BifurcationBlock, DaughterSweep, best_construction,
                                       bifurcation_block)
from vascmesh.mesh.blocks import block_quality
from vascmesh.mesh.tube import SubCurve, TubeFrame, ray_exit, sphere_samples, tube_path
from vascmesh.model.geometry import HermiteTube

# n-furcations: where the virtual tube of a group of daughters may end (tube parameters,
# tried in order) and how clear of the other group its outlet must be (x its radius).
GROUP_END_CANDIDATES = np.linspace(0.4, 0.85, 10)
GROUP_END_CLEARANCE = 0.1




class _GroupTube:
    """The virtual tube of a group of daughters over [0, ``end``] of their tubes (reparameterised
    to [0, 1]): centre the mean of their centres, radius the mean over the group of (own radius
    + half the distance to that centre): between the members' mean radius and the circle
    enclosing them (which would grow so fast that it would stay fused with the other
    group's tubes)."""

    def __init__(self, tubes, end: float):
        self.tubes, self.end = list(tubes), float(end)

    def _value(self, t):
        tau = self.end * np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, 1.0)
        xyzr = np.stack([tube.evaluate(tau) for tube in self.tubes])  # (m, n, 4)
        center = xyzr[:, :, :3].mean(axis=0)
        radius = (0.5 * np.linalg.norm(xyzr[:, :, :3] - center[None], axis=2) + xyzr[:, :, 3]).mean(axis=0)
        return np.c_[center, radius]

    def evaluate(self, t, derivative: int = 0):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if derivative == 0:
            return self._value(t)
        # central differences (one-sided at the ends): the radius is not polynomial.
        h = 1e-5
        lo, hi = np.clip(t - h, 0, 1), np.clip(t + h, 0, 1)
        return (self._value(hi) - self._value(lo)) / (hi - lo)[:, None]


def daughter_groups(inlet, tubes) -> tuple[list[int], list[int]]:
    """Split the daughters of an n-furcation into two groups, by single linkage on the angles
    between their directions seen from the inlet centre (toward each tube's middle): the
    longest link of the minimum spanning tree is the widest gap between daughters.

    Returns
    -------
    two lists of daughter indices (the first holds daughter 0).
    """
    c0 = np.asarray(inlet.center, dtype=float)
    d = unit(np.stack([t.evaluate(np.array([0.5]))[0, :3] for t in tubes]) - c0)
    angle = np.arccos(np.clip(d @ d.T, -1.0, 1.0))
    n = len(tubes)
    # Prim's minimum spanning tree on a handful of daughters.
    in_tree, links = [0], []
    while len(in_tree) < n:
        rest = [k for k in range(n) if k not in in_tree]
        sub = angle[np.ix_(in_tree, rest)]
        i, j = np.unravel_index(np.argmin(sub), sub.shape)
        links.append((in_tree[i], rest[j], sub[i, j]))
        in_tree.append(rest[j])
    cut = int(np.argmax([w for _, _, w in links]))
    group = {0}
    kept = [(a, b) for k, (a, b, _) in enumerate(links) if k != cut]
    changed = True
    while changed:
        changed = False
        for a, b in kept:
            if (a in group) != (b in group):
                group |= {a, b}
                changed = True
    first = sorted(group)
    return first, [k for k in range(n) if k not in group]


def _group_end(member_tubes, other_tubes, clearance: float = GROUP_END_CLEARANCE) -> float:
    """Tube parameter where a group's virtual tube ends (the next bifurcation block begins):
    the first of GROUP_END_CANDIDATES where the virtual outlet's wall circle lies outside
    every tube of the other group by GROUP_END_CLEARANCE x its radius (else the block's
    separation surface would reach past the virtual outlet)."""
    centers, radii = sphere_samples(other_tubes)
    angle = 2 * np.pi * np.arange(24) / 24
    for end in GROUP_END_CANDIDATES:
        virtual = _GroupTube(member_tubes, end)
        c = virtual.evaluate(np.array([1.0]))[0]
        n = unit(virtual.evaluate(np.array([1.0]), derivative=1)[0, :3])
        e1 = any_perpendicular(n)
        e2 = np.cross(n, e1)
        ring = c[:3] + c[3] * (np.cos(angle)[:, None] * e1 + np.sin(angle)[:, None] * e2)
        depth = (np.linalg.norm(ring[:, None] - centers[None], axis=2) - radii[None]).min()
        if depth > clearance * c[3]:
            return float(end)
    return float(GROUP_END_CANDIDATES[-1])


@dataclass(eq=False)
class NFurcationBlock:
    """An n-furcation as successive bifurcation blocks (see :func:`furcation_block`).

    ``first`` is the bifurcation block at the inlet; ``children[j]`` the block (bifurcation
    or n-furcation) that continues the first block's daughter j when it is a group's
    virtual tube, else None; ``members[j]`` the real daughter indices of that daughter.
    """

    first: BifurcationBlock
    children: list
    members: list
    degree: int

    @property
    def inlet_e1(self):
        return self.first.inlet_e1

    @property
    def inlet_normal(self):
        return self.first.inlet_normal

    @property
    def inlet_center(self):
        return self.first.inlet_center

    @property
    def top_daughters(self) -> list[DaughterSweep]:
        out = [None] * self.degree
        for j, child in enumerate(self.children):
            if child is None:
                out[self.members[j][0]] = self.first.daughters[j]
            else:
                for k, sweep in zip(self.members[j], child.top_daughters):
                    out[k] = sweep
        return out

    def allocate(self, store, inlet_ids=None) -> dict:
        """As :meth:`BifurcationBlock.allocate`; ``outlets`` keyed by real daughter index."""
        ids = self.first.allocate(store, inlet_ids)
        sweeps, outlets = list(ids["sweeps"]), {}
        for j, child in enumerate(self.children):
            if child is None:
                outlets[self.members[j][0]] = ids["outlets"][j]
                continue
            # The virtual outlet's frame is the child's inlet frame turned by q quarter
            # turns: its node i sits where the child's node turn(-q)[i] does.
            q = self.first.daughters[j].quarters
            virtual = ids["outlets"][j]
            child_inlet = np.empty_like(virtual)
            child_inlet[self._turn(-q)] = virtual
            sub = child.allocate(store, child_inlet)
            sweeps.extend(sub["sweeps"])
            for k, out in sub["outlets"].items():
                outlets[self.members[j][k]] = out
        return {"inlet": ids["inlet"], "sweeps": sweeps, "outlets": outlets}

    def all_tubes(self) -> list:
        """The tubes of the first block and of every child block."""
        found = self.first.all_tubes()
        for child in self.children:
            if child is not None:
                found.extend(child.all_tubes())
        return found

    def _turn(self, quarters):
        perm = np.arange(self.first.mirror.size)
        for _ in range(int(quarters) % 4):
            perm = self.first.quarter_turn[perm]
        return perm


def nfurcation_block(inlet, outlets, tubes, vessels, template, density, depth: int = 0, **options):
    """An n-furcation (degree >= 3) decomposed into successive bifurcation blocks (a group of
    two daughters gets a bifurcation block).

    Parameters are those of :func:`vascmesh.mesh.furcation.bifurcation_block`; ``depth`` is
    how deep this block is nested in a decomposition (see :func:`_decomposed_block`).

    Returns
    -------
    NFurcationBlock
    """
    degree = len(tubes)
    if degree == 3:
        # Both constructions, kept by their unoptimised cells: (inverted cells, -min scaled
        # Jacobian). The sector block fails (MeshError) on planar trifurcations.
        candidates = []
        for make in (sector_block, partial(_decomposed_block, depth=depth)):
            try:
                candidates.append(make(inlet, outlets, tubes, vessels, template, density, **options))
            except MeshError:
                continue
        if not candidates:
            raise MeshError("trifurcation: neither the sector block nor the decomposition could be built")
        return min(candidates, key=lambda b: _rank(b, template))
    return _decomposed_block(inlet, outlets, tubes, vessels, template, density, depth=depth, **options)


def _rank(block, template) -> tuple[int, float]:
    """Sort key of a block: (cells with scaled Jacobian <= 0, -min scaled Jacobian)."""
    n_bad, worst = block_quality(block, template)
    return n_bad, -worst


def _decomposed_block(inlet, outlets, tubes, vessels, template, density, depth: int = 0, **options):
    """An n-furcation as successive bifurcation blocks (see the module docstring), the best
    of :data:`GROUP_CLEARANCES` (where the group's virtual tube ends decides how much room
    both blocks get; no single value suits every shape).

    A group of three or more daughters is itself decomposed, with fewer clearances the deeper
    it is nested (all at the top, half one level down, the first below): trying all of them at
    every level cost 4^depth builds, minutes for the 8-furcation of a looped graph."""
    candidates = []
    for clearance in GROUP_CLEARANCES[: max(1, len(GROUP_CLEARANCES) >> depth)]:
        try:
            candidates.append(_decomposition(inlet, outlets, tubes, vessels, template, density,
                                             group_clearance=clearance, depth=depth, **options))
        except MeshError:
            continue
        if _rank(candidates[-1], template)[0] == 0:
            break
    if not candidates:
        raise MeshError(f"{len(tubes)}-furcation: no decomposition into bifurcation blocks could be built")
    return min(candidates, key=lambda b: _rank(b, template))


#: clearances (x the virtual outlet radius) tried, in order, for the end of a group's virtual tube.
GROUP_CLEARANCES = (0.1, 0.3, 0.2, 0.45)


def _decomposition(inlet, outlets, tubes, vessels, template, density, group_clearance=GROUP_END_CLEARANCE,
                   depth: int = 0, **options):
    from vascmesh.model.base import Section

    degree = len(tubes)
    groups = daughter_groups(inlet, tubes)
    first_tubes, first_outlets, first_vessels, children_specs = [], [], [], []
    for members in groups:
        if len(members) == 1:
            k = members[0]
            first_tubes.append(tubes[k]); first_outlets.append(outlets[k]); first_vessels.append(vessels[k])
            children_specs.append(None)
            continue
        member_tubes = [tubes[k] for k in members]
        others = [tubes[k] for k in range(degree) if k not in members]
        virtual = _GroupTube(member_tubes, _group_end(member_tubes, others, group_clearance))
        end = virtual.evaluate(np.array([1.0]))[0]
        normal = unit(virtual.evaluate(np.array([1.0]), derivative=1)[0, :3])
        section = Section(center=end[:3].copy(), normal=normal, radius=float(end[3]))
        # The group's own tubes: from the virtual section to each member's outlet, C1 there
        # (cubic Hermite, end derivatives of chord length, radius linear).
        sub_tubes = []
        for k in members:
            c1, n1, r1 = (np.asarray(outlets[k].center, float), unit(np.asarray(outlets[k].normal, float)),
                          float(outlets[k].radius))
            chord = float(np.linalg.norm(c1 - section.center))
            sub_tubes.append(HermiteTube(np.r_[section.center, section.radius], np.r_[chord * normal, r1 - section.radius],
                                          np.r_[c1, r1], np.r_[chord * n1, r1 - section.radius]))
        child = geometric_block(section, [outlets[k] for k in members], sub_tubes, [vessels[k] for k in members],
                                template, density, depth=depth + 1, **options)
        first_tubes.append(virtual); first_outlets.append(section); first_vessels.append(-1)
        children_specs.append(child)
    outlet_e1 = [None if c is None else c.inlet_e1 for c in children_specs]
    first = bifurcation_block(inlet, first_outlets, first_tubes, first_vessels, template, density,
                              outlet_e1=outlet_e1, **options)
    return NFurcationBlock(first=first, children=children_specs, members=groups, degree=degree)


# ---------------------------------------------------------------------------------------
# The sector block of a trifurcation (three daughters around the trunk).

#: the sector block's trunk ends where every pair of daughter centrelines is this many
#: mean radii apart (cf. SPLIT_FRACTION of the bifurcation block).
SECTOR_SPLIT_FRACTION = 1.0


def _circular_mid(a: float, b: float) -> float:
    """The azimuth halfway from ``a`` counter-clockwise to ``b`` (radians)."""
    return a + 0.5 * ((b - a) % (2 * np.pi))


def _warp(phi: np.ndarray, knots_phi: np.ndarray, knots_psi: np.ndarray, blend: float) -> np.ndarray:
    """Template angle -> physical angle: the piecewise-linear map through the knots, blended
    with the identity (``blend`` 0 at the regular inlet, 1 at the split section)."""
    p = np.mod(phi, 2 * np.pi)
    return (1 - blend) * p + blend * np.interp(p, knots_phi, knots_psi)


@dataclass(eq=False)
class SectorBlock:
    """A trifurcation block with the inlet split into three sectors (see :func:`sector_block`).

    Attributes
    ----------
    inlet_e1, inlet_normal, inlet_center : the inlet section's frame (shared with the parent).
    inlet : (n_nodes, 3) inlet section, template order, mm.
    trunk : (T, n_nodes, 3) trunk sections, the last one is the split section.
    separation1 : (n_nodes, 3) the first separation surface (own nodes where y > 0).
    separation2 : (n_nodes, 3) the second separation surface (own nodes where x > 0).
    daughters : one DaughterSweep per daughter, in the model's order.
    folded : per daughter, how its first section is taken (see :meth:`allocate`).
    """

    inlet_e1: np.ndarray
    inlet_normal: np.ndarray
    inlet_center: np.ndarray
    inlet: np.ndarray
    trunk: np.ndarray
    separation1: np.ndarray
    separation2: np.ndarray
    daughters: list
    folded: list
    upper: np.ndarray
    right: np.ndarray
    mirror_y: np.ndarray
    mirror_x: np.ndarray
    tubes: list
    first_y: np.ndarray  # template nodes of the split section the "half" daughter takes
    first_x: np.ndarray  # ... and the group's right and left daughters take
    last_x: np.ndarray

    def all_tubes(self) -> list:
        """The tubes this block's wall lies on."""
        return list(self.tubes)

    @property
    def top_daughters(self) -> list[DaughterSweep]:
        return self.daughters

    def first_sections(self, split, sep1, sep2):
        """Each daughter's folded first section, from split section, separations (template order)."""
        out = []
        for kind in self.folded:
            if kind == "half":  # its half y >= 0 of the split section, separation 1 folded
                out.append(np.where(self.first_y[:, None] if split.ndim == 2 else self.first_y, split,
                                    sep1[self.mirror_y]))
            elif kind == "right":  # group section x >= 0, separation 2 folded
                out.append(np.where(self.first_x[:, None] if split.ndim == 2 else self.first_x, sep1,
                                    sep2[self.mirror_x]))
            else:  # "left": group section x <= 0, separation 2 as it is
                out.append(np.where(self.last_x[:, None] if split.ndim == 2 else self.last_x, sep1, sep2))
        return out

    def allocate(self, store, inlet_ids=None) -> dict:
        """As :meth:`vascmesh.mesh.furcation.BifurcationBlock.allocate`."""
        inlet = store.add(self.inlet) if inlet_ids is None else inlet_ids
        trunk = store.add(self.trunk)
        split = trunk[-1]
        sep1 = split.copy()
        sep1[self.upper] = store.add(self.separation1[self.upper])
        sep2 = sep1.copy()
        sep2[self.right] = store.add(self.separation2[self.right])
        sweeps, outlets = [[inlet] + list(trunk)], {}
        for j, (d, first) in enumerate(zip(self.daughters, self.first_sections(split, sep1, sep2))):
            mid = store.add(d.layers)
            out = store.add(d.outlet)
            sweeps.append([first] + list(mid) + [out])
            outlets[j] = out
        return {"inlet": inlet, "sweeps": sweeps, "outlets": outlets}


def _sector_split_parameter(tubes, fraction: float) -> float:
    tau = np.linspace(0.0, 1.0, 257)
    xyzr = [t.evaluate(tau) for t in tubes]
    gap = np.full(tau.size, np.inf)
    for i in range(len(tubes)):
        for j in range(i + 1, len(tubes)):
            a, b = xyzr[i], xyzr[j]
            gap = np.minimum(gap, np.linalg.norm(a[:, :3] - b[:, :3], axis=1) / (0.5 * (a[:, 3] + b[:, 3])))
    reached = np.flatnonzero(gap >= fraction)
    if reached.size == 0:
        return 0.5
    return float(min(max(tau[reached[0]], 0.05), 0.7))


def _onto_surface(layers: np.ndarray, template, project, share: float = 1.0) -> np.ndarray:
    """Move the wall nodes of swept sections (L, n_nodes, 3) onto the furcation surface and
    carry each wall node's displacement inward, weighted by the template radius squared.

    A crease node of the folded first section lies on its daughter's tube but, in that
    tube's coordinates, off its unit circle: the interpolated sweep would then leave the
    surface by up to 0.3 radius halfway to the outlet. ``share`` < 1 moves only part way."""
    if layers.shape[0] == 0:
        return layers
    xy = template.xy
    n_wall = template.nodes
    wall = template.wall
    flat = layers[:, wall].reshape(-1, 3)
    disp = (project(flat) - flat).reshape(layers.shape[0], n_wall, 3)
    phi = np.arctan2(xy[:, 1], xy[:, 0]) % (2 * np.pi)
    pos = phi / (2 * np.pi) * n_wall
    lo = np.floor(pos).astype(int) % n_wall
    hi = (lo + 1) % n_wall
    w = (pos - np.floor(pos))[None, :, None]
    weight = share * (np.einsum("ij,ij->i", xy, xy))[None, :, None]
    return layers + weight * ((1 - w) * disp[:, lo] + w * disp[:, hi])


def sector_block(inlet, outlets, tubes, vessels, template, density: float, layer_factor: float = 1.0,
                 split_fraction: float = SECTOR_SPLIT_FRACTION, half: int | None = None,
                 trunk_min_rows: int = TRUNK_MIN_ROWS, **_ignored) -> SectorBlock:
    """Build the sector block of a trifurcation.

    Parameters
    ----------
    inlet : Section shared with the parent (centre mm, downstream normal, radius mm).
    outlets, tubes, vessels : three of each, one per daughter (model order).
    template : the SectionTemplate; density : a section every density x radius.
    layer_factor : multiplies the layers of the daughters' sweeps (repair).
    split_fraction : the trunk ends where every pair of daughter centrelines is this many
        mean radii apart.
    half : the daughter that gets half of the split section (default: the one standing
        apart, :func:`daughter_groups`).
    trunk_min_rows : the trunk has at least this many rows (as for a bifurcation block,
        :data:`vascmesh.mesh.bifurcation.TRUNK_MIN_ROWS`): a short trunk with 2 rows leaves its
        wall-ring cells long and warped next to the split section.

    Returns
    -------
    SectorBlock

    Raises
    ------
    MeshError : degenerate geometry (daughters not around the trunk).
    """
    from scipy.spatial import cKDTree

    from vascmesh.mesh.frames import rotate_about
    from vascmesh.mesh.quality import swept_scaled_jacobian
    from vascmesh.mesh.smoothing import sphere_projector

    if len(tubes) != 3:
        raise MeshError(f"sector block: a trifurcation has 3 daughters, got {len(tubes)}")
    xy = template.xy
    n_nodes, n_wall = xy.shape[0], template.nodes
    c0 = np.asarray(inlet.center, dtype=float)
    n0 = unit(np.asarray(inlet.normal, dtype=float))
    r0 = float(inlet.radius)
    centers, radii = sphere_samples(tubes)
    if half is None:
        groups = daughter_groups(inlet, tubes)
        half = groups[0][0] if len(groups[0]) == 1 else groups[1][0]

    # Split section: centre the mean of the daughter centres, normal their mean tangent.
    tau_split = _sector_split_parameter(tubes, split_fraction)
    ev = np.stack([t.evaluate(np.array([tau_split]))[0] for t in tubes])
    split_c = ev[:, :3].mean(axis=0)
    split_n = unit(sum(unit(t.evaluate(np.array([tau_split]), 1)[0, :3]) for t in tubes))
    # Daughter azimuths around the split normal, seen from the split centre, by each tube's
    # point halfway from the split to its outlet.
    u0 = any_perpendicular(split_n)
    w0 = np.cross(split_n, u0)
    far = np.stack([t.evaluate(np.array([0.5 * (1 + tau_split)]))[0, :3] for t in tubes]) - split_c
    far = far - np.outer(far @ split_n, split_n)
    if np.min(np.linalg.norm(far, axis=1)) < 0.2 * r0:
        raise MeshError("sector block: a daughter runs along the trunk axis (planar trifurcation)")
    alpha = np.arctan2(far @ w0, far @ u0)
    ccw = [half] + [k for k in np.argsort((alpha - alpha[half]) % (2 * np.pi)) if k != half]
    h, p, q = ccw  # counter-clockwise: h, then p, then q

    def crease(a, b):
        # The crease between two neighbouring daughters at the split section: the notch
        # (least exit distance) of the union of tubes between their azimuths; with equal
        # radii it is the bisector, with unequal ones it leans toward the thinner daughter.
        span = (b - a) % (2 * np.pi)
        az = a + span * np.linspace(0.05, 0.95, 73)
        dist = ray_exit(split_c, np.cos(az)[:, None] * u0 + np.sin(az)[:, None] * w0, centers, radii)
        k = int(np.argmin(dist))
        return float(az[k]) if 0 < k < az.size - 1 else _circular_mid(a, b)

    th_qh = crease(alpha[q], alpha[h])
    th_hp = crease(alpha[h], alpha[p])
    th_pq = crease(alpha[p], alpha[q])
    # Template sectors: y >= 0 (phi in [0, pi]) -> h; phi in [pi, 3pi/2] -> p; [3pi/2, 2pi] -> q.
    psi = np.array([th_qh, th_hp, th_pq, th_qh + 2 * np.pi])
    psi = th_qh + np.concatenate([[0.0], np.cumsum(np.diff(psi) % (2 * np.pi))])
    knots_phi = np.array([0.0, np.pi, 1.5 * np.pi, 2 * np.pi])
    # Frame offset: the template angle nearest the physical one on average.
    offset = float(np.angle(np.exp(1j * (psi[:3] - knots_phi[:3])).mean()))
    knots_psi = psi - offset
    e1s = np.cos(offset) * u0 + np.sin(offset) * w0  # template x at the split section
    # The inlet frame: the split frame carried back onto the inlet plane.
    e1 = unit(e1s - np.dot(e1s, n0) * n0)
    e2 = np.cross(n0, e1)
    inlet_pts = c0 + r0 * (xy[:, :1] * e1 + xy[:, 1:] * e2)

    rho = np.linalg.norm(xy, axis=1)
    phi = np.arctan2(xy[:, 1], xy[:, 0]) % (2 * np.pi)
    wall_phi = 2 * np.pi * np.arange(n_wall) / n_wall
    # Trunk: sections of the union of tubes from the inlet to the split section, their
    # angles warped gradually from the template's (inlet) to the sectors' (split).
    trunk_len = float(np.linalg.norm(split_c - c0))
    n_trunk = max(int(trunk_min_rows), 2, int(round(trunk_len / (density * r0))))
    tau_k = tau_split * np.arange(1, n_trunk + 1) / n_trunk
    evk = np.stack([t.evaluate(tau_k) for t in tubes])  # (3, T, 4)
    trunk_c = evk[:, :, :3].mean(axis=0)
    trunk_n = unit(sum(unit(t.evaluate(tau_k, 1)[:, :3]) for t in tubes))
    trunk_c[-1], trunk_n[-1] = split_c, split_n
    trunk = []
    for k in range(n_trunk):
        blend = 0.5 - 0.5 * np.cos(np.pi * (k + 1) / n_trunk)  # smooth start, full warp at the split
        ek1 = unit(e1s - np.dot(e1s, trunk_n[k]) * trunk_n[k])
        ek2 = np.cross(trunk_n[k], ek1)
        wall_psi = _warp(wall_phi, knots_phi, knots_psi, blend)
        dirs = np.cos(wall_psi)[:, None] * ek1 + np.sin(wall_psi)[:, None] * ek2
        dist = ray_exit(trunk_c[k], dirs, centers, radii)
        if np.any(dist <= 0):
            raise MeshError("sector block: the trunk leaves the union of the daughter tubes")
        d_node = np.interp(phi, np.r_[wall_phi, 2 * np.pi], np.r_[dist, dist[:1]])
        node_psi = _warp(phi, knots_phi, knots_psi, blend)
        trunk.append(trunk_c[k] + (rho * d_node)[:, None] * (np.cos(node_psi)[:, None] * ek1
                                                            + np.sin(node_psi)[:, None] * ek2))
    split_pts = trunk[-1]
    s1 = unit(e1s - np.dot(e1s, split_n) * split_n)
    s2 = np.cross(split_n, s1)

    def azimuth_dir(a):
        return np.cos(a) * s1 + np.sin(a) * s2

    def split_radius(node_phi):
        k = template.wall[int(round(node_phi / (2 * np.pi) * n_wall)) % n_wall]
        return float(np.linalg.norm(split_pts[k] - split_c))

    m = split_n
    a_qh, a_hp, a_pq = azimuth_dir(knots_psi[0]), azimuth_dir(knots_psi[1]), azimuth_dir(knots_psi[2])

    def stand(angles, base_dir_lo, base_dir_hi, d_lo, d_hi, node_angles, node_rho, a_hi=np.pi):
        """Nodes of a separation surface made of two quarter planes: angle in [0, pi/2] in
        span(base_dir_lo, m), angle in [pi/2, pi] in span(base_dir_hi, m); wall by ray exit."""
        def direction(a):
            a = np.atleast_1d(a)
            lo = a <= 0.5 * np.pi
            return np.where(lo[:, None], np.cos(a)[:, None] * base_dir_lo[None],
                            -np.cos(a)[:, None] * base_dir_hi[None]) + np.sin(a)[:, None] * m[None]
        d_wall = ray_exit(split_c, unit(direction(angles)), centers, radii)
        if np.any(d_wall < 0.3 * min(d_lo, d_hi)):
            raise MeshError("sector block: a separation surface does not reach out of the split section")
        a_all = np.r_[0.0, angles, a_hi]
        d_all = np.r_[d_lo, d_wall, d_hi]
        order = np.argsort(a_all)
        dist = np.interp(node_angles, a_all[order], d_all[order])
        return split_c + (node_rho * dist)[:, None] * unit(direction(node_angles))

    # Separation 1 (between h and the group p, q): the template half y > 0, phi in (0, pi).
    upper = xy[:, 1] > 1e-12
    wall_up = np.flatnonzero(upper[template.wall])
    sep1 = split_pts.copy()
    sep1[upper] = stand(wall_phi[wall_up], a_qh, a_hp, split_radius(0.0), split_radius(np.pi),
                        phi[upper], rho[upper])
    # Separation 2 (between p and q): the template half x > 0, standing on the group
    # section's line x = 0 (split radius toward th_pq, then separation 1's mid line).
    right = xy[:, 0] > 1e-12
    phi_r = np.arctan2(xy[:, 1], xy[:, 0])  # (-pi, pi]; (-pi/2, pi/2) where x > 0
    wall_right = np.flatnonzero(right[template.wall])
    top = sep1[template.wall[n_wall // 4]]
    d_top = float(np.linalg.norm(top - split_c))
    sep2 = sep1.copy()
    wall_angles = 0.5 * (phi_r[template.wall][wall_right] + 0.5 * np.pi)  # (0, pi/2)
    sep2[right] = stand(wall_angles, a_pq, a_pq, split_radius(1.5 * np.pi), d_top,
                        0.5 * (phi_r[right] + 0.5 * np.pi), rho[right], a_hi=0.5 * np.pi)

    mirror_y = template.mirror
    dist_x, mirror_x = cKDTree(xy).query(xy * np.array([-1.0, 1.0]))
    if dist_x.max() > 1e-9:
        raise MeshError("section template is not symmetric in x (internal error)")
    folded = ["half" if j == h else ("left" if j == p else "right") for j in range(3)]
    block = SectorBlock(inlet_e1=e1, inlet_normal=n0, inlet_center=c0, inlet=inlet_pts, trunk=np.stack(trunk),
                        separation1=sep1, separation2=sep2, daughters=[], folded=folded, upper=upper, right=right,
                        mirror_y=mirror_y, mirror_x=mirror_x, tubes=list(tubes),
                        first_y=xy[:, 1] >= -1e-12, first_x=xy[:, 0] >= -1e-12, last_x=xy[:, 0] <= 1e-12)
    firsts = block.first_sections(split_pts, sep1, sep2)
    # each daughter's sweep stays on its own tube (the union's nearest sphere can belong to
    # a neighbour where the tubes still overlap)
    own = [sphere_projector(*sphere_samples([SubCurve(t, tau_split)])) for t in tubes]
    for j in range(3):
        first = firsts[j]
        sub = SubCurve(tubes[j], tau_split)
        t0 = unit(sub.evaluate(np.array([0.0]), 1)[0, :3])
        # The daughter's frame: the rotation about its tangent that best lines its folded
        # section's tube coordinates up with the template (least squares angle).
        e_start = unit(s1 - np.dot(s1, t0) * t0)
        for _ in range(2):
            tube = TubeFrame(sub, e_start)
            start = tube.coordinates(first)
            X, Y = start[:, 1], start[:, 2]
            beta = np.arctan2(np.sum(xy[:, 0] * Y - xy[:, 1] * X), np.sum(xy[:, 0] * X + xy[:, 1] * Y))
            e_start = rotate_about(e_start, t0, beta)
        tube = TubeFrame(sub, e_start)
        start = tube.coordinates(first)
        n_out = unit(np.asarray(outlets[j].normal, dtype=float))
        e1_out = unit(tube.u[-1] - np.dot(tube.u[-1], n_out) * n_out)
        outlet_pts = (np.asarray(outlets[j].center, dtype=float)
                      + float(outlets[j].radius) * (xy[:, :1] * e1_out + xy[:, 1:] * np.cross(n_out, e1_out)))
        r_mean = float(np.mean(tube.radii))
        n_layers = max(3, int(np.ceil(layer_factor * tube.length_mm / (density * r_mean))))
        s = np.linspace(0.0, 1.0, n_layers + 1)[1:-1][:, None]
        layers = tube_path(tube, start, xy, rho, np.broadcast_to(s, (s.shape[0], n_nodes)))
        # Onto the surface, fully or halfway, unless that costs more than a fifth of the
        # sweep's worst scaled Jacobian (where the fold is tight the interpolated nodes are
        # the safer ones).
        ends = (first[None], outlet_pts[None])
        raw_min = swept_scaled_jacobian(np.concatenate([ends[0], layers, ends[1]]), template.quads).min()
        for share in (1.0, 0.5):
            moved = _onto_surface(layers, template, own[j], share)
            if swept_scaled_jacobian(np.concatenate([ends[0], moved, ends[1]]), template.quads).min() >= 0.8 * raw_min:
                layers = moved
                break
        block.daughters.append(DaughterSweep(vessel=int(vessels[j]), outlet_e1=e1_out, outlet=outlet_pts,
                                             layers=layers, first_inlet=None, first_mirror=False,
                                             outlet_center=np.asarray(outlets[j].center, dtype=float),
                                             outlet_normal=n_out, outlet_radius=float(outlets[j].radius)))
    return block


def geometric_block(inlet, outlets, tubes, vessels, template, density, apex=None, depth: int = 0, **options):
    """The unoptimised block of a furcation: a bifurcation block (of the construction named
    in ``options``, else the best of :data:`vascmesh.mesh.bifurcation.CONSTRUCTIONS`) or an
    n-furcation block (degree >= 3).

    Parameters are those of :func:`vascmesh.mesh.bifurcation.bifurcation_block`; ``depth``:
    the nesting in an n-furcation's decomposition (0 for a furcation of the network).

    Raises
    ------
    MeshError : fewer than 2 daughters, or degenerate geometry.
    """
    degree = len(tubes)
    if degree < 2:
        raise MeshError(f"furcation at inlet centre {np.round(np.asarray(inlet.center), 3).tolist()} has "
                        f"{degree} daughter(s): a furcation needs at least 2")
    if degree > 2:
        return nfurcation_block(inlet, outlets, tubes, vessels, template, density, depth=depth, **options)
    if {"split_fraction", "separation_reach", "separation_bisects"} & set(options):
        return bifurcation_block(inlet, outlets, tubes, vessels, template, density, apex=apex, **options)
    return best_construction(inlet, outlets, tubes, vessels, template, density, apex, options)
