"""Oblique slices: exact geometry on generated images, the lumen disc on the real CTA,
and the PNG writer."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_file
from scipy import ndimage
from test_image_sample import oblique_image, read_vmtk_centerline

from vascmesh import image as vimage
from vascmesh.errors import ImageError, WriteError


def test_slice_of_a_linear_field_and_its_frame():
    img, c, d = oblique_image(shape=(40, 40, 30))
    normal = np.array([0.3, -0.5, 0.8])
    section = vimage.slice(img, img.center_mm, normal, size_mm=8.0, spacing_mm=0.1)
    assert section.shape == (80, 80)
    n = normal / np.linalg.norm(normal)
    np.testing.assert_allclose(section.normal, n)
    frame = np.stack([section.u_axis, section.v_axis, section.normal])
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.cross(section.u_axis, section.v_axis), section.normal, atol=1e-12)
    # every pixel = the field at its world position (exact for trilinear on a linear field)
    points = section.points_mm
    np.testing.assert_allclose(section.data, points @ c + d, atol=1e-9)
    np.testing.assert_allclose((points - img.center_mm) @ n, 0.0, atol=1e-12)
    # row 0 is the top (+v), column 0 the left (-u)
    assert (points[0, 0] - points[-1, 0]) @ section.v_axis == pytest.approx(7.9)
    assert (points[0, -1] - points[0, 0]) @ section.u_axis == pytest.approx(7.9)
    # corners: outer pixel edges, counter-clockwise from bottom-left, 8 mm square
    corners = section.corners_mm
    sides = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    np.testing.assert_allclose(sides, 8.0)
    np.testing.assert_allclose(corners.mean(axis=0), img.center_mm, atol=1e-12)
    np.testing.assert_allclose(corners[0] + 0.05 * (section.u_axis + section.v_axis), points[-1, 0], atol=1e-12)
    turn = np.cross(corners[1] - corners[0], corners[2] - corners[1])
    assert turn @ section.normal > 0
    rows, cols, height = section.world_to_pixel(points[5, 7])
    assert (rows, cols, height) == pytest.approx((5, 7, 0))


def test_default_up_and_explicit_up():
    img, _, _ = oblique_image()
    coronal = vimage.slice(img, img.center_mm, [0, 1, 0], size_mm=2)
    np.testing.assert_allclose(coronal.v_axis, [0, 0, 1])  # superior up
    axial = vimage.slice(img, img.center_mm, [0.1, 0.0, 1.0], size_mm=2)
    assert axial.v_axis @ np.array([0, 1, 0]) == pytest.approx(1.0)  # anterior up near axial
    tilted = vimage.slice(img, img.center_mm, [1, 0, 0], size_mm=2, up=[0, 1, 1])
    np.testing.assert_allclose(tilted.v_axis, np.array([0, 1, 1]) / np.sqrt(2))
    with pytest.raises(ImageError, match="parallel"):
        vimage.slice(img, img.center_mm, [0, 0, 2], up=[0, 0, -1])
    with pytest.raises(ImageError, match="non-zero"):
        vimage.slice(img, img.center_mm, [0, 0, 0])
    with pytest.raises(ImageError, match="spacing"):
        vimage.slice(img, img.center_mm, [0, 0, 1], spacing_mm=0)


def test_default_spacing_and_outside_fill():
    img, _, _ = oblique_image()
    section = vimage.slice(img, img.center_mm, [0, 0, 1])
    assert section.spacing_mm == pytest.approx(0.6) and section.shape == (67, 67)
    # 40 mm is wider than this small image: the rim is NaN, the centre is not
    assert np.isnan(section.data[0, 0]) and np.isfinite(section.data[33, 33])
    far = vimage.slice(img, img.center_mm + 1000, [0, 0, 1], size_mm=5)
    assert np.isnan(far.data).all() and np.isnan(far.value_range()).all()


def test_tube_cross_section_is_a_disc_of_the_right_area():
    """A bright cylinder of radius 3 mm along an oblique axis; the slice along the axis
    shows a disc of area pi r^2 centred at the axis point."""
    radius = 3.0
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    affine = np.diag([0.5, 0.5, 0.7, 1.0])
    shape = (60, 60, 50)
    world = np.indices(shape).reshape(3, -1).T * np.diag(affine)[:3]
    centre = world.mean(axis=0)
    offset = world - centre
    distance = np.linalg.norm(offset - np.outer(offset @ axis, axis), axis=1)
    data = np.where(distance < radius, 1000.0, 0.0).reshape(shape)
    img = vimage.Image(data, affine)
    section = vimage.slice(img, centre, axis, size_mm=16, spacing_mm=0.05)
    disc = section.data > 500
    area_mm2 = disc.sum() * section.spacing_mm ** 2
    assert area_mm2 == pytest.approx(np.pi * radius ** 2, rel=0.05)
    centroid = section.pixel_to_world(*np.argwhere(disc).mean(axis=0))
    assert np.linalg.norm(centroid - centre) < 0.1


def disc_centroid_offset_mm(cta, threshold, point, tangent):
    """Distance from the slice centre to the centroid of the bright region containing it
    (inf when the centre itself is not bright)."""
    section = vimage.slice(cta, point, tangent, size_mm=40)
    bright = np.nan_to_num(section.data, nan=-np.inf) > threshold
    labels, _ = ndimage.label(bright)
    centre = (section.shape[0] // 2, section.shape[1] // 2)
    label = labels[centre]
    if label == 0:
        return np.inf
    centroid = section.pixel_to_world(*np.argwhere(labels == label).mean(axis=0))
    return float(np.linalg.norm(centroid - point))


def chord_tangents(path_points, half_length_mm):
    """Tangent at each point: the chord between the points 1 mm of arc before and after
    (robust to the repeated and nearly repeated points VMTK polylines contain)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path_points, axis=0), axis=1))])
    ahead = np.clip(arc + half_length_mm, 0, arc[-1])
    behind = np.clip(arc - half_length_mm, 0, arc[-1])
    at = lambda s: np.stack([np.interp(s, arc, path_points[:, a]) for a in range(3)], axis=1)  # noqa: E731
    return at(ahead) - at(behind)


