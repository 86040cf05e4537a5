"""``vascmesh extract SURFACE -o OUT``: centerline network of a vessel surface (ROSA)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("extract")
    def extract(
        surface: Path = typer.Argument(..., help="vessel surface: .stl, .vtp, .vtk, .ply or .obj"),
        out: Path = typer.Option(..., "-o", "--out", help="centerline file to write (.swc, .vtp, ...)"),
        json_: bool = typer.Option(False, "--json", help="print a JSON summary"),
        inlet: str = typer.Option(None, "--inlet", help="x,y,z (mm, after --units) near the inlet end"),
        seed: int = typer.Option(0, "--seed", help="random seed (the result is deterministic per seed)"),
        units: str = typer.Option("mm", "--units", help="units of the surface file: mm, cm, m, um (a surface "
                                  "that looks like metres or centimetres when read as mm is reported)"),
    ) -> None:
        """Extract the centerline network of a vessel surface."""
        import time

        from vascmesh.cli._common import parse_floats, print_json, refuse_overwriting_inputs
        from vascmesh.extract import rosa
        from vascmesh.io import write

        t0 = time.perf_counter()
        refuse_overwriting_inputs([surface], [out])
        point = parse_floats(inlet, 3, "--inlet") if inlet else None
        report: dict = {}
        network = rosa(surface, seed=seed, inlet=point, units=units, report=report)
        write(network, out)
        topo = network.topology()
        summary = {
            "vertices_in": report["vertices_in"],
            "vertices_after_preprocessing": report["vertices_after_preprocessing"],
            "duplicates_merged": report["duplicates_merged"],
            "cap_centres_removed": report["cap_centres_removed"],
            "points": network.n_points,
            "branches": topo.n_branches,
            "furcations": len(topo.furcations),
            "inlets": len(topo.inlets),
            "outlets": len(topo.outlets),
            "seconds": round(time.perf_counter() - t0, 3),
            "output": str(out),
            "warnings": list(network.warnings),
        }
        if json_:
            print_json(summary)
        else:
            typer.echo(f"{surface}: {summary['points']} points, {summary['branches']} branches, "
                       f"{summary['furcations']} furcations -> {out} ({summary['seconds']} s)")
            for warning in network.warnings:
                typer.echo(f"warning: {warning}", err=True)
