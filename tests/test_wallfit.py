"""The wall fitted to the image: a synthetic tube of known radius (partial volume, blurred, noisy)
with an elliptic narrowing, meshed from a centerline whose radius is 30 % wrong; the VMTK aorta
CTA against its Otsu lumen boundary; the mesh CLI's --fit-wall-to."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage
from typer.testing import CliRunner

from conftest import data_file
from vascmesh import pipeline
from vascmesh.cli import app
from vascmesh.errors import ImageError
from vascmesh.image import Image, otsu_threshold
from vascmesh.image.wallfit import boundary_distance, fit_wall
from vascmesh.mesh.deform import wall_rays
from vascmesh.model.pathology import bump
from vascmesh.network import Network

R = 2.0  # true lumen radius, mm
VOXEL = 0.25
BLUR = 0.4  # Gaussian point-spread sigma, mm
NOISE = 0.05  # of a lumen / background contrast of 0.9


def semi_axes(x):
    """The true lumen: a circle of radius R, narrowed to an ellipse (minor axis 0.75 R along z)
    over 8 mm around x = 15."""
    return np.full_like(x, R), R * (1.0 - 0.25 * bump(x - 15.0, 8.0, "cosine"))


def true_distance(centres, rays):
    a, b = semi_axes(centres[:, 0])
    return 1.0 / np.sqrt((rays[:, 1] / a) ** 2 + (rays[:, 2] / b) ** 2)


@pytest.fixture(scope="module")
def tube_image() -> Image:
    x = np.arange(-4.0, 34.0 + 1e-9, VOXEL)
    y = np.arange(-6.0, 6.0 + 1e-9, VOXEL)
    occupancy = np.zeros((x.size, y.size, y.size))
    for dx in (-0.25, 0.25):  # partial volume: 8 sub-voxel samples
        for dy in (-0.25, 0.25):
            for dz in (-0.25, 0.25):
                X, Y, Z = np.meshgrid(x + dx * VOXEL, y + dy * VOXEL, y + dz * VOXEL, indexing="ij")
                a, b = semi_axes(X)
                occupancy += (Y / a) ** 2 + (Z / b) ** 2 <= 1.0
    occupancy /= 8.0
    rng = np.random.default_rng(7)
    data = 0.1 + 0.9 * ndimage.gaussian_filter(occupancy, BLUR / VOXEL) + rng.normal(0.0, NOISE, occupancy.shape)
    affine = np.diag([VOXEL, VOXEL, VOXEL, 1.0])
    affine[:3, 3] = [x[0], y[0], y[0]]
    return Image(data.astype(np.float32), affine)


def tube_mesh(radius_factor: float):
    n = 61
    net = Network(np.column_stack([np.linspace(0, 30, n), np.zeros(n), np.zeros(n)]), np.full(n, radius_factor * R),
                  np.column_stack([np.arange(n - 1), np.arange(1, n)]))
    return pipeline.mesh(pipeline.fit(net), nodes=32, density=0.5).mesh


@pytest.fixture(scope="module")
def wide_mesh():
    return tube_mesh(1.3)


def errors(mesh):
    """Per wall node |fitted - true| / true distance along its ray, and per ring the error of its
    mean radius (the section's radius)."""
    nodes, centres, rays, _ = wall_rays(mesh)
    d = np.einsum("ij,ij->i", mesh.points[nodes] - centres, rays)
    true = true_distance(centres, rays)
    _, ring = np.unique(np.round(centres, 6), axis=0, return_inverse=True)
    ring_error = np.abs(np.bincount(ring, d) / np.bincount(ring, true) - 1.0)
    return np.abs(d - true) / true, ring_error, (d - true) / true


@pytest.mark.parametrize("section", ["free", "ellipse"])
def test_radius_30_percent_too_large_is_corrected(tube_image, wide_mesh, section):
    before, _, _ = errors(wide_mesh)
    assert before.mean() > 0.25
    fitted, report = fit_wall(wide_mesh, tube_image, section=section)
    node, ring, _ = errors(fitted)
    print(f"{section}: wall node error mean {node.mean():.2%} p95 {np.percentile(node, 95):.2%} max {node.max():.2%}; "
          f"section radius error max {ring.max():.2%}")
    assert ring.max() <= 0.05
    assert np.percentile(node, 95) <= 0.05 and node.mean() <= 0.02
    assert node.max() <= (0.06 if section == "ellipse" else 0.08)
    assert fitted.quality().n_nonpositive == 0 and report.deformation["scaled_jacobian"]["n_nonpositive"] == 0
    (vessel,) = [r for r in report.regions if r["kind"] == "vessel"]
    assert vessel["valid_fraction"] > 0.95
    assert vessel["relative_change"] == pytest.approx(1 / 1.3 - 1, abs=0.03)
    # the narrowing is elliptic: at its middle the fitted section is 0.75 as high as wide
    nodes, centres, rays, _ = wall_rays(fitted)
    middle = np.abs(centres[:, 0] - 15.0) < 0.7
    d = np.einsum("ij,ij->i", fitted.points[nodes] - centres, rays)
    along_z = middle & (np.abs(rays[:, 2]) > 0.98)
    along_y = middle & (np.abs(rays[:, 1]) > 0.98)
    true = true_distance(centres, rays)
    print(f"narrowing: fitted height / width {d[along_z].mean() / d[along_y].mean():.3f}, true "
          f"{true[along_z].mean() / true[along_y].mean():.3f} (z {d[along_z].mean():.3f} vs {true[along_z].mean():.3f}, "
          f"y {d[along_y].mean():.3f} vs {true[along_y].mean():.3f} mm)")
    assert d[along_z].mean() / d[along_y].mean() == pytest.approx(true[along_z].mean() / true[along_y].mean(), abs=0.04)


def test_radius_30_percent_too_small_and_the_gradient_method(tube_image):
    narrow = tube_mesh(0.7)
    for method in ("half-maximum", "gradient"):
        fitted, _ = fit_wall(narrow, tube_image, method=method, section="ellipse")
        node, ring, _ = errors(fitted)
        print(f"0.7 R, {method}: node error mean {node.mean():.2%} p95 {np.percentile(node, 95):.2%}, "
              f"section max {ring.max():.2%}")
        assert ring.max() <= 0.05 and np.percentile(node, 95) <= 0.05


def test_curvature_correction_removes_the_blur_bias(tube_image, wide_mesh):
    """The half-maximum of a blurred convex lumen lies sigma^2 / (2 R) inside its wall (2.0 % here):
    without the correction the fit is biased inwards, with it the bias is under 0.5 %."""
    biased, _ = fit_wall(wide_mesh, tube_image, section="ellipse", curvature_correction=False)
    corrected, _ = fit_wall(wide_mesh, tube_image, section="ellipse")
    b = np.median(errors(biased)[2])
    c = np.median(errors(corrected)[2])
    print(f"median signed error: {b:+.2%} without, {c:+.2%} with the correction")
    assert b < -0.01 and abs(c) < 0.005


def test_bad_parameters(tube_image, wide_mesh):
    with pytest.raises(ImageError, match="section"):
        fit_wall(wide_mesh, tube_image, section="square")
    with pytest.raises(ImageError, match="method"):
        fit_wall(wide_mesh, tube_image, method="edge")
    elsewhere = np.eye(4)
    elsewhere[:3, 3] = 500.0  # an image that does not hold the mesh
    with pytest.raises(ImageError, match="no wall ray"):
        fit_wall(wide_mesh, Image(np.zeros((4, 4, 4), np.float32), elsewhere))


def test_mesh_cli_fit_wall_to(tube_image, tmp_path):
    import nibabel as nib

    nib.save(nib.Nifti1Image(np.asarray(tube_image.data), tube_image.affine), tmp_path / "tube.nii.gz")
    (tmp_path / "tube.txt").write_text(f"0 30 {1.3 * R} 61 0 -1\n")
    result = CliRunner().invoke(app, ["mesh", str(tmp_path / "tube.txt"), "-o", str(tmp_path / "m.vtu"),
                                      "--nodes", "24", "--density", "0.5", "--fit-wall-to",
                                      str(tmp_path / "tube.nii.gz"), "--wall-section", "ellipse", "--json"])
    assert result.exit_code == 0, result.output[-2000:]
    record = json.loads(result.stdout)
    (vessel,) = [r for r in record["wall_fit"]["regions"] if r["kind"] == "vessel"]
    assert vessel["relative_change"] == pytest.approx(1 / 1.3 - 1, abs=0.03)
    assert record["scaled_jacobian"]["n_nonpositive"] == 0


def _otsu_surface_distance(mesh, image, threshold):
    """Distance (mm) from each wall node to the Otsu iso-surface of the image (VTK flying
    edges, the component nearest the mesh), independent of the wall fit's rays."""
    import pyvista as pv

    nodes = np.unique(mesh.patch_faces("wall"))
    lo = np.floor(image.world_to_index(mesh.points.min(axis=0) - 10)).astype(int).clip(0)
    hi = np.ceil(image.world_to_index(mesh.points.max(axis=0) + 10)).astype(int) + 1
    sub = np.asarray(image.data[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], dtype=np.float32)
    grid = pv.ImageData(dimensions=sub.shape, origin=lo.astype(float))
    grid.point_data["v"] = sub.ravel(order="F")
    surface = grid.contour([threshold], scalars="v")
    surface.points = image.index_to_world(np.asarray(surface.points))
    surface = surface.connectivity("closest", closest_point=mesh.points[nodes].mean(axis=0))
    probe = pv.PolyData(mesh.points[nodes])
    return np.abs(np.asarray(probe.compute_implicit_distance(surface)["implicit_distance"]))


@pytest.mark.slow
def test_aorta_cta_wall_closer_to_the_otsu_boundary(shared_data):
    network = pipeline.load(data_file(shared_data, "centerlines/vmtk/aorta-centerline.vtp"))
    image_path = data_file(shared_data, "images/vmtk/aorta_cta_from_vmtk.nii.gz")
    from vascmesh.image import load

    cta = load(image_path)
    mesh = pipeline.mesh(pipeline.fit(network), nodes=32, density=0.5).mesh
    fitted, report = fit_wall(mesh, cta)
    assert fitted.quality().n_nonpositive == 0
    # Otsu's threshold of the voxels within two radii of the centerline: lumen against its surroundings
    from scipy.spatial import cKDTree

    reach = 2.0 * float(network.radii.max())
    lo = np.floor(cta.world_to_index(network.positions.min(axis=0) - reach)).astype(int).clip(0)
    hi = np.ceil(cta.world_to_index(network.positions.max(axis=0) + reach)).astype(int) + 1
    box = np.asarray(cta.data)[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    ijk = np.indices(box.shape).reshape(3, -1).T + lo
    d, k = cKDTree(network.positions).query(cta.index_to_world(ijk), distance_upper_bound=reach)
    near = np.isfinite(d)
    near[near] = d[near] <= 2.0 * network.radii[k[near]]
    threshold = otsu_threshold(box.ravel()[near])
    rays_before = np.abs(boundary_distance(mesh, cta, threshold))
    rays_after = np.abs(boundary_distance(fitted, cta, threshold))
    surface_before = _otsu_surface_distance(mesh, cta, threshold)
    surface_after = _otsu_surface_distance(fitted, cta, threshold)
    print(f"aorta CTA, Otsu threshold {threshold:.1f}: wall to the Otsu boundary along the rays, mean "
          f"{np.nanmean(rays_before):.3f} -> {np.nanmean(rays_after):.3f} mm (median {np.nanmedian(rays_before):.3f} "
          f"-> {np.nanmedian(rays_after):.3f}); to the Otsu iso-surface, mean {surface_before.mean():.3f} -> "
          f"{surface_after.mean():.3f} mm (median {np.median(surface_before):.3f} -> {np.median(surface_after):.3f}); "
          f"per vessel: {[(r['kind'], r['id'], round(r['relative_change'], 3)) for r in report.regions]}")
    assert np.nanmean(rays_after) < 0.6 * np.nanmean(rays_before)
    assert surface_after.mean() < 0.7 * surface_before.mean()
    assert np.median(surface_after) < np.median(surface_before)
