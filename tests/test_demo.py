"""`vascmesh demo` runs the README's main job end to end on the bundled example."""

from __future__ import annotations

import meshio
import numpy as np
from typer.testing import CliRunner

import vascmesh
from vascmesh import edit
from vascmesh.cli import app
from vascmesh.mesh.quality import scaled_jacobian


def test_demo_writes_every_stage(tmp_path, examples):
    out = tmp_path / "demo"
    result = CliRunner().invoke(app, ["demo", "--output", str(out)])
    assert result.exit_code == 0, result.output
    # it names what it wrote, on a first run too (the outputs are committed at the end)
    assert "mesh.vtu" in result.output and "openfoam-case" in result.output

    original = edit.branch_angles(vascmesh.read(examples / "ideal_bifurcation.txt"))
    edited = edit.branch_angles(vascmesh.read(out / "edited.swc"))
    # The demo rotates one daughter by 10 degrees in the furcation plane.
    change = abs(edited[0]["daughter_angles_deg"][0] - original[0]["daughter_angles_deg"][0])
    assert np.isclose(change, 10.0, atol=1e-6)

    mesh = meshio.read(out / "mesh.vtu")
    hexes = mesh.cells_dict["hexahedron"]
    assert len(hexes) > 1000
    assert scaled_jacobian(mesh.points, hexes).min() > 0
    assert (out / "wall.stl").stat().st_size > 0
    for name in ("points", "faces", "owner", "neighbour", "boundary"):
        assert (out / "openfoam-case" / "constant" / "polyMesh" / name).exists()
