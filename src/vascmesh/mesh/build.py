"""Meshing a NetworkModel: its parts built one by one, then assembled.

:func:`build` is a pure function of the model and the options: it meshes exactly the
model it is given (no model-side repair: those are corrections of the model, made by
:func:`vascmesh.mesh.correct.correct` before meshing, and returned with the model they
produced).  Stages (each timed in ``mesh.timings``, CPU seconds):

1. furcation blocks: each built, its cells checked on its own sections and, if some
   invert, rebuilt with the block repairs of :data:`vascmesh.mesh.parts.FURCATION_REPAIRS`
   (:func:`vascmesh.mesh.parts.build_furcation`);
2. vessel sweeps: sections, normals (repaired where consecutive sections cross inside the
   lumen), rotation-minimizing frames with the twist to the downstream block absorbed,
   nodes and quality, vessel by vessel (:func:`vascmesh.mesh.parts.sweep_vessel`);
3. assembly, once (:func:`vascmesh.mesh.assembly.assemble`).

:func:`remesh` rebuilds only the parts a model edit touched and reuses the others.
"""

from __future__ import annotations

import time

import numpy as np

from vascmesh.errors import MeshError, TopologyError
from vascmesh.limits import check_mesh_parameters
from vascmesh.mesh.assembly import assemble
from vascmesh.mesh.hexmesh import HexMesh
from vascmesh.mesh.parts import MeshOptions, MeshParts, build_furcation, is_swept, moved_furcation_part, moved_vessel_part
from vascmesh.parallel import build_furcations, sweep_vessels


def _check_tree(model) -> None:
    if model.network is None:  # a model made by hand, not fitted to a network
        return
    topo = model.network.topology()
    if topo.loops > 0:
        raise TopologyError(f"the network has {topo.loops} loop(s): a structured hex mesh needs a "
                            "tree (vascmesh.condition.cut_loops cuts them; the pipeline does it for you)")


def _sweep_all(model, parts: MeshParts, vessel_ids, report, timings, workers: int | None = 1) -> None:
    """Sweep the swept vessels among ``vessel_ids`` into ``parts.vessels`` (``workers``
    processes: :func:`vascmesh.parallel.sweep_vessels`, the same parts whatever the number)."""
    outlet_of = parts.outlet_of()
    todo = [v for v in model.vessels if v.id in vessel_ids and is_swept(v)]
    gaps = [v for v in model.vessels if v.id in vessel_ids and not is_swept(v) and v.id in outlet_of]
    if gaps:  # a block's outlet with no vessel behind it: the mesh would have a hole there
        v = gaps[0]
        raise MeshError(f"vessel {v.id}: swept range [{v.t_start:.4g}, {v.t_end:.4g}] is empty but it leaves "
                        f"furcation {outlet_of[v.id][0]} (the cuts of its two furcations overlap)",
                        [("vessel", v.id), ("furcation", outlet_of[v.id][0])])
    jobs = []
    for v in todo:
        up = outlet_of.get(v.id)
        upstream = None if up is None else (parts.furcations[up[0]], up[1])
        downstream = parts.furcations[v.downstream_furcation] if v.downstream_furcation >= 0 else None
        jobs.append((v, upstream, downstream))
    swept = sweep_vessels(jobs, parts.template, parts.options.density, workers,
                          progress=lambda done, total: report("vessel sweeps", done / total))
    for v, part in zip(todo, swept):
        parts.vessels[v.id] = part
        timings["vessel sweeps"] += part.seconds
    # keep the model's vessel order (the assembly numbers nodes in it)
    parts.vessels = {v.id: parts.vessels[v.id] for v in model.vessels if v.id in parts.vessels}


