"""Assembly of the whole hexahedral mesh from a NetworkModel.

Stages (each timed in ``mesh.timings``, CPU seconds):

1. furcation blocks: each built, its cells checked (:func:`swept_scaled_jacobian` on its
   own sections) and, if some invert, rebuilt with the next repair of
   :data:`FURCATION_REPAIRS` -- only that block is rebuilt and re-checked; a bifurcation
   block still under :data:`RECUT_BELOW` is rebuilt from a model with that furcation's
   outlets cut further past the apex (:func:`_recut_poor_blocks`);
2. vessel sections: parameters, centres, normals (repaired where consecutive sections
   cross inside the lumen, :func:`smooth_section_normals`), frames for all vessels in
   one batched rotation-minimizing propagation, twist absorption;
3. vessel sweeps: the nodes of each vessel in one broadcast, its cells checked;
4. assembly, once: global node ids, (H, 8) connectivity (int32 while the node count
   allows it: half the memory of int64), regions, sections, wall and cap faces, all
   written into preallocated arrays.

Every section of the mesh (vessel sections, furcation inlet / outlet sections, the
intermediate sections of the furcation blocks, the folded first sections of each
daughter sweep) is one row of node indices in template order. A vessel shares its
first and last rows with the furcation blocks at its ends, so the mesh is conforming
by construction: no KD-tree merge, no duplicate nodes, no hanging faces. The cells are
then one gather: the hexahedra of a pair of consecutive rows ``(a, b)`` are
``[a[quads], b[quads]]``, and the wall faces ``[a[e0], a[e1], b[e1], b[e0]]`` over the
template's wall edges.
"""

from __future__ import annotations

import time

import numpy as np

from vascmesh.errors import MeshError, TopologyError
from vascmesh.limits import check_mesh_parameters
from vascmesh.mesh.hexmesh import HexMesh
from vascmesh.mesh.quality import swept_scaled_jacobian
from vascmesh.mesh.section import ogrid_template
from vascmesh.mesh.vessel import (section_parameters, section_points, smooth_section_normals,
                                  vessel_frames)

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
)


class _Points:
    """Append-only node store: blocks of coordinates, contiguous global ids."""

    def __init__(self):
        self.blocks: list[np.ndarray] = []
        self.count = 0

    def add(self, xyz: np.ndarray) -> np.ndarray:
        xyz = np.asarray(xyz, dtype=np.float64)
        n = int(np.prod(xyz.shape[:-1]))
        ids = np.arange(self.count, self.count + n, dtype=np.int64).reshape(xyz.shape[:-1])
        self.blocks.append(xyz.reshape(-1, 3))
        self.count += n
        return ids

    def array(self) -> np.ndarray:
        return np.concatenate(self.blocks, axis=0) if self.blocks else np.empty((0, 3))


def _furcation_block(furcation, template, density, params):
    from vascmesh.mesh.furcation import furcation_block

    apex = furcation.apex[0] if getattr(furcation, "apex", None) is not None and len(furcation.apex) else None
    return furcation_block(furcation.inlet, furcation.outlets, furcation.tubes, furcation.daughters,
                           template, density, apex=apex, **params)


