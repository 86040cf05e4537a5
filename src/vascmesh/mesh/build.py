"""Assembly of the whole hexahedral mesh from a NetworkModel.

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
from vascmesh.mesh.hexmesh import HexMesh
from vascmesh.mesh.section import ogrid_template
from vascmesh.mesh.vessel import section_parameters, section_points, vessel_frames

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
    HexMesh, with ``repaired`` listing the automatic repairs made.

    Raises
    ------
    TopologyError : the network has loops (only trees can be swept).
    MeshError : invalid parameters, or cells with scaled Jacobian <= 0 that the repair
        could not fix (``regions`` lists the vessels / furcations), unless
        ``allow_invalid``.
    """
    from vascmesh.mesh.quality import scaled_jacobian

    report = progress or (lambda stage, fraction: None)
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
    timings = {}

    # Furcation blocks: independent of each other and of the vessels.
    t0 = time.perf_counter()
    params = [dict() for _ in furcations]
    blocks = [_furcation_block(f, template, density, params[i]) for i, f in enumerate(furcations)]
    report("furcations", 1.0)
    timings["furcations"] = time.perf_counter() - t0

    # Vessel sections: parameters, centres, frames (one RMF per vessel, with twist).
    t0 = time.perf_counter()
    outlet_of = {}  # daughter vessel id -> (furcation, daughter index)
    for fid, blk in enumerate(blocks):
        for j, d in enumerate(blk.top_daughters):
            outlet_of[d.vessel] = (fid, j)
    centers, tangents, radii, first_e1, last_e1, last_axis = [], [], [], [], [], []
    for v in vessels:
        t = section_parameters(v, density)
        xyzr = v.evaluate(t)
        d = v.evaluate(t, derivative=1)[:, :3]
        tan = d / np.linalg.norm(d, axis=1, keepdims=True)
        c, r = xyzr[:, :3].copy(), xyzr[:, 3].copy()
        up = outlet_of.get(v.id)
        if up is not None:
            blk_out = blocks[up[0]].top_daughters[up[1]]
            first_e1.append(blk_out.outlet_e1)
            c[0], tan[0], r[0] = blk_out.outlet_center, blk_out.outlet_normal, blk_out.outlet_radius
        else:
            first_e1.append(None)
        if v.downstream_furcation >= 0:
            blk = blocks[v.downstream_furcation]
            last_e1.append(blk.inlet_e1)
            last_axis.append(blk.inlet_normal)
            c[-1], tan[-1] = blk.inlet_center, blk.inlet_normal
        else:
            last_e1.append(None)
            last_axis.append(None)
        centers.append(c); tangents.append(tan); radii.append(r)
    e1s, quarters, twist_deg = vessel_frames(centers, tangents, first_e1, last_e1, last_axis)
    report("vessel frames", 1.0)
    timings["vessel frames"] = time.perf_counter() - t0

    repaired: list[str] = []
    attempt = [0] * len(furcations)
    while True:
        mesh, bad_regions = _assemble(model, template, blocks, centers, tangents, radii, e1s, quarters,
                                      outlet_of, scaled_jacobian, report)
        fixable = [fid for kind, fid in bad_regions if kind == "furcation" and attempt[fid] < len(FURCATION_REPAIRS)]
        if not fixable:
            break
        for fid in fixable:
            name, p = FURCATION_REPAIRS[attempt[fid]]
            attempt[fid] += 1
            blocks[fid] = _furcation_block(furcations[fid], template, density, p)
            repaired.append(f"furcation {fid}: {name}")
    mesh.repaired = repaired
    mesh.warnings.extend(f"vessel {v}: twist of {twist_deg[v]:.1f} deg spread along it"
                         for v in range(len(vessels)) if abs(twist_deg[v]) > 30)
    if bad_regions and not allow_invalid:
        sj = mesh.cell_quality
        raise MeshError(f"{int((sj <= 0).sum())} hexahedra have a scaled Jacobian <= 0 after repair, in "
                        + ", ".join(f"{k} {i}" for k, i in bad_regions)
                        + " (pass allow_invalid=True to keep them)", bad_regions)
    return mesh


