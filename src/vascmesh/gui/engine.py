"""The GUI's one door into the vascmesh pipeline: load, fit, edit the model, mesh, remesh.

Everything the application asks of the core goes through this module, so that the
interactive core (``remesh`` of the touched parts, a pipeline that returns the model it
meshed with its corrections) can replace the bodies below without any other GUI file
changing.  How the pieces are used:

- model edits (``refit_vessel``, ``move_control_point``) return a new model and leave
  theirs untouched; a data edit that moved points inside branches refits those vessels
  alone (:func:`touched_vessels`, :func:`model_after_edit`); any other edit refits the
  whole network (:func:`model_for`) and re-applies the per-vessel smoothing the user
  chose;
- a mesh is kept as its parts (``HexMesh.parts``); after a model edit :func:`remesh`
  rebuilds only the parts the edit touched (:func:`remesh_parts`) and the viewer draws
  the mesh from its parts (:func:`vascmesh.views.parts_surface`), so a remesh shows
  without assembling the whole mesh; the assembled HexMesh (for export, the volume
  section display) is made when first asked for (:attr:`MeshResult.mesh`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: whether :func:`remesh` rebuilds only the touched parts (fast enough to run in the
#: server process) or the whole mesh (run as a background job)
REMESH_IS_INCREMENTAL = True

#: suffixes read as vessel surfaces (a centerline is extracted from them with ROSA);
#: ``.vtp`` / ``.vtk`` files are surfaces when they hold polygons and no lines
SURFACE_SUFFIXES = (".stl", ".ply", ".obj")
CENTERLINE_SUFFIXES = (".swc", ".vtp", ".vtk", ".txt", ".csv", ".gxl", ".xml")


@dataclass(frozen=True)
class MeshParams:
    """What the mesh pane sets: O-grid and sweep parameters, flow extensions, deformation.

    Attributes
    ----------
    nodes, density, layers, counts, grading : see :func:`vascmesh.mesh.build`.
    extensions_radii : flow extensions at inlets and outlets, in end radii (0: none).
    deform_surface : target surface (path) to deform the wall onto, or None.
    deform_max_mm : largest wall move for the deformation, mm.
    """

    nodes: int = 24
    density: float = 0.5
    layers: tuple = (0.2, 0.4, 0.4)
    counts: tuple = (4, 4)
    grading: float | None = None
    extensions_radii: float = 0.0
    deform_surface: str | None = None
    deform_max_mm: float = 1.0

    def to_dict(self) -> dict:
        return {"nodes": self.nodes, "density": self.density, "layers": list(self.layers),
                "counts": list(self.counts), "grading": self.grading, "extensions_radii": self.extensions_radii,
                "deform_surface": self.deform_surface, "deform_max_mm": self.deform_max_mm}

    @classmethod
    def from_dict(cls, data: dict) -> "MeshParams":
        data = dict(data or {})
        for key in ("layers", "counts"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**{k: v for k, v in data.items() if k in cls.__dataclass_fields__})


@dataclass
class ModelEdit:
    """A model edit: the new model and the vessels and furcations it changed.

    The core's :class:`vascmesh.model.base.ModelEdit` for one edit, or several of them
    accumulated (:func:`model_after_edit`); the edited model is left untouched.
    """

    model: object
    vessels: list = field(default_factory=list)
    furcations: list = field(default_factory=list)
    #: the parts that only moved rigidly (:class:`vascmesh.model.rotate.Rigid`), or None
    rigid: object = None


class MeshResult:
    """A mesh with the model actually meshed and the corrections made on the way.

    Attributes
    ----------
    model : the NetworkModel that was meshed (with its flow extensions, if any).
    corrections : list of dicts ``{"kind", "message", "vessel", "furcation",
        "location" ((3,) mm or None)}`` for the message bar.
    params : the MeshParams used.
    seconds : wall seconds of the build.
    parts : the mesh's :class:`vascmesh.mesh.parts.MeshParts` (None for a deformed mesh).
    mesh : the assembled HexMesh (assembled from the parts when first asked for).
    """

    def __init__(self, model, corrections, params, seconds=0.0, parts=None, mesh=None, quality_cache=None,
                 edit_model=None):
        self.model = model
        #: the model the parts were built from, before flow extensions: what later edits
        #: must act on for a remesh to reuse the parts (None: no remesh from this mesh)
        self.edit_model = edit_model
        #: per-part quality figures, shared with the results remeshed from this one
        self.quality_cache = {} if quality_cache is None else quality_cache
        self.corrections = corrections
        self.params = params
        self.seconds = seconds
        self.parts = parts
        self._mesh = mesh

    @property
    def mesh(self):
        if self._mesh is None:
            from vascmesh.mesh.assembly import assemble

            self._mesh = assemble(self.parts, self.model.vessels)
            self._mesh.repaired = [c["message"] for c in self.corrections if c["kind"] == "mesh_repair"]
        return self._mesh

    @property
    def assembled(self) -> bool:
        return self._mesh is not None

    def quality(self) -> dict:
        """``{"cells", "min", "mean", "inverted"}`` of the scaled Jacobian (from the parts when
        the mesh is not assembled)."""
        from vascmesh import views

        known = self.__dict__.get("_quality")
        if known is not None:
            return known
        if self.parts is not None:
            q = views.parts_quality(self.parts, self.__dict__.setdefault("quality_cache", {}))
            known = {k: q[k] for k in ("cells", "min", "mean", "inverted")}
        else:
            report = self._mesh.quality()
            known = {"cells": self._mesh.n_cells, "min": report.min, "mean": report.mean,
                     "inverted": report.n_nonpositive}
        self._quality = known
        return known

    def __getstate__(self):
        # between processes the parts are enough (the assembly is redone where needed):
        # half the bytes of a whole-brain mesh
        state = dict(self.__dict__)
        if state.get("parts") is not None:
            state["_mesh"] = None
        state["quality_cache"] = {}  # keyed by object ids: meaningless in another process
        return state


# ------------------------------------------------------------------ loading
def is_surface_file(path) -> bool:
    """Whether ``path`` holds a vessel surface (polygons) rather than centerlines (lines)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in SURFACE_SUFFIXES:
        return True
    if suffix not in (".vtp", ".vtk"):
        return False
    # vascmesh's own parser, not VTK's readers: those crash the server on a hostile file
    from vascmesh.errors import ReadError
    from vascmesh.io import _vtkfile
    from vascmesh.io._files import read_bytes

    try:
        data = _vtkfile.read(path, read_bytes(path, ReadError), suffix)
    except ReadError:
        return False  # not a readable surface: the centerline reader will say what is wrong
    return data.lines.n == 0 and data.polys.n > 0