def build(model, nodes: int = 48, density: float = 0.25, layers=(0.2, 0.4, 0.4), counts=(4, 4),
          grading: float | None = None, allow_invalid: bool = False, progress=None) -> HexMesh:
    """Mesh a NetworkModel with structured, flow-oriented hexahedra.

    Parameters
    ----------
    model : NetworkModel (``vascmesh.model.fit``).
    nodes : nodes on each cross-section circumference, a multiple of 8.
    density : longitudinal density: one cross section every ``density x radius`` of
        centreline length (local radius; dimensionless).
    layers : O-grid radial fractions of the radius: (wall ring, middle ring, core),
        summing to 1.
    counts : cell layers in the (wall ring, middle ring); the core has
        (nodes/4) x (nodes/4) quads.
    grading : optional geometric ratio between consecutive wall-ring cell thicknesses
        toward the wall (< 1: thinner cells at the wall, for boundary layers).
    allow_invalid : return a mesh with inverted cells instead of raising.
    progress : optional callable ``progress(stage: str, fraction: float)``.

    Returns
    -------
    HexMesh, with ``repaired`` listing the automatic repairs made, ``cell_quality`` the
    scaled Jacobian of every cell and ``timings`` the CPU seconds of each stage. A
    bifurcation whose block stays under :data:`RECUT_BELOW` is meshed with its outlets
    cut further past the apex (listed in ``repaired``: "outlets cut A radii past the
    apex"); the vessel splines are the model's and ``model`` itself is not modified.

    Raises
    ------
    TopologyError : the network has loops (only trees can be swept).
    MeshError : invalid parameters, or cells with scaled Jacobian <= 0 that the repair
        could not fix (``regions`` lists the vessels / furcations), unless
        ``allow_invalid``.
    """
    report = progress or (lambda stage, fraction: None)
    check_mesh_parameters(nodes, density, layers, counts, grading, model=model)  # before allocating
    if density <= 0:
        raise MeshError(f"density must be > 0, got {density}")
    network = getattr(model, "network", None)
    if network is not None and hasattr(network, "topology"):
        topo = network.topology()
        if topo.loops > 0:
            raise TopologyError(f"the network has {topo.loops} loop(s): a structured hex mesh needs a "
                                "tree (remove the loop edges first, e.g. with vascmesh edit)")
    template = ogrid_template(nodes, layers, counts, grading)
    vessels, furcations = model.vessels, model.furcations
    timings = {"furcation blocks": 0.0, "vessel sections": 0.0, "vessel sweeps": 0.0, "quality": 0.0,
               "assembly": 0.0}
    repaired: list[str] = []

    # 1. Furcation blocks: independent of each other and of the vessels; each is checked
    # on its own cells and only a block with inverted cells is rebuilt.
    pieces = []
    for fid, furcation in enumerate(furcations):
        pieces.append(_repaired_block(fid, furcation, template, density, timings, repaired))
        report("furcation blocks", (fid + 1) / max(len(furcations), 1))
    model = _recut_poor_blocks(model, pieces, template, density, timings, repaired)
    vessels, furcations = model.vessels, model.furcations

    # 2. Vessel sections.
    t0 = time.process_time()
    outlet_of = {}  # daughter vessel id -> (furcation, daughter index)
    for fid, piece in enumerate(pieces):
        for j, d in enumerate(piece.block.top_daughters):
            outlet_of[d.vessel] = (fid, j)
    swept = [v for v in vessels if _is_swept(v)]
    centers, normals, tangents, radii, first_e1, last_e1, last_axis = [], [], [], [], [], [], []
    for v in swept:
        t = section_parameters(v, density)
        xyzr = v.evaluate(t)
        d = v.evaluate(t, derivative=1)[:, :3]
        tan = d / np.linalg.norm(d, axis=1, keepdims=True)
        c, r = xyzr[:, :3].copy(), xyzr[:, 3].copy()
        up = outlet_of.get(v.id)
        if up is not None:
            blk_out = pieces[up[0]].block.top_daughters[up[1]]
            first_e1.append(blk_out.outlet_e1)
            c[0], tan[0], r[0] = blk_out.outlet_center, blk_out.outlet_normal, blk_out.outlet_radius
        else:
            first_e1.append(None)
        if v.downstream_furcation >= 0:
            blk = pieces[v.downstream_furcation].block
            last_e1.append(blk.inlet_e1)
            last_axis.append(blk.inlet_normal)
            c[-1], tan[-1] = blk.inlet_center, blk.inlet_normal
        else:
            last_e1.append(None)
            last_axis.append(None)
        normal, repair = smooth_section_normals(c, tan, r)
        if repair is not None and repair["ok"]:
            a, b = repair["sections"]
            repaired.append(f"vessel {v.id}: section normals smoothed over sections {a}-{b} (consecutive "
                            f"sections crossed inside the lumen, clearance {repair['min_clearance_before']:.2f}"
                            f" -> {repair['min_clearance_after']:.2f}; max tilt {repair['max_tilt_deg']:.0f} deg)")
        centers.append(c); normals.append(normal); tangents.append(tan); radii.append(r)
    if swept:
        e1s, quarters, twist_deg = vessel_frames(centers, normals, first_e1, last_e1, last_axis)
    else:
        e1s, quarters, twist_deg = [], np.zeros(0, dtype=np.int64), np.zeros(0)
    timings["vessel sections"] = time.process_time() - t0
    report("vessel sections", 1.0)

    # 3. Vessel sweeps: nodes and quality, vessel by vessel (bounded memory).
    sweep_points, sweep_quality = [], []
    for k, v in enumerate(swept):
        t0 = time.process_time()
        tilted = tangents[k] if np.any(np.abs(normals[k] - tangents[k]) > 1e-12) else None
        pts = section_points(template.xy, centers[k], radii[k], e1s[k], normals[k], tilted)
        t1 = time.process_time()
        sweep_points.append(pts)
        sweep_quality.append(swept_scaled_jacobian(pts, template.quads))
        t2 = time.process_time()
        timings["vessel sweeps"] += t1 - t0
        timings["quality"] += t2 - t1
        report("vessel sweeps", (k + 1) / len(swept))

    # 4. Assembly, once.
    t0 = time.process_time()
    mesh = _assemble(template, vessels, pieces, swept, sweep_points, sweep_quality, quarters, outlet_of)
    timings["assembly"] = time.process_time() - t0
    report("assembly", 1.0)

    sj = mesh.cell_quality
    bad_regions = [mesh.regions[i] for i in np.unique(mesh.cell_region[sj <= 0])]
    mesh.repaired = repaired
    mesh.timings = timings
    mesh.warnings.extend(f"vessel {v.id}: twist of {twist_deg[k]:.1f} deg spread along it"
                         for k, v in enumerate(swept) if abs(twist_deg[k]) > 30)
    if bad_regions and not allow_invalid:
        raise MeshError(f"{int((sj <= 0).sum())} hexahedra have a scaled Jacobian <= 0 after repair, in "
                        + ", ".join(f"{k} {i}" for k, i in bad_regions)
                        + " (pass allow_invalid=True to keep them)", bad_regions)
    return mesh


