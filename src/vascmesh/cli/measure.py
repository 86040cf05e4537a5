"""``vascmesh measure FILE [--json] [--plots DIR]``: morphometry of a centerline network.

Per branch: id, parent, generation, length, chord, tortuosity, mean / min / max radius,
mean curvature, angle to the parent and to the siblings by both methods (topology and
model); per furcation: angles, radius ratios, area ratio, Murray exponent; network
totals; inlet-to-outlet paths (see :mod:`vascmesh.morphometry`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def print_tables(title: str, m) -> None:
    """The branches, furcations and totals of a Morphometry as rich tables."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console(width=max(Console().width, 160))  # the tables are wide; never squeeze them to 80
    table = Table(title=escape(f"{title}: branches"), title_justify="left")
    for name in ("id", "parent", "gen", "length mm", "chord mm", "tortuosity", "r mean", "r min", "r max",
                 "curvature 1/mm", "to parent deg", "(model)"):
        table.add_column(name, justify="right")
    for b in m.branches:
        curvature = b["model_mean_curvature_per_mm"]
        table.add_row(*(escape(_fmt(v)) for v in (
            b["id"], b["parent"], b["generation"], b["length_mm"], b["chord_mm"], b["tortuosity"],
            b["radius_mean_mm"], b["radius_min_mm"], b["radius_max_mm"],
            curvature if curvature is not None else b["mean_curvature_per_mm"],
            b["angle_to_parent_deg"], b["model_angle_to_parent_deg"])))
    console.print(table)
    if m.furcations:
        table = Table(title=escape(f"{title}: furcations"), title_justify="left")
        for name in ("id", "point", "degree", "parent", "daughters", "to parent deg", "(model)",
                     "between daughters deg", "(model)", "radius ratios", "area ratio", "Murray x"):
            table.add_column(name, justify="right")
        for f in m.furcations:
            table.add_row(*(escape(v) for v in (
                _fmt(f["id"]), _fmt(f["point"]), _fmt(f["degree"]), _fmt(f["parent"]),
                ",".join(map(str, f["daughters"])),
                ", ".join(_fmt(a, 3) for a in f["angle_to_parent_deg"]),
                ", ".join(_fmt(a, 3) for a in f["model_angle_to_parent_deg"] or []) or "-",
                ", ".join(_fmt(a, 3) for a in f["angle_between_daughters_deg"]),
                ", ".join(_fmt(a, 3) for a in f["model_angle_between_daughters_deg"] or []) or "-",
                ", ".join(_fmt(a, 3) for a in f["radius_ratios"]), _fmt(f["area_ratio"], 3),
                _fmt(f["murray_exponent"], 3))))
        console.print(table)
    table = Table(title=escape(f"{title}: network"), show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")
    for key, value in m.totals.items():
        if isinstance(value, dict):
            value = ", ".join(f"{k} {_fmt(v)}" for k, v in value.items()) or "none"
        table.add_row(escape(key), escape(_fmt(value)))
    console.print(table)
    for w in m.warnings:
        console.print(f"[yellow]warning:[/] {escape(w)}", highlight=False, soft_wrap=True)


def measure(
    file: Path = typer.Argument(..., metavar="FILE", help="Centerline file (any format vascmesh reads)."),
    json: bool = typer.Option(False, "--json", help="Print JSON: totals, branches, furcations, paths."),
    plots: Optional[Path] = typer.Option(None, "--plots", metavar="DIR",
                                         help="Write radius.png, histograms.png and overview.png into DIR."),
    no_model: bool = typer.Option(False, "--no-model", help="Skip the model figures (no fit: faster on big trees)."),
    units: str = typer.Option("mm", help="Length unit of the file: mm, cm or m (converted to mm)."),
    radius_from: Optional[Path] = typer.Option(
        None, "--radius-from", help="Lumen surface (units of FILE): each point's radius is its distance to the wall."),
    inlet: Optional[int] = typer.Option(None, help="Inlet point index for files without a flow direction."),
) -> None:
    """Measure a centerline network: branches, furcations, totals (and plots)."""
    from vascmesh import io
    from vascmesh.cli._common import print_json, refuse_overwriting_inputs
    from vascmesh.morphometry import measure as measure_network
    from vascmesh.morphometry import write_plots

    refuse_overwriting_inputs([file], [plots])
    network = io.read(file, units=units, inlet=inlet, radius_from=radius_from)
    figures = measure_network(network, fit_model=not no_model)
    written = write_plots(figures, plots, title=file.name) if plots is not None else []
    if json:
        print_json({"input": str(file), **figures.to_dict(), "plots": [str(p) for p in written]})
        return
    print_tables(file.name, figures)
    if written:
        from rich.console import Console

        Console().print(f"wrote {', '.join(map(str, written))}", markup=False, highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("measure")(measure)