def _assemble(model, template, blocks, centers, tangents, radii, e1s, quarters, outlet_of,
              scaled_jacobian, report):
    """Allocate nodes and cells for the blocks and the vessel sweeps; return (mesh, bad regions)."""
    store = _Points()
    rows: list[np.ndarray] = []  # per section row: (n_nodes,) global ids
    pairs: list[tuple[int, int, int, int]] = []  # (row a, row b, region, section index)
    wall_pairs: list[int] = []  # indices into pairs that carry wall faces (all, here)
    regions: list[tuple[str, int]] = []
    inlet_ids, outlet_ids = {}, {}

    def add_row(ids):
        rows.append(ids)
        return len(rows) - 1

    for fid, blk in enumerate(blocks):
        region = len(regions)
        regions.append(("furcation", fid))
        ids = blk.allocate(store)
        inlet_ids[fid] = ids["inlet"]
        section = 0
        for sweep in ids["sweeps"]:
            row_ids = [add_row(r) for r in sweep]
            for a, b in zip(row_ids[:-1], row_ids[1:]):
                pairs.append((a, b, region, section))
                section += 1
        for j, val in ids["outlets"].items():
            outlet_ids[(fid, j)] = val

    inlet_caps, outlet_caps = [], []
    for v, vessel in enumerate(model.vessels):
        region = len(regions)
        regions.append(("vessel", v))
        n = centers[v].shape[0]
        pts = section_points(template.xy, centers[v], radii[v], e1s[v], tangents[v])
        lo = 0
        vessel_rows = []
        if v in outlet_of:
            vessel_rows.append(outlet_ids[outlet_of[v]])
            lo = 1
        hi = n
        last = None
        if vessel.downstream_furcation >= 0:
            last = inlet_ids[vessel.downstream_furcation][template.turn(-int(quarters[v]))]
            hi = n - 1
        if hi > lo:
            new = store.add(pts[lo:hi])
            vessel_rows.extend(list(new))
        if last is not None:
            vessel_rows.append(last)
        if len(vessel_rows) < 2:
            raise MeshError(f"vessel {v} has fewer than 2 sections", [("vessel", v)])
        row_ids = [add_row(r) for r in vessel_rows]
        for k, (a, b) in enumerate(zip(row_ids[:-1], row_ids[1:])):
            pairs.append((a, b, region, k))
        if v not in outlet_of:
            inlet_caps.append(row_ids[0])
        if vessel.downstream_furcation < 0:
            outlet_caps.append(row_ids[-1])
    report("nodes", 1.0)

    row_array = np.stack(rows)  # (R, n_nodes)
    pair_array = np.asarray(pairs, dtype=np.int64)
    a_rows = row_array[pair_array[:, 0]]
    b_rows = row_array[pair_array[:, 1]]
    quads = template.quads
    hexahedra = np.concatenate([a_rows[:, quads], b_rows[:, quads]], axis=2).reshape(-1, 8)
    n_q = quads.shape[0]
    cell_region = np.repeat(pair_array[:, 2].astype(np.int32), n_q)
    cell_section = np.repeat(pair_array[:, 3].astype(np.int32), n_q)
    e0, e1 = template.wall_edges[:, 0], template.wall_edges[:, 1]
    wall = np.stack([a_rows[:, e0], a_rows[:, e1], b_rows[:, e1], b_rows[:, e0]], axis=2).reshape(-1, 4)
    faces = [wall]
    patch_names = ["wall"]
    patch = [np.zeros(wall.shape[0], dtype=np.int32)]
    for k, r in enumerate(inlet_caps):
        patch_names.append(f"inlet_{k}")
        faces.append(row_array[r][quads][:, ::-1])
        patch.append(np.full(n_q, len(patch_names) - 1, dtype=np.int32))
    for k, r in enumerate(outlet_caps):
        patch_names.append(f"outlet_{k}")
        faces.append(row_array[r][quads])
        patch.append(np.full(n_q, len(patch_names) - 1, dtype=np.int32))
    points = store.array()
    report("cells", 1.0)
    sj = scaled_jacobian(points, hexahedra)
    bad = np.unique(cell_region[sj <= 0])
    bad_regions = [regions[i] for i in bad]
    mesh = HexMesh(points=points, hexahedra=hexahedra, cell_region=cell_region, cell_section=cell_section,
                   regions=regions, boundary_faces=np.concatenate(faces), boundary_patch=np.concatenate(patch),
                   patch_names=patch_names)
    mesh.cell_quality = sj
    report("quality", 1.0)
    return mesh, bad_regions