def _is_swept(vessel) -> bool:
    # a vessel inside a merged n-furcation has t_start == t_end: the block covers it
    return bool(getattr(vessel, "swept", vessel.t_end > vessel.t_start))


class _BlockPiece:
    """A furcation block with its nodes in a block-local store and its cells' quality."""

    def __init__(self, block, template):
        self.block = block
        store = _Points()
        ids = block.allocate(store)
        self.points = store.array()
        self.sweeps = [np.stack(rows) for rows in ids["sweeps"]]  # each (S, n_nodes) local ids
        self.inlet = np.asarray(ids["inlet"])
        self.outlets = {j: np.asarray(v) for j, v in ids["outlets"].items()}
        self.quality = [swept_scaled_jacobian(self.points[rows], template.quads) for rows in self.sweeps]
        self.n_cells = sum(q.size for q in self.quality)
        self.n_bad = int(sum(int((q <= 0).sum()) for q in self.quality))
        self.min_quality = min((float(q.min()) for q in self.quality if q.size), default=1.0)


#: blocks whose unoptimised construction already reaches this minimum scaled Jacobian
#: skip the (costly) node optimisation of the furcation module.
OPTIMISE_BELOW = 0.5


def _repaired_block(fid, furcation, template, density, timings, repaired, plain=None) -> _BlockPiece:
    """Build furcation ``fid``'s block; if cells invert, try :data:`FURCATION_REPAIRS` on
    this block alone and keep the best.

    The furcation module's node optimisation (``optimise`` in ``furcation_block``) costs
    5-20x the construction, so the variants (the plain block, then the repairs when it
    has inverted cells) are built and ranked unoptimised -- (inverted cells, -min scaled
    Jacobian) ranks them as the optimised blocks rank -- and only the best one or two
    are optimised. ``plain``: the plain block already built unoptimised (the recut pass
    builds it to decide whether to go on), so it is not built again.

    An unoptimised variant that is then optimised is optimised in place
    (``optimise_furcation_block``), not constructed a second time: the same nodes as
    ``furcation_block(..., optimise=True)`` (the construction is deterministic), one
    construction less per optimised block.
    """
    from vascmesh.mesh.furcation import optimise_furcation_block

    t0 = time.process_time()
    unoptimised = {}  # id(params) -> the unoptimised block of those params, not yet optimised

    def make(params, optimise):
        block = unoptimised.pop(id(params), None) if optimise else None
        if block is not None:
            optimise_furcation_block(block, furcation.tubes, template)
            return _BlockPiece(block, template)
        options = dict(params) if optimise else {**params, "optimise": False}
        piece = _BlockPiece(_furcation_block(furcation, template, density, options), template)
        if not optimise:
            # the piece's points are a copy: optimising its block later leaves them as built
            unoptimised[id(params)] = piece.block
        return piece

    def rank(piece):
        return (piece.n_bad, -piece.min_quality)

    no_repair: dict = {}
    optimised = False
    if plain is not None:
        variants = [(plain, None, no_repair)]
        unoptimised[id(no_repair)] = plain.block
    else:
        try:
            variants = [(make(no_repair, False), None, no_repair)]
        except TypeError:  # a furcation module without the ``optimise`` option
            variants = [(make(no_repair, True), None, no_repair)]
            optimised = True
    if variants[0][0].n_bad:
        for name, params in FURCATION_REPAIRS:
            try:
                variants.append((make(params, optimised), name, params))
            except MeshError:
                continue
    variants.sort(key=lambda item: rank(item[0]))
    piece, kept = variants[0][0], variants[0][1]
    if not optimised and piece.min_quality < OPTIMISE_BELOW:
        # The plain block is optimised first even when a repair ranks better unoptimised:
        # its optimisation also untangles mildly inverted cells (BraVa P1 furcations 31, 66).
        plain = next(v for v in variants if v[1] is None)
        for trial, name, params in [plain] + [v for v in variants[:2] if v is not plain]:
            try:
                candidate = make(params, True)
            except MeshError:
                continue
            if rank(candidate) < rank(piece) or (trial is variants[0][0] and rank(candidate) <= rank(trial)):
                piece, kept = candidate, name
            if piece.n_bad == 0:
                break
    if kept is not None:
        repaired.append(f"furcation {fid}: {kept}"
                        + ("" if piece.n_bad == 0 else f" ({piece.n_bad} cells still inverted)"))
    timings["furcation blocks"] += time.process_time() - t0
    return piece


