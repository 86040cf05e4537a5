"""n-furcation blocks (degree >= 3): the hexahedra of a furcation with three or more daughters.

Moved out of :mod:`vascmesh.mesh.furcation` (which keeps the bifurcation block and calls
:func:`nfurcation_block` for degree >= 3).

Decomposition into successive bifurcation blocks: the daughters are split into two groups at the
widest angular gap (:func:`daughter_groups`); a group of several daughters continues along a
virtual tube (the mean of its tubes) to a section where a second block (recursively) separates
them, its tubes being cubic Hermite curves from that section to the members' outlets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vascmesh.geometry import unit
from vascmesh.mesh.frames import perpendicular
from vascmesh.mesh.furcation import BifurcationBlock, DaughterSweep, _sphere_samples, bifurcation_block

# n-furcations: where the virtual tube of a group of daughters may end (tube parameters,
# tried in order) and how clear of the other group its outlet must be (x its radius).
GROUP_END_CANDIDATES = np.linspace(0.4, 0.85, 10)
GROUP_END_CLEARANCE = 0.1


class _HermiteTube:
    """A cubic Hermite curve in (x, y, z, r): a tube from a section to an outlet section."""

    def __init__(self, p0, d0, p1, d1):
        self.p0, self.d0, self.p1, self.d1 = (np.asarray(a, dtype=float) for a in (p0, d0, p1, d1))

    def evaluate(self, t, derivative: int = 0):
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, 1.0)[:, None]
        if derivative == 0:
            h = (2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2)
        else:
            h = (6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1, -6 * t**2 + 6 * t, 3 * t**2 - 2 * t)
        return h[0] * self.p0 + h[1] * self.d0 + h[2] * self.p1 + h[3] * self.d1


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


def _group_end(member_tubes, other_tubes) -> float:
    """Tube parameter where a group's virtual tube ends (the next bifurcation block begins):
    the first of GROUP_END_CANDIDATES where the virtual outlet's wall circle lies outside
    every tube of the other group by GROUP_END_CLEARANCE x its radius (else the block's
    separation surface would reach past the virtual outlet)."""
    centers, radii = _sphere_samples(other_tubes)
    angle = 2 * np.pi * np.arange(24) / 24
    for end in GROUP_END_CANDIDATES:
        virtual = _GroupTube(member_tubes, end)
        c = virtual.evaluate(np.array([1.0]))[0]
        n = unit(virtual.evaluate(np.array([1.0]), derivative=1)[0, :3])
        e1 = perpendicular(n)
        e2 = np.cross(n, e1)
        ring = c[:3] + c[3] * (np.cos(angle)[:, None] * e1 + np.sin(angle)[:, None] * e2)
        depth = (np.linalg.norm(ring[:, None] - centers[None], axis=2) - radii[None]).min()
        if depth > GROUP_END_CLEARANCE * c[3]:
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

    def _turn(self, quarters):
        perm = np.arange(self.first.mirror.size)
        for _ in range(int(quarters) % 4):
            perm = self.first.quarter_turn[perm]
        return perm


def nfurcation_block(inlet, outlets, tubes, vessels, template, density, **options):
    """An n-furcation (degree >= 3) decomposed into successive bifurcation blocks (a group of
    two daughters gets a bifurcation block).

    Parameters are those of :func:`vascmesh.mesh.furcation.bifurcation_block`.

    Returns
    -------
    NFurcationBlock
    """
    from vascmesh.mesh.furcation import _nfurcation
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
        virtual = _GroupTube(member_tubes, _group_end(member_tubes, others))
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
            sub_tubes.append(_HermiteTube(np.r_[section.center, section.radius], np.r_[chord * normal, r1 - section.radius],
                                          np.r_[c1, r1], np.r_[chord * n1, r1 - section.radius]))
        child = _nfurcation(section, [outlets[k] for k in members], sub_tubes, [vessels[k] for k in members],
                            template, density, **options)
        first_tubes.append(virtual); first_outlets.append(section); first_vessels.append(-1)
        children_specs.append(child)
    outlet_e1 = [None if c is None else c.inlet_e1 for c in children_specs]
    first = bifurcation_block(inlet, first_outlets, first_tubes, first_vessels, template, density,
                              outlet_e1=outlet_e1, **options)
    first.quarter_turn = template.quarter_turn
    return NFurcationBlock(first=first, children=children_specs, members=groups, degree=degree)