def test_lumen_is_a_centred_disc_along_both_centerline_paths(shared_data):
    cta = vimage.load(data_file(shared_data, "images/vmtk/aorta.mha"))
    points, radii, paths = read_vmtk_centerline(data_file(shared_data, "centerlines/vmtk/aorta-centerline.vtp"))
    threshold = vimage.otsu_threshold(cta.data)
    assert len(paths) == 2
    for ids in paths:
        path_points = points[ids]
        tangents = chord_tangents(path_points, half_length_mm=1.0)
        chosen = np.unique(np.linspace(0, len(ids) - 1, 50).round().astype(int))
        assert chosen.size == 50
        offsets = np.array([disc_centroid_offset_mm(cta, threshold, path_points[k], tangents[k]) for k in chosen])
        good = offsets <= 0.5 * radii[ids][chosen]
        assert good.mean() >= 0.8, f"{good.mean():.0%} centred discs; offsets/r = {offsets / radii[ids][chosen]}"


def test_png_writer_windows_and_atomicity(tmp_path):
    from PIL import Image as PILImage

    img, c, d = oblique_image()
    section = vimage.slice(img, img.center_mm, [0, 0, 1], size_mm=30, spacing_mm=0.5)
    path = tmp_path / "slice.png"
    low, high = vimage.write_png(section, path, window=(-10.0, 30.0))
    assert (low, high) == (-10.0, 30.0)
    picture = np.asarray(PILImage.open(path))
    assert picture.shape == section.shape and picture.dtype == np.uint8
    expected = np.clip(np.rint((np.nan_to_num(section.data, nan=-10.0) + 10.0) * 255 / 40), 0, 255)
    np.testing.assert_array_equal(picture, expected)
    assert vimage.window_bounds("cta") == (-100.0, 700.0)
    auto = vimage.window_bounds("auto", section.data)
    finite = section.data[np.isfinite(section.data)]
    assert auto == pytest.approx(tuple(np.percentile(finite, [1, 99])))
    vimage.write_png(section, tmp_path / "overlay.png", window="mra", transparent_outside=True)
    overlay = np.asarray(PILImage.open(tmp_path / "overlay.png"))
    np.testing.assert_array_equal(overlay[..., 1] == 0, np.isnan(section.data))
    with pytest.raises(ImageError, match="unknown window"):
        vimage.write_png(section, tmp_path / "x.png", window="bone")
    with pytest.raises(WriteError):
        vimage.write_png(section, tmp_path / "no" / "such" / "folder.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["overlay.png", "slice.png"]
