"""The parts of a hexahedral mesh: one per furcation block and one per swept vessel.

A mesh is built part by part, each part a pure function of its inputs:

- a :class:`FurcationPart` of the furcation's model (inlet, outlets, tubes) and the mesh
  options (:func:`build_furcation`);
- a :class:`VesselPart` of the vessel's spline, its swept range and the two blocks it
  joins (their outlet / inlet sections and frames: :func:`sweep_vessel`).

:func:`vascmesh.mesh.assembly.assemble` joins the parts into one conforming HexMesh (a
vessel shares its first and last sections with the blocks at its ends).  An edit of the
model that changes a few vessels and furcations changes only their parts and the vessels
next to the rebuilt furcations, so :func:`vascmesh.mesh.build.remesh` rebuilds those and
reuses the rest: the same parts, bit for bit, as a full build of the edited model.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from vascmesh.errors import MeshError
from vascmesh.geometry import any_perpendicular
from vascmesh.limits import check_mesh_parameters
from vascmesh.mesh.blocks import NodeStore, optimise_furcation_block, relax_skewness, untangle_block
from vascmesh.mesh.frames import rotate_about, rotation_minimizing_frames, signed_angle
from vascmesh.mesh.furcation import furcation_block
from vascmesh.mesh.quality import swept_scaled_jacobian
from vascmesh.mesh.section import SectionTemplate, ogrid_template, swept_hexahedra
from vascmesh.mesh.solver_quality import SolverQuality, solver_quality
from vascmesh.mesh.vessel import section_parameters, section_points, smooth_section_normals

#: repairs tried, in order, on a furcation block with inverted cells. Inverted cells in a
#: block come from the fold where the daughters leave the separation surface: moving
#: the split section (where the trunk of the union of tubes ends) changes the fold's
#: height and angle; more layers make each step of the fold's opening smaller.
FURCATION_REPAIRS = (
    ("split section moved downstream (daughters 1.2 radii apart)", {"split_fraction": 1.2}),
    ("split section moved upstream (daughters 0.6 radii apart)", {"split_fraction": 0.6}),
    ("split section 1.5 radii, twice the layers", {"split_fraction": 1.5, "layer_factor": 2.0}),
    ("split section 0.4 radii, twice the layers", {"split_fraction": 0.4, "layer_factor": 2.0}),
    ("shorter separation cut, twice the layers", {"separation_scale": 0.8, "layer_factor": 2.0}),
    ("the trunk's rows from the density alone", {}),
)
#: what every repair variant keeps: the trunk's rows of the density alone (the plain
#: construction has at least :data:`vascmesh.mesh.bifurcation.TRUNK_MIN_ROWS`): on the
#: short trunks these variants make, 6 rows left BraVa BG0002.CNG's root trifurcation with
#: 17 inverted cells, 0 so
REPAIR_OPTIONS = {"trunk_min_rows": 1}

#: a block passes when its faces stay under these (checkMesh fails at skewness 4 and
#: counts an error at 90 degrees of non-orthogonality (70: a warning); a margin for the faces
#: a block shares with its vessels)
MAX_SKEWNESS = 3.9
MAX_NON_ORTHOGONALITY = 80.0
#: the minimum scaled Jacobian a block should reach (the correction stage's target); up
#: to it a block ranks by its quality, above it face-tet errors rank first
TARGET_QUALITY = 0.3

#: a block left with inverted cells after its optimisation gets its wall nodes freed when
#: they move at most this fraction of the inlet radius (:func:`vascmesh.mesh.blocks.untangle_block`;
#: the repair names the move in mm and radii): half the model's own tolerance to the data
#: (0.3 radii, p95)
UNTANGLE_MAX_MOVE = 0.15

#: the skewness relaxation keeps the minimum scaled Jacobian at or above this (or what it was)
OPTIMISE_TARGET_FLOOR = 0.3

#: blocks whose unoptimised construction already reaches this minimum scaled Jacobian
#: skip the (costly) node optimisation.
OPTIMISE_BELOW = 0.5


@dataclass(frozen=True)
class MeshOptions:
    """The parameters of a mesh (see :func:`vascmesh.mesh.build.build`).

    Raises
    ------
    MeshError : a parameter out of its range (checked on construction).
    """

    nodes: int = 48
    density: float = 0.25
    layers: tuple = (0.2, 0.4, 0.4)
    counts: tuple = (4, 4)
    grading: float | None = None

    def __post_init__(self):
        check_mesh_parameters(self.nodes, self.density, self.layers, self.counts, self.grading)  # 1.5 is no count
        object.__setattr__(self, "layers", tuple(float(x) for x in self.layers))
        object.__setattr__(self, "counts", tuple(int(c) for c in self.counts))
        if not (np.isfinite(self.density) and self.density > 0):
            raise MeshError(f"density must be a finite number > 0, got {self.density}")

    @property
    def template(self) -> SectionTemplate:
        """The O-grid section template (built on each call; :class:`MeshParts` keeps one)."""
        return ogrid_template(self.nodes, self.layers, self.counts, self.grading)


@dataclass(eq=False)
class FurcationPart:
    """A furcation block with its nodes in a block-local store and its cells' quality.

    Attributes
    ----------
    furcation : the furcation id.
    block : the block object (bifurcation, n-furcation or sector block).
    points : (P, 3) the block's own nodes, mm (its inlet and outlet sections included).
    sweeps : per sweep of the block, (S, n_nodes) local node ids, consecutive rows make cells.
    inlet : (n_nodes,) local ids of the inlet section; outlets: {daughter index: ids}.
    quality : per sweep, (S - 1, n_quads) scaled Jacobian of its cells.
    repair : the repair of :data:`FURCATION_REPAIRS` kept, or None.
    seconds : CPU seconds spent on this block.
    """

    furcation: int
    block: object
    points: np.ndarray
    sweeps: list
    inlet: np.ndarray
    outlets: dict
    quality: list
    repair: str | None = None
    seconds: float = 0.0
    quads: np.ndarray | None = field(default=None, repr=False)
    _solver: SolverQuality | None = field(default=None, init=False, repr=False)
    _skewness: float | None = field(default=None, init=False, repr=False)

    @classmethod
    def of(cls, furcation: int, block, template, repair: str | None = None) -> "FurcationPart":
        store = NodeStore()
        ids = block.allocate(store)
        points = store.points()
        sweeps = [np.stack(rows) for rows in ids["sweeps"]]
        quality = [swept_scaled_jacobian(points[rows], template.quads) for rows in sweeps]
        return cls(furcation, block, points, sweeps, np.asarray(ids["inlet"]),
                   {j: np.asarray(v) for j, v in ids["outlets"].items()}, quality, repair, quads=template.quads)

    @property
    def solver(self) -> SolverQuality:
        """checkMesh's skewness, non-orthogonality and face pyramids of the block's cells
        (computed on first use: ~0.1 s for a block of 50 k cells), leaving out the
        sections it shares with its vessels."""
        if self._solver is None:
            self._solver = self._solver_quality(tets=True)
        return self._solver

    @property
    def max_skewness(self) -> float:
        """checkMesh's largest face skewness of the block (without the face tets, a third
        of :attr:`solver`'s cost, unless :attr:`solver` is known)."""
        if self._solver is not None:
            return self._solver.max_skewness
        if self._skewness is None:
            self._skewness = self._solver_quality(tets=False).max_skewness
        return self._skewness

    def _solver_quality(self, tets: bool) -> SolverQuality:
        hexes = np.concatenate([swept_hexahedra(rows, self.quads) for rows in self.sweeps])
        interface = np.zeros(self.points.shape[0], dtype=bool)
        interface[self.inlet] = True
        for out in self.outlets.values():
            interface[out] = True
        return solver_quality(self.points, hexes, interface, tets=tets)

    def cell_rank(self) -> tuple[int, float]:
        """Sort key on the cells alone: (inverted cells, -min scaled Jacobian)."""
        return self.n_bad, -self.min_quality

    @property
    def n_cells(self) -> int:
        return int(sum(q.size for q in self.quality))

    @property
    def n_bad(self) -> int:
        """Cells with scaled Jacobian <= 0."""
        return int(sum(int((q <= 0).sum()) for q in self.quality))

    @property
    def min_quality(self) -> float:
        return min((float(q.min()) for q in self.quality if q.size), default=1.0)

    def rank(self) -> tuple:
        """Sort key: inverted cells, face-pyramid errors, skewness over :data:`MAX_SKEWNESS`,
        then the scaled Jacobian up to :data:`TARGET_QUALITY`, then checkMesh's face-tet
        errors, then the scaled Jacobian above it: a block the solver rejects ranks below
        any it accepts, and a few warped faces are never traded for a block under the
        target (ranked before the quality they traded 0.26 for 0.05 on BraVa BG0002.CNG)."""
        s = self.solver
        q = self.min_quality
        return (self.n_bad, s.pyramid_errors, round(max(s.max_skewness - MAX_SKEWNESS, 0.0), 3),
                -min(round(q, 6), TARGET_QUALITY), s.tet_errors, -q)

    def passes(self, target: float) -> bool:
        """No inverted cell, minimum scaled Jacobian >= ``target``, and the solver's checks
        pass with a margin (skewness < :data:`MAX_SKEWNESS`, non-orthogonality <
        :data:`MAX_NON_ORTHOGONALITY`)."""
        return (self.n_bad == 0 and self.min_quality >= target
                and self.solver.passes(MAX_SKEWNESS, MAX_NON_ORTHOGONALITY))


