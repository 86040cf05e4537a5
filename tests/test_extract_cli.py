"""``vascmesh extract SURFACE -o OUT [--json] [--inlet x,y,z] [--units]``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from _extract_helpers import swept_tube, write_stl_ascii
from vascmesh.cli import app
from vascmesh.io import read

runner = CliRunner()
KEYS = {"vertices_in", "vertices_after_preprocessing", "points", "branches", "furcations", "inlets",
        "outlets", "seconds"}


def _tube_stl(path, scale=1.0):
    # a straight open tube, r 1.5 -> 1.0 mm over 20 mm along z: the inlet is the wider end at z = 0
    points, faces, axis, radius = swept_tube(lambda s: np.array([0.0, 0.0, 20.0 * s]), lambda s: 1.5 - 0.5 * s,
                                             80, 32)
    write_stl_ascii(path, points * scale, faces)
    return faces.shape[0], points.shape[0]


def test_extract_json_and_output(tmp_path):
    n_faces, n_vertices = _tube_stl(tmp_path / "tube.stl")
    out = tmp_path / "tube.swc"
    result = runner.invoke(app, ["extract", str(tmp_path / "tube.stl"), "-o", str(out), "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert KEYS <= set(record)
    assert record["vertices_in"] == 3 * n_faces  # STL: three per facet, before merging
    assert record["vertices_after_preprocessing"] == n_vertices
    assert (record["branches"], record["furcations"], record["inlets"], record["outlets"]) == (1, 0, 1, 1)
    net = read(out)
    assert net.n_points == record["points"]
    inlet = net.positions[net.topology().inlets[0]]
    assert abs(inlet[2]) < 0.1 and np.linalg.norm(inlet[:2]) < 0.1
    # spaced about 0.5 r, radii of the swept rings (1.5 -> 1.0 mm)
    assert np.median(net.edge_lengths_mm / net.radii[net.edges[:, 0]]) == pytest.approx(0.5, rel=0.2)
    assert 0.95 <= net.radii.min() and net.radii.max() <= 1.55


def test_extract_inlet_option_and_units(tmp_path):
    _tube_stl(tmp_path / "tube_m.stl", scale=1e-3)
    out = tmp_path / "tube.vtp"
    result = runner.invoke(app, ["extract", str(tmp_path / "tube_m.stl"), "-o", str(out), "--units", "m",
                                 "--inlet", "0,0,20"])
    assert result.exit_code == 0, result.output
    net = read(out)
    # millimetres after --units m, and the flow starts at the named end (z = 20 mm)
    assert abs(net.positions[net.topology().inlets[0]][2] - 20.0) < 0.1
    assert 19.0 < np.ptp(net.positions[:, 2]) < 21.0


def test_extract_bad_surfaces_are_one_line_errors(tmp_path):
    """Through the console script: exit 1, one line naming the file and what is wrong, no output file."""
    script = Path(sys.executable).with_name("vascmesh")
    if not script.exists():
        pytest.skip("the vascmesh console script is not installed")
    (tmp_path / "empty.stl").write_bytes(b"")
    (tmp_path / "one.stl").write_text("solid t\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n"
                                      "   vertex 1 0 0\n   vertex 0 1 0\n  endloop\n endfacet\nendsolid t\n")
    for name, why in (("empty.stl", "empty"), ("one.stl", "triangle")):
        out = tmp_path / f"{name}.swc"
        run = subprocess.run([str(script), "extract", str(tmp_path / name), "-o", str(out)],
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 1, run.stderr
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and name in lines[0] and why in lines[0], run.stderr
        assert "Traceback" not in run.stderr and not out.exists()
