"""``vascmesh sweep STUDY.yaml``: a database of meshes (and CFD results) from one network.

Runs :func:`vascmesh.sweep.run`: every variant of the study as a Dask task, on a
LocalCluster of ``--workers`` processes (default: one per core) or on the cluster whose
scheduler is ``--scheduler tcp://HOST:PORT``; ``--serial`` runs them here, one after the
other. Writes ``results.csv``, ``results.png`` and a folder per variant in the study's
output folder; a rerun skips the variants already done.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from vascmesh.cli._common import print_json


def sweep(
    study: Path = typer.Argument(..., metavar="STUDY", help="Study file (.yaml, .yml or .toml)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDRESS",
                                            help="Dask scheduler of an existing cluster, e.g. tcp://HOST:8786 "
                                            "(default: a LocalCluster on this machine)."),
    workers: Optional[int] = typer.Option(None, "--workers", metavar="N",
                                          help="LocalCluster worker processes (default: one per core)."),
    serial: bool = typer.Option(False, "--serial", help="Run the variants one by one in this process (no Dask)."),
    rerun: bool = typer.Option(False, "--rerun", help="Run every variant again, even those already done."),
    json: bool = typer.Option(False, "--json", help="Print the table as JSON on stdout."),
) -> None:
    """Mesh every variant of a study (rotations, radius scales, removals, nodes, density,
    extensions; optionally OpenFOAM) and tabulate the results."""
    from vascmesh import sweep as sweep_module

    if workers is not None and workers < 1:
        raise typer.BadParameter("--workers must be >= 1")
    if scheduler is not None and (serial or workers is not None):
        raise typer.BadParameter("--scheduler runs on that cluster: leave out --serial and --workers")
    table = sweep_module.run(study, client=scheduler, workers=workers, serial=serial, rerun=rerun,
                             progress=not json)
    failed = table.failed
    if json:
        print_json({"table": str(table.path), "plot": None if table.plot is None else str(table.plot),
                    "variants": len(table.rows), "skipped": table.skipped, "failed": len(failed),
                    "seconds": table.seconds, "rows": table.rows})
        return
    from rich.console import Console

    console = Console()
    console.print(f"{len(table.rows)} variants ({table.skipped} done before, {len(failed)} failed) in "
                  f"{table.seconds:.1f} s: {table.path}" + (f", {table.plot}" if table.plot else ""),
                  highlight=False, soft_wrap=True, markup=False)
    for row in failed:
        console.print(f"failed: {row['variant']}: {row.get('error')}", highlight=False, soft_wrap=True,
                      markup=False)


def register(app: typer.Typer) -> None:
    app.command("sweep")(sweep)
