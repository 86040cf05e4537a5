"""Curvature bound of the model: no swept vessel part and no furcation tube may bend so tightly
that a swept tube folds (curvature x radius >= 1); the fit keeps it <= 0.5 with a margin, and
reports hairpins the data demand instead of following them."""

from __future__ import annotations

import numpy as np
import pytest

import vascmesh.io as vio
from conftest import EXAMPLES, data_file
from test_model_fit import assert_continuous
from vascmesh.model import check_model, fit, move_control_point, summary
from vascmesh.model.geometry import curvature
from vascmesh.network import Network

STRESS = ["stress_trifurcation_nonplanar.txt", "stress_close_bifurcations.txt", "stress_trifurcation_planar.txt"]


def curvature_radius(curve, a=0.0, b=1.0, n=1001):
    """Curvature x radius along a curve, sampled densely (independent of the fit's samples)."""
    t = np.linspace(a, b, n)
    return curvature(curve, t) * curve.evaluate(t)[:, 3]


def worst_tube(model):
    return max((curvature_radius(tb).max() for f in model.furcations for tb in f.tubes), default=0.0)


def worst_swept_vessel(model, relaxed_ok=False):
    """Largest curvature x radius over the swept vessel parts; with ``relaxed_ok`` each vessel
    is measured against the bound its fit recorded (relaxed only where the data need it)."""
    worst = 0.0
    for v in model.vessels:
        if not v.swept:
            continue
        kr = curvature_radius(v, v.t_start, v.t_end).max()
        if relaxed_ok:
            kr = kr / v.problem.curvature["bound"] * 0.5
        worst = max(worst, kr)
    return worst


def hairpin(bend_radius_mm, arm_mm=10.0, step_mm=0.3, radius_mm=1.0):
    """Two straight arms joined by a half circle of centerline radius ``bend_radius_mm``."""
    a = np.arange(0.0, arm_mm, step_mm)
    theta = np.linspace(0.0, np.pi, int(np.pi * bend_radius_mm / step_mm) + 2)[1:-1]
    up = np.column_stack([np.full(a.size, -bend_radius_mm), -a[::-1], np.zeros(a.size)])
    arc = np.column_stack([-bend_radius_mm * np.cos(theta), bend_radius_mm * np.sin(theta), np.zeros(theta.size)])
    down = np.column_stack([np.full(a.size, bend_radius_mm), -a, np.zeros(a.size)])
    points = np.vstack([up, arc, down])
    n = len(points)
    return Network(points, np.full(n, radius_mm), np.column_stack([np.arange(n - 1), np.arange(1, n)]))


