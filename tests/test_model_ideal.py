"""Model on ideal networks (known angles) and the stress networks in examples/, the ParaView
writer and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import vascmesh.io as vio
from conftest import EXAMPLES, data_file
from test_model_fit import assert_continuous
from vascmesh.model import branch_angles, check_furcation, fit, summary

STRESS = ["stress_trifurcation_nonplanar.txt", "stress_close_bifurcations.txt", "stress_trifurcation_planar.txt"]


def test_ideal_model_angles_match_file(shared_data):
    path = data_file(shared_data, "centerlines/vascularmd/ideal_model.txt")
    rows = np.loadtxt(path)
    model = fit(vio.read(path))
    assert_continuous(model)
    expected = {int(r[0]): abs(r[4]) for r in rows if r[5] >= 0}  # angle to the parent, per branch
    checked = 0
    for item in branch_angles(model):
        for d, angle in zip(item["daughters"], item["daughter_parent_deg"]):
            assert abs(angle - expected[model.vessels[d].branch]) < 2.0, (d, angle)
            checked += 1
    assert checked == 4
    # between the daughters: 40 + 30 at the first furcation
    first = branch_angles(model)[0]
    assert abs(first["between_daughters_deg"][0][1] - 70.0) < 2.0


@pytest.mark.parametrize("name", STRESS)
def test_stress_networks_continuous_and_valid(name):
    model = fit(vio.read(EXAMPLES / name))
    assert_continuous(model)
    for f in model.furcations:
        assert check_furcation(f) == [], (name, f.id)
        for k, d in enumerate(f.daughters):
            assert model.vessels[d].t_start < model.vessels[d].t_end
        assert model.vessels[f.parent].t_start < model.vessels[f.parent].t_end
    s = summary(model)
    assert s["distance_over_radius"]["max"] < 0.01  # straight ideal branches are fitted exactly


def test_nonplanar_trifurcation_has_three_cyclic_apexes():
    model = fit(vio.read(EXAMPLES / "stress_trifurcation_nonplanar.txt"))
    (f,) = model.furcations
    assert f.degree == 3 and f.apex.shape == (3, 3)
    axis = f.inlet.normal
    # the apexes sit between the daughters, 120 degrees apart around the trunk, at one level
    radial = f.apex - f.inlet.center
    radial -= (radial @ axis)[:, None] * axis
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    cos = radial @ radial.T
    assert np.allclose(cos[np.triu_indices(3, 1)], -0.5, atol=0.02)
    levels = (f.apex - f.inlet.center) @ axis
    assert np.ptp(levels) < 0.02
    assert np.allclose(branch_angles(model)[0]["daughter_parent_deg"], 40.0, atol=2.0)


def test_planar_trifurcation_has_two_apexes_in_order():
    model = fit(vio.read(EXAMPLES / "stress_trifurcation_planar.txt"))
    (f,) = model.furcations
    assert f.apex.shape == (2, 3)
    angles = branch_angles(model)[0]["daughter_parent_deg"]
    assert abs(angles[1]) < 2.0 and abs(angles[0] - 45) < 2.0 and abs(angles[2] - 45) < 2.0


def test_close_bifurcations_merge_into_trifurcation():
    model = fit(vio.read(EXAMPLES / "stress_close_bifurcations.txt"))
    (f,) = model.furcations
    assert f.degree == 3 and len(f.internal) == 1
    inner = model.vessels[f.internal[0]]
    assert not inner.swept and inner.upstream_furcation == inner.downstream_furcation == f.id
    assert any("merged" in w for w in model.warnings)


def test_write_vtp_blocks(tmp_path, shared_data):
    import vtk
    from vtk.util import numpy_support as ns

    model = fit(vio.read(data_file(shared_data, "centerlines/vascularmd/example_centerline_ICA.swc")))
    out = tmp_path / "model.vtp"
    vio.write(model, out)
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(out))
    reader.Update()
    poly = reader.GetOutput()
    kind = ns.vtk_to_numpy(poly.GetCellData().GetArray("kind"))
    counts = np.bincount(kind, minlength=5)
    assert counts[0] == 5 and counts[1] == 5  # centerlines, control polygons
    assert counts[2] == 2 * (1 + 2 + 1)  # inlet, 2 outlets, 1 apical section per bifurcation
    assert counts[3] == 2 and counts[4] == 4  # apexes, tubes
    radius = ns.vtk_to_numpy(poly.GetPointData().GetArray("radius"))
    assert radius.max() == pytest.approx(max(v.control_points[:, 3].max() for v in model.vessels), rel=0.2)
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no temporary left
    from vascmesh.errors import WriteError

    with pytest.raises(WriteError):
        vio.write(model, tmp_path / "model.stl")


def test_cli_model_json(tmp_path, shared_data):
    from vascmesh.cli import app

    src = data_file(shared_data, "centerlines/vascularmd/example_centerline_ICA.swc")
    result = CliRunner().invoke(app, ["model", str(src), "-o", str(tmp_path / "m.vtp"), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)
    for key in ("vessels", "furcations", "distance_over_radius", "radius_rel_error", "lambda_s", "lambda_r", "seconds"):
        assert key in payload
    assert payload["furcations"] == {"2": 2} and payload["vessels"] == 5
    assert set(payload["distance_over_radius"]) == {"median", "p95", "max"}
    assert payload["distance_over_radius"]["p95"] <= 0.15
    assert (tmp_path / "m.vtp").stat().st_size > 0


def test_merging_close_furcations_goes_on_from_the_merged_one(tmp_path, monkeypatch):
    import importlib

    fit_module = importlib.import_module("vascmesh.model.fit")
    # a trunk with 9 furcations, every other trunk piece (2 mm) too short to hold two cuts
    lines, parent, nid = ["0 10 1 21 0 -1"], 0, 1
    for k in range(8):
        lines.append(f"{nid} 10 0.6 11 {50 if k % 2 else -50} {parent} 0")
        lines.append(f"{nid + 1} {2 if k % 2 else 30} 1 5 0 {parent} 0")
        parent, nid = nid + 1, nid + 2
    lines += [f"{nid} 10 0.8 11 40 {parent} 0", f"{nid + 1} 10 0.8 11 -40 {parent} 0"]
    (tmp_path / "chain.txt").write_text("\n".join(lines) + "\n")
    calls = []
    build = fit_module.build_group
    monkeypatch.setattr(fit_module, "build_group", lambda *a, **k: (calls.append(1), build(*a, **k))[1])
    model = fit(vio.read(tmp_path / "chain.txt"))
    merges = sum("merged" in w for w in model.warnings)
    assert merges == 4 and [f.degree for f in model.furcations] == [2, 3, 3, 3, 3]
    # each merge builds again from the merged furcation on, not from the first one:
    # 9 + 4 builds (a full restart per merge built 23, growing with the square of the merges)
    assert len(calls) <= 9 + 2 * merges
    for f, group in zip(model.furcations[1:], model.groups[1:]):
        paths = [tuple(path) for _, path in group.daughters]
        assert len(f.internal) == 1 and paths.count(()) == 1  # one daughter leaves at each point