def _finish(model, parts: MeshParts, timings, allow_invalid: bool, keep_parts: bool) -> HexMesh:
    t0 = time.process_time()
    repaired = [f"furcation {p.furcation}: {p.repair}" + ("" if p.n_bad == 0 else f" ({p.n_bad} cells still inverted)")
                for p in parts.furcations if p.repair is not None]
    repaired += [p.repair for p in parts.vessels.values() if p.repair is not None]
    warnings = [f"vessel {p.vessel}: twist of {p.twist_deg:.1f} deg spread along it"
                for p in parts.vessels.values() if abs(p.twist_deg) > 30]
    mesh = assemble(parts, model.vessels, keep_parts=keep_parts)
    timings["assembly"] = time.process_time() - t0
    mesh.repaired = repaired
    mesh.warnings = warnings
    mesh.timings = timings
    sj = mesh.cell_quality
    bad = sj <= 0
    if bad.any() and not allow_invalid:
        bad_regions = [mesh.regions[i] for i in np.unique(mesh.cell_region[bad])]
        raise MeshError(f"{int(bad.sum())} hexahedra have a scaled Jacobian <= 0 after repair, in "
                        + ", ".join(f"{k} {i}" for k, i in bad_regions)
                        + " (pass allow_invalid=True to keep them)", bad_regions)
    return mesh


def build(model, nodes: int = 48, density: float = 0.25, layers=(0.2, 0.4, 0.4), counts=(4, 4),
          grading: float | None = None, allow_invalid: bool = False, progress=None,
          keep_parts: bool = True) -> HexMesh:
    """Mesh a NetworkModel with structured, flow-oriented hexahedra.

    Parameters
    ----------
    model : NetworkModel (``vascmesh.model.fit``); meshed as it is (see
        :func:`vascmesh.mesh.correct.correct` for the model corrections that make any
        network meshable).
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
    keep_parts : keep the parts on the mesh for :func:`remesh` (False halves a batch
        run's peak memory for the nodes).

    Returns
    -------
    HexMesh, with ``repaired`` listing the block repairs made, ``cell_quality`` the scaled
    Jacobian of every cell, ``timings`` the CPU seconds of each stage and ``parts``.

    Raises
    ------
    TopologyError : the network has loops (only trees can be swept).
    MeshError : invalid parameters, or cells with scaled Jacobian <= 0 that the block
        repairs could not fix (``regions`` lists the vessels / furcations), unless
        ``allow_invalid``.
    """
    options = MeshOptions(nodes, density, layers, counts, grading)
    return build_with(model, options, allow_invalid=allow_invalid, progress=progress, keep_parts=keep_parts)


def build_with(model, options: MeshOptions, allow_invalid: bool = False, progress=None, keep_parts: bool = True,
               furcation_parts: dict | None = None, workers: int | None = 1) -> HexMesh:
    """:func:`build` with a :class:`MeshOptions`; ``furcation_parts`` (furcation id ->
    FurcationPart) are blocks already built for this model with these options (the
    correction stage builds them), used as they are; ``workers`` processes build the
    other blocks and the vessel sweeps (:mod:`vascmesh.parallel`; None: every core): the
    same mesh, bit for bit, whatever the number."""
    report = progress or (lambda stage, fraction: None)
    check_mesh_parameters(options.nodes, options.density, options.layers, options.counts, options.grading,
                          model=model)  # bounds before anything is allocated
    _check_tree(model)
    template = options.template
    timings = {"furcation blocks": 0.0, "vessel sweeps": 0.0, "assembly": 0.0}
    parts = MeshParts(options=options, template=template)
    known = dict(furcation_parts or {})
    missing = [fid for fid in range(len(model.furcations)) if known.get(fid) is None]
    built = build_furcations([model.furcations[fid] for fid in missing], template, options.density, workers,
                             fids=missing)
    known.update(zip(missing, built))
    for fid, furcation in enumerate(model.furcations):
        part = known[fid]
        parts.furcations.append(part)
        timings["furcation blocks"] += part.seconds
        report("furcation blocks", (fid + 1) / max(len(model.furcations), 1))
    _sweep_all(model, parts, {v.id for v in model.vessels}, report, timings, workers)
    return _finish(model, parts, timings, allow_invalid, keep_parts)


