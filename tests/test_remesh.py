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