def load(path, units: str = "mm", inlet=None):
    """Read and condition a centerline file (:func:`vascmesh.pipeline.load`): a Network in mm,
    in the flow direction, with the conditioning's ``corrections``."""
    from vascmesh import pipeline

    return pipeline.load(path, units=units, inlet=inlet)


def extract(path, units: str = "mm", seed: int = 0):
    """The centerline of a vessel surface file, by ROSA (:func:`vascmesh.extract.rosa.rosa`)."""
    from vascmesh.extract.rosa import rosa

    return rosa(Path(path), seed=seed, units=units)


def load_any(path, units: str = "mm"):
    """A Network from a centerline file, or extracted from a surface file.

    Returns
    -------
    (Network, extracted: bool).
    """
    if is_surface_file(path):
        return extract(path, units=units), True
    return load(path, units=units), False


# ------------------------------------------------------------------ modelling
def fit(network, lambda_s=None, lambda_r=None, vessel_lambdas=None):
    """Fit the model of a network (:func:`vascmesh.pipeline.fit`; AIC where a lambda is None),
    with per-vessel ``{vessel: (lambda_s, lambda_r)}`` overrides."""
    from vascmesh import pipeline

    return pipeline.fit(network, lambda_s=lambda_s, lambda_r=lambda_r, vessel_lambdas=vessel_lambdas)


