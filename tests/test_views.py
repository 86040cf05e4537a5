"""vascmesh.views: the pyvista conversions of networks, models, meshes and image slices,
checked against the objects they come from and against VTK's own filters."""

from __future__ import annotations

import numpy as np
import pytest

import vascmesh
from vascmesh import mesh, model, views

pv = pytest.importorskip("pyvista")


@pytest.fixture(scope="module")
def bifurcation(examples):
    net = vascmesh.read(examples / "ideal_bifurcation.txt")
    fitted = model.fit(net)
    return net, fitted, mesh.build(fitted, nodes=16, density=0.5)


def test_network_layers_keep_ids(bifurcation):
    net, _, _ = bifurcation
    points = views.network_points(net)
    assert points.n_points == net.n_points and points.n_cells == net.n_points  # one vertex each
    assert np.allclose(points.point_data["radius"], net.radii)
    lines = views.network_lines(net)
    assert lines.n_cells == net.n_edges and lines.n_lines == net.n_edges
    assert np.array_equal(lines.lines.reshape(-1, 3)[:, 1:], net.edges)
    keys = views.topology_key_points(net)
    topo = net.topology()
    kinds = dict(zip(keys.point_data["point"].tolist(), keys.point_data["kind"].tolist()))
    assert kinds == {int(topo.inlets[0]): 0, **{int(o): 1 for o in topo.outlets}, int(topo.furcations[0]): 2}
    branches = views.topology_branches(net)
    assert branches.n_cells == topo.n_branches
    for b in range(topo.n_branches):
        cell = branches.get_cell(b)
        assert np.array_equal(branches.point_data["point"][cell.point_ids], topo.branch(b))
    angles = views.topology_angles(net)
    assert sorted(round(a["angle_deg"], 6) for a in angles) == [35.0, 35.0]  # the file's angles


def test_model_layers_follow_the_splines(bifurcation):
    _, fitted, _ = bifurcation
    curves = views.model_curves(fitted)
    offsets = curves.field_data["offsets"]
    assert curves.n_cells == len(fitted.vessels)
    for v in fitted.vessels:
        pts = np.asarray(curves.points)[offsets[v.id]:offsets[v.id + 1]]
        assert np.allclose(pts[[0, -1]], v.evaluate([0.0, 1.0])[:, :3])
    controls = views.control_points(fitted)
    assert controls.n_points == sum(v.control_points.shape[0] for v in fitted.vessels)
    assert controls.point_data["pinned"].sum() == sum(v.fixed_start for v in fitted.vessels)
    polygons = views.control_polygons(fitted)
    assert polygons.n_cells == len(fitted.vessels)
    keys = views.model_key_points(fitted)
    assert sorted(keys.point_data["kind"].tolist()) == [0, 1, 1, 2]  # inlet, two outlets, one furcation
    everything = views.model_polydata(fitted)
    assert set(np.unique(everything.cell_data["kind"])) <= set(range(len(views.MODEL_KINDS)))
    sections = views.model_sections(fitted)
    assert sections.n_cells == sum(1 + len(f.outlets) + len(f.apical_sections) for f in fitted.furcations)
    labels = views.model_angles(fitted)
    assert len(labels) == len(fitted.furcations) and labels[0]["label"].endswith("deg")


def test_mesh_surface_matches_the_boundary_and_vtk(bifurcation):
    _, _, hexmesh = bifurcation
    owners = views.boundary_face_cells(hexmesh)
    assert (owners >= 0).all()
    faces = np.asarray(hexmesh.boundary_faces)
    cell_nodes = np.asarray(hexmesh.hexahedra)[owners]
    assert all(set(f) <= set(c) for f, c in zip(faces.tolist(), cell_nodes.tolist()))  # each face on its cell
    # outward: the owner's centre lies behind each face
    points = hexmesh.points
    centre = points[cell_nodes].mean(axis=1)
    quad = points[faces]
    normal = np.cross(quad[:, 2] - quad[:, 0], quad[:, 3] - quad[:, 1])
    assert (np.einsum("ij,ij->i", normal, quad.mean(axis=1) - centre) > 0).all()
    surface = views.mesh_surface(hexmesh)
    assert surface.n_cells == len(faces)
    # VTK's own boundary extraction of the volume grid finds the same number of faces
    grid = views.hex_grid(hexmesh)
    assert grid.n_cells == hexmesh.n_cells
    assert grid.extract_surface(algorithm="dataset_surface").n_cells == surface.n_cells
    assert np.array_equal(surface.cell_data["region"], np.asarray(hexmesh.cell_region)[owners])
    wall = views.mesh_surface(hexmesh, caps=False)
    assert wall.n_cells == hexmesh.patch_face_counts()["wall"]