@pytest.fixture(scope="module")
def brava_model(shared_data):
    return fit(vio.read(data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc")))


def test_brava_every_tube_and_swept_vessel_within_half(brava_model):
    # before the bound: 22 tubes above 1 (folding), swept vessels up to 10.6
    assert worst_tube(brava_model) <= 0.5
    assert worst_swept_vessel(brava_model) <= 0.5
    # the whole vessels too, not only their swept parts (the bound is met on 16 samples per
    # knot span; a peak between them may pass it by a few per mille)
    assert max(curvature_radius(v).max() for v in brava_model.vessels) <= 0.505
    assert check_model(brava_model) == [] and brava_model.hairpins == []
    s = summary(brava_model)
    assert s["furcations"] == {"2": 78}
    assert s["distance_over_radius"]["median"] <= 0.3 and s["distance_over_radius"]["p95"] <= 0.8
    assert_continuous(brava_model)


def test_ica_within_bound_relaxed_only_at_the_siphon(shared_data):
    model = fit(vio.read(data_file(shared_data, "centerlines/vascularmd/example_centerline_ICA.swc")))
    assert worst_tube(model) <= 0.5
    # Every vessel but the trunk meets 0.5.  The trunk's siphon itself bends to ~0.55 (its
    # data's 3-point circumcircles reach 0.5-0.64): holding it to 0.5 moves the model 0.3-3
    # radii off clean data, so the fit relaxes that vessel's bound one step (0.55) and no more.
    bounds = {v.id: v.problem.curvature["bound"] for v in model.vessels}
    assert all(b == 0.5 for vid, b in bounds.items() if vid != 0) and bounds[0] <= 0.55 + 1e-9
    assert worst_swept_vessel(model, relaxed_ok=True) <= 0.5
    assert check_model(model) == []
    s = summary(model)
    assert s["distance_over_radius"]["median"] <= 0.05 and s["distance_over_radius"]["p95"] <= 0.15
    assert_continuous(model)


@pytest.mark.parametrize("name", STRESS + ["ideal_bifurcation.txt", "nonplanar_trifurcation.txt"])
def test_ideal_and_stress_within_half(name):
    model = fit(vio.read(EXAMPLES / name))
    assert worst_tube(model) <= 0.5 and worst_swept_vessel(model) <= 0.5
    assert check_model(model) == []


def test_ideal_model_within_half(shared_data):
    model = fit(vio.read(data_file(shared_data, "centerlines/vascularmd/ideal_model.txt")))
    assert worst_tube(model) <= 0.5 and worst_swept_vessel(model) <= 0.5


def test_bound_follows_a_wide_bend_exactly():
    # bend radius 3 mm for a 1 mm lumen: kappa r = 0.33, under the bound: fitted to the data
    model = fit(hairpin(3.0))
    assert model.hairpins == [] and check_model(model) == []
    assert summary(model)["distance_over_radius"]["max"] < 0.01
    v = model.vessels[0]
    assert curvature_radius(v, 0.5, 0.5, 1)[0] == pytest.approx(1 / 3, abs=0.02)  # mid-bend
    assert curvature_radius(v).max() < 0.45  # the spline's overshoot where arc meets line


def test_hairpin_tighter_than_the_lumen_is_corrected_reported_and_refused_only_when_strict(tmp_path):
    # bend radius 0.6 mm for a 1 mm lumen (kappa r = 1.7): a swept tube would fold
    network = hairpin(0.6)
    model = fit(network)
    assert len(model.hairpins) == 1 and model.hairpins[0]["vessel"] == 0
    assert model.hairpins[0]["departure_radii"] > 1.0
    assert curvature_radius(model.vessels[0]).max() <= 0.55  # the model itself does not fold
    problems = check_model(model)
    assert problems and "hairpin" in problems[0]
    assert any("bend tighter" in w for w in model.warnings)
    # the mesh CLI meshes it, valid, and lists the correction (SWC ids of the bend's points)
    import json

    from typer.testing import CliRunner

    from vascmesh.cli import app

    src = tmp_path / "hairpin.swc"
    vio.write(network, src)
    out = tmp_path / "hairpin.vtu"
    result = CliRunner().invoke(app, ["mesh", str(src), "-o", str(out), "--nodes", "16", "--density", "0.5", "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout[result.stdout.index("{"):])
    assert record["scaled_jacobian"]["n_nonpositive"] == 0 and record["scaled_jacobian"]["min"] >= 0.3
    bends = [c for c in record["corrections"] if c["kind"] == "bend_smoothed"]
    assert len(bends) == 1 and bends[0]["vessel"] == 0 and bends[0]["deviation_radii"] > 1.0
    # the points left too far, by their SWC ids (1-based, as written): the bend in the middle of
    # the file and, since a lumen of radius 1 cannot turn within 2 mm, the arms it pushes apart
    ids = bends[0]["point_ids"]
    assert network.n_points // 2 + 1 in ids and len(ids) > 10
    # --strict refuses it with the same list; --max-correction below the departure too
    out2 = tmp_path / "strict.vtu"
    strict = CliRunner().invoke(app, ["mesh", str(src), "-o", str(out2), "--nodes", "16", "--strict"])
    assert strict.exit_code == 1 and not out2.exists()
    assert "--strict" in str(strict.exception) and "bend tighter" in str(strict.exception)
    bounded = CliRunner().invoke(app, ["mesh", str(src), "-o", str(out2), "--nodes", "16", "--max-correction", "0.5"])
    assert bounded.exit_code == 1 and not out2.exists() and "--max-correction" in str(bounded.exception)
