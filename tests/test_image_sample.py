"""Image.sample: trilinear interpolation at world points, checked against exact answers
(trilinear interpolation reproduces a linear field exactly; voxel centres return the
voxel values) and against the real CTA with VMTK's centerline of the same aorta."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_file

from vascmesh import image as vimage
from vascmesh.errors import ImageError


def oblique_image(shape=(20, 17, 13), seed=0):
    """An image of the linear field f(x) = c . x + d (x in RAS mm) on an oblique,
    anisotropic grid, with the field's coefficients."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    affine = np.eye(4)
    affine[:3, :3] = q * np.array([0.6, 0.8, 1.7])
    affine[:3, 3] = [10.0, -20.0, 3.0]
    c, d = np.array([1.5, -2.0, 0.7]), 4.0
    world = np.indices(shape).reshape(3, -1).T @ affine[:3, :3].T + affine[:3, 3]
    data = (world @ c + d).reshape(shape)
    return vimage.Image(data, affine), c, d


def test_linear_field_is_reproduced_exactly():
    img, c, d = oblique_image()
    rng = np.random.default_rng(1)
    indices = rng.uniform(0, 1, size=(5000, 3)) * (np.array(img.shape) - 1)
    points = img.index_to_world(indices)
    np.testing.assert_allclose(img.sample(points), points @ c + d, atol=1e-9)
    # voxel centres give the stored values; the shape of the point array is kept
    grid = img.index_to_world(np.indices(img.shape).transpose(1, 2, 3, 0))
    np.testing.assert_allclose(img.sample(grid), img.data, atol=1e-9)


def test_outside_points_get_the_fill_value():
    img, c, d = oblique_image()
    upper = np.array(img.shape) - 1.0
    indices = np.array([[-0.01, 3, 3], [3, upper[1] + 0.01, 3], [-5, -5, -5],
                        [0, 0, 0], upper, [upper[0], 0, upper[2]], [2.5, 3.5, 4.5]])
    values = img.sample(img.index_to_world(indices))
    assert np.isnan(values[:3]).all()
    # the border voxel planes are inside, despite world -> index round-off
    points = img.index_to_world(indices[3:])
    np.testing.assert_allclose(values[3:], points @ c + d, atol=1e-9)
    filled = img.sample(img.index_to_world(indices), fill=-1.0)
    np.testing.assert_array_equal(filled[:3], -1.0)
    assert img.contains(img.index_to_world(indices)).tolist() == [False] * 3 + [True] * 4
    with pytest.raises(ImageError, match=r"shape \(\.\.\., 3\)"):
        img.sample(np.zeros((4, 2)))


def test_integer_image_is_interpolated_in_float():
    data = np.zeros((3, 3, 3), dtype=np.int16)
    data[1, 1, 1] = 1001
    img = vimage.Image(data, np.diag([2.0, 2.0, 2.0, 1.0]))
    # midway between voxel (1,1,1) and (2,1,1): weight 1/2
    assert img.sample([[3.0, 2.0, 2.0]])[0] == pytest.approx(500.5)


def read_vmtk_centerline(path):
    """Points, MaximumInscribedSphereRadius and the point ids of each polyline, with VTK."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    polydata = reader.GetOutput()
    points = vtk_to_numpy(polydata.GetPoints().GetData()).astype(float)
    radii = vtk_to_numpy(polydata.GetPointData().GetArray("MaximumInscribedSphereRadius")).astype(float)
    paths = []
    for cell in range(polydata.GetNumberOfCells()):
        ids = polydata.GetCell(cell).GetPointIds()
        paths.append(np.array([ids.GetId(k) for k in range(ids.GetNumberOfIds())]))
    return points, radii, paths


def test_centerline_points_lie_in_the_bright_lumen(shared_data):
    cta = vimage.load(data_file(shared_data, "images/vmtk/aorta.mha"))
    points, radii, paths = read_vmtk_centerline(data_file(shared_data, "centerlines/vmtk/aorta-centerline.vtp"))
    assert len(paths) == 2
    threshold = vimage.otsu_threshold(cta.data)
    values = cta.sample(points)
    assert np.isfinite(values).all()
    in_lumen = values > threshold
    assert in_lumen.mean() >= 0.95, f"only {in_lumen.mean():.1%} of the centerline points above Otsu"
    assert np.median(values[in_lumen]) > np.percentile(cta.data, 90)
    # the same test in the wrong (LPS) convention puts the centerline outside the image
    lps = points * np.array([-1.0, -1.0, 1.0])
    assert np.isnan(cta.sample(lps)).mean() > 0.9


def test_otsu_separates_two_known_classes():
    rng = np.random.default_rng(4)
    # overlapping classes: Otsu's optimum satisfies t = (mu0(t) + mu1(t)) / 2
    values = np.concatenate([rng.normal(100, 25, 30000), rng.normal(220, 25, 10000)])
    threshold = vimage.otsu_threshold(values)
    below, above = values[values <= threshold], values[values > threshold]
    bin_width = np.ptp(values) / 256
    assert abs(threshold - 0.5 * (below.mean() + above.mean())) < 2 * bin_width
    assert 140 < threshold < 180
    # separated classes: the middle of the empty gap, not its lower end
    values = np.concatenate([rng.normal(100, 5, 30000), rng.normal(300, 5, 10000)])
    gap = (values[values < 200].max(), values[values > 200].min())
    assert abs(vimage.otsu_threshold(values) - 0.5 * sum(gap)) < 2 * np.ptp(values) / 256
    assert vimage.otsu_threshold(np.full(10, 7.0)) == 7.0
    with pytest.raises(ImageError):
        vimage.otsu_threshold([np.nan])
