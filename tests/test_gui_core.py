"""The GUI's parts that need no browser: the working-folder sandbox, the session (edits,
merging, undo / redo, save / restore by replay), the point edits, the key bindings, the
engine's model policy, the background worker and the scene's picking (offscreen VTK)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import vascmesh
from vascmesh import edit
from vascmesh.errors import EditError, VascmeshError

pytest.importorskip("trame")

from vascmesh.gui import edits as guiedit  # noqa: E402
from vascmesh.gui import engine  # noqa: E402
from vascmesh.gui.keys import KeySettings, binding  # noqa: E402
from vascmesh.gui.session import Session  # noqa: E402
from vascmesh.gui.workdir import Workdir, WorkdirError  # noqa: E402

import _gui  # noqa: E402


@pytest.fixture
def tree(tmp_path):
    return vascmesh.read(_gui.write_tree(tmp_path))


# ------------------------------------------------------------------ workdir
@pytest.mark.parametrize("name", ["../x.swc", "/etc/passwd", "a/../../b", "", "  ", "a\\b", "c:x", "x\x00y",
                                  "sub/../x"])
def test_workdir_refuses_names_that_leave_it(tmp_path, name):
    with pytest.raises(WorkdirError):
        Workdir(tmp_path).resolve(name)


def test_workdir_refuses_a_symlink_out_and_keeps_uploads_inside(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.txt").write_text("no")
    wd = Workdir(tmp_path / "work")
    os.symlink(outside, wd.root / "link")
    with pytest.raises(WorkdirError, match="outside"):
        wd.resolve("link/secret.txt")
    assert wd.resolve("cases/mesh.vtu") == wd.root / "cases" / "mesh.vtu"
    path = wd.save_upload("../../evil/../tree.swc", b"1 1 0 0 0 1 -1\n")  # only the base name is used
    assert path == wd.root / "tree.swc" and path.read_bytes() == b"1 1 0 0 0 1 -1\n"
    assert wd.files((".swc",)) == ["tree.swc"]
    with pytest.raises(WorkdirError):
        wd.relative(outside / "secret.txt")


# ------------------------------------------------------------------ edits
def test_point_edits(tree):
    topo = tree.topology()
    trunk = topo.branch(0)
    p = int(trunk[5])
    deleted = guiedit.delete_point(tree, p)
    assert deleted.network.n_points == tree.n_points - 1
    assert deleted.network.topology().n_branches == 5
    assert len(deleted.network.topology().branch(0)) == len(trunk) - 1
    with pytest.raises(EditError, match="furcation"):
        guiedit.delete_point(tree, int(topo.furcations[0]))
    added = guiedit.add_point(tree, p)
    assert added.network.n_points == tree.n_points + 1
    assert np.allclose(added.network.positions[-1], 0.5 * (tree.positions[p] + tree.positions[trunk[6]]))
    outlet = int(topo.outlets[0])
    grown = guiedit.add_point(tree, outlet)
    assert grown.network.topology().n_branches == 5 and int(grown.network.topology().outlets.size) == 3
    branch = guiedit.add_branch(tree, p, [0, 0, 1], length_mm=6.0, n_points=4)
    new_topo = branch.network.topology()
    assert new_topo.n_branches == 7 and new_topo.furcations.size == 3
    assert np.isclose(np.linalg.norm(branch.network.positions[-1] - tree.positions[p]), 6.0)
    if hasattr(branch, "branch_map") and branch.branch_map is not None:
        assert branch.branch_map[0] >= 0  # the trunk still exists
    moved = guiedit.move_points(tree, [p, p + 1], [[1, 2, 3], [np.nan, np.nan, np.nan]], [np.nan, 3.0])
    assert np.allclose(moved.network.positions[p], [1, 2, 3])
    assert np.allclose(moved.network.positions[p + 1], tree.positions[p + 1])
    assert moved.network.radii[p + 1] == 3.0 and moved.network.topology() is tree.topology()


# ------------------------------------------------------------------ session
def test_session_merges_key_repeats_and_undoes_exactly(tree):
    session = Session(tree)
    for _ in range(10):
        session.apply({"op": "rotate_branch", "branch": 1, "axis": [0, 0, -1], "angle_deg": 0.1 * 180 / np.pi})
    assert session.index == 1 and len(session.ops) == 1
    assert session.ops[0]["angle_deg"] == pytest.approx(10 * 0.1 * 180 / np.pi)
    direct = edit.rotate_branch(tree, 1, axis=[0, 0, -1], angle_deg=session.ops[0]["angle_deg"]).network
    assert np.array_equal(session.network.positions, direct.positions)  # one rotation by the summed angle
    session.apply({"op": "remove_branch", "branch": 3})
    assert session.network.topology().n_branches == 3
    session.undo()
    session.undo()
    assert session.network.identical(tree)
    session.redo()
    assert np.array_equal(session.network.positions, direct.positions)
    with pytest.raises(EditError):
        session.apply({"op": "remove_branch", "branch": 99})
    assert session.index == 1  # a failed edit changes nothing


def test_session_model_ops_and_restore_by_replay(tree, tmp_path):
    session = Session(tree, source="tree.swc", settings={"display": {"mode": "model"}})
    with pytest.raises(VascmeshError, match="still being computed"):
        session.apply({"op": "lambda", "vessel": 2, "lambda_s": 1.0, "lambda_r": None})
    session.set_model(session.current, engine.model_for(**session.model_inputs()))
    session.apply({"op": "lambda", "vessel": 2, "lambda_s": 0.5, "lambda_r": None})
    session.apply({"op": "lambda", "vessel": 2, "lambda_s": 4.0, "lambda_r": None})  # merges
    assert session.index == 1 and session.model.vessels[2].lambda_s == 4.0
    cp = session.model.vessels[1].control_points[3, :3] + [0.0, 0.4, 0.0]
    session.apply({"op": "control_point", "vessel": 1, "index": 3, "xyz": cp.tolist()})
    assert np.allclose(session.model.vessels[1].control_points[3, :3], cp)
    session.apply({"op": "move_points", "points": [5], "xyz": [[5.0, 1.0, 0.0]], "radii": [None]})
    assert session.current.touched == [0]  # a point inside the trunk: that vessel alone refits
    assert session.current.control_edits == ((1, 3, cp.tolist(), None),)  # vessel 1 kept its edit
    folder = session.save(tmp_path / "saved").parent
    data = json.loads((folder / "session.json").read_text())
    assert [op["op"] for op in data["ops"]] == ["lambda", "control_point", "move_points"]
    restored = Session.load(folder)
    assert restored.index == session.index and restored.network.identical(session.network)
    assert restored.current.lambdas == {2: (4.0, None)}
    assert restored.settings["display"]["mode"] == "model"
    model = engine.model_for(**restored.model_inputs())
    assert model.vessels[2].lambda_s == 4.0
    assert np.allclose(model.vessels[1].control_points[3, :3], cp)


def test_session_restores_undone_operations_for_redo(tree, tmp_path):
    session = Session(tree)
    session.apply({"op": "remove_branch", "branch": 4})
    session.apply({"op": "resample", "spacing_mm": 2.0})
    session.undo()
    session.save(tmp_path / "s")
    restored = Session.load(tmp_path / "s")
    assert restored.index == 1 and restored.can_redo
    restored.redo()
    assert restored.network.n_points == edit.resample(edit.remove_branch(tree, 4).network, 2.0).network.n_points


def test_crop_and_uncrop(tree):
    session = Session(tree)
    session.apply({"op": "crop", "branches": [3]})
    assert session.network.topology().n_branches < 5
    session.apply({"op": "uncrop"})
    assert session.network.identical(tree)
    with pytest.raises(EditError):
        Session(tree).apply({"op": "uncrop"})


# ------------------------------------------------------------------ engine
def test_engine_refits_one_vessel_after_a_point_moves(tree):
    model = engine.fit(tree)
    topo = tree.topology()
    p = int(topo.branch(2)[6])
    result = guiedit.move_points(tree, [p], [tree.positions[p] + [0, 0.8, 0]])
    touched = engine.touched_vessels(tree, result)
    assert touched == [2]
    new = engine.model_after_edit(model, result.network, touched, {}).model
    assert new.vessels[3] is model.vessels[3]  # vessels away from the edit are shared
    assert np.array_equal(new.vessels[0].control_points, model.vessels[0].control_points)  # the parent keeps its spline
    assert new.vessels[2] is not model.vessels[2]
    assert engine.touched_vessels(tree, edit.remove_branch(tree, 3)) is None
    furcation = int(topo.furcations[0])
    assert engine.touched_vessels(tree, edit.move_point(tree, furcation, tree.positions[furcation] + 0.1)) is None


def test_keys_bindings_and_overrides(tmp_path):
    keys = KeySettings()
    assert keys.action("z", ctrl=True) == "undo" and keys.action("Z", shift=True, ctrl=True) == "redo"
    assert keys.action("r") == "rotate_cw" and keys.action("R", shift=True) == "rotate_ccw"
    assert keys.rotation_step_deg == pytest.approx(np.degrees(0.1))
    (tmp_path / "vascmesh-gui.json").write_text(json.dumps({"keys": {"rotate_cw": "e"}, "rotation_step_deg": 2}))
    custom = KeySettings.load(tmp_path)
    assert custom.action("e") == "rotate_cw" and custom.action("r") is None and custom.rotation_step_deg == 2.0
    (tmp_path / "vascmesh-gui.json").write_text(json.dumps({"keys": {"fly": "f"}}))
    with pytest.raises(VascmeshError, match="unknown key action"):
        KeySettings.load(tmp_path)
    assert binding("Z", shift=True, ctrl=True) == "ctrl+shift+z"


def test_worker_runs_jobs_reports_errors_and_cancels():
    import time

    from vascmesh.gui.jobs import Worker

    worker = Worker()
    try:
        job = worker.submit("sleep", {"seconds": 0.1})
        bad = worker.submit("nonsense", {})
        events = []
        deadline = time.time() + 60
        while worker.running and time.time() < deadline:
            events += worker.poll()
            time.sleep(0.05)
        done = {e.job: e for e in events if e.kind in ("done", "error")}
        assert done[job].kind == "done" and done[job].result == {"slept": 0.1}
        assert done[bad].kind == "error" and "unknown job kind" in done[bad].message
        long = worker.submit("sleep", {"seconds": 30})
        assert worker.cancel() == [long] and worker.alive
    finally:
        worker.close()


def test_scene_picks_what_is_under_the_mouse(tree):
    from vascmesh.gui.scene import Scene

    scene = Scene((400, 300))
    scene.show_network(tree)
    scene.show_topology(tree)
    model = engine.fit(tree)
    scene.show_model(model)
    scene.set_visible("model_controls", True)
    scene.reset_camera()
    scene.render()
    topo = tree.topology()
    p = int(topo.branch(2)[8])
    x, y, _ = scene.world_to_display(tree.positions[p])[0]
    picked = scene.pick_data_point(x, y)
    assert picked is not None and np.linalg.norm(tree.positions[picked] - tree.positions[p]) < 2 * tree.radii[p]
    assert scene.pick_branch(x, y) == 2
    assert scene.pick_vessel(*scene.world_to_display(model.vessels[3].evaluate(0.5)[0, :3])[0, :2]) == 3
    k = model.vessels[4].control_points.shape[0] // 2
    assert scene.pick_control_point(*scene.world_to_display(model.vessels[4].control_points[k, :3])[0, :2]) == (4, k)
    assert scene.pick_data_point(1, 1) is None
    xyz = scene.display_to_world(x + 20, y, scene.world_to_display(tree.positions[p])[0, 2])
    assert np.allclose(scene.world_to_display(xyz)[0, :2], [x + 20, y], atol=1e-6)
    frame = scene.screenshot()
    assert frame.shape == (300, 400, 3) and np.mean(np.any(frame < 235, axis=2)) > 0.02


def test_remesh_parts_equal_the_cores_remesh(tree):
    from vascmesh import mesh

    params = engine.MeshParams(nodes=16, density=0.6)
    first = engine.mesh(engine.fit(tree), params)
    vessel = 2
    k = first.model.vessels[vessel].control_points.shape[0] // 2
    xyz = first.model.vessels[vessel].control_points[k, :3] + [0.0, 0.3, 0.0]
    edit_record = engine.move_control_point(first.model, vessel, k, xyz=xyz)
    second = engine.remesh(first, edit_record, params)
    core = mesh.remesh(first.mesh, edit_record)  # the core's rule, assembled
    assert second.parts is not None and not second.assembled
    reused = [v for v, p in second.parts.vessels.items() if p is first.parts.vessels[v]]
    assert reused and vessel not in reused  # untouched parts shared, the edited one rebuilt
    for v, part in second.parts.vessels.items():
        assert np.array_equal(part.points, core.parts.vessels[v].points)
    for a, b in zip(second.parts.furcations, core.parts.furcations):
        assert np.array_equal(a.points, b.points)
    assembled = second.mesh  # assembled on demand
    assert np.array_equal(assembled.points, core.points) and np.array_equal(assembled.hexahedra, core.hexahedra)
    assert second.quality()["cells"] == core.n_cells


def test_engine_mesh_with_extensions_and_deformation(tree, tmp_path):
    from vascmesh.export import write_mesh

    model = engine.fit(tree)
    plain = engine.mesh(model, engine.MeshParams(nodes=8, density=0.8))
    extended = engine.mesh(model, engine.MeshParams(nodes=8, density=0.8, extensions_radii=3.0))
    assert extended.model.options.get("flow_extensions_radii") == 3.0
    assert extended.quality()["cells"] > plain.quality()["cells"]
    wall = tmp_path / "wall.stl"
    write_mesh(plain.mesh, wall)
    deformed = engine.mesh(model, engine.MeshParams(nodes=8, density=0.8, deform_surface=str(wall), deform_max_mm=1.0))
    assert deformed.parts is None and deformed.mesh.n_cells == plain.mesh.n_cells  # drawn from the assembled mesh
    assert any(c["kind"] == "deformed" for c in deformed.corrections)
    assert not engine.can_remesh(deformed, deformed.params)
    assert engine.can_remesh(plain, plain.params) and not engine.can_remesh(plain, engine.MeshParams(nodes=16))
    written = engine.export("mesh_vtu", tmp_path / "m.vtu", mesh_result=plain)
    assert written[0].exists()
    with pytest.raises(VascmeshError, match="no mesh"):
        engine.export("mesh_msh", tmp_path / "m.msh")


def test_engine_rotates_the_model_as_a_refit_would_and_moves_the_parts(tree):
    params = engine.MeshParams(nodes=16, density=0.6)
    first = engine.mesh(engine.fit(tree), params)
    model = first.edit_model
    topo = tree.topology()
    branch = int(np.flatnonzero(topo.branch_parent >= 0)[0])
    rotated = edit.rotate_branch(tree, branch, angle_deg=12.0).network
    fast = engine.rotate_branch(model, rotated, branch, 12.0)
    assert fast.rigid is not None and fast.model.network is rotated
    refit = engine.fit(rotated)
    # the rotated model is the refit's: they differ by the rotation of the gap between the
    # pivot data point and the parent's spline end (a small fraction of a radius)
    for v in fast.model.vessels:
        t = np.linspace(0.0, 1.0, 33)
        gap = np.linalg.norm(v.evaluate(t)[:, :3] - refit.vessels[v.id].evaluate(t)[:, :3], axis=1).max()
        assert gap < 0.02 * float(v.evaluate(t)[:, 3].min()), (v.id, gap)
    from vascmesh import mesh

    second = engine.remesh(first, fast, params)
    core = mesh.remesh(first.mesh, fast)  # the core's rule, assembled
    for fid in fast.rigid.furcations:  # moved, not built
        assert second.parts.furcations[fid].seconds == 0.0
        assert np.abs(second.parts.furcations[fid].points - fast.rigid.apply(first.parts.furcations[fid].points)).max() < 1e-12
    assert np.array_equal(second.mesh.hexahedra, core.hexahedra) and np.array_equal(second.mesh.points, core.points)
    pivot = model.vessels[branch].upstream_furcation
    assert pivot not in fast.rigid.furcations and second.parts.furcations[pivot].seconds > 0.0  # built again