def check(model) -> list[str]:
    """Problems that would make the mesh of ``model`` fold (see :func:`vascmesh.model.check_model`)."""
    from vascmesh.model import check_model

    return check_model(model)


def _edit_of(result, model) -> "ModelEdit":
    """A core edit's outcome as a ModelEdit (the core returns one; a model edited in place
    is wrapped)."""
    if hasattr(result, "model"):
        return ModelEdit(result.model, list(result.vessels), list(result.furcations))
    return ModelEdit(model, [], [])


def refit_vessel(model, vessel: int, network=None, lambda_s=None, lambda_r=None) -> ModelEdit:
    """Refit one vessel, with new smoothing weights (None: AIC) and / or to moved data.

    Parameters
    ----------
    model : NetworkModel (left untouched).
    vessel : vessel id.
    network : the current network when its points moved since the fit (same topology),
        or None to refit the data the vessel was fitted to.
    lambda_s, lambda_r : smoothing weights, >= 0, or None.

    Returns
    -------
    ModelEdit with the vessel and the furcations at its ends.

    Raises
    ------
    EditError : unknown vessel, negative weight, a network of another topology.
    """
    from vascmesh.model import refit_vessel as refit

    return _edit_of(refit(model, vessel, network=network, lambda_s=lambda_s, lambda_r=lambda_r), model)


def move_control_point(model, vessel: int, index: int, xyz=None, r=None) -> ModelEdit:
    """Move one control point of a vessel (position and / or radius); the model is left untouched.

    Returns
    -------
    ModelEdit with the vessel (and the daughters whose pinned first control point
    follows its last one) and the furcations around them.

    Raises
    ------
    EditError : unknown vessel or index, pinned control point, radius <= 0.
    """
    from vascmesh.model import move_control_point as move

    return _edit_of(move(model, vessel, index, xyz=xyz, r=r), model)


def rotate_branch(model, network, branch: int, angle_deg: float, axis=None) -> ModelEdit:
    """The model of ``network`` (``model``'s network with branch ``branch`` rotated by
    :func:`vascmesh.edit.rotate_branch` with the same ``axis`` and ``angle_deg``) made by
    rotating ``model`` itself: no refit, and the mesh parts downstream move with it.

    Raises
    ------
    EditError : the branch does not leave a furcation, or lies inside a merged one.
    """
    from vascmesh.edit import default_rotation_axis
    from vascmesh.model.rotate import rotate_branch as rotate

    if axis is None:
        axis = default_rotation_axis(model.network, int(branch))
    edit = rotate(model, int(branch), float(angle_deg), axis=axis, network=network)
    return ModelEdit(edit.model, list(edit.vessels), list(edit.furcations), edit.rigid)


def touched_vessels(network, result):
    """The vessels a network edit changed the data of, when each can be refitted alone.

    A geometric edit (same topology) that moved only points inside branches (no key
    point: the refit keeps a vessel's end points, which its neighbours share) touches the
    vessels of those branches; anything else needs a whole new fit.

    Parameters
    ----------
    network : the network before the edit.  result : the EditResult.

    Returns
    -------
    sorted list of vessel ids (vessel k models branch k), or None for a whole refit.
    """
    if result.topology_changed or result.old_to_new is not None:
        return None
    changed = np.asarray(result.changed_points, dtype=np.int64)
    topo = network.topology()
    if changed.size == 0:
        return []
    key = (topo.in_degree[changed] != 1) | (topo.out_degree[changed] != 1)
    if key.any():
        return None
    return sorted(set(int(b) for b in topo.branch_of_point[changed]))


def model_after_edit(model, network, vessels, lambdas: dict, lambda_s=None, lambda_r=None):
    """The model of an edited network refitted vessel by vessel (see :func:`touched_vessels`).

    Parameters
    ----------
    model : the model before the edit.  network : the edited network.
    vessels : the vessels to refit.  lambdas : per-vessel ``(lambda_s, lambda_r)`` choices;
    lambda_s, lambda_r : the weights of the other vessels (None: AIC).

    Returns
    -------
    ModelEdit (the new model, with ``network`` as its data).
    """
    edit = ModelEdit(model, [], [])
    current = model
    for vessel in vessels:
        ls, lr = lambdas.get(vessel, (lambda_s, lambda_r))
        step = refit_vessel(current, vessel, network=network, lambda_s=ls, lambda_r=lr)
        current = step.model
        edit.vessels += [v for v in step.vessels if v not in edit.vessels]
        edit.furcations += [f for f in step.furcations if f not in edit.furcations]
    if not vessels:
        current = model.copy() if hasattr(model, "copy") else copy.copy(model)
        current.network = network
    edit.model = current
    return edit


