"""Morphometry against analytic values on generated ideal networks (lengths, angles by both
methods, curvature and tortuosity of an arc, Murray's exponent), against VMTK's own centerlines
of the aorta, the CLI and its plots; and against VMTK itself when it is installed."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import data_file
from vascmesh import io
from vascmesh.cli import app
from vascmesh.morphometry import measure, murray_exponent
from vascmesh.network import Network

# id length radius n_points angle_deg parent_id azimuth_deg: a non-planar trifurcation (azimuths
# 0, 120, 180 via a negative angle) and a planar bifurcation downstream of daughter 1.
IDEAL = """0 20 2.0 21 0 -1 0
1 15 1.5 31 35 0 0
2 12 1.2 25 50 0 120
3 10 1.0 11 -25 0 0
4 8 1.0 9 30 1 0
5 9 0.9 10 -40 1 0
"""
ROWS = np.array([[float(x) for x in line.split()] for line in IDEAL.splitlines()])


def unit_directions(rows):
    """Each branch's direction from the ideal format's rule (README): the root along +x with
    reference normal +y; a child turns its parent's direction p by the angle towards
    cos(az) u + sin(az) w, u the parent's reference normal, w = p x u (planar children keep
    the reference normal in the plane)."""
    direction, normal = {}, {}
    for bid, _, _, _, angle, parent, azimuth in rows:
        if parent < 0:
            direction[bid], normal[bid] = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
            continue
        p, u = direction[parent], normal[parent]
        w = np.cross(p, u)
        a, az = np.radians(angle), np.radians(azimuth)
        towards = np.cos(az) * u + np.sin(az) * w
        direction[bid] = np.cos(a) * p + np.sin(a) * towards
        normal[bid] = -np.sin(a) * p + np.cos(a) * towards
    return direction


def angle(u, v):
    return np.degrees(np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1)))


@pytest.fixture(scope="module")
def ideal(tmp_path_factory):
    path = tmp_path_factory.mktemp("ideal") / "ideal6.txt"
    path.write_text(IDEAL)
    return path, measure(io.read(path))


def test_ideal_lengths_and_radii_are_exact(ideal):
    _, m = ideal
    assert not m.warnings
    for row, b in zip(ROWS, m.branches):
        length, radius = row[1], row[2]
        assert b["length_mm"] == pytest.approx(length, rel=1e-9)
        assert b["chord_mm"] == pytest.approx(length, rel=1e-9)
        assert b["tortuosity"] == pytest.approx(1.0, rel=1e-9)
        assert b["model_length_mm"] == pytest.approx(length, rel=1e-6)
        for key in ("radius_mean_mm", "radius_min_mm", "radius_max_mm"):
            assert b[key] == pytest.approx(radius, rel=1e-9)
        assert b["mean_curvature_per_mm"] < 1e-12 and b["model_mean_curvature_per_mm"] < 1e-6
        assert b["volume_mm3"] == pytest.approx(np.pi * radius**2 * length, rel=1e-9)
    assert m.totals["length_mm"] == pytest.approx(ROWS[:, 1].sum(), rel=1e-12)
    assert m.totals["generations"] == 3 and m.totals["terminal_branches"] == 4
    assert m.totals["furcations"] == {"2": 1, "3": 1}


def test_ideal_angles_by_both_methods(ideal):
    _, m = ideal
    direction = unit_directions(ROWS)
    checked = 0
    for row, b in zip(ROWS, m.branches):
        if row[5] < 0:
            assert b["angle_to_parent_deg"] is None
            continue
        assert b["angle_to_parent_deg"] == pytest.approx(abs(row[4]), rel=1e-6)
        assert b["model_angle_to_parent_deg"] == pytest.approx(abs(row[4]), rel=1e-6)
        for other, value in b["angle_to_siblings_deg"].items():
            expected = angle(direction[b["id"]], direction[int(other)])
            assert value == pytest.approx(expected, rel=1e-6)
            assert b["model_angle_to_siblings_deg"][other] == pytest.approx(expected, rel=1e-6)
            checked += 1
    assert checked == 8  # 3 pairs at the trifurcation, 1 at the bifurcation, both ways
    f0, f1 = m.furcations
    assert (f0["degree"], f0["daughters"], f1["daughters"]) == (3, [1, 2, 3], [4, 5])
    assert f0["radius_ratios"] == pytest.approx([0.75, 0.6, 0.5], rel=1e-9)
    assert f0["area_ratio"] == pytest.approx((1.5**2 + 1.2**2 + 1.0) / 4.0, rel=1e-9)
    assert f1["asymmetry"] == pytest.approx(0.9, rel=1e-9)
    x = f1["murray_exponent"]
    assert 1.5**x == pytest.approx(1.0 + 0.9**x, rel=1e-9)


def test_arc_curvature_and_tortuosity():
    radius_c, sweep, n = 20.0, np.pi / 2, 361
    a = np.linspace(0.0, sweep, n)
    xyz = np.column_stack([radius_c * np.sin(a), radius_c * (1 - np.cos(a)), np.zeros(n)])
    net = Network(xyz, np.full(n, 1.0), np.column_stack([np.arange(n - 1), np.arange(1, n)]))
    (b,) = measure(net).branches
    step = sweep / (n - 1)
    assert b["length_mm"] == pytest.approx(2 * (n - 1) * radius_c * np.sin(step / 2), rel=1e-12)
    assert b["length_mm"] == pytest.approx(radius_c * sweep, rel=1e-5)
    assert b["tortuosity"] == pytest.approx(sweep / (2 * np.sin(sweep / 2)), rel=1e-5)
    # total turning over length: n - 2 interior points turn by one step each
    assert b["mean_curvature_per_mm"] == pytest.approx((n - 2) * step / b["length_mm"], rel=1e-9)
    assert b["mean_curvature_per_mm"] == pytest.approx(1 / radius_c, rel=5e-3)
    assert b["model_mean_curvature_per_mm"] == pytest.approx(1 / radius_c, rel=0.01)
    assert b["model_length_mm"] == pytest.approx(radius_c * sweep, rel=1e-4)


def test_murray_exponent():
    x = murray_exponent(np.array([2 ** (1 / 3), 1.0, 1.0, 2.0]),
                        [np.array([1.0, 1.0]), np.array([1.0, 0.5]), np.array([0.5, 0.5, 0.5]), np.array([1.0])])
    assert x[0] == pytest.approx(3.0, rel=1e-12)
    assert np.isnan(x[1])  # a daughter as wide as its parent: no exponent
    assert 0.5 ** x[2] * 3 == pytest.approx(1.0, rel=1e-12)
    assert np.isnan(x[3])  # one daughter: no furcation


def test_measure_cli_json_and_plots(ideal, tmp_path):
    path, _ = ideal
    result = CliRunner().invoke(app, ["measure", str(path), "--json", "--plots", str(tmp_path / "plots")])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert {"totals", "branches", "furcations", "paths", "warnings", "plots"} <= set(record)
    assert len(record["branches"]) == 6 and len(record["paths"]) == 4
    for name in ("radius.png", "histograms.png", "overview.png"):
        data = (tmp_path / "plots" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    table = CliRunner().invoke(app, ["measure", str(path), "--no-model"])
    assert table.exit_code == 0 and "furcations" in table.stdout and "Murray" in table.stdout
    info = CliRunner().invoke(app, ["info", str(path), "--branches", "--json"])
    assert info.exit_code == 0
    listing = json.loads(info.stdout)
    assert len(listing["branch_list"]) == 6 and listing["branch_list"][4]["angle_to_parent_deg"] == pytest.approx(30)


def _vmtk_paths(branches_file):
    """Per VMTK centerline (CenterlineIds): the summed length of its groups' polylines, from the
    branch file VMTK's vmtkbranchextractor wrote."""
    import pyvista as pv

    lines = pv.read(branches_file)
    out = {}
    for cell in range(lines.n_cells):
        p = lines.get_cell(cell).points
        cid = int(lines.cell_data["CenterlineIds"][cell])  # its groups come in flow order (TractIds)
        first, _, length = out.get(cid, (p[0], None, 0.0))
        out[cid] = (first, p[-1], length + np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    return out


def test_vmtk_aorta_path_lengths(shared_data):
    """Our inlet-to-outlet paths on VMTK's aorta centerlines against VMTK's own branch split of
    the same centerlines: same lengths and chords within 2 %."""
    network = io.read(data_file(shared_data, "centerlines/vmtk/aorta-centerline.vtp"))
    m = measure(network, fit_model=False)
    vmtk = _vmtk_paths(data_file(shared_data, "centerlines/vmtk/aorta-centerline-branches.vtp"))
    assert len(m.paths) == len(vmtk) == 2
    for first, last, length in vmtk.values():
        ours = min(m.paths, key=lambda p: np.linalg.norm(network.positions[network.index_of_id(p["outlet"])] - last))
        chord = np.linalg.norm(last - first)
        print(f"aorta path to outlet {ours['outlet']}: {ours['length_mm']:.3f} mm vs VMTK {length:.3f} mm, "
              f"chord {ours['chord_mm']:.3f} vs {chord:.3f}")
        assert ours["length_mm"] == pytest.approx(length, rel=0.02)
        assert ours["chord_mm"] == pytest.approx(chord, rel=0.02)


@pytest.mark.skipif(shutil.which("vmtkcenterlinegeometry") is None, reason="VMTK is not installed")
def test_against_vmtk_centerline_geometry_and_bifurcation_angles(shared_data, tmp_path):  # pragma: no cover
    """Runs VMTK on the aorta centerlines (vmtkcenterlinegeometry: per-centerline Length and
    Tortuosity = L / chord - 1; vmtkbranchextractor + vmtkbifurcationvectors: the daughters'
    bifurcation vectors) and compares: 2 % on lengths and tortuosity, 2 degrees on the angle
    between the daughters."""
    import subprocess

    import pyvista as pv

    source = data_file(shared_data, "centerlines/vmtk/aorta-centerline.vtp")
    geometry = tmp_path / "geometry.vtp"
    subprocess.run(["vmtkcenterlinegeometry", "-ifile", str(source), "-smoothing", "0", "-ofile", str(geometry)],
                   check=True, capture_output=True, timeout=300)
    lines = pv.read(geometry)
    network = io.read(source)
    m = measure(network)
    for cell in range(lines.n_cells):
        end = lines.get_cell(cell).points[-1]
        ours = min(m.paths, key=lambda p: np.linalg.norm(network.positions[network.index_of_id(p["outlet"])] - end))
        assert ours["length_mm"] == pytest.approx(float(lines.cell_data["Length"][cell]), rel=0.02)
        assert ours["tortuosity"] - 1 == pytest.approx(float(lines.cell_data["Tortuosity"][cell]), rel=0.02,
                                                       abs=2e-3)
    branches, vectors = tmp_path / "branches.vtp", tmp_path / "vectors.vtp"
    subprocess.run(["vmtkbranchextractor", "-ifile", str(source), "-radiusarray", "MaximumInscribedSphereRadius",
                    "-ofile", str(branches)], check=True, capture_output=True, timeout=300)
    subprocess.run(["vmtkbifurcationvectors", "-ifile", str(branches), "-radiusarray", "MaximumInscribedSphereRadius",
                    "-groupidsarray", "GroupIds", "-centerlineidsarray", "CenterlineIds", "-tractidsarray", "TractIds",
                    "-blankingarray", "Blanking", "-ofile", str(vectors)], check=True, capture_output=True, timeout=300)
    v = pv.read(vectors)
    orientation = np.asarray(v.point_data["BifurcationVectorsOrientation"])
    daughters = np.asarray(v.point_data["BifurcationVectors"])[orientation == 1]
    vmtk_angle = angle(daughters[0], daughters[1])
    (f,) = m.furcations
    assert f["angle_between_daughters_deg"][0] == pytest.approx(vmtk_angle, abs=2.0)
