"""``vascmesh info FILE``: what a centerline (or image) file holds.

For centerline files the JSON has exactly the keys of :data:`INFO_KEYS` (``--branches`` adds
``branch_list`` and ``furcation_list``, :mod:`vascmesh.morphometry`'s records); for image
files (``.nii``, ``.nii.gz``, ``.mha``, ``.mhd``, ``.nrrd``, ``.nhdr``) it is the
dictionary of :func:`vascmesh.image.describe`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from vascmesh.cli._common import VOXEL_SIZE_HELP, print_json

IMAGE_SUFFIXES = (".nii.gz", ".nii", ".mha", ".mhd", ".nrrd", ".nhdr")

INFO_KEYS = ("points", "branches", "furcations", "inlets", "outlets", "trees", "loops",
             "length_mm", "radius_mm", "warnings")


def is_image(path: Path) -> bool:
    """True when the file name ends with an image suffix (checked on the name, no import)."""
    return str(path).lower().endswith(IMAGE_SUFFIXES)


def network_info(network) -> dict:
    """The ``info`` record of a Network: counts, total length (mm), radius range (mm), warnings."""
    topo = network.topology()
    radii = network.radii
    return {
        "points": int(network.n_points),
        "branches": int(topo.n_branches),
        "furcations": topo.furcation_degrees(),
        "inlets": int(topo.inlets.size),
        "outlets": int(topo.outlets.size),
        "trees": int(topo.n_trees),
        "loops": int(topo.loops),
        "length_mm": float(network.length_mm),
        "radius_mm": [float(radii.min()), float(radii.max())] if radii.size else [None, None],
        "warnings": [str(w) for w in network.warnings],
    }


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_format(v)}" for k, v in value.items()) or "none"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_format(v) for v in value) + "]"
    return str(value)


def print_table(title: str, record: dict) -> None:
    """Print a record as a two-column rich table; warnings (a list) go below it."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
    table = Table(title=escape(title), show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")
    for key, value in record.items():
        if key == "warnings":
            continue
        if key == "furcations" and isinstance(value, dict):
            value = {f"degree {k}": v for k, v in value.items()}
        table.add_row(escape(str(key)), escape(_format(value)))
    console.print(table)
    for w in record.get("warnings", []) or []:
        console.print(f"[yellow]warning:[/] {escape(str(w))}", highlight=False, soft_wrap=True)


def info(
    file: Path = typer.Argument(..., help="Centerline file (.swc, .vtp, .vtk, .txt, .csv, .gxl) or image."),
    json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    units: str = typer.Option("mm", help="Length unit of the file: mm, cm or m (converted to mm)."),
    voxel_size: Optional[float] = typer.Option(None, "--voxel-size", help=VOXEL_SIZE_HELP),
    radius_from: Optional[Path] = typer.Option(
        None, "--radius-from", help="Lumen surface (units of IN): each point's radius is its distance to the wall."),
    inlet: Optional[int] = typer.Option(None, help="Inlet point index for files without a flow direction."),
    branches: bool = typer.Option(False, "--branches", help="Also list every branch and furcation (the data "
                                  "figures of `vascmesh measure`, without the model)."),
) -> None:
    """Print the topology of a centerline network, or the header of an image.

    Centerlines: points, branches, furcations by degree, inlets, outlets, trees,
    loops, total length and radius range (mm), and the reader's warnings.
    """
    if is_image(file):
        from vascmesh import image

        record = image.describe(file)
        title = f"{file.name} (image)"
    else:
        from vascmesh import io

        network = io.read(file, units=units, inlet=inlet, radius_from=radius_from, voxel_size=voxel_size)
        record = network_info(network)
        title = file.name
        if branches:  # per-branch listing: vascmesh.morphometry on the data alone
            from vascmesh.morphometry import measure

            figures = measure(network, fit_model=False)
            record = {**record, "branch_list": figures.branches, "furcation_list": figures.furcations}
    if json:
        print_json(record)
    else:
        print_table(title, {k: v for k, v in record.items() if k not in ("branch_list", "furcation_list")})
        if branches and not is_image(file):
            from vascmesh.cli.measure import print_tables

            print_tables(title, figures)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