def model_for(network, lambdas: dict | None = None, control_edits=(), lambda_s=None, lambda_r=None):
    """The model of ``network`` with the user's smoothing choices and control-point edits.

    Parameters
    ----------
    network : Network.
    lambdas : ``{vessel: (lambda_s, lambda_r)}`` per-vessel smoothing weights (None
        entries: AIC), applied after the fit.
    control_edits : sequence of ``(vessel, index, xyz or None, r or None)`` moves,
        applied in order after the smoothing.
    lambda_s, lambda_r : the weights of every other vessel (None: AIC).

    Returns
    -------
    NetworkModel.

    Raises
    ------
    ModelError : the network cannot be modelled.  EditError : an edit does not apply.
    """
    n_branches = network.topology().n_branches
    overrides = {int(v): tuple(value) for v, value in sorted((lambdas or {}).items()) if 0 <= int(v) < n_branches}
    model = fit(network, lambda_s=lambda_s, lambda_r=lambda_r, vessel_lambdas=overrides)
    for vessel, index, xyz, r in control_edits:
        model = move_control_point(model, int(vessel), int(index), xyz=xyz, r=r).model
    return model


def remap_lambdas(lambdas: dict, branch_map) -> dict:
    """Per-vessel smoothing choices carried across a structural edit (vessel k models branch k).

    Parameters
    ----------
    lambdas : ``{vessel: (lambda_s, lambda_r)}``.
    branch_map : (B_old,) new branch id of every old branch (-1: removed), or None when
        branch ids are unchanged.
    """
    if branch_map is None:
        return dict(lambdas)
    out = {}
    for vessel, value in lambdas.items():
        if 0 <= int(vessel) < len(branch_map) and branch_map[int(vessel)] >= 0:
            out[int(branch_map[int(vessel)])] = value
    return out


def branch_map(result):
    """The old -> new branch ids of an edit result (None: ids unchanged).

    Structural edits (remove, crop, resample) renumber branches; the core's
    ``EditResult.branch_map`` says how.  A network edit without one whose topology
    changed maps by the branches' end points.
    """
    mapping = getattr(result, "branch_map", None)
    if mapping is not None or not result.topology_changed:
        return mapping
    return None


# -------------------------------------------------------------------- meshing
def mesh(model, params: MeshParams, progress=None) -> MeshResult:
    """Mesh a model (with flow extensions and deformation when the params ask), never refusing.

    Invalid cells are kept (``allow_invalid``) so that the user sees them red; the
    writers still refuse to export them unless asked.

    Parameters
    ----------
    model : NetworkModel.
    params : MeshParams.
    progress : optional ``progress(stage: str, fraction: float)``.

    Returns
    -------
    MeshResult (with its parts, unless deformed).

    Raises
    ------
    MeshError / TopologyError / ModelError : the model cannot be meshed at all.
    """
    import time

    from vascmesh import pipeline

    start = time.perf_counter()
    report = progress or (lambda stage, fraction: None)
    result = pipeline.mesh(model, nodes=params.nodes, density=params.density, layers=tuple(params.layers),
                           counts=tuple(params.counts), grading=params.grading,
                           extensions=params.extensions_radii or None, allow_invalid=True, keep_parts=True,
                           progress=report, workers=1)
    corrections = [_correction_entry(c) for c in result.corrections] + _corrections(result.mesh.parts)
    # the parts are those of the corrected model: edits act on it for a remesh to reuse them
    # (with flow extensions the corrected model before them is not returned: no remesh)
    edit_model = result.model if not params.extensions_radii else None
    if params.deform_surface:
        from vascmesh.mesh.deform import deform_to_surface

        report("deforming onto the surface", 0.0)
        deformed, deformation = deform_to_surface(result.mesh, params.deform_surface, params.deform_max_mm)
        corrections.append({"kind": "deformed", "message": f"wall deformed onto {Path(params.deform_surface).name}: "
                            f"{_deform_summary(deformation)}", "vessel": None, "furcation": None, "location": None})
        corrections += invalid_regions(deformed)
        return MeshResult(result.model, corrections, params, time.perf_counter() - start, parts=None, mesh=deformed)
    return MeshResult(result.model, corrections, params, time.perf_counter() - start, parts=result.mesh.parts,
                      mesh=result.mesh, edit_model=edit_model)