def remesh_parts(previous: MeshParts, edit, progress=None, timings: dict | None = None) -> MeshParts:
    """The parts of ``edit.model``'s mesh, rebuilding only those the edit touched.

    The furcations in ``edit.furcations`` are rebuilt; the vessels in ``edit.vessels`` and
    those joining a rebuilt furcation are swept again; every other part is reused (the
    same objects).  Each part is a pure function of its inputs, so the parts equal those
    of a full build of ``edit.model`` bit for bit.  An edit that moved some parts
    rigidly (``edit.rigid``, a rotation: :func:`vascmesh.model.rotate.rotate_branch`) has
    them rotated instead (those that join a rebuilt furcation are built again): a full
    build of the rotated model gives the same nodes up to round-off where the blocks are
    built in their own frame (bifurcations); an n-furcation block picks a reference axis
    in world coordinates, so a full build may differ there.  No assembly: a viewer draws
    the parts, :func:`vascmesh.mesh.assembly.assemble` joins them when a whole mesh is wanted.

    Raises
    ------
    MeshError : the edit changed the number of furcations (build again).
    """
    model = edit.model
    if len(model.furcations) != len(previous.furcations):
        raise MeshError(f"the edit changed the furcations ({len(previous.furcations)} -> "
                        f"{len(model.furcations)}): build the mesh again")
    report = progress or (lambda stage, fraction: None)
    timings = {"furcation blocks": 0.0, "vessel sweeps": 0.0} if timings is None else timings
    parts = MeshParts(options=previous.options, template=previous.template, furcations=list(previous.furcations))
    rigid = getattr(edit, "rigid", None)
    moved_furcations = set(rigid.furcations) if rigid is not None else set()
    moved_vessels = set(rigid.vessels) if rigid is not None else set()
    rebuilt = sorted(set(int(f) for f in edit.furcations) - moved_furcations)
    for fid in sorted(moved_furcations):
        parts.furcations[fid] = moved_furcation_part(previous.furcations[fid], rigid)
    for fid in rebuilt:
        # no face tets: nothing on this path ranks the blocks (the parts' solver measures
        # them when asked)
        parts.furcations[fid] = build_furcation(fid, model.furcations[fid], parts.template, parts.options.density,
                                                measure_tets=False)
        timings["furcation blocks"] = timings.get("furcation blocks", 0.0) + parts.furcations[fid].seconds
    touched = set(int(v) for v in edit.vessels) - moved_vessels
    for fid in rebuilt:
        f = model.furcations[fid]
        touched |= {f.parent, *f.daughters}
    for vid, part in previous.vessels.items():
        if vid in touched:
            continue
        parts.vessels[vid] = moved_vessel_part(part, rigid) if vid in moved_vessels else part
    timings.setdefault("vessel sweeps", 0.0)
    _sweep_all(model, parts, touched, report, timings)
    return parts


def remesh(previous: HexMesh, edit, allow_invalid: bool = True, progress=None) -> HexMesh:
    """The mesh of ``edit.model``, rebuilding only what the edit touched
    (:func:`remesh_parts`, then one assembly).

    The result equals ``build(edit.model, <the same options>)`` bit for bit.

    Parameters
    ----------
    previous : a HexMesh built (or remeshed) with its parts (``keep_parts=True``) from the
        model ``edit`` started from.
    edit : a :class:`vascmesh.model.base.ModelEdit`.
    allow_invalid : return a mesh with inverted cells instead of raising (default True:
        an interactive session shows them).

    Returns
    -------
    HexMesh (with its parts, sharing the reused ones with ``previous``).

    Raises
    ------
    MeshError : ``previous`` has no parts, the edit changed the number of furcations, or
        (without ``allow_invalid``) inverted cells.
    """
    if previous.parts is None:
        raise MeshError("remesh needs a mesh built with keep_parts=True (its parts)")
    _check_tree(edit.model)
    timings = {"furcation blocks": 0.0, "vessel sweeps": 0.0, "assembly": 0.0}
    parts = remesh_parts(previous.parts, edit, progress, timings)
    return _finish(edit.model, parts, timings, allow_invalid, keep_parts=True)
