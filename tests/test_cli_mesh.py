"""``vascmesh mesh``: centerlines -> mesh files, JSON summary, refusal to write inverted meshes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import REPO, data_file
from vascmesh.cli import app
from vascmesh.errors import MeshError

runner = CliRunner()
KEYS = {"hexahedra", "points", "boundary_faces", "scaled_jacobian", "repaired", "invalid_regions",
        "seconds", "peak_memory_mb"}


def write_swc(path: Path, points, radius) -> Path:
    rows = "".join(f"{i + 1} 3 {float(x)!r} {float(y)!r} {float(z)!r} {float(radius)!r} {i if i else -1}\n"
                   for i, (x, y, z) in enumerate(np.asarray(points, dtype=float)))
    path.write_text(rows)
    return path


def straight(path: Path) -> Path:
    z = np.linspace(0.0, 10.0, 21)
    return write_swc(path, np.c_[0 * z, 0 * z, z], 1.0)


def hairpin(path: Path) -> Path:
    """Up 6 mm, a U-turn of centerline radius 0.4 mm, down 6 mm, with a vessel radius of 1 mm:
    the sections overlap in the turn, so no valid hex sweep exists."""
    a = np.linspace(0, np.pi, 9)[1:-1]
    up = np.c_[np.full(13, -0.4), np.zeros(13), np.linspace(0, 6, 13)]
    turn = np.c_[-0.4 * np.cos(a), np.zeros(7), 6 + 0.4 * np.sin(a)]
    down = np.c_[np.full(13, 0.4), np.zeros(13), np.linspace(6, 0, 13)]
    return write_swc(path, np.vstack([up, turn, down]), 1.0)


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_straight_tube_json_and_files(tmp_path):
    source = straight(tmp_path / "tube.swc")
    out = tmp_path / "tube.vtu"
    result = invoke("mesh", source, "-o", out, "--surface", tmp_path / "wall.stl", "--nodes", 16, "--json")
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert KEYS <= set(record)
    assert set(record["seconds"]) == {"model", "mesh", "write"} and record["peak_memory_mb"] > 10
    assert set(record["scaled_jacobian"]) == {"min", "mean", "n_nonpositive"}
    assert record["scaled_jacobian"]["n_nonpositive"] == 0 and record["invalid_regions"] == []
    assert set(record["boundary_faces"]) == {"wall", "inlet_0", "outlet_0"}
    # counts agree with the files as an independent reader sees them
    volume = meshio.read(out)
    boundary = meshio.read(tmp_path / "tube_boundary.vtu")
    assert len(volume.cells_dict["hexahedron"]) == record["hexahedra"] and len(volume.points) == record["points"]
    patches = np.bincount(boundary.cell_data["patch"][0])
    assert dict(zip(["wall", "inlet_0", "outlet_0"], patches.tolist())) == record["boundary_faces"]
    assert volume.cell_data["scaled_jacobian"][0].min() == pytest.approx(record["scaled_jacobian"]["min"])
    # 16 nodes: the cap is an O-grid of (16/4)^2 core quads plus 16 per ring layer
    assert record["boundary_faces"]["inlet_0"] == 16 + 16 * 8
    wall = meshio.read(tmp_path / "wall.stl")
    assert len(wall.cells_dict["triangle"]) == 2 * record["boundary_faces"]["wall"]


def test_gmsh_output_and_parameters(tmp_path):
    source = straight(tmp_path / "tube.swc")
    out = tmp_path / "tube.msh"
    result = invoke("mesh", source, "-o", out, "--nodes", 24, "--counts", "2,3", "--density", 0.5,
                    "--msh-version", "4.1", "--json")
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    mesh = meshio.read(out)
    assert set(mesh.field_data) == {"wall", "inlet_0", "outlet_0", "fluid"}
    assert sum(len(c) for c in mesh.cells if c.type == "hexahedron") == record["hexahedra"]
    # per section: (24/4)^2 core + 24 * (2 + 3) ring cells
    assert record["boundary_faces"]["outlet_0"] == 36 + 24 * 5


def test_bad_parameters_are_usage_errors(tmp_path):
    source = straight(tmp_path / "tube.swc")
    result = invoke("mesh", source, "-o", tmp_path / "x.vtu", "--layers", "0.5,0.5")
    assert result.exit_code == 2 and "--layers" in result.output
    result = invoke("mesh", source, "-o", tmp_path / "x.vtu", "--deform-to", source)
    assert result.exit_code == 2 and "--max-distance" in result.output
    assert not (tmp_path / "x.vtu").exists()


def test_hairpin_is_corrected_written_and_refused_when_strict(tmp_path):
    """The U-turn cannot be swept as it is: the mesh is written valid, with the correction
    listed; --strict refuses it and writes nothing."""
    source = hairpin(tmp_path / "hairpin.swc")
    out = tmp_path / "hairpin.vtu"
    result = invoke("mesh", source, "-o", out, "--nodes", 16, "--surface", tmp_path / "wall.vtp", "--json")
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["scaled_jacobian"]["n_nonpositive"] == 0
    assert {c["kind"] for c in record["corrections"]} & {"bend_smoothed", "radius_bounded"}
    assert all(c["point_ids"] for c in record["corrections"])
    assert out.exists() and (tmp_path / "wall.vtp").exists()
    out2 = tmp_path / "strict.vtu"
    result = invoke("mesh", source, "-o", out2, "--nodes", 16, "--strict")
    assert result.exit_code == 1 and "--strict" in str(result.exception)
    assert not out2.exists()


def test_inverted_cells_are_refused_then_written_and_reported_with_allow_invalid(tmp_path, monkeypatch):
    """A model made to follow the hairpin (no curvature bound) and left uncorrected gives
    inverted cells: the CLI refuses them at the mesh check, and writes them, reported,
    only with --allow-invalid."""
    import functools

    import vascmesh.mesh.correct
    import vascmesh.model

    monkeypatch.setattr(vascmesh.model, "fit", functools.partial(vascmesh.model.fit, max_curvature_radius=None))
    monkeypatch.setattr(vascmesh.mesh.correct, "VESSEL_MAX_KR", 1e9)
    source = hairpin(tmp_path / "hairpin.swc")
    out = tmp_path / "hairpin.vtu"
    result = invoke("mesh", source, "-o", out, "--nodes", 16)
    assert result.exit_code == 1 and isinstance(result.exception, MeshError)
    assert "--allow-invalid" in str(result.exception) and result.exception.regions
    assert not out.exists()
    inspection = tmp_path / "hairpin.invalid.vtu"  # the refused mesh, for the user to look at
    assert str(inspection) in str(result.exception)
    refused_sj = meshio.read(inspection).cell_data["scaled_jacobian"][0]

    result = invoke("mesh", source, "-o", out, "--nodes", 16, "--allow-invalid", "--json")
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["scaled_jacobian"]["n_nonpositive"] > 0 and record["scaled_jacobian"]["min"] <= 0
    assert record["invalid_regions"] and record["invalid_regions"][0]["cells"] > 0
    sj = meshio.read(out).cell_data["scaled_jacobian"][0]
    assert (sj <= 0).sum() == record["scaled_jacobian"]["n_nonpositive"] == (refused_sj <= 0).sum()


def test_console_script_refuses_with_one_line_and_exit_1(tmp_path):
    source = hairpin(tmp_path / "hairpin.swc")
    script = Path(sys.executable).with_name("vascmesh")
    if not script.exists():
        pytest.skip("console script not installed")
    run = subprocess.run([str(script), "mesh", str(source), "-o", str(tmp_path / "h.msh"), "--nodes", "16",
                          "--strict"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert run.returncode == 1
    assert run.stderr.strip().startswith("error:") and "--strict" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "h.msh").exists()


def test_deform_to_a_wider_surface(tmp_path):
    import pyvista as pv

    source = straight(tmp_path / "tube.swc")
    target = tmp_path / "target.stl"
    pv.Cylinder(center=(0, 0, 5), direction=(0, 0, 1), radius=1.08, height=14, resolution=400,
                capping=False).triangulate().save(target)
    out = tmp_path / "tube.vtu"
    result = invoke("mesh", source, "-o", out, "--nodes", 16, "--deform-to", target, "--max-distance", 0.3, "--json")
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["deformation"]["moved"] == record["deformation"]["wall_nodes"] > 0
    assert record["scaled_jacobian"]["n_nonpositive"] == 0
    boundary = meshio.read(tmp_path / "tube_boundary.vtu")
    wall = boundary.cells_dict["quad"][boundary.cell_data["patch"][0] == 0]
    radius = np.linalg.norm(boundary.points[np.unique(wall), :2], axis=1)
    assert np.abs(radius / 1.08 - 1).max() < 0.01


def test_checkmesh_measures_of_the_blocks_are_reported(tmp_path):
    """The blocks' own checkMesh measures, summed, are what the whole mesh counts (the
    close bifurcations merged into a trifurcation fail the face-tet test at 16 nodes,
    density 1: 60 errors, all in its block), and the CLI warns with the way out."""
    from conftest import EXAMPLES
    from vascmesh import pipeline
    from vascmesh.mesh.solver_quality import solver_quality

    source = EXAMPLES / "stress_close_bifurcations.txt"
    result = pipeline.mesh(pipeline.fit(pipeline.load(source)), nodes=16, density=1.0, workers=1)
    whole = solver_quality(result.mesh.points, result.mesh.hexahedra)
    checks = result.solver
    assert checks["blocks"] == len(result.model.furcations)
    assert checks["face_tet_errors"] == whole.tet_errors > 0
    assert [f["furcation"] for f in checks["failing"]] == [0]
    assert checks["max_skewness"] == pytest.approx(whole.max_skewness, rel=0.05)
    run = invoke("mesh", source, "-o", tmp_path / "m.vtu", "--nodes", 16, "--density", 1)
    assert run.exit_code == 0 and "checkMesh -allGeometry would fail on 1 furcation block" in run.output
    assert f"{whole.tet_errors} face-tet errors" in run.output and "finer --density" in run.output
    # finer, the same network passes: no warning, nothing failing
    run = invoke("mesh", source, "-o", tmp_path / "f.vtu", "--json")
    record = json.loads(run.stdout)
    assert record["solver_checks"]["face_tet_errors"] == 0 and record["solver_checks"]["failing"] == []