def _correction_entry(correction) -> dict:
    """A :class:`vascmesh.corrections.Correction` as a message-bar entry."""
    location = getattr(correction, "location", None)
    return {"kind": correction.kind, "message": correction.message, "vessel": correction.vessel,
            "furcation": correction.furcation, "location": list(location) if location is not None else None}


def _with_extensions(model, params: MeshParams):
    if params.extensions_radii and params.extensions_radii > 0:
        from vascmesh.model.extensions import add_flow_extensions

        return add_flow_extensions(model, length_in_radii=params.extensions_radii)
    return model


def _corrections(parts, quality_cache: dict | None = None) -> list[dict]:
    """The repairs the mesher made and the parts left with inverted cells, for the message bar."""
    from vascmesh import views

    out = [{"kind": "mesh_repair", "message": f"furcation {p.furcation}: {p.repair}", "vessel": None,
            "furcation": int(p.furcation), "location": np.asarray(p.points).mean(axis=0).tolist()}
           for p in parts.furcations if p.repair is not None]
    out += [{"kind": "mesh_repair", "message": p.repair, "vessel": int(p.vessel), "furcation": None,
             "location": np.asarray(p.points).reshape(-1, 3).mean(axis=0).tolist()}
            for p in parts.vessels.values() if p.repair is not None]
    for kind, rid, cells, centre in views.parts_quality(parts, quality_cache)["invalid_parts"]:
        where = "its sections in red" if kind == "vessel" else "the whole block in red"
        out.append({"kind": "invalid_cells", "message": f"{kind} {rid}: {cells} inverted cell(s), {where}",
                    "vessel": rid if kind == "vessel" else None, "furcation": rid if kind == "furcation" else None,
                    "location": np.asarray(centre).tolist()})
    return out


def _deform_summary(deformation) -> str:
    record = deformation.to_dict() if hasattr(deformation, "to_dict") else {}
    moved = record.get("moved_wall_nodes", record.get("moved", None))
    return f"{moved} wall nodes moved" if moved is not None else "done"


def invalid_regions(hexmesh) -> list[dict]:
    """One correction entry per vessel / furcation of an assembled mesh holding inverted cells."""
    from vascmesh import views

    quality = hexmesh.quality()
    if not quality.invalid_by_region:
        return []
    centres = views.region_centres(hexmesh)
    index = {tuple(r): k for k, r in enumerate(hexmesh.regions)}
    out = []
    for (kind, rid), cells in quality.invalid_by_region.items():
        k = index.get((kind, rid))
        location = centres[k].tolist() if k is not None else None
        out.append({"kind": "invalid_cells", "message": f"{kind} {rid}: {cells.size} inverted cell(s)",
                    "vessel": rid if kind == "vessel" else None, "furcation": rid if kind == "furcation" else None,
                    "location": location})
    return out


def can_remesh(previous: MeshResult | None, params: MeshParams) -> bool:
    """Whether :func:`remesh` can reuse ``previous``: it has its parts, the same parameters, no
    deformation, and the model its parts came from is the one edits act on
    (:attr:`MeshResult.edit_model`)."""
    return (previous is not None and previous.parts is not None and previous.params == params
            and not params.deform_surface and previous.edit_model is not None)