@dataclass(eq=False)
class VesselPart:
    """One vessel's sweep: all its sections (those shared with the blocks at its ends
    included) and its cells' quality.

    Attributes
    ----------
    vessel : the vessel id.
    points : (S, n_nodes, 3) section nodes, mm.
    quality : (S - 1, n_quads) scaled Jacobian of its cells.
    upstream : (furcation id, daughter index) of the block whose outlet is its first
        section, or None (an inlet).
    downstream : the furcation id whose inlet is its last section, or -1 (an outlet).
    quarters : the quarter turns q such that the last section's node i is the downstream
        inlet's node ``turn(-q)[i]``.
    twist_deg : the frame twist spread along the vessel, degrees.
    repair : what the sweep repaired (section normals), or None.
    """

    vessel: int
    points: np.ndarray
    quality: np.ndarray
    upstream: tuple | None
    downstream: int
    quarters: int = 0
    twist_deg: float = 0.0
    repair: str | None = None
    seconds: float = 0.0

    @property
    def n_sections(self) -> int:
        return int(self.points.shape[0])

    @property
    def min_quality(self) -> float:
        return float(np.min(self.quality)) if self.quality.size else 1.0


@dataclass(eq=False)
class MeshParts:
    """All the parts of a mesh of one model, and the options they were built with.

    ``furcations[f]`` is furcation f's part; ``vessels`` maps each swept vessel id to its
    part, in the model's vessel order.
    """

    options: MeshOptions
    template: SectionTemplate
    furcations: list = field(default_factory=list)
    vessels: dict = field(default_factory=dict)

    def outlet_of(self) -> dict:
        """Daughter vessel id -> (furcation id, daughter index) of the block it leaves."""
        out = {}
        for part in self.furcations:
            for j, d in enumerate(part.block.top_daughters):
                out[d.vessel] = (part.furcation, j)
        return out


