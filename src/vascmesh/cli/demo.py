"""``vascmesh demo``: the main job on a bundled example, stage by stage.

Reads ``examples/ideal_bifurcation.txt`` (shipped with the project), prints its
topology, applies an edit (rotates one daughter), fits the model, builds the
hexahedral mesh, checks its quality and writes the results (edited centerline,
model, mesh, wall surface, OpenFOAM case) into the output folder.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "ideal_bifurcation.txt"


def demo(
    output: Path = typer.Option(Path("demo-output"), "--output", "-o", help="Folder for the results."),
    example: Path = typer.Option(EXAMPLE, help="Centerline file to run on (default: the bundled ideal bifurcation)."),
    nodes: int = typer.Option(24, help="Nodes on each cross-section circumference (multiple of 8)."),
) -> None:
    """Run the whole pipeline on a bundled example and write every stage's output."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    import vascmesh
    from vascmesh import edit, pipeline

    console = Console()
    output.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    network = pipeline.load(example)
    topo = network.topology()
    table = Table(title=escape(f"{example.name}: topology"), show_header=False)
    for key in ("points", "branches", "furcations", "inlets", "outlets", "trees", "loops"):
        value = network.n_points if key == "points" else topo.summary()[key]
        table.add_row(key, str(value))
    table.add_row("length_mm", f"{network.length_mm:.1f}")
    console.print(table)

    angles = edit.branch_angles(network)
    daughter = int(topo.branch_children[0][0]) if topo.n_branches > 1 else 0
    result = edit.rotate_branch(network, daughter, axis=None, angle_deg=10.0)
    edited = result.network
    after = edit.branch_angles(edited)
    console.print(f"rotated branch {daughter} by 10 deg about its furcation: "
                  f"daughter angles {_fmt(angles)} -> {_fmt(after)} deg")
    vascmesh.write(edited, output / "edited.swc")
    vascmesh.write(edited, output / "edited.vtp")

    model = pipeline.fit(edited)
    console.print(f"model: {len(model.vessels)} vessels, {len(model.furcations)} furcations")

    result = pipeline.mesh(model, nodes=nodes)
    vascmesh.write(result.model, output / "model.vtp")  # the model the mesh was built from
    for c in result.corrections:
        console.print(f"corrected: {c.message}", markup=False, highlight=False)
    hexmesh, quality = result.mesh, result.quality
    console.print(f"mesh: {hexmesh.n_cells} hexahedra, {hexmesh.n_points} points, "
                  f"scaled Jacobian min {quality.min:.3f} mean {quality.mean:.3f}, "
                  f"{quality.n_nonpositive} invalid; patches {hexmesh.patch_face_counts()}")
    vascmesh.write(hexmesh, output / "mesh.vtu")
    vascmesh.write(hexmesh, output / "wall.stl")
    from vascmesh.export.openfoam import write_case

    write_case(hexmesh, output / "openfoam-case")
    # the outputs are staged until the command ends (the folder does not hold them yet)
    import os

    from vascmesh.io._atomic import current_transaction

    staged = current_transaction()
    names = ({s.target.name for s in staged.steps if str(s.target.parent) == os.path.abspath(output)} if staged is not None
             else {p.name for p in output.iterdir() if not p.name.startswith(".")})
    console.print(f"wrote {', '.join(sorted(names))} in {output}/ ({time.perf_counter() - t0:.1f} s)", markup=False)


def _fmt(records) -> str:
    values = []
    for rec in records:
        values.extend(f"{value:.1f}" for value in rec["daughter_angles_deg"])
    return "[" + ", ".join(values) + "]"


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