#: bifurcation blocks still under this minimum scaled Jacobian after the block repairs get a model
#: whose outlets are cut further past the apex (:func:`vascmesh.model.fit.recut_outlets`),
#: distances tried in order (daughter radii), the first block reaching
#: ``RECUT_TARGET`` kept, else the best.
RECUT_BELOW = 0.25
RECUT_TARGET = 0.3
RECUT_OUTLET_RADII = (2.0, 3.0, 4.0, 4.5, 5.0)
#: a recut construction is optimised (and compared) only from this unoptimised minimum
#: (the last distance tried always is)
RECUT_OPTIMISE_FROM = 0.15


def _recut_poor_blocks(model, pieces, template, density, timings, repaired):
    """Rebuild each block under :data:`RECUT_BELOW` from a model with longer outlet cuts
    at that furcation only; returns the model the mesh is built from (the caller's model
    is not modified).

    Why: where the outlets are cut close to the apex, the block's separation surface must
    end inside the lumen, and the daughters' first cells share the 360 deg around its
    edge (about 180 deg each: scaled Jacobian near 0, which no node optimisation lifts).
    With the outlets further downstream the separation ends on the crease of the tubes.
    Only the cut parameters of that furcation's parent and daughters change, so the other
    blocks stay valid as built.
    """
    from vascmesh.errors import EditError, ModelError

    try:
        from vascmesh.model.fit import recut_outlets
    except ImportError:  # pragma: no cover - a model without recut support
        return model
    for fid in range(len(pieces)):
        piece = pieces[fid]
        # bifurcations only: the n-furcation blocks (vascmesh.mesh.nfurcation) have their
        # own cut rule, and longer cuts there traded scaled Jacobian for OpenFOAM skewness
        # (non-planar stress trifurcation: 0.23 -> 0.30 but max skewness 3.9 -> 4.04)
        if (piece.min_quality >= RECUT_BELOW or not hasattr(model, "_groups")
                or len(model.furcations[fid].daughters) != 2):
            continue
        before, kept = piece.min_quality, None
        for alpha in RECUT_OUTLET_RADII:
            try:
                trial_model = recut_outlets(model, fid, alpha)
                # the furcation and any downstream one whose inlet cut had to move
                changed = [k for k, f in enumerate(trial_model.furcations) if f is not model.furcations[k]]
                # The node optimisation (half the cost of a block) is spent only on a
                # construction that can reach the goal: it lifts the minimum by ~0.05-0.1
                # on these blocks (BraVa P1: 0.117 -> 0.21, 0.238 -> 0.31, 0.058 -> 0.16).
                t0 = time.process_time()
                rough = _BlockPiece(_furcation_block(trial_model.furcations[fid], template, density,
                                                     {"optimise": False}), template)
                timings["furcation blocks"] += time.process_time() - t0
                if rough.min_quality < RECUT_OPTIMISE_FROM and alpha != RECUT_OUTLET_RADII[-1]:
                    continue
                trials = {k: _repaired_block(k, trial_model.furcations[k], template, density, timings, [],
                                             plain=rough if k == fid else None)
                          for k in changed}
            except (EditError, ModelError, MeshError):
                continue
            others_ok = all(trials[k].n_bad == 0 and trials[k].min_quality >= min(RECUT_BELOW, pieces[k].min_quality)
                            for k in changed if k != fid)
            if others_ok and (trials[fid].n_bad, -trials[fid].min_quality) < (piece.n_bad, -piece.min_quality):
                model, piece, kept = trial_model, trials[fid], alpha
                for k in changed:
                    pieces[k] = trials[k]
            if piece.n_bad == 0 and piece.min_quality >= RECUT_TARGET:
                break
        if kept is not None:
            repaired.append(f"furcation {fid}: outlets cut {kept:g} radii past the apex "
                            f"(min scaled Jacobian {before:.3f} -> {piece.min_quality:.3f})")
    return model