@dataclass(frozen=True, eq=False)
class MovedOutlet:
    """A block outlet after a rigid motion: what the daughter's sweep reads from it."""

    vessel: int
    outlet_center: np.ndarray
    outlet_normal: np.ndarray
    outlet_e1: np.ndarray
    outlet_radius: float


@dataclass(frozen=True, eq=False)
class MovedBlock:
    """A furcation block's interface after a rigid motion (:class:`vascmesh.model.rotate.Rigid`):
    its inlet and outlet sections and frames, which the vessels it joins are swept to.

    ``original`` is the block as built (its own coordinates, before the motion)."""

    inlet_center: np.ndarray
    inlet_normal: np.ndarray
    inlet_e1: np.ndarray
    top_daughters: tuple
    original: object

    @classmethod
    def of(cls, block, rigid) -> "MovedBlock":
        base = block.original if isinstance(block, MovedBlock) else block
        outlets = tuple(MovedOutlet(int(d.vessel), rigid.apply(d.outlet_center), rigid.turn(d.outlet_normal),
                                    rigid.turn(d.outlet_e1), float(d.outlet_radius)) for d in block.top_daughters)
        return cls(rigid.apply(block.inlet_center), rigid.turn(block.inlet_normal), rigid.turn(block.inlet_e1),
                   outlets, base)


def moved_furcation_part(part: FurcationPart, rigid) -> FurcationPart:
    """``part`` moved rigidly: its nodes and its interface moved, its cells' quality (the
    scaled Jacobian and checkMesh's measures do not change under a rotation) kept."""
    moved = FurcationPart(part.furcation, MovedBlock.of(part.block, rigid), rigid.apply(part.points), part.sweeps,
                          part.inlet, part.outlets, part.quality, part.repair, 0.0, quads=part.quads)
    moved._solver, moved._skewness = part._solver, part._skewness
    return moved


def moved_vessel_part(part: "VesselPart", rigid) -> "VesselPart":
    """``part`` moved rigidly (same sections, frames and quality)."""
    return replace(part, points=rigid.apply(part.points), seconds=0.0)


