"""``vascmesh mesh IN -o mesh.vtu``: centerlines -> model -> hexahedral mesh -> files.

The command runs :mod:`vascmesh.pipeline` (the same policy as the API and the GUI): local
defects are corrected and listed (``--json``: ``corrections``), ``--strict`` refuses any
correction and ``--max-correction R`` those departing more than R radii from the data.
An inverted mesh (cells with scaled Jacobian <= 0) is never written without
``--allow-invalid``: the command exits with status 1 and a message naming the
vessels / furcations at fault, and writes nothing.
"""

from __future__ import annotations

import resource
import time
from pathlib import Path
from typing import Optional

import typer

from vascmesh.cli._case_options import case_option_declarations, case_options_from_cli
from vascmesh.cli._common import (VOXEL_SIZE_HELP, parse_floats, parse_ints, print_json, read_model_options,
                                  refuse_overwriting_inputs)

_CASE = case_option_declarations()


def _peak_memory_mb() -> float:
    # ru_maxrss is in KiB on Linux
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class _Progress:
    """A rich progress bar on stderr (stdout stays clean for --json), shown only for slow stages."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.progress = None
        self.task = None

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            # transient, and rich only starts drawing after the refresh period: quick runs show nothing
            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                                     console=Console(stderr=True), transient=True)
            self.progress.__enter__()
            self.task = self.progress.add_task("meshing", total=1.0)
        return self

    def stage(self, description: str, fraction: float | None = None) -> None:
        if self.progress is not None:
            kwargs = {"description": description}
            if fraction is not None:
                kwargs["completed"] = float(min(max(fraction, 0.0), 1.0))
            self.progress.update(self.task, **kwargs)

    def __exit__(self, *exc):
        if self.progress is not None:
            self.progress.__exit__(*exc)
        return False


def _refuse_invalid(hexmesh, output: Path, quality):
    """Refuse a mesh with inverted cells (MeshError), after writing it as
    ``<output stem>.invalid.vtu`` so the user sees the bad cells.

    The mesh a user asked for is not written; this file, which no solver reads by its
    suffix, shows where they are (vascularmd shows them in red).  It is written in an
    output transaction of its own, so the failing command leaves it in place.
    """
    from vascmesh.errors import MeshError
    from vascmesh.export import write_mesh
    from vascmesh.io._atomic import output_transaction

    inspection = output.with_name(f"{output.stem}.invalid.vtu")
    with output_transaction(detached=True):
        write_mesh(hexmesh, inspection, allow_invalid=True, scaled_jacobian=quality.scaled_jacobian, boundary=False)
    raise MeshError(f"{output}: not written: {quality.n_nonpositive} cells have a scaled Jacobian <= 0 "
                    f"(min {quality.min:.3g}) in {quality.describe_invalid()}; they are flagged in "
                    f"{inspection} (cell data scaled_jacobian) for inspection; "
                    "rerun with --allow-invalid to write them anyway (flagged per cell)",
                    regions=list(quality.invalid_by_region))


def mesh(
    source: Path = typer.Argument(..., metavar="IN", help="Centerline file (any format vascmesh reads)."),
    output: Path = typer.Option(..., "-o", "--output", help="Mesh file: .vtu, .vtk, .msh (suffix picks the format)."),
    surface: Optional[Path] = typer.Option(None, "--surface", help="Also write the wall surface (.vtp or .stl)."),
    nodes: int = typer.Option(48, help="Nodes on each cross-section circumference (multiple of 8)."),
    density: float = typer.Option(0.25, help="One cross section every DENSITY x radius along each vessel."),
    layers: str = typer.Option("0.2,0.4,0.4", help="O-grid radial fractions: wall ring, middle ring, core."),
    counts: str = typer.Option("4,4", help="Cell layers in the wall ring and the middle ring."),
    grading: Optional[float] = typer.Option(None, help="Geometric growth of wall-ring cells toward the wall."),
    deform_to: Optional[Path] = typer.Option(None, "--deform-to", help="Target lumen surface (STL/VTP/VTK, mm)."),
    max_distance: Optional[float] = typer.Option(None, "--max-distance",
                                                 help="With --deform-to: largest wall move, mm."),
    # the wall fitted to the image itself (vascmesh.image.wallfit): no segmentation needed
    fit_wall_to: Optional[Path] = typer.Option(None, "--fit-wall-to", metavar="IMAGE",
                                               help="Move the wall to the lumen boundary of this image (NIfTI / "
                                               "MHA / NRRD, same world mm as IN), from intensity profiles."),
    wall_method: str = typer.Option("half-maximum", "--wall-method",
                                    help="With --fit-wall-to: half-maximum or gradient (steepest descent)."),
    wall_section: str = typer.Option("free", "--wall-section",
                                     help="With --fit-wall-to: free (every ray), circle or ellipse sections."),
    allow_invalid: bool = typer.Option(False, "--allow-invalid",
                                       help="Write the mesh even if cells have scaled Jacobian <= 0 (without it such "
                                            "a mesh goes only to OUTPUT_STEM.invalid.vtu, for inspection)."),
    openfoam: Optional[Path] = typer.Option(None, "--openfoam", help="Also write an OpenFOAM case folder."),
    extensions: Optional[float] = typer.Option(None, "--extensions",
                                               help="Add flow extensions of R radii at inlets / outlets."),
    units: str = typer.Option("mm", help="Length unit of IN: mm, cm or m."),
    voxel_size: Optional[float] = typer.Option(None, "--voxel-size", help=VOXEL_SIZE_HELP),
    radius_from: Optional[Path] = typer.Option(
        None, "--radius-from", help="Lumen surface (units of IN): each point's radius is its distance to the wall."),
    msh_version: str = typer.Option("2.2", "--msh-version", help="Gmsh format version for .msh: 2.2 or 4.1."),
    json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
    inlet: Optional[int] = typer.Option(None, "--inlet", help="File id of the inlet point (SWC id, VMTK point id); "
                                        "default: each tree's root, or its widest terminal if the root is mid-vessel."),
    strict: bool = typer.Option(False, "--strict", help="Refuse the network if it needs any correction "
                                "(the error lists them)."),
    max_correction: Optional[float] = typer.Option(None, "--max-correction", metavar="R",
                                                   help="Refuse corrections that depart more than R local radii "
                                                   "from the data."),
    lambda_s: Optional[float] = typer.Option(None, "--lambda-s", help="Space smoothing of every vessel "
                                             "(default: AIC held within 0.2 r of the data)."),
    lambda_r: Optional[float] = typer.Option(None, "--lambda-r", help="Radius smoothing of every vessel "
                                             "(default: AICc)."),
    model_options: Optional[Path] = typer.Option(None, "--model-options", metavar="FILE",
                                                 help="TOML / YAML / JSON file of per-vessel smoothing: "
                                                 "{vessels: {ID: {lambda_s: .., lambda_r: ..}}}."),
    # CFD case and solver formats (vascmesh.cli._case_options builds the CaseOptions)
    solver: str = _CASE["solver"], inflow: str = _CASE["inflow"], velocity: Optional[str] = _CASE["velocity"],
    flow_rate: Optional[str] = _CASE["flow_rate"], total_flow_rate: Optional[float] = _CASE["total_flow_rate"],
    inlet_split: str = _CASE["inlet_split"], flow_unit: str = _CASE["flow_unit"],
    viscosity: float = _CASE["viscosity"], fluid_density: float = _CASE["density"],
    rheology: str = _CASE["rheology"], carreau: Optional[str] = _CASE["carreau"],
    outlets: str = _CASE["outlets"], outlet_pressure: float = _CASE["outlet_pressure"],
    waveform: Optional[Path] = _CASE["waveform"], cycles: float = _CASE["cycles"],
    time_step: Optional[float] = _CASE["time_step"], iterations: int = _CASE["iterations"],
    write_every: int = _CASE["write_every"], low_wss: float = _CASE["low_wss"],
    fluent: Optional[Path] = typer.Option(None, "--fluent", help="Also write a Fluent mesh (.msh, metres)."),
    svfsi: Optional[Path] = typer.Option(None, "--svfsi", help="Also write an svFSI / svMultiPhysics "
                                         "mesh-complete folder (mm)."),
    scale: float = typer.Option(1.0, "--scale", help="Factor on .msh (Gmsh) coordinates: 1e-3 writes metres "
                                "(for gmshToFoam)."),
    workers: Optional[int] = typer.Option(None, "--workers", metavar="N",
                                          help="Worker processes for the furcation blocks and vessel sweeps "
                                          "(default: every core; 1: none). The mesh is the same for any N."),
) -> None:
    """Mesh a centerline network with structured hexahedra and write it (never silently invalid)."""
    import numpy as np

    from vascmesh import io

    case_options = case_options_from_cli(
        openfoam, extensions, solver=solver, inflow=inflow, velocity=velocity, flow_rate=flow_rate,
        total_flow_rate=total_flow_rate, inlet_split=inlet_split, flow_unit=flow_unit, viscosity=viscosity,
        density=fluid_density, rheology=rheology, carreau=carreau, outlets=outlets,
        outlet_pressure=outlet_pressure, waveform=waveform, cycles=cycles, time_step=time_step,
        iterations=iterations, write_every=write_every, low_wss=low_wss)
    layer_values = tuple(parse_floats(layers, 3, "--layers"))
    count_values = tuple(parse_ints(counts, 2, "--counts"))
    from vascmesh.limits import check_mesh_parameters  # bounds before anything is allocated

    check_mesh_parameters(nodes, density, layer_values, count_values, grading, extensions)
    refuse_overwriting_inputs([source, deform_to, waveform, fit_wall_to], [output, surface, openfoam, fluent, svfsi])
    if deform_to is not None and max_distance is None:
        raise typer.BadParameter("--deform-to needs --max-distance MM")
    seconds = {"model": 0.0, "mesh": 0.0, "write": 0.0}

    from vascmesh import pipeline
    from vascmesh.limits import check_smoothing

    check_smoothing(lambda_s, lambda_r)
    vessel_lambdas = read_model_options(model_options)
    with _Progress(enabled=True) as progress:
        start = time.perf_counter()
        progress.stage("reading and modelling")
        network = pipeline.load(source, units=units, inlet=inlet, radius_from=radius_from, voxel_size=voxel_size)
        model = pipeline.fit(network, lambda_s=lambda_s, lambda_r=lambda_r, vessel_lambdas=vessel_lambdas)
        seconds["model"] = time.perf_counter() - start

        start = time.perf_counter()
        progress.stage("meshing", 0.0)
        result = pipeline.mesh(model, nodes=nodes, density=density, layers=layer_values, counts=count_values,
                               grading=grading, extensions=extensions, strict=strict,
                               max_correction=max_correction, allow_invalid=True, keep_parts=False,
                               progress=lambda stage, fraction: progress.stage(f"meshing: {stage}", fraction),
                               workers=workers)
        hexmesh = result.mesh
        if result.quality.n_nonpositive and not allow_invalid:  # refused before moving its wall
            _refuse_invalid(hexmesh, output, result.quality)
        deform_record = None
        if deform_to is not None:
            progress.stage("deforming onto the surface")
            from vascmesh.mesh.deform import deform_to_surface

            hexmesh, deformation = deform_to_surface(hexmesh, deform_to, max_distance)
            deform_record = deformation.to_dict()
        wall_record = None
        if fit_wall_to is not None:
            progress.stage("fitting the wall to the image")
            from vascmesh.image.wallfit import fit_wall

            hexmesh, wall_fit = fit_wall(hexmesh, fit_wall_to, method=wall_method, section=wall_section)
            wall_record = wall_fit.to_dict()
        progress.stage("checking quality")
        from vascmesh.mesh.quality import report

        moved = deform_record is not None or wall_record is not None
        quality = report(hexmesh) if moved else result.quality
        seconds["mesh"] = time.perf_counter() - start
        if quality.n_nonpositive and not allow_invalid:  # the wall moves inverted cells
            _refuse_invalid(hexmesh, output, quality)

        start = time.perf_counter()
        from rich.markup import escape

        progress.stage(f"writing {escape(output.name)}")
        from vascmesh.export import write_mesh

        options = {"version": msh_version, "scale": scale} if output.suffix.lower() == ".msh" else {}
        written = write_mesh(hexmesh, output, allow_invalid=allow_invalid,
                             scaled_jacobian=quality.scaled_jacobian, **options)
        if surface is not None:
            written += write_mesh(hexmesh, surface, allow_invalid=allow_invalid,
                                  scaled_jacobian=quality.scaled_jacobian)
        if openfoam is not None:
            from vascmesh.export.openfoam import write_case

            write_case(hexmesh, openfoam, case_options)
            written.append(openfoam)
        for target, kind in ((fluent, "fluent"), (svfsi, "svfsi")):
            if target is not None:
                written += write_mesh(hexmesh, target, allow_invalid=allow_invalid,
                                      scaled_jacobian=quality.scaled_jacobian, format=kind)
        seconds["write"] = time.perf_counter() - start

    record = {
        "input": str(source),
        "output": [str(p) for p in written],
        "hexahedra": hexmesh.n_cells,
        "points": hexmesh.n_points,
        "boundary_faces": hexmesh.patch_face_counts(),
        "scaled_jacobian": {"min": quality.min, "mean": quality.mean, "n_nonpositive": quality.n_nonpositive},
        "repaired": list(hexmesh.repaired),
        "solver_checks": result.solver,
        "invalid_regions": quality.invalid_regions,
        "corrections": result.corrections_json(),
        "corrected_length_mm": pipeline.corrections_within(result.corrections, network)["length_mm"],
        "network_length_mm": float(network.length_mm),
        "largest_correction_radii": float(max((c.deviation_radii for c in result.corrections), default=0.0)),
        "warnings": list(model.warnings),
        "seconds": seconds,
        "peak_memory_mb": _peak_memory_mb(),
    }
    if deform_record is not None:
        record["deformation"] = deform_record
    if wall_record is not None:
        record["wall_fit"] = wall_record
    if json:
        print_json(record)
        return
    from rich.console import Console

    console = Console()
    console.print(f"wrote {', '.join(record['output'])}: {record['hexahedra']} hexahedra, "
                  f"{record['points']} points; scaled Jacobian min {quality.min:.3f}, mean {quality.mean:.3f}",
                  highlight=False, soft_wrap=True, markup=False)
    for line in record["repaired"]:
        console.print(f"repaired: {line}", highlight=False, soft_wrap=True, markup=False)
    for c in result.corrections:
        console.print(f"corrected: {c.message}", highlight=False, soft_wrap=True, markup=False)
    if result.corrections:
        console.print(f"{len(result.corrections)} correction(s), the largest {record['largest_correction_radii']:.2f} "
                      "radii from the data (--max-correction R refuses larger ones, --strict any)",
                      highlight=False, soft_wrap=True, markup=False)
    solver_line = pipeline.describe_solver_checks(result.solver)
    if solver_line is not None:
        console.print(f"[yellow]warning:[/] {escape(solver_line)}", highlight=False, soft_wrap=True)
    if quality.n_nonpositive:
        console.print(f"[yellow]warning:[/] written with {quality.n_nonpositive} invalid cells "
                      f"({quality.describe_invalid()}) because of --allow-invalid", highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("mesh")(mesh)
