"""``vascmesh report CASE``: pressures, flow split and wall shear stress of a solved case."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from vascmesh.cli._common import print_json


def report(
    case: Path = typer.Argument(..., metavar="CASE", help="An OpenFOAM case written by vascmesh, solved."),
    low_wss: Optional[float] = typer.Option(None, "--low-wss", help="Low-WSS threshold, Pa (default: the case's)."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Also plot pressures and flow rates (.png)."),
    json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Inlet / outlet pressures, flow split, anatomical-section pressures and WSS statistics of a solved case."""
    from vascmesh.export.foam_report import case_report, plot_report

    result = case_report(case, low_wss_pa=low_wss)
    if plot is not None:
        plot_report(result, plot)
    if json:
        record = result.to_dict()
        if plot is not None:
            record["plot"] = str(plot)
        print_json(record)
        return
    from rich.console import Console

    console = Console()
    for line in result.lines():
        console.print(line, highlight=False, soft_wrap=True, markup=False)
    if plot is not None:
        console.print(f"plot: {plot}", highlight=False, markup=False)


def register(app: typer.Typer) -> None:
    app.command("report")(report)