def is_swept(vessel) -> bool:
    """False for a vessel inside a merged n-furcation (``t_start == t_end``: the block covers it)."""
    return bool(vessel.t_end > vessel.t_start)


def build_furcation(fid: int, furcation, template, density: float, measure_tets: bool = True,
                    outlet_e1=None) -> FurcationPart:
    """Furcation ``fid``'s block; if cells invert, :data:`FURCATION_REPAIRS` tried on this
    block alone and the best kept.

    ``outlet_e1`` (a bifurcation's only): one reference vector or None per daughter, the
    frame its outlet section is turned to (the turn spread along the daughter's sweep
    inside the block, :func:`vascmesh.mesh.bifurcation.bifurcation_block`).

    ``measure_tets=False`` leaves checkMesh's face tets unmeasured until the part's
    :attr:`FurcationPart.solver` is asked for (a remesh for a viewer never asks: a third of
    the measures' cost saved); the block is the same either way.

    The node optimisation costs 5-20x the construction, so the variants (the plain block,
    then the repairs when it has inverted cells) are built and ranked unoptimised --
    (inverted cells, -min scaled Jacobian) ranks them as the optimised blocks rank -- and
    only the best one or two are optimised (in place: no second construction).  The
    plain block is optimised first even when a repair ranks better unoptimised: its
    optimisation also untangles mildly inverted cells (BraVa P1 furcations 31, 66).
    """
    t0 = time.process_time()
    apex = furcation.apex[0] if furcation.apex is not None and len(furcation.apex) else None

    turned = {} if outlet_e1 is None else {"outlet_e1": outlet_e1}

    def construct(params):
        return furcation_block(furcation.inlet, furcation.outlets, furcation.tubes, furcation.daughters,
                               template, density, apex=apex, optimise=False, **turned, **params)

    variants = [(FurcationPart.of(fid, construct({}), template), None, {})]
    if variants[0][0].n_bad:
        for name, params in FURCATION_REPAIRS:
            try:
                variants.append((FurcationPart.of(fid, construct({**REPAIR_OPTIONS, **params}), template, name),
                                 name, params))
            except MeshError:
                continue
    order = sorted(range(len(variants)), key=lambda i: variants[i][0].cell_rank())
    best, kept = variants[order[0]][0], variants[order[0]][1]
    if best.min_quality < OPTIMISE_BELOW:
        tried = [0] + [i for i in order[:2] if i != 0]
        for i in tried:
            rough, name, _ = variants[i]
            optimise_furcation_block(rough.block, furcation.tubes, template)
            candidate = FurcationPart.of(fid, rough.block, template, name)
            if candidate.cell_rank() < best.cell_rank() or (i == order[0] and candidate.cell_rank() <= rough.cell_rank()):
                best, kept = candidate, name
            if best.n_bad == 0:
                break
    if best.n_bad or best.min_quality < TARGET_QUALITY:
        radius = float(furcation.inlet.radius)
        freed = untangle_block(best.block, template, UNTANGLE_MAX_MOVE * radius, TARGET_QUALITY)
        if freed is not None:
            did = (f"untangle {freed.inverted_before - freed.inverted_after} cell(s)"
                   if freed.inverted_after < freed.inverted_before else
                   f"raise the minimum scaled Jacobian {freed.min_before:.3f} -> {freed.min_after:.3f}")
            kept = (f"{kept}; " if kept else "") + (f"wall nodes freed to {did} (moved {freed.move_mm:.3f} mm, "
                                                    f"{freed.move_mm / radius:.2f} radii, at most)")
            best = FurcationPart.of(fid, best.block, template, kept)
    if (best.solver.max_skewness if measure_tets else best.max_skewness) >= MAX_SKEWNESS:
        if relax_skewness(best.block, template, MAX_SKEWNESS, OPTIMISE_TARGET_FLOOR):
            best = FurcationPart.of(fid, best.block, template, kept)
    best.repair = kept
    best.seconds = time.process_time() - t0
    return best


