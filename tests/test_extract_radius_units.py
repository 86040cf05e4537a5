"""Radius from a lumen surface (``read(..., radius_from=)``, ``--radius-from``) and units detection.

The radius of a centerline point is its distance to the wall (VMTK's
MaximumInscribedSphereRadius), checked on a generated tube whose radius is known exactly.  Units
are detected from the radius and the extent together, for centerlines and surfaces, in metres,
centimetres and millimetres, and the advice names the CLI option.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import _surfaces
from _extract_helpers import write_stl_binary
from vascmesh.cli import app
from vascmesh.errors import ReadError
from vascmesh.io import read
from vascmesh.io.radius import radius_from_surface
from vascmesh.io.surface import Surface, read_surface
from vascmesh.io.units import guess_scale

runner = CliRunner()


def _bare_polyline(path, points, scale=1.0):
    """A legacy VTK file with one polyline and no point data (gmsh's centerlinesAORTA.vtk style)."""
    n = points.shape[0]
    lines = ["# vtk DataFile Version 4.2", "bare centerline", "ASCII", "DATASET POLYDATA", f"POINTS {n} double"]
    lines += [" ".join(f"{v * scale:.10g}" for v in p) for p in points]
    lines += [f"LINES 1 {n + 1}", " ".join(map(str, [n, *range(n)]))]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def stenosis():
    return _surfaces.stenosis(0.5)


def test_radius_from_surface_is_the_wall_distance(stenosis):
    axis = stenosis.axis_points[::5]
    radii, warnings = radius_from_surface(axis, Surface(stenosis.points, stenosis.faces))
    true = stenosis.axis_radii[::5]
    # where the radius is constant the inscribed sphere is the section's circle (the facets lie 1-2 %
    # inside it); on the stenosis' flanks the sphere touches the throat side first: smaller than the
    # section; at the throat it is the throat's radius
    flat = true == true.max()
    assert np.abs(radii[flat] / true[flat] - 1).max() < 0.03
    assert (radii <= 1.01 * true).all()
    assert radii.min() == pytest.approx(true.min(), rel=0.03)
    assert not any("outside" in w for w in warnings)
    # a point outside the lumen is reported (its distance is no inscribed sphere)
    outside = axis[len(axis) // 2] + 3.0 * np.cross(axis[-1] - axis[0], [0.0, 0.0, 1.0]) / np.linalg.norm(
        np.cross(axis[-1] - axis[0], [0.0, 0.0, 1.0]))
    _, warnings = radius_from_surface(np.vstack([axis, outside]), Surface(stenosis.points, stenosis.faces))
    assert any("1 centerline point(s) lie outside" in w for w in warnings), warnings


def test_bare_vtk_polyline_needs_radius_from(tmp_path, stenosis):
    path = tmp_path / "bare.vtk"
    _bare_polyline(path, stenosis.axis_points[::4])
    with pytest.raises(ReadError, match="--radius-from SURFACE"):
        read(path)
    surface = tmp_path / "lumen.stl"
    write_stl_binary(surface, stenosis.points, stenosis.faces)
    net = read(path, radius_from=surface)
    true = stenosis.axis_radii[::4]
    assert net.n_points == true.size and net.topology().n_branches == 1
    assert net.radii.max() == pytest.approx(2.0, rel=0.03)
    assert net.radii.min() == pytest.approx(stenosis.axis_radii.min(), rel=0.04)
    # the narrowest point is the throat, in the middle of the vessel
    throat = net.positions[np.argmin(net.radii)]
    assert np.linalg.norm(throat - stenosis.axis_points[np.argmin(stenosis.axis_radii)]) < 0.5
    assert any("radius from the surface" in w for w in net.warnings)


def test_radius_from_in_metres_and_through_the_cli(tmp_path, stenosis):
    """The centerline and its surface in metres: --units m scales both, --radius-from gives mm radii."""
    path = tmp_path / "bare_m.vtk"
    _bare_polyline(path, stenosis.axis_points[::4], scale=1e-3)
    surface = tmp_path / "lumen_m.stl"
    write_stl_binary(surface, stenosis.points * 1e-3, stenosis.faces)
    result = runner.invoke(app, ["info", str(path), "--units", "m", "--radius-from", str(surface), "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    low, high = record["radius_mm"]
    assert low == pytest.approx(stenosis.axis_radii.min(), rel=0.05)
    assert high == pytest.approx(2.0, rel=0.05)
    result = runner.invoke(app, ["info", str(path), "--units", "m"])
    assert result.exit_code != 0 and "--radius-from" in result.output + str(result.exception)
    out = tmp_path / "with_radius.swc"
    result = runner.invoke(app, ["convert", str(path), str(out), "--units", "m", "--radius-from", str(surface)])
    assert result.exit_code == 0, result.output
    assert read(out).radii.min() == pytest.approx(stenosis.axis_radii.min(), rel=0.05)


def test_radius_from_replaces_an_swc_radius(tmp_path, stenosis):
    path = tmp_path / "wrong.swc"
    axis = stenosis.axis_points[::8]
    rows = "".join(f"{i + 1} 3 {p[0]:.9g} {p[1]:.9g} {p[2]:.9g} 9.0 {i if i else -1}\n" for i, p in enumerate(axis))
    path.write_text(rows)
    surface = tmp_path / "lumen.stl"
    write_stl_binary(surface, stenosis.points, stenosis.faces)
    net = read(path, radius_from=surface)
    assert net.radii.max() == pytest.approx(2.0, rel=0.03)  # not the file's 9 mm
    assert (net.radii <= 1.01 * stenosis.axis_radii[::8]).all()
    assert net.radii.min() < 0.8 * 2.0  # the stenosis


# ------------------------------------------------------------------ units
def _swc(path, scale):
    """A 60 mm, r 1.5 mm vessel (11 points) written in a unit ``scale`` mm long."""
    rows = "".join(f"{i + 1} 3 {6.0 * i / scale!r} 0 0 {1.5 / scale!r} {i if i else -1}\n" for i in range(11))
    path.write_text(rows)
    return path


@pytest.mark.parametrize("unit, scale", [("m", 1000.0), ("cm", 10.0), ("mm", 1.0)])
def test_centerline_units(tmp_path, unit, scale):
    net = read(_swc(tmp_path / f"v_{unit}.swc", scale))
    doubts = [w for w in net.warnings if "implausible units" in w]
    if unit == "mm":
        assert doubts == []
        return
    assert len(doubts) == 1 and f"--units {unit}" in doubts[0] and 'units="' not in doubts[0], doubts
    assert read(tmp_path / f"v_{unit}.swc", units=unit).radii == pytest.approx(np.full(11, 1.5))


def test_aorta_in_metres_is_metres():
    """Radius 0.012, extent 0.3: centimetres would make a 0.12 mm radius on a 3 mm tree (issue 13: the
    advice was 'centimetres', 100x wrong); only metres puts both in range."""
    assert guess_scale(0.012, 0.3) == "m"
    assert guess_scale(0.0019, 0.075) == "m"  # the gmsh carotid
    assert guess_scale(0.106, 10.4) == "cm"  # the LIMA graft
    assert guess_scale(0.0137, 171.0) is None  # VascuSynth in voxel units: no unit fits, no doubt
    assert guess_scale(4.5, 79.0) is None  # an aorta in mm


@pytest.mark.parametrize("unit, scale", [("m", 1e-3), ("cm", 0.1), ("mm", 1.0)])
def test_surface_units(tmp_path, stenosis, unit, scale):
    path = tmp_path / f"lumen_{unit}.stl"
    write_stl_binary(path, stenosis.points * scale, stenosis.faces)
    surface = read_surface(path)
    doubts = [w for w in surface.warnings if "implausible units" in w]
    if unit == "mm":
        assert doubts == []
    else:
        name = {"m": "metres", "cm": "centimetres"}[unit]
        assert len(doubts) == 1 and f"--units {unit}" in doubts[0] and f"like {name}" in doubts[0], doubts
        converted = read_surface(path, units=unit)
        assert not [w for w in converted.warnings if "implausible units" in w]
        assert np.ptp(converted.points, axis=0) == pytest.approx(np.ptp(stenosis.points, axis=0), rel=1e-5)


def test_extract_reports_surface_units(tmp_path, stenosis):
    path = tmp_path / "lumen_m.stl"
    write_stl_binary(path, stenosis.points * 1e-3, stenosis.faces)
    result = runner.invoke(app, ["extract", str(path), "-o", str(tmp_path / "c.swc"), "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert any("--units m" in w for w in record["warnings"]), record["warnings"]


@pytest.mark.parametrize("command", ["info", "convert", "edit", "model", "mesh"])
def test_every_centerline_command_takes_radius_from(command):
    result = runner.invoke(app, [command, "--help"])
    assert result.exit_code == 0 and "--radius-from" in result.output, result.output
