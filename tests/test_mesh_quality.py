"""Scaled Jacobian (Verdict definition) cross-checked against VTK's vtkMeshQuality, and the report.

Also home of ``o_grid_tube``, the hand-made O-grid tube of ``_tubes`` (exact geometry) with
the argument names the export, deformation and CLI tests use.
"""

from __future__ import annotations

import numpy as np
import pytest

from _tubes import tube_mesh
from vascmesh.errors import MeshError
from vascmesh.mesh.hexmesh import HexMesh
from vascmesh.mesh.quality import (VERDICT_DBL_MAX, hexahedron_volumes, report,
                                   scaled_jacobian)

UNIT_CUBE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                      [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)


def o_grid_tube(nodes: int = 16, radius: float = 1.0, length: float = 4.0, sections: int = 8,
                ring_layers: int = 3) -> HexMesh:
    """A straight O-grid tube along +z (:func:`_tubes.tube_mesh`), patches wall / inlet_0 / outlet_0."""
    return tube_mesh(radius_mm=radius, length_mm=length, n_circ=nodes, n_rings=ring_layers, n_axial=sections)


def vtk_quality(points, hexahedra, measure="ScaledJacobian"):
    """Per-cell hex quality by VTK's vtkMeshQuality (independent implementation)."""
    import vtk
    from vtk.util import numpy_support as ns

    grid = vtk.vtkUnstructuredGrid()
    vpoints = vtk.vtkPoints()
    vpoints.SetData(ns.numpy_to_vtk(np.ascontiguousarray(points, dtype=float), deep=True))
    grid.SetPoints(vpoints)
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 8 * len(hexahedra) + 1, 8)
    cells.SetData(ns.numpy_to_vtk(offsets, deep=True, array_type=vtk.VTK_ID_TYPE),
                  ns.numpy_to_vtk(np.ascontiguousarray(hexahedra).ravel(), deep=True,
                                  array_type=vtk.VTK_ID_TYPE))
    grid.SetCells(vtk.VTK_HEXAHEDRON, cells)
    quality = vtk.vtkMeshQuality()
    quality.SetInputData(grid)
    getattr(quality, f"SetHexQualityMeasureTo{measure}")()
    quality.Update()
    return ns.vtk_to_numpy(quality.GetOutput().GetCellData().GetArray("Quality")).copy()


def test_unit_cube_is_one_and_mirrored_cube_is_minus_one():
    assert scaled_jacobian(UNIT_CUBE, np.arange(8)[None]) == pytest.approx([1.0], abs=1e-15)
    mirrored = UNIT_CUBE * [1, 1, -1]
    assert scaled_jacobian(mirrored, np.arange(8)[None]) == pytest.approx([-1.0], abs=1e-15)


def test_parallelepiped_matches_analytic_angle():
    # A cube sheared by angle a in x-z: every corner frame has normalised triple product cos(a).
    a = np.deg2rad(35.0)
    sheared = UNIT_CUBE.copy()
    sheared[:, 0] += np.tan(a) * sheared[:, 2]
    assert scaled_jacobian(sheared, np.arange(8)[None])[0] == pytest.approx(np.cos(a), abs=1e-12)


@pytest.mark.parametrize("noise", [0.05, 0.2, 0.45])
def test_matches_vtk_mesh_quality_on_distorted_and_inverted_cells(noise):
    rng = np.random.default_rng(int(noise * 1000))
    n = 3000
    corners = UNIT_CUBE[None] * rng.uniform(0.2, 3.0, size=(n, 1, 3)) + rng.normal(scale=noise, size=(n, 8, 3))
    points = corners.reshape(-1, 3) + rng.uniform(-100, 100, size=(n, 1, 3)).repeat(8, 1).reshape(-1, 3)
    hexahedra = rng.permutation(n * 8).reshape(n, 8)  # shuffled node storage, same cells
    points_shuffled = np.empty_like(points)
    points_shuffled[hexahedra.ravel()] = points
    ours = scaled_jacobian(points_shuffled, hexahedra, chunk=700)  # several chunks
    theirs = vtk_quality(points_shuffled, hexahedra)
    assert np.abs(ours - theirs).max() < 1e-9
    if noise >= 0.2:
        assert (ours <= 0).sum() > 10  # the test really covers inverted cells