def _frames(centers, normals, first_e1, last_e1, last_axis):
    """Section frames of one vessel: a rotation-minimizing propagation from its first frame,
    and the twist to its downstream block absorbed by a quarter-turn relabelling plus a
    remainder spread along its arc length.  One curve at a time, always on the same code
    path, so a vessel's frames never depend on which other vessels are swept with it."""
    first = first_e1 if first_e1 is not None else any_perpendicular(normals[0])
    e1 = rotation_minimizing_frames(centers[None], normals[None], np.array([centers.shape[0]]), first[None])[0]
    quarters, twist = 0, 0.0
    if last_e1 is not None:
        psi = float(signed_angle(e1[-1], last_e1, last_axis))
        q = int(np.round(psi / (np.pi / 2)))
        rest = psi - q * np.pi / 2
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centers, axis=0), axis=1))])
        frac = arc / arc[-1] if arc[-1] > 0 else np.linspace(0, 1, centers.shape[0])
        e1 = rotate_about(e1, normals, rest * frac)
        quarters, twist = q % 4, float(np.degrees(rest))
    return e1, quarters, twist


#: a vessel has at least one section interval per this many degrees of twist (or of
#: tilt between its first and last sections)
MAX_TURN_PER_SECTION_DEG = 10.0


def _sweep_sections(vessel, template, t, upstream, downstream):
    """Section points (n, P, 3) of a vessel at parameters ``t``, joined to its blocks;
    with the quarter turns, the twist (deg), the normal-smoothing repair text or None,
    and the largest of twist and end-section tilt (deg)."""
    xyzr = vessel.evaluate(t)
    d = vessel.evaluate(t, derivative=1)[:, :3]
    tan = d / np.linalg.norm(d, axis=1, keepdims=True)
    c, r = xyzr[:, :3].copy(), xyzr[:, 3].copy()
    first_e1 = last_e1 = last_axis = None
    if upstream is not None:
        out = upstream[0].block.top_daughters[upstream[1]]
        first_e1 = out.outlet_e1
        c[0], tan[0], r[0] = out.outlet_center, out.outlet_normal, out.outlet_radius
    if downstream is not None:
        blk = downstream.block
        last_e1, last_axis = blk.inlet_e1, blk.inlet_normal
        c[-1], tan[-1] = blk.inlet_center, blk.inlet_normal
    normal, fix = smooth_section_normals(c, tan, r)
    repair = None
    if fix is not None and fix["ok"]:
        a, b = fix["sections"]
        repair = (f"vessel {vessel.id}: section normals smoothed over sections {a}-{b} (consecutive "
                  f"sections crossed inside the lumen, clearance {fix['min_clearance_before']:.2f}"
                  f" -> {fix['min_clearance_after']:.2f}; max tilt {fix['max_tilt_deg']:.0f} deg)")
    e1, quarters, twist = _frames(c, normal, first_e1, last_e1, last_axis)
    tilted = tan if np.any(np.abs(normal - tan) > 1e-12) else None
    pts = section_points(template.xy, c, r, e1, normal, tilted)
    tilt = float(np.degrees(np.arccos(np.clip(np.dot(normal[0], normal[-1]), -1.0, 1.0))))
    return pts, quarters, twist, repair, max(abs(twist), tilt)


def sweep_vessel(vessel, template, density: float, upstream=None, downstream=None) -> VesselPart:
    """The sweep of one vessel over its ``[t_start, t_end]``.

    Parameters
    ----------
    vessel : VesselModel.
    template, density : the O-grid and the longitudinal density (a section every
        density x local radius).
    upstream : (FurcationPart, daughter index) of the block the vessel leaves, or None.
    downstream : the FurcationPart the vessel enters, or None.

    Returns
    -------
    VesselPart

    Raises
    ------
    MeshError : the swept range is empty or the radius is not positive.
    """
    t0 = time.process_time()
    t = section_parameters(vessel, density)
    pts, quarters, twist, repair, turn = _sweep_sections(vessel, template, t, upstream, downstream)
    # a short vessel between two blocks takes their frames' mismatch in few layers: its
    # side faces warp until OpenFOAM's face tets fail, so it gets a layer every
    # MAX_TURN_PER_SECTION_DEG of twist (and of tilt between its end sections)
    need = int(np.ceil(turn / MAX_TURN_PER_SECTION_DEG))
    if need > t.size - 1:
        t = section_parameters(vessel, density, min_intervals=need)
        pts, quarters, twist, repair, turn = _sweep_sections(vessel, template, t, upstream, downstream)
    quality = swept_scaled_jacobian(pts, template.quads)
    return VesselPart(vessel=int(vessel.id), points=pts, quality=quality,
                      upstream=None if upstream is None else (int(upstream[0].furcation), int(upstream[1])),
                      downstream=-1 if downstream is None else int(downstream.furcation),
                      quarters=int(quarters), twist_deg=twist, repair=repair,
                      seconds=time.process_time() - t0)
