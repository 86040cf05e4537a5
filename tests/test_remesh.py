"""Incremental remeshing (issue 11): a model edit rebuilds only the parts it touches, and the
result equals a full build of the edited model bit for bit, over random edit sequences."""

from __future__ import annotations

import numpy as np
import pytest

from vascmesh import pipeline
from vascmesh.mesh import build, remesh
from vascmesh.model import move_control_point, refit_vessel
from vascmesh.model.base import ModelEdit

OPTIONS = dict(nodes=16, density=0.5, counts=(2, 2))


def assert_same_mesh(a, b):
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.hexahedra, b.hexahedra)
    assert np.array_equal(a.cell_quality, b.cell_quality)
    assert np.array_equal(a.boundary_faces, b.boundary_faces) and a.patch_names == b.patch_names
    assert np.array_equal(a.cell_region, b.cell_region) and np.array_equal(a.cell_section, b.cell_section)


def random_edit(model, rng):
    """A control-point move (inside a vessel or at its end) or a smoothing change."""
    vessel = int(rng.integers(len(model.vessels)))
    v = model.vessels[vessel]
    if rng.random() < 0.5:
        K = v.control_points.shape[0]
        k = int(rng.integers(v.fixed_start, K))
        r = float(v.control_points[k, 3])
        xyz = v.control_points[k, :3] + rng.normal(0.0, 0.15 * r, 3)
        return move_control_point(model, vessel, k, xyz=xyz, r=r * float(rng.uniform(0.9, 1.1)))
    return refit_vessel(model, vessel, lambda_s=float(v.lambda_s * 10 ** rng.uniform(-1, 1)))


def tree(tmp_path):
    """An ideal tree of three bifurcations (7 vessels) far enough apart to be cut apart."""
    path = tmp_path / "tree.txt"
    path.write_text("0 20 1.2 21 0 -1\n1 16 1.0 17 35 0\n2 16 0.9 17 -35 0\n"
                    "3 12 0.8 13 30 1\n4 12 0.7 13 -30 1\n5 12 0.7 13 30 2\n6 12 0.6 13 -30 2\n")
    return path


@pytest.mark.parametrize("seed", [0, 1])
def test_remesh_equals_a_full_build_over_random_edit_sequences(tmp_path, seed):
    rng = np.random.default_rng(seed)
    model = pipeline.fit(pipeline.load(tree(tmp_path)))
    assert len(model.furcations) == 3 and len(model.vessels) == 7
    mesh = build(model, allow_invalid=True, **OPTIONS)
    rebuilt_parts = []
    for _ in range(4):
        edit = random_edit(model, rng)
        assert isinstance(edit, ModelEdit) and edit.model is not model
        new = remesh(mesh, edit)
        assert_same_mesh(new, build(edit.model, allow_invalid=True, **OPTIONS))
        # parts the edit did not touch are the same objects (not rebuilt)
        touched = set(edit.vessels) | {d for f in edit.furcations
                                        for d in (edit.model.furcations[f].parent, *edit.model.furcations[f].daughters)}
        for vid, part in mesh.parts.vessels.items():
            if vid not in touched:
                assert new.parts.vessels[vid] is part
        for fid, part in enumerate(mesh.parts.furcations):
            if fid not in edit.furcations:
                assert new.parts.furcations[fid] is part
        rebuilt_parts.append(len(edit.furcations) + len(touched))
        model, mesh = edit.model, new
    assert min(rebuilt_parts) < len(model.vessels) + len(model.furcations)  # some edits stayed local


def test_pipeline_remesh_keeps_the_corrections_and_the_mesh_of_the_edited_model(examples):
    model = pipeline.fit(pipeline.load(examples / "ideal_bifurcation.txt"))
    result = pipeline.mesh(model, **OPTIONS)
    v = result.model.vessels[0]
    k = v.control_points.shape[0] // 2
    edit = move_control_point(result.model, 0, k, xyz=v.control_points[k, :3] + [0.0, 0.3, 0.0])
    again = pipeline.remesh(result, edit)
    assert again.model is edit.model and again.corrections == result.corrections
    assert_same_mesh(again.mesh, build(edit.model, allow_invalid=True, **OPTIONS))
    assert again.mesh.points.shape == result.mesh.points.shape  # the same sections, moved
    assert not np.array_equal(again.mesh.points, result.mesh.points)


