"""Pathology templates: stenosis and aneurysms declared on a network, applied to the model as
local edits, meshed as part of the structured mesh, saved beside the network file, undone."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from vascmesh import io, pathology, pipeline
from vascmesh.cli import app
from vascmesh.errors import EditError, ModelError, ReadError
from vascmesh.model import pathology as model_pathology
from vascmesh.model.geometry import t_at_arc
from vascmesh.network import Network

R = 1.0


def tube(length=30.0, radius=R, n=61) -> Network:
    x = np.linspace(0.0, length, n)
    return Network(np.column_stack([x, np.zeros(n), np.zeros(n)]), np.full(n, radius),
                   np.column_stack([np.arange(n - 1), np.arange(1, n)]))


@pytest.fixture(scope="module")
def healthy():
    return pipeline.fit(tube())


def radius_along(vessel, s_mm):
    return vessel.evaluate(t_at_arc(vessel, np.asarray(s_mm, float)))[:, 3]


def ring_areas(mesh, axis=0):
    """Area of every wall ring of a straight tube along ``axis`` (shoelace in the normal plane),
    by ring position."""
    wall = np.unique(mesh.patch_faces("wall"))
    p = mesh.points[wall]
    key = np.round(p[:, axis], 9)
    out = {}
    others = [k for k in range(3) if k != axis]
    for x in np.unique(key):
        q = p[key == x][:, others]
        c = q.mean(axis=0)
        order = np.argsort(np.arctan2(q[:, 1] - c[1], q[:, 0] - c[0]))
        a, b = q[order], np.roll(q[order], -1, axis=0)
        out[float(x)] = 0.5 * abs(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    return out


def test_stenosis_profile_is_exact_and_local(healthy):
    net = pathology.stenosis(tube(), branch=0, position_mm=15.0, percent=50.0, length_radii=4.0).network
    model = pipeline.fit(net)
    v, v0 = model.vessels[0], healthy.vessels[0]
    s = np.linspace(0.5, 29.5, 581)
    want = R * (1.0 - (1.0 - np.sqrt(0.5)) * model_pathology.bump(s - 15.0, 4.0 * R, "cosine"))
    got = radius_along(v, s)
    assert np.max(np.abs(got - want)) < 1e-3 * R
    assert radius_along(v, [15.0])[0] ** 2 == pytest.approx(0.5 * R**2, rel=2e-3)
    far = (s < 12.5) | (s > 17.5)  # beyond the template and the spill of its refined spans
    assert np.max(np.abs(got[far] - radius_along(v0, s[far]))) < 1e-9
    # the centerline of a symmetric stenosis is untouched
    t = np.linspace(0, 1, 200)
    assert np.abs(v.evaluate(t)[:, :3] - v0.evaluate(t)[:, :3]).max() < 1e-9


def test_gaussian_and_fusiform_profiles():
    net = pathology.stenosis(tube(), 0, 15.0, 75.0, 6.0, profile="gaussian").network
    v = pipeline.fit(net).vessels[0]
    assert radius_along(v, [15.0])[0] == pytest.approx(0.5 * R, rel=2e-3)
    # sigma = 6 R / 6 = 1 mm: one sigma off the throat the loss is exp(-1/2) of the peak loss
    loss = 0.5 * (np.exp(-0.5) - np.exp(-8.0)) / (1 - np.exp(-8.0))
    assert radius_along(v, [16.0])[0] == pytest.approx(R - loss, rel=2e-3)
    net = pathology.fusiform_aneurysm(tube(), 0, 12.0, dilation=1.8, length_radii=8.0).network
    v = pipeline.fit(net).vessels[0]
    assert radius_along(v, [12.0])[0] == pytest.approx(1.8 * R, rel=1e-3)
    assert radius_along(v, [14.0])[0] == pytest.approx(R * (1 + 0.8 * 0.5), rel=1e-3)
    assert radius_along(v, [17.0])[0] == pytest.approx(R, abs=1e-9)


def test_eccentric_stenosis_keeps_the_far_wall():
    net = pathology.stenosis(tube(), 0, 15.0, 50.0, 4.0, eccentricity=1.0, direction=(0, 1, 0)).network
    v = pipeline.fit(net).vessels[0]
    t = np.linspace(0.3, 0.7, 801)
    e = v.evaluate(t)
    assert np.abs(e[:, 1] - e[:, 3] - (-R)).max() < 2e-3 * R  # the wall opposite the plaque stays
    assert e[:, 3].min() ** 2 == pytest.approx(0.5 * R**2, rel=3e-3)  # same throat area
    assert e[:, 1].min() == pytest.approx(-(1 - np.sqrt(0.5)) * R, rel=5e-3)  # centre moved off the plaque
    assert np.abs(e[:, 2]).max() < 1e-9  # and only in the plaque's plane


def test_stenosis_meshed_without_inverted_cells_and_throat_area():
    net = pathology.stenosis(tube(), 0, 15.0, 50.0, 4.0).network
    result = pipeline.mesh(pipeline.fit(net), nodes=32, density=0.25)
    assert result.quality.n_nonpositive == 0
    areas = ring_areas(result.mesh)
    healthy = np.median(list(areas.values()))
    throat = min(areas.values())
    print(f"throat / healthy section area {throat / healthy:.4f}")
    assert throat / healthy == pytest.approx(0.5, rel=0.02)


@pytest.fixture
def bifurcation(tmp_path) -> Network:
    path = tmp_path / "bif.txt"
    path.write_text("0 20 2.0 21 0 -1\n1 15 1.5 16 35 0\n2 15 1.5 16 -35 0\n")
    return io.read(path)


def test_stenosis_on_a_daughter_leaves_the_rest_untouched(bifurcation):
    net = bifurcation
    base = pipeline.fit(net)
    edit = model_pathology.apply(base, pathology.Stenosis(1, 8.0, 60.0, 3.0), network=net)
    assert edit.vessels == (1,) and edit.furcations == ()
    assert edit.model.vessels[0] is base.vessels[0] and edit.model.vessels[2] is base.vessels[2]
    assert edit.model.furcations[0] is base.furcations[0]
    # near the furcation the template reaches into its block: the furcation is rebuilt
    near = model_pathology.apply(base, pathology.Stenosis(1, 2.5, 30.0, 3.0), network=net)
    assert near.furcations == (0,)


def test_saved_beside_the_file_and_meshed_by_the_cli(tmp_path):
    (tmp_path / "tube.txt").write_text("0 30 1.0 61 0 -1\n")
    runner = CliRunner()
    out = tmp_path / "sten.swc"
    r = runner.invoke(app, ["edit", str(tmp_path / "tube.txt"), str(out), "--stenosis", "0:15:50:4", "--json"])
    assert r.exit_code == 0, r.output
    saved = json.loads((tmp_path / "sten.swc.pathologies.json").read_text())
    assert saved["pathologies"][0]["kind"] == "stenosis" and saved["pathologies"][0]["percent"] == 50.0
    net = io.read(out)
    assert len(net.pathologies) == 1 and net.pathologies[0].percent == 50.0
    r = runner.invoke(app, ["mesh", str(out), "-o", str(tmp_path / "m.vtu"), "--nodes", "24", "--density", "0.5",
                            "--json"])
    assert r.exit_code == 0, r.output
    import meshio

    m = meshio.read(tmp_path / "m.vtu")
    pts = m.points
    r_wall = np.hypot(pts[:, 1], pts[:, 2])
    near = np.abs(pts[:, 0] - 15.0) < 0.3
    assert r_wall[near].max() == pytest.approx(np.sqrt(0.5) * R, rel=0.02)
    # undo: --clear-pathologies writes the network healthy again, and the stale sidecar is emptied
    r = runner.invoke(app, ["edit", str(out), str(tmp_path / "healthy.swc"), "--clear-pathologies"])
    assert r.exit_code == 0, r.output
    assert io.read(tmp_path / "healthy.swc").pathologies == ()
    r = runner.invoke(app, ["edit", str(tmp_path / "healthy.swc"), str(out)])
    assert r.exit_code == 0, r.output
    assert io.read(out).pathologies == ()
    assert json.loads((tmp_path / "sten.swc.pathologies.json").read_text())["pathologies"] == []


def test_anchor_follows_the_network_through_edits(bifurcation, tmp_path):
    from vascmesh import edit

    net = pathology.stenosis(bifurcation, 1, 7.0, 40.0, 3.0).network
    # the bifurcation disappears with branch 2: trunk and branch 1 become one branch
    cropped = edit.remove_branch(net, 2).network
    (p,) = pathology.rebind(cropped).pathologies
    assert cropped.topology().n_branches == 1
    assert p.branch == 0 and p.position_mm == pytest.approx(27.0, abs=1e-9)
    # a rotation moves the branch rigidly: its branch id and position are kept
    rotated = edit.rotate_branch(net, 1, angle_deg=10.0).network
    (q,) = pathology.rebind(rotated).pathologies
    assert (q.branch, q.position_mm) == (1, 7.0)
    # resampling keeps it on the same branch, at the same place
    resampled = edit.resample(net, 0.7).network
    (s,) = pathology.rebind(resampled).pathologies
    assert np.linalg.norm(pathology.point_on_branch(resampled, s.branch, s.position_mm)[0]
                          - np.array(net.pathologies[0].center_mm)) < 1e-6
    # removing the branch that carries it is an error naming the template
    with pytest.raises(EditError, match="lies on no branch"):
        pathology.rebind(edit.remove_branch(net, 1).network)
    # written and read back (SWC point order), the template is re-bound
    io.write(net, tmp_path / "bif.swc")
    back = io.read(tmp_path / "bif.swc")
    assert np.allclose(back.pathologies[0].center_mm, net.pathologies[0].center_mm)


def test_undo_restores_the_healthy_model(healthy):
    net = pathology.stenosis(tube(), 0, 15.0, 50.0, 4.0).network
    undone = pathology.remove(net, 0).network
    assert undone.pathologies == ()
    model = pipeline.fit(undone)
    assert np.array_equal(model.vessels[0].control_points, healthy.vessels[0].control_points)


def test_parameter_errors(tmp_path):
    net = tube()
    with pytest.raises(EditError, match="percent"):
        pathology.stenosis(net, 0, 15.0, 100.0)
    with pytest.raises(EditError, match="beyond the branch"):
        pathology.stenosis(net, 0, 1.0, 50.0, 4.0)
    with pytest.raises(EditError, match="branch 3 does not exist"):
        pathology.stenosis(net, 3, 1.0, 50.0)
    with pytest.raises(EditError, match="profile"):
        pathology.stenosis(net, 0, 15.0, 50.0, profile="square")
    with pytest.raises(EditError, match="dilation"):
        pathology.fusiform_aneurysm(net, 0, 15.0, 0.9)
    with pytest.raises(EditError, match="neck radius"):
        pathology.saccular_aneurysm(net, 1.0, 2.0, branch=0, position_mm=10.0)
    with pytest.raises(EditError, match="exactly one"):
        pathology.saccular_aneurysm(net, 2.0, 1.0)
    with pytest.raises(EditError, match="expected 4 to 7"):
        pathology.parse_stenosis("0:15:50")
    with pytest.raises(ReadError, match="pathology 0"):
        path = tmp_path / "t.txt"
        path.write_text("0 30 1.0 61 0 -1\n")
        path.with_name("t.txt.pathologies.json").write_text(
            json.dumps({"vascmesh_pathologies": 1, "pathologies": [{"kind": "stenosis", "branch": 0}]}))
        io.read(path)


def test_cli_reports_bad_templates(tmp_path):
    (tmp_path / "tube.txt").write_text("0 30 1.0 61 0 -1\n")
    r = CliRunner().invoke(app, ["edit", str(tmp_path / "tube.txt"), str(tmp_path / "o.swc"),
                                 "--stenosis", "0:15:150:4"])
    assert r.exit_code != 0 and "percent" in str(r.exception)
    assert not (tmp_path / "o.swc").exists()


def test_saccular_aneurysm_reported_and_its_dome_closed(bifurcation):
    net = pathology.saccular_aneurysm(bifurcation, 2.0, 1.2, furcation=0).network
    net = pathology.saccular_aneurysm(net, 1.5, 1.0, branch=2, position_mm=7.0, direction=(0, 0, 1)).network
    model = pipeline.fit(net)
    notes = [w for w in model.warnings if "saccular" in w]
    assert len(notes) == 2 and all("cannot carry a side pouch" in w for w in notes)
    with pytest.raises(ModelError, match="side pouch"):
        model_pathology.apply(model, net.pathologies[0])
    for p in net.pathologies:
        v, t = model_pathology.dome_surface(model, p)
        edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert (counts == 2).all()  # closed
        a, b, c = (v[t[:, i]] for i in range(3))
        volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
        assert volume > (2.0 / 3.0) * np.pi * p.neck_radius_mm**3  # outward, at least a hemisphere of the neck
    # the wall dome points along +z from the wall of branch 2 at 7 mm
    v, _ = model_pathology.dome_surface(model, net.pathologies[1])
    top = 1.5 + np.sqrt(1.5**2 - 1.0**2) + 1.5  # wall, sphere centre above the neck, dome radius
    assert v[:, 2].max() == pytest.approx(top, rel=0.02)