def test_collapsed_cell_is_invalid_by_default_and_verdict_value_on_request():
    collapsed = UNIT_CUBE.copy()
    collapsed[1] = collapsed[0]
    assert scaled_jacobian(collapsed, np.arange(8)[None])[0] == 0.0
    verdict = scaled_jacobian(collapsed, np.arange(8)[None], degenerate_value=VERDICT_DBL_MAX)
    assert verdict[0] == vtk_quality(collapsed, np.arange(8)[None])[0] == VERDICT_DBL_MAX


def test_bad_connectivity_raises_mesh_error():
    with pytest.raises(MeshError, match="hexahedron 0 references node"):
        scaled_jacobian(UNIT_CUBE, np.array([[0, 1, 2, 3, 4, 5, 6, 8]]))
    with pytest.raises(MeshError, match=r"\(H, 8\)"):
        scaled_jacobian(UNIT_CUBE, np.arange(6)[None])


def test_volumes_match_vtk_and_tube_volume_is_polygon_area_times_length():
    rng = np.random.default_rng(3)
    corners = UNIT_CUBE[None] + rng.normal(scale=0.15, size=(500, 8, 3))
    hexahedra = np.arange(4000).reshape(500, 8)
    ours = hexahedron_volumes(corners.reshape(-1, 3), hexahedra)
    assert np.abs(ours - vtk_quality(corners.reshape(-1, 3), hexahedra, "Volume")).max() < 1e-12
    tube = o_grid_tube(nodes=24, radius=1.5, length=3.0)
    polygon_area = 24 / 2 * 1.5**2 * np.sin(2 * np.pi / 24)
    assert hexahedron_volumes(tube.points, tube.hexahedra).sum() == pytest.approx(polygon_area * 3.0, rel=1e-12)


def test_o_grid_tube_is_valid_and_report_groups_invalid_cells_by_region_and_section():
    tube = o_grid_tube()
    good = tube.quality()
    assert good.n_nonpositive == 0 and good.valid
    assert 0.3 < good.min <= good.mean <= 1.0
    assert good.histogram[0].sum() == tube.n_cells
    assert good.invalid_by_region == {}

    # Two regions; invert cells of the second by swapping bottom and top quads.
    n_per_section = tube.n_cells // 8
    tube.cell_region = np.where(tube.cell_section >= 4, 1, 0)
    tube.regions = [("vessel", 0), ("furcation", 7)]
    bad_cells = np.array([5 * n_per_section + 2, 6 * n_per_section + 9, 6 * n_per_section + 10])
    tube.hexahedra[bad_cells] = tube.hexahedra[bad_cells][:, [4, 5, 6, 7, 0, 1, 2, 3]]
    bad = report(tube)
    assert bad.n_nonpositive == 3 and not bad.valid
    assert list(bad.invalid_by_region) == [("furcation", 7)]
    assert bad.invalid_by_region[("furcation", 7)].tolist() == bad_cells.tolist()
    assert bad.invalid_sections[("furcation", 7)].tolist() == [5, 6]
    assert bad.invalid_regions == [{"kind": "furcation", "id": 7, "cells": 3, "sections": [5, 6]}]
    assert bad.histogram[0][:10].sum() == 3  # the three cells fall in the negative bins
    assert "furcation 7: 3 cells" in bad.describe_invalid()


