"""Deformation of a mesh wall onto a target surface: known answers on tubes."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv

from test_mesh_quality import o_grid_tube
from vascmesh.errors import MeshError, ReadError
from vascmesh.mesh.deform import deform_to_surface, ray_triangle_distances, wall_rays


def _cylinder(radius, resolution=360, center=(0.0, 0.0, 2.0), height=6.0):
    return pv.Cylinder(center=center, direction=(0, 0, 1), radius=radius, height=height,
                       resolution=resolution, capping=False).triangulate()


@pytest.fixture(scope="module")
def tube():
    return o_grid_tube(nodes=48, radius=1.0, length=4.0, sections=16, ring_layers=4)


def test_wall_rays_of_a_straight_tube_are_radial_from_the_axis(tube):
    wall_nodes, centres, rays, on_ring = wall_rays(tube)
    assert len(wall_nodes) == 48 * 17 and on_ring.all()
    assert np.abs(centres[:, :2]).max() < 1e-12  # the ring centroids are on the axis
    assert np.allclose(centres[:, 2], tube.points[wall_nodes, 2])
    radial = tube.points[wall_nodes, :2] / np.linalg.norm(tube.points[wall_nodes, :2], axis=1, keepdims=True)
    assert np.allclose(rays[:, :2], radial, atol=1e-12) and np.abs(rays[:, 2]).max() < 1e-12


def test_ray_triangle_distances_on_a_single_triangle():
    triangle = np.array([[[0.0, -1.0, -1.0], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]]])
    origins = np.array([[-0.5, 0, 0], [0.4, 0, 0], [-0.5, 0.9, 0.5], [-2.0, 0, 0]])
    directions = np.tile([1.0, 0.0, 0.0], (4, 1))
    t = ray_triangle_distances(origins, directions, triangle, max_distance_mm=1.0)
    assert t[0] == pytest.approx(0.5) and t[1] == pytest.approx(-0.4)
    assert np.isnan(t[2]) and np.isnan(t[3])  # outside the triangle; beyond max distance


@pytest.mark.parametrize("factor", [1.10, 0.92])
def test_tube_onto_a_wider_or_narrower_tube_reaches_the_target_radius(tube, factor):
    target = _cylinder(factor)
    deformed, report = deform_to_surface(tube, target, max_distance_mm=0.3)
    wall_nodes = np.unique(tube.patch_faces("wall"))
    radius = np.linalg.norm(deformed.points[wall_nodes, :2], axis=1)
    # the 360-gon target lies between factor*cos(pi/360) and factor: within 1 % of it
    assert np.abs(radius / factor - 1).max() < 0.01
    assert np.abs(deformed.points[wall_nodes, 2] - tube.points[wall_nodes, 2]).max() < 1e-12  # radial moves only
    assert report.n_moved == len(wall_nodes) and report.n_out_of_range == 0
    assert report.max_displacement_mm == pytest.approx(abs(factor - 1), abs=2e-4)
    assert report.quality.n_nonpositive == 0 and deformed.quality().n_nonpositive == 0
    assert report.quality.min > 0.6
    # interior nodes follow: the volume scales like the section area
    from vascmesh.mesh.quality import hexahedron_volumes

    ratio = hexahedron_volumes(deformed.points, deformed.hexahedra).sum() / \
        hexahedron_volumes(tube.points, tube.hexahedra).sum()
    assert ratio == pytest.approx(factor**2, rel=0.01)
    centre = np.flatnonzero(np.linalg.norm(tube.points[:, :2], axis=1) < 1e-12)
    assert np.abs(deformed.points[centre] - tube.points[centre]).max() < 1e-12  # the axis stays
    assert deformed.hexahedra is tube.hexahedra and deformed.patch_names == tube.patch_names


def test_target_beyond_max_distance_leaves_nodes_unmoved(tube):
    deformed, report = deform_to_surface(tube, _cylinder(1.10), max_distance_mm=0.05)
    assert np.array_equal(deformed.points, tube.points)
    assert report.n_moved == 0 and report.n_out_of_range == 48 * 17 and report.n_interior_moved == 0


def test_only_the_part_within_reach_moves(tube, tmp_path):
    # A target 10 % wider but only 1.1 mm long: sections outside it have nothing on their ray.
    path = tmp_path / "short_target.stl"
    _cylinder(1.10, center=(0, 0, 2.0), height=1.1).save(path)
    deformed, report = deform_to_surface(tube, path, max_distance_mm=0.3)
    wall_nodes = np.unique(tube.patch_faces("wall"))
    z = tube.points[wall_nodes, 2]
    radius = np.linalg.norm(deformed.points[wall_nodes, :2], axis=1)
    inside = np.abs(z - 2.0) < 0.55
    assert np.abs(radius[inside] / 1.1 - 1).max() < 0.01
    assert np.allclose(radius[~inside], 1.0)
    assert report.n_moved == inside.sum() == 48 * 5
    assert report.quality.n_nonpositive == 0


def test_bad_inputs(tube, tmp_path):
    with pytest.raises(ReadError, match="does not exist"):
        deform_to_surface(tube, tmp_path / "none.stl", 1.0)
    with pytest.raises(MeshError, match="must be positive"):
        deform_to_surface(tube, _cylinder(1.1), 0.0)