#: section pairs gathered at once by the assembly
ASSEMBLY_CHUNK_PAIRS = 256


def _assemble(template, vessels, pieces, swept, sweep_points, sweep_quality, quarters, outlet_of) -> HexMesh:
    """Global node ids, connectivity, regions, sections and patches, written once into
    preallocated arrays; ``sweep_points`` is emptied as the vessels' nodes are copied."""
    n_nodes, quads = template.n_nodes, template.quads
    n_q = quads.shape[0]
    n_wall = template.wall_edges.shape[0]
    e0, e1 = template.wall_edges[:, 0], template.wall_edges[:, 1]
    n_furcations = len(pieces)
    regions = [("furcation", fid) for fid in range(n_furcations)] + [("vessel", v.id) for v in vessels]

    # Sizes: block nodes (their inlet / outlet sections included), then each vessel's own
    # sections (without the end sections it shares with blocks).
    own = []
    for k, v in enumerate(swept):
        n_sections = sweep_points[k].shape[0]
        lo = 1 if v.id in outlet_of else 0
        hi = n_sections - 1 if v.downstream_furcation >= 0 else n_sections
        if n_sections < 2 or hi < lo:
            raise MeshError(f"vessel {v.id} has fewer than 2 sections", [("vessel", v.id)])
        own.append((lo, hi))
    block_offset = np.cumsum([0] + [p.points.shape[0] for p in pieces])
    vessel_offset = block_offset[-1] + np.cumsum([0] + [(hi - lo) * n_nodes for lo, hi in own])
    n_points = int(vessel_offset[-1])
    pair_counts = [sum(rows.shape[0] - 1 for rows in p.sweeps) for p in pieces] + \
                  [pts.shape[0] - 1 for pts in sweep_points]
    n_cells = int(sum(pair_counts)) * n_q
    index = np.int32 if n_points < 2**31 - 1 else np.int64

    points = np.empty((n_points, 3))
    hexahedra = np.empty((n_cells, 8), dtype=index)
    cell_region = np.empty(n_cells, dtype=np.int32)
    cell_section = np.empty(n_cells, dtype=np.int32)
    cell_quality = np.empty(n_cells)
    wall = np.empty((int(sum(pair_counts)) * n_wall, 4), dtype=index)
    cursor = {"cell": 0, "wall": 0}
    # The 8 nodes of a cell and the 4 of a wall face as columns of the pair of rows
    # (a, b) side by side: one gather per sweep straight into the output arrays.
    cell_columns = np.concatenate([quads, quads + n_nodes], axis=1)
    wall_columns = np.stack([e0, e1, e1 + n_nodes, e0 + n_nodes], axis=1)

    def emit(rows, region, quality, first_section=0):
        """Cells and wall faces between consecutive rows (S, n_nodes) of global ids."""
        n_pairs = rows.shape[0] - 1
        c, w = cursor["cell"], cursor["wall"]
        cells = hexahedra[c:c + n_pairs * n_q].reshape(n_pairs, n_q, 8)
        faces = wall[w:w + n_pairs * n_wall].reshape(n_pairs, n_wall, 4)
        # in chunks of section pairs: the side-by-side rows stay in cache (BraVa P1: the
        # gathers 7x faster than in one piece)
        for k0 in range(0, n_pairs, ASSEMBLY_CHUNK_PAIRS):
            k1 = min(k0 + ASSEMBLY_CHUNK_PAIRS, n_pairs)
            pairs = np.concatenate([rows[k0:k1], rows[k0 + 1:k1 + 1]], axis=1)
            np.take(pairs, cell_columns, axis=1, out=cells[k0:k1])
            np.take(pairs, wall_columns, axis=1, out=faces[k0:k1])
        cell_region[c:c + n_pairs * n_q] = region
        cell_section[c:c + n_pairs * n_q] = np.repeat(np.arange(first_section, first_section + n_pairs,
                                                                dtype=np.int32), n_q)
        cell_quality[c:c + n_pairs * n_q] = quality.reshape(-1)
        cursor["cell"] += n_pairs * n_q
        cursor["wall"] += n_pairs * n_wall

    inlet_ids, outlet_ids = {}, {}
    for fid, piece in enumerate(pieces):
        off = int(block_offset[fid])
        points[off:off + piece.points.shape[0]] = piece.points
        inlet_ids[fid] = (piece.inlet + off).astype(index)
        for j, ids in piece.outlets.items():
            outlet_ids[(fid, j)] = (ids + off).astype(index)
        section = 0
        for rows, quality in zip(piece.sweeps, piece.quality):
            emit((rows + off).astype(index), fid, quality, section)
            section += rows.shape[0] - 1

    inlet_rows, outlet_rows = [], []
    for k, v in enumerate(swept):
        pts = sweep_points[k]
        lo, hi = own[k]
        base = int(vessel_offset[k])
        rows = np.empty((pts.shape[0], n_nodes), dtype=index)
        rows[lo:hi] = (base + np.arange((hi - lo) * n_nodes)).reshape(hi - lo, n_nodes)
        points[base:base + (hi - lo) * n_nodes] = pts[lo:hi].reshape(-1, 3)
        sweep_points[k] = None  # free the vessel's nodes as soon as they are copied
        if lo == 1:
            rows[0] = outlet_ids[outlet_of[v.id]]
        else:
            inlet_rows.append(rows[0].copy())
        if hi < pts.shape[0]:
            rows[-1] = inlet_ids[v.downstream_furcation][template.turn(-int(quarters[k]))]
        else:
            outlet_rows.append(rows[-1].copy())
        emit(rows, n_furcations + v.id, sweep_quality[k])

    patch_names = ["wall"]
    faces = [wall]
    patch = [np.zeros(wall.shape[0], dtype=np.int32)]
    for prefix, caps, flip in (("inlet", inlet_rows, True), ("outlet", outlet_rows, False)):
        for k, row in enumerate(caps):
            patch_names.append(f"{prefix}_{k}")
            # inlet caps face upstream: the template quads reversed
            faces.append(row[quads][:, ::-1] if flip else row[quads])
            patch.append(np.full(n_q, len(patch_names) - 1, dtype=np.int32))
    mesh = HexMesh(points=points, hexahedra=hexahedra, cell_region=cell_region, cell_section=cell_section,
                   regions=regions, boundary_faces=np.concatenate(faces), boundary_patch=np.concatenate(patch),
                   patch_names=patch_names)
    mesh.cell_quality = cell_quality
    return mesh