@pytest.mark.openfoam
@pytest.mark.parametrize("seed, amplitude", [(0, 0.02), (2, 0.06), (4, 0.05), (7, 0.09)])
def test_solver_quality_counts_what_checkmesh_counts(tmp_path, seed, amplitude):
    """The mesher's own checkMesh checks (solver_quality) on a tube whose inner nodes are
    shaken until faces warp and cells fold: max skewness and non-orthogonality to 1e-6
    relative, face pyramid and face tet errors exactly as checkMesh -allGeometry counts them
    (seed 2 has 67 face tet errors and no pyramid error, seed 7 212 and 12)."""
    import re

    from _openfoam import require_openfoam
    from vascmesh.export.openfoam import write_case
    from vascmesh.mesh.solver_quality import solver_quality

    run = require_openfoam()
    mesh = tube_mesh(n_axial=10)
    pts = mesh.points.copy()
    inner = (np.hypot(pts[:, 0], pts[:, 1]) < 1.0) & (pts[:, 2] > 0.5) & (pts[:, 2] < 19.5)
    pts[inner] += amplitude * np.random.default_rng(seed).standard_normal((int(inner.sum()), 3))
    mesh.points = pts
    ours = solver_quality(pts, mesh.hexahedra)
    write_case(mesh, tmp_path / "case")
    log = run("checkMesh", tmp_path / "case", "-allGeometry", "-allTopology", timeout=300).stdout

    def count(pattern):
        m = re.search(pattern, log)
        return int(m.group(1)) if m else 0

    assert ours.tet_errors == count(r"Error in face tets: (\d+)")
    assert ours.pyramid_errors == count(r"Error in face pyramids: (\d+) faces")
    skew = float(re.search(r"Max skewness = ([\d.e+-]+)", log).group(1))
    non_orth = float(re.search(r"Mesh non-orthogonality Max: ([\d.e+-]+)", log).group(1))
    assert ours.max_skewness == pytest.approx(skew, rel=1e-6)
    assert ours.max_non_orthogonality_deg == pytest.approx(non_orth, rel=1e-6)
    if seed == 2:
        assert ours.tet_errors == 67 and ours.pyramid_errors == 0


def test_solver_quality_reuses_paired_faces_and_can_skip_the_tets():
    """The faces paired once (hex_faces) serve while the nodes move: the same figures as a
    fresh call; without the face tets only their count is left out."""
    from vascmesh.mesh.solver_quality import hex_faces, solver_quality

    mesh = tube_mesh(n_axial=10)
    faces = hex_faces(mesh.hexahedra)
    n_cells = mesh.hexahedra.shape[0]
    # a closed set of hexahedra: every cell's 6 faces, each internal one paired once
    assert faces.quads.shape == (6 * n_cells, 4)
    assert 2 * faces.first.size + int(faces.boundary.sum()) == 6 * n_cells
    pts = mesh.points.copy()
    inner = (np.hypot(pts[:, 0], pts[:, 1]) < 1.0) & (pts[:, 2] > 0.5) & (pts[:, 2] < 19.5)
    pts[inner] += 0.06 * np.random.default_rng(2).standard_normal((int(inner.sum()), 3))
    fresh = solver_quality(pts, mesh.hexahedra)
    assert fresh.tet_errors > 0  # the shaken tube of the checkMesh comparison (67 there)
    assert solver_quality(pts, mesh.hexahedra, faces=faces) == fresh
    quick = solver_quality(pts, mesh.hexahedra, faces=faces, tets=False)
    assert quick.tet_errors == 0 and quick.max_skewness == fresh.max_skewness
    assert quick.pyramid_errors == fresh.pyramid_errors


def test_hex_faces_pairs_the_same_faces_on_both_key_paths():
    """Under 46 340 nodes a face's sorted nodes are packed into one int64 key; above, the
    four are lexsorted: the same pairing either way (the same mesh, its ids shifted past
    the limit)."""
    from vascmesh.mesh.solver_quality import _ONE_KEY_NODES, hex_faces

    hexes = tube_mesh(n_axial=10).hexahedra
    packed, sorted4 = hex_faces(hexes), hex_faces(hexes + _ONE_KEY_NODES)
    assert np.array_equal(packed.first, sorted4.first) and np.array_equal(packed.second, sorted4.second)
    assert np.array_equal(packed.boundary, sorted4.boundary)
    # every internal face pairs two different cells with the same four nodes
    assert np.array_equal(np.sort(packed.quads[packed.first], axis=1), np.sort(packed.quads[packed.second], axis=1))
    assert np.all(packed.first // 6 != packed.second // 6) and packed.first.size > 0
