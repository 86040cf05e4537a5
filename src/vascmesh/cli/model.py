"""``vascmesh model IN -o model.vtp [--json]``: fit the model and report how well it fits."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from vascmesh.cli._common import VOXEL_SIZE_HELP


def model(
    source: Path = typer.Argument(..., help="Centerline file (any format vascmesh reads)."),
    output: Path = typer.Option(None, "--output", "-o", help="Write the model for ParaView (.vtp)."),
    json: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    lambda_s: float = typer.Option(None, help="Space smoothing weight for every vessel (default: AIC)."),
    lambda_r: float = typer.Option(None, help="Radius smoothing weight for every vessel (default: AIC)."),
    units: str = typer.Option("mm", help="Length unit of the file: mm, cm or m."),
    voxel_size: Optional[float] = typer.Option(None, "--voxel-size", help=VOXEL_SIZE_HELP),
    radius_from: Optional[Path] = typer.Option(
        None, "--radius-from", help="Lumen surface (units of IN): each point's radius is its distance to the wall."),
) -> None:
    """Fit penalized-spline vessels and parametric furcations to a centerline network."""
    import vascmesh.io as vio
    from vascmesh.cli._common import print_json, refuse_overwriting_inputs
    from vascmesh.limits import check_smoothing
    from vascmesh.model import fit, summary

    refuse_overwriting_inputs([source], [output])
    check_smoothing(lambda_s, lambda_r)
    network = vio.read(source, units=units, radius_from=radius_from, voxel_size=voxel_size)
    fitted = fit(network, lambda_s=lambda_s, lambda_r=lambda_r)
    figures = summary(fitted)
    if output is not None:
        vio.write(fitted, output)
    if json:
        print_json(figures)
        return
    from rich.console import Console
    from rich.markup import escape

    console = Console()
    dor, rre = figures["distance_over_radius"], figures["radius_rel_error"]
    console.print(f"{figures['vessels']} vessels, furcations {figures['furcations']}, {figures['seconds']:.2f} s")
    console.print(f"distance/radius median {dor['median']:.3f} p95 {dor['p95']:.3f} max {dor['max']:.3f}; "
                  f"radius error median {rre['median']:.3f} p95 {rre['p95']:.3f}")
    for w in figures["warnings"]:
        console.print(f"[yellow]warning:[/] {escape(str(w))}", highlight=False, soft_wrap=True)
    if output is not None:
        console.print(f"wrote {output}", markup=False, highlight=False)


def register(app: typer.Typer) -> None:
    app.command("model")(model)