def test_remesh_needs_the_parts(examples):
    from vascmesh.errors import MeshError

    model = pipeline.fit(pipeline.load(examples / "ideal_bifurcation.txt"))
    mesh = build(model, keep_parts=False, **OPTIONS)
    with pytest.raises(MeshError, match="keep_parts"):
        remesh(mesh, refit_vessel(model, 0, lambda_s=1.0))


def deep_tree(tmp_path):
    """Four bifurcations, two of them downstream of vessel 1 (and one of those of vessel 3)."""
    path = tmp_path / "deep.txt"
    path.write_text("0 20 1.2 21 0 -1\n1 16 1.0 17 35 0\n2 16 0.9 17 -35 0\n"
                    "3 14 0.8 15 30 1\n4 12 0.7 13 -30 1\n5 12 0.7 13 30 2\n6 12 0.6 13 -30 2\n"
                    "7 10 0.6 11 30 3 90\n8 10 0.5 11 -30 3 90\n")
    return path


def test_rotation_moves_the_downstream_parts_and_equals_a_full_build(tmp_path):
    from vascmesh.errors import EditError
    from vascmesh.model.rotate import downstream_vessels, rotate_branch

    model = pipeline.fit(pipeline.load(deep_tree(tmp_path)))
    assert len(model.furcations) == 4 and all(f.degree == 2 for f in model.furcations)
    mesh = build(model, allow_invalid=True, **OPTIONS)
    subtree = downstream_vessels(model, 1)
    assert sorted(subtree) == [1, 3, 4, 7, 8]
    edit = rotate_branch(model, 1, 20.0)
    pivot = model.vessels[1].upstream_furcation
    below = sorted(f.id for f in model.furcations if f.parent in (1, 3))
    assert edit.rigid.furcations == tuple(below) and sorted(edit.furcations) == sorted([pivot, *below])
    # the model downstream is the old one rotated about the vessel's start
    for vid in (3, 4, 7, 8):
        t = np.linspace(0, 1, 9)
        np.testing.assert_allclose(edit.model.vessels[vid].evaluate(t)[:, :3],
                                   edit.rigid.apply(model.vessels[vid].evaluate(t)[:, :3]), atol=1e-12)
    for vid in (0, 2, 5, 6):  # upstream and beside: the same spline
        np.testing.assert_array_equal(edit.model.vessels[vid].control_points, model.vessels[vid].control_points)
    # the branch angle at the pivot opened by the rotation
    start = model.vessels[1].evaluate(0.0)[0, :3]
    before = model.vessels[1].evaluate(1.0)[0, :3] - start
    after = edit.model.vessels[1].evaluate(1.0)[0, :3] - start
    turned = np.degrees(np.arccos(before @ after / np.linalg.norm(before) / np.linalg.norm(after)))
    assert turned == pytest.approx(20.0, abs=1e-6)
    # only the pivot block is built again; the blocks and sweeps downstream are moved
    new = remesh(mesh, edit)
    for fid in below:
        assert new.parts.furcations[fid].seconds == 0.0
        np.testing.assert_allclose(new.parts.furcations[fid].points,
                                   edit.rigid.apply(mesh.parts.furcations[fid].points), atol=1e-12)
    assert new.parts.vessels[3].seconds == 0.0 and new.parts.vessels[1].seconds > 0.0
    for vid in (5, 6):  # beside the subtree, and not joining the pivot: the same objects
        assert new.parts.vessels[vid] is mesh.parts.vessels[vid]
    # ... and the mesh is a full build's, up to round-off (bifurcation blocks are built in
    # their own frame)
    full = build(edit.model, allow_invalid=True, **OPTIONS)
    assert np.array_equal(new.hexahedra, full.hexahedra)
    assert np.abs(new.points - full.points).max() < 1e-9
    assert np.abs(new.cell_quality - full.cell_quality).max() < 1e-9
    # rotating back gives the first mesh again
    back = remesh(new, rotate_branch(edit.model, 1, -20.0, axis=edit.rigid.axis))
    assert np.abs(back.points - mesh.points).max() < 1e-9
    with pytest.raises(EditError, match="no furcation"):
        rotate_branch(model, 0, 10.0)
