"""The pipeline every front end runs: read, condition, fit, correct, mesh, export.

The CLI (``vascmesh mesh``, ``vascmesh model``, ``vascmesh demo``), the GUI and the sweep
runner all call these functions, so the same policy holds everywhere:

- nothing is refused for a local defect: the input is conditioned
  (:mod:`vascmesh.condition`), the model and the blocks corrected
  (:mod:`vascmesh.mesh.correct`), and every change listed in ``corrections``;
- ``strict`` refuses any correction, ``max_correction`` (radii) those that depart further
  from the data (:func:`vascmesh.corrections.enforce`), with the same list;
- a mesh with inverted cells is returned only with ``allow_invalid`` (flagged per cell).

>>> from vascmesh import pipeline
>>> network = pipeline.load("tree.swc")                       # doctest: +SKIP
>>> model = pipeline.fit(network)                              # doctest: +SKIP
>>> result = pipeline.mesh(model, nodes=48, density=0.25)     # doctest: +SKIP
>>> result.mesh, result.model, result.corrections              # doctest: +SKIP
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from vascmesh.corrections import Correction, enforce
from vascmesh.errors import MeshError


@dataclass
class MeshResult:
    """A mesh with the model it meshes and what was corrected to get there.

    Attributes
    ----------
    mesh : the HexMesh (with its parts, for :func:`remesh`).
    model : the NetworkModel actually meshed (corrected, with flow extensions).
    fitted : the model before corrections and extensions (what edits apply to).
    corrections : every Correction (input, model, mesh stages), in order.
    quality : the scaled-Jacobian report (:class:`vascmesh.mesh.quality.QualityReport`).
    seconds : CPU seconds per stage.
    options : the MeshOptions used; extensions : the flow extension length in radii.
    solver : checkMesh's measures on the furcation blocks (:func:`solver_checks`), where
        every face-tet and skewness failure of the corpus lies; the vessel sweeps are not
        measured (a whole BraVa mesh would cost tens of seconds); None after :func:`remesh`.
    """

    mesh: object
    model: object
    fitted: object
    corrections: list
    quality: object
    seconds: dict = field(default_factory=dict)
    options: object = None
    extensions: float | None = None
    solver: dict | None = None

    def corrections_json(self) -> list[dict]:
        return [c.to_dict() for c in self.corrections]

    def report(self) -> dict:
        """The numbers the CLI prints with ``--json``."""
        q = self.quality
        out = {
            "hexahedra": self.mesh.n_cells,
            "points": self.mesh.n_points,
            "boundary_faces": self.mesh.patch_face_counts(),
            "scaled_jacobian": {"min": q.min, "mean": q.mean, "n_nonpositive": q.n_nonpositive},
            "invalid_regions": q.invalid_regions,
            "corrections": self.corrections_json(),
            "corrected_length_mm": float(sum(c.length_mm for c in self.corrections if c.stage != "input"
                                             or c.kind != "reoriented")),
            "network_length_mm": float(self.fitted.network.length_mm) if self.fitted.network is not None else None,
            "largest_correction_radii": float(max((c.deviation_radii for c in self.corrections), default=0.0)),
            "repaired": list(self.mesh.repaired),
            "solver_checks": self.solver,
            "seconds": dict(self.seconds),
        }
        return out


def solver_checks(furcation_parts: dict) -> dict:
    """checkMesh's measures (:mod:`vascmesh.mesh.solver_quality`) summed over the furcation
    blocks: face-tet and face-pyramid errors, the largest skewness and non-orthogonality,
    and the blocks that fail one (``failing``: furcation id, face tets, skewness), worst
    first.  The sections a block shares with its vessels are left out of its own measure.

    A block fails as checkMesh fails a mesh (a ``***`` line): any face-tet or face-pyramid
    error, skewness over 4, or a face over 90 degrees non-orthogonal (over 70 checkMesh
    only counts the faces; the correction ladder aims under 70 all the same)."""
    from vascmesh.mesh.solver_quality import MAX_SKEWNESS, NON_ORTHOGONALITY_ERROR

    measures = {fid: part.solver for fid, part in sorted(furcation_parts.items())}
    failing = [{"furcation": int(fid), "face_tet_errors": int(s.tet_errors), "pyramid_errors": int(s.pyramid_errors),
                "max_skewness": float(s.max_skewness)}
               for fid, s in measures.items() if not s.passes(MAX_SKEWNESS, NON_ORTHOGONALITY_ERROR)]
    failing.sort(key=lambda f: (-f["pyramid_errors"], -f["face_tet_errors"], -f["max_skewness"]))
    values = list(measures.values())
    return {
        "blocks": len(values),
        "face_tet_errors": int(sum(s.tet_errors for s in values)),
        "pyramid_errors": int(sum(s.pyramid_errors for s in values)),
        "max_skewness": float(max((s.max_skewness for s in values), default=0.0)),
        "max_non_orthogonality_deg": float(max((s.max_non_orthogonality_deg for s in values), default=0.0)),
        "failing": failing,
    }


def describe_solver_checks(checks: dict | None) -> str | None:
    """One line for the user when checkMesh would fail on the blocks, else None."""
    if not checks or not checks["failing"]:
        return None
    worst = ", ".join(f"furcation {f['furcation']} ({f['face_tet_errors']} face tets, skewness {f['max_skewness']:.2f})"
                      for f in checks["failing"][:5])
    more = len(checks["failing"]) - 5
    return (f"checkMesh -allGeometry would fail on {len(checks['failing'])} furcation block(s): "
            f"{checks['face_tet_errors']} face-tet errors, {checks['pyramid_errors']} face-pyramid errors, "
            f"max skewness {checks['max_skewness']:.2f}, worst {worst}{f' and {more} more' if more > 0 else ''} "
            "(a finer --density or more --nodes gives the blocks more rows)")


def load(path, units: str = "mm", inlet: int | None = None, smooth: bool = True, **options):
    """Read a centerline file and condition it (:func:`vascmesh.condition.condition`).

    Parameters
    ----------
    path : any centerline file vascmesh reads (see :func:`vascmesh.io.read`).
    units : the file's length unit (mm, cm, m).
    inlet : the file id of the inlet point (an SWC id, a VMTK point id...), for every
        format; None keeps each tree's inlet unless its root lies mid-vessel.
    smooth : average jitter and back-tracks of the tracer (reported as corrections).
    options : passed to the reader (e.g. ``radius_from``).

    Returns
    -------
    Network, with the conditioning's ``corrections``.
    """
    from vascmesh import io
    from vascmesh.condition import condition

    network = io.read(path, units=units, **options)
    return condition(network, inlet=inlet, smooth=smooth).network


def fit(network, lambda_s: float | None = None, lambda_r: float | None = None,
        vessel_lambdas: dict | None = None, **options):
    """Fit the model (:func:`vascmesh.model.fit`), with per-vessel smoothing overrides.

    Parameters
    ----------
    network : a conditioned Network (:func:`load`).
    lambda_s, lambda_r : smoothing for every vessel (None: AIC).
    vessel_lambdas : {vessel id: (lambda_s or None, lambda_r or None)} re-fits of single
        vessels with their own weights (an options file's overrides).
    options : model options (:data:`vascmesh.model.fit.DEFAULTS`).

    The pathology templates declared on the network (``network.pathologies``) are then
    applied to the fitted model (:func:`vascmesh.model.pathology.apply_declared`).
    """
    from vascmesh.model import fit as fit_model
    from vascmesh.model.fit import refit_vessel

    from vascmesh.parallel import blas_threads

    with blas_threads(1):  # small matrix products: one BLAS thread is fastest (issue 11)
        model = fit_model(network, lambda_s=lambda_s, lambda_r=lambda_r, **options)
        for vessel, (ls, lr) in (vessel_lambdas or {}).items():
            model = refit_vessel(model, int(vessel), lambda_s=ls, lambda_r=lr).model
    if network.pathologies:  # stenosis / aneurysm templates declared on the network (vascmesh.pathology)
        from vascmesh.model.pathology import apply_declared

        model = apply_declared(model)
    return model


def mesh(model, nodes: int = 48, density: float = 0.25, layers=(0.2, 0.4, 0.4), counts=(4, 4),
         grading: float | None = None, extensions: float | None = None, strict: bool = False,
         max_correction: float | None = None, allow_invalid: bool = False, keep_parts: bool = True,
         progress=None, workers: int | None = None) -> MeshResult:
    """Correct and mesh a fitted model.

    Parameters
    ----------
    model : NetworkModel (:func:`fit`).
    nodes, density, layers, counts, grading : the mesh (see :func:`vascmesh.mesh.build`).
    extensions : flow extensions of this many radii at every inlet and outlet (None: none).
    strict : refuse any correction (the error lists them all).
    max_correction : refuse corrections that depart more than this many radii from the data.
    allow_invalid : return a mesh with inverted cells (flagged in ``cell_quality``)
        instead of raising.
    keep_parts : keep the mesh parts for :func:`remesh`.
    progress : optional ``progress(stage, fraction)``.
    workers : worker processes for the furcation blocks and the vessel sweeps (None:
        every core, 1: this process; :mod:`vascmesh.parallel`): the same mesh, bit for
        bit, whatever the number. ``seconds`` counts the workers' CPU time too.

    Returns
    -------
    MeshResult

    Raises
    ------
    CorrectionRefused : with ``strict`` / ``max_correction``.
    MeshError : cells with scaled Jacobian <= 0 remain (without ``allow_invalid``).
    """
    from vascmesh.limits import check_mesh_parameters
    from vascmesh.mesh.build import build_with
    from vascmesh.mesh.correct import correct
    from vascmesh.mesh.parts import MeshOptions
    from vascmesh.mesh.quality import report as quality_report
    from vascmesh.model.extensions import add_flow_extensions

    options = MeshOptions(nodes, density, layers, counts, grading)
    check_mesh_parameters(nodes, density, layers, counts, grading, extensions, model=model)  # before allocating
    from vascmesh.parallel import blas_threads, cpu_seconds

    seconds = {}
    t0 = cpu_seconds()
    with blas_threads(1):
        corrected = correct(model, options, progress=progress, workers=workers)
    seconds["corrections"] = cpu_seconds() - t0
    corrections: list[Correction] = list(model.network.corrections) if model.network is not None else []
    corrections += corrected.corrections
    enforce(corrections, strict=strict, max_correction=max_correction)
    meshed = corrected.model
    if extensions:
        meshed = add_flow_extensions(meshed, length_in_radii=extensions)
    t0 = cpu_seconds()
    with blas_threads(1):
        hexmesh = build_with(meshed, options, allow_invalid=True, progress=progress, keep_parts=keep_parts,
                             furcation_parts=corrected.furcation_parts, workers=workers)
    seconds["mesh"] = cpu_seconds() - t0
    quality = quality_report(hexmesh)
    seconds.update({f"mesh: {k}": v for k, v in hexmesh.timings.items()})
    result = MeshResult(hexmesh, meshed, model, corrections, quality, seconds, options, extensions,
                        solver=solver_checks(corrected.furcation_parts))
    if quality.n_nonpositive and not allow_invalid:
        raise MeshError(f"{quality.n_nonpositive} cells have a scaled Jacobian <= 0 (min {quality.min:.3g}) in "
                        f"{quality.describe_invalid()} after {len(corrections)} correction(s); "
                        "--allow-invalid writes the mesh with them flagged",
                        regions=list(quality.invalid_by_region))
    return result


def remesh(previous: MeshResult, edit) -> MeshResult:
    """The mesh of an edited model, rebuilding only the parts the edit touched.

    Parameters
    ----------
    previous : a MeshResult of the model ``edit`` started from, made by :func:`mesh`
        without flow extensions and with its parts.
    edit : a :class:`vascmesh.model.base.ModelEdit` of ``previous.model`` (the corrected
        model: edits made in a viewer act on what it shows).

    Returns
    -------
    MeshResult (inverted cells are kept and flagged: an interactive session shows them).
    """
    from vascmesh.mesh.build import remesh as remesh_parts
    from vascmesh.mesh.quality import report as quality_report

    if previous.extensions:
        raise MeshError("remesh works on meshes without flow extensions (add them when exporting)")
    t0 = time.process_time()
    hexmesh = remesh_parts(previous.mesh, edit)
    quality = quality_report(hexmesh)
    seconds = {"remesh": time.process_time() - t0}
    return MeshResult(hexmesh, edit.model, previous.fitted, previous.corrections, quality, seconds,
                      previous.options, None)


def corrections_within(corrections, network) -> dict:
    """Share of the network's centerline length the corrections touch (the geometric ones;
    a furcation block the mesh stage corrected more than once counts once, its longest)."""
    total = float(network.length_mm) if network is not None else 0.0
    per_block: dict = {}
    loose = 0.0
    for c in corrections:
        if c.kind == "reoriented":
            continue
        if c.stage == "mesh" and c.furcation is not None:
            per_block[c.furcation] = max(per_block.get(c.furcation, 0.0), float(c.length_mm))
        else:
            loose += float(c.length_mm)
    touched = loose + sum(per_block.values())
    return {"length_mm": touched, "fraction": touched / total if total > 0 else 0.0}


def fit_accuracy(result: MeshResult, exclude_corrected: bool = True) -> dict:
    """Distance from the data points to the meshed model's centerline, in local radii
    (p50, p95, max), outside the corrected places when ``exclude_corrected``."""
    from vascmesh.model.fit import fit_errors

    model = result.model
    network = result.fitted.network
    dor, _ = fit_errors(model, network)
    used = np.zeros(network.n_points, bool)
    used[network.edges.ravel()] = True
    ids = np.flatnonzero(used)
    keep = np.ones(ids.size, dtype=bool)
    if exclude_corrected:
        corrected_ids = {i for c in result.corrections if c.kind != "reoriented" for i in c.point_ids}
        if corrected_ids:
            keep = ~np.isin(network.file_ids[ids], np.array(sorted(corrected_ids)))
    d = dor[keep]
    if d.size == 0:
        return {"p50": 0.0, "p95": 0.0, "max": 0.0, "points": 0}
    return {"p50": float(np.median(d)), "p95": float(np.percentile(d, 95)), "max": float(d.max()),
            "points": int(d.size)}