def test_quality_flags_mark_whole_sections_and_furcations(bifurcation):
    _, _, hexmesh = bifurcation
    sj = hexmesh.scaled_jacobian().copy()
    assert not views.quality_flags(hexmesh, sj).any()
    region = np.asarray(hexmesh.cell_region)
    section = np.asarray(hexmesh.cell_section)
    kinds = [kind for kind, _ in hexmesh.regions]
    vessel_region = kinds.index("vessel")
    furcation_region = kinds.index("furcation")
    in_vessel = np.flatnonzero(region == vessel_region)
    bad_vessel_cell = in_vessel[len(in_vessel) // 2]
    bad_furcation_cell = np.flatnonzero(region == furcation_region)[0]
    sj[[bad_vessel_cell, bad_furcation_cell]] = -0.5
    flags = views.quality_flags(hexmesh, sj).astype(bool)
    same_section = (region == vessel_region) & (section == section[bad_vessel_cell])
    assert np.array_equal(flags, same_section | (region == furcation_region))


def test_parts_and_plane_cells(bifurcation):
    _, _, hexmesh = bifurcation
    part = views.mesh_part(hexmesh, vessels=[0])
    assert part.n_cells == int(np.sum(np.asarray(hexmesh.cell_region) == hexmesh.regions.index(("vessel", 0))))
    cut = views.plane_cells(hexmesh, [10.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    xs = hexmesh.points[np.asarray(hexmesh.hexahedra)[cut]][..., 0]
    assert cut.size and (xs.min(axis=1) <= 10).all() and (xs.max(axis=1) >= 10).all()
    grid = views.cells_grid(hexmesh, cut)
    assert grid.n_cells == cut.size
    centres = views.region_centres(hexmesh)
    assert centres.shape == (len(hexmesh.regions), 3)


def test_image_slice_plane_and_orientation_letters():
    from vascmesh.image import Image, slice as cut

    data = np.zeros((20, 20, 20))
    data[10:, :, :] = 100.0
    img = Image(data, np.diag([1.0, 1.0, 1.0, 1.0]))
    section = cut(img, [10, 10, 10], [0, 0, 1], size_mm=10)
    plane, rgba = views.image_slice_plane(section, (0.0, 100.0))
    assert plane.n_cells == 1 and np.allclose(plane.points, section.corners_mm)
    assert rgba.shape == section.data.shape + (4,) and rgba[..., 3].min() == 255
    assert rgba[..., 0].min() == 0 and rgba[..., 0].max() == 255  # tissue black, the bright half white
    letters = views.orientation_labels(section.u_axis, section.v_axis)
    assert {letters["left"], letters["right"]} == {"R", "L"} and {letters["top"], letters["bottom"]} == {"A", "P"}
    assert views.orientation_labels([0.8, 0.6, 0], [0, 0, 1])["right"] == "RA"


def test_parts_surface_is_the_assembled_surface(bifurcation):
    _, _, hexmesh = bifurcation
    assembled = views.mesh_surface(hexmesh)
    cache = {}
    from_parts = views.parts_surface(hexmesh.parts, cache)
    assert from_parts.n_cells == assembled.n_cells
    order_a = np.lexsort(np.round(assembled.cell_centers().points, 6).T)
    order_p = np.lexsort(np.round(from_parts.cell_centers().points, 6).T)
    assert np.allclose(assembled.cell_centers().points[order_a], from_parts.cell_centers().points[order_p])
    normals = [s.compute_normals(cell_normals=True, point_normals=False, auto_orient_normals=False,
                                 consistent_normals=False, split_vertices=False).cell_data["Normals"]
               for s in (assembled, from_parts)]
    assert np.allclose(normals[0][order_a], normals[1][order_p], atol=1e-9)  # outward alike
    for name in ("scaled_jacobian", "quality_flag", "region_kind", "region_id"):
        assert np.array_equal(np.asarray(assembled.cell_data[name])[order_a],
                              np.asarray(from_parts.cell_data[name])[order_p]), name
    again = views.parts_surface(hexmesh.parts, cache)  # every piece from the cache
    assert again.n_cells == from_parts.n_cells and len(cache) == len(hexmesh.parts.furcations) + len(
        hexmesh.parts.vessels)
    quality = views.parts_quality(hexmesh.parts)
    assert quality["cells"] == hexmesh.n_cells and quality["min"] == pytest.approx(hexmesh.scaled_jacobian().min())
