"""``vascmesh convert IN OUT``: read a centerline file and write it in another format."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from vascmesh.cli._common import VOXEL_SIZE_HELP, print_json, refuse_overwriting_inputs


def convert(
    source: Path = typer.Argument(..., metavar="IN", help="Centerline file to read."),
    target: Path = typer.Argument(..., metavar="OUT", help="File to write; its suffix picks the format."),
    units: str = typer.Option("mm", help="Length unit of IN: mm, cm or m (OUT is always in mm)."),
    voxel_size: Optional[float] = typer.Option(None, "--voxel-size", help=VOXEL_SIZE_HELP),
    radius_from: Optional[Path] = typer.Option(
        None, "--radius-from", help="Lumen surface (units of IN): each point's radius is its distance to the wall."),
    inlet: Optional[int] = typer.Option(None, help="Inlet point index for files without a flow direction."),
    json: bool = typer.Option(False, "--json", help="Print JSON (input, output, info of what was written)."),
) -> None:
    """Convert between centerline formats (SWC, VMTK .vtp/.vtk, ...); repairs are reported."""
    from vascmesh import io
    from vascmesh.cli.info import network_info

    refuse_overwriting_inputs([source], [target])
    network = io.read(source, units=units, inlet=inlet, radius_from=radius_from, voxel_size=voxel_size)
    io.write(network, target)
    record = network_info(network)
    if json:
        print_json({"input": str(source), "output": str(target), "info": record})
        return
    from rich.console import Console
    from rich.markup import escape

    console = Console()
    console.print(f"wrote {target} ({record['points']} points, {record['branches']} branches, "
                  f"{sum(record['furcations'].values())} furcations)", highlight=False, soft_wrap=True, markup=False)
    for w in record["warnings"]:
        console.print(f"[yellow]warning:[/] {escape(w)}", highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)