def remesh_parts(previous_parts, edit):
    """The parts of ``edit.model``'s mesh, rebuilding only those the edit touched
    (:func:`vascmesh.mesh.remesh_parts`: no whole-mesh assembly, which a viewer drawing the
    parts does not need).

    Raises
    ------
    MeshError : the edit changed the number of furcations (mesh again).
    """
    from vascmesh.mesh import remesh_parts as rebuild

    return rebuild(previous_parts, edit)


def remesh(previous: MeshResult, edit: ModelEdit, params: MeshParams | None = None, progress=None) -> MeshResult:
    """The mesh of ``edit.model`` reusing every part of ``previous`` the edit did not touch.

    Falls back to a whole :func:`mesh` when ``previous`` cannot be reused
    (:func:`can_remesh`) or the edit changed the furcations.
    """
    import time

    from vascmesh.errors import MeshError

    params = params or previous.params
    if not can_remesh(previous, params):
        return mesh(edit.model, params, progress)
    start = time.perf_counter()
    meshed = _with_extensions(edit.model, params)
    try:
        parts = remesh_parts(previous.parts, ModelEdit(meshed, list(edit.vessels), list(edit.furcations),
                                                       getattr(edit, "rigid", None)))
    except MeshError:
        return mesh(edit.model, params, progress)
    cache = dict(previous.quality_cache)
    kept = [c for c in previous.corrections if c["kind"] not in ("mesh_repair", "invalid_cells")]
    return MeshResult(meshed, kept + _corrections(parts, cache), params, time.perf_counter() - start, parts=parts,
                      quality_cache=cache, edit_model=edit.model if not params.extensions_radii else None)


# ----------------------------------------------------------------- exporting
EXPORTS = {
    "centerline_swc": ("Centerline (SWC)", ".swc"),
    "centerline_vtp": ("Centerline (VTP polylines)", ".vtp"),
    "model_vtp": ("Model (VTP)", ".vtp"),
    "wall_stl": ("Wall surface (STL)", ".stl"),
    "wall_vtp": ("Wall surface (VTP)", ".vtp"),
    "mesh_vtu": ("Volume mesh (VTU)", ".vtu"),
    "mesh_msh": ("Volume mesh (Gmsh MSH)", ".msh"),
    "openfoam": ("OpenFOAM case (folder)", ""),
}


def export(kind: str, target: Path, network=None, model=None, mesh_result: MeshResult | None = None) -> list[Path]:
    """Write one export of :data:`EXPORTS` to ``target``.

    Invalid meshes are written (the user sees their red cells before exporting); the
    files carry the scaled Jacobian.

    Returns
    -------
    list of Path written.

    Raises
    ------
    VascmeshError : nothing to export of that kind yet, or the writer failed.
    """
    from vascmesh.io._atomic import output_transaction

    with output_transaction():  # all the files of one export, or none
        return _export(kind, Path(target), network, model, mesh_result)


def _export(kind, target, network, model, mesh_result) -> list[Path]:
    import vascmesh
    from vascmesh.errors import VascmeshError

    if kind.startswith("centerline"):
        if network is None:
            raise VascmeshError("no network to export")
        vascmesh.write(network, target)
        return [target]
    if kind == "model_vtp":
        if model is None:
            raise VascmeshError("no model yet: wait for the fit to finish")
        vascmesh.write(model, target)
        return [target]
    if mesh_result is None:
        raise VascmeshError("no mesh yet: press Mesh first")
    hexmesh = mesh_result.mesh
    if kind == "openfoam":
        from vascmesh.export.openfoam import write_case

        write_case(hexmesh, target)
        return [target]
    from vascmesh.export import write_mesh

    return list(write_mesh(hexmesh, target, allow_invalid=True))


__all__ = [
    "REMESH_IS_INCREMENTAL", "MeshParams", "ModelEdit", "MeshResult", "EXPORTS", "can_remesh", "remesh_parts",
    "is_surface_file", "load", "extract", "load_any", "fit", "check", "refit_vessel", "move_control_point",
    "touched_vessels", "model_after_edit", "model_for", "remap_lambdas", "branch_map", "mesh", "invalid_regions",
    "remesh", "export",
]
