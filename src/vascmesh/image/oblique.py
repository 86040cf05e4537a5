"""Oblique slices of an image: a square plane through a point, perpendicular to a normal.

The GUI shows the image under the network at a cursor, with the view direction as
the slice normal; a :class:`Slice` carries everything a renderer needs to place the
2-D array as a textured quad exactly (its four corners in world mm).

Pixel layout
------------
``data[row, col]`` is sampled at::

    origin_mm + (col - (n - 1) / 2) * spacing_mm * u_axis
              + ((n - 1) / 2 - row) * spacing_mm * v_axis

so row 0 is the top (+v) and column 0 the left (-u), as in a PNG.  ``u_axis``,
``v_axis`` and ``normal`` form a right-handed frame (u x v = normal): the slice is
seen as drawn when the normal points at the viewer.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from vascmesh.errors import ImageError
from vascmesh.image.image import Image, sample_indices

# Default "up": the patient's superior axis projected on the plane, as coronal and
# sagittal views show it; for planes within 45 degrees of axial (normal close to S/I)
# the projection is unstable, so anterior is up there, as axial views show it.
_SUPERIOR = np.array([0.0, 0.0, 1.0])
_ANTERIOR = np.array([0.0, 1.0, 0.0])
_AXIAL_COS = np.sqrt(0.5)

# 8192 x 8192 float64 = 512 MiB: anything larger is a typo in size or spacing.
_MAX_PIXELS_PER_SIDE = 8192


@dataclass(frozen=True, eq=False)
class Slice:
    """A square oblique slice of an image.

    Attributes
    ----------
    data : (n, n) float64 array of interpolated values, NaN (or the fill value)
        where the plane leaves the image; row 0 is the top (+v_axis).
    origin_mm : (3,) slice centre in RAS mm.
    normal : (3,) unit normal (RAS).
    u_axis : (3,) unit in-plane axis of increasing column (image right).
    v_axis : (3,) unit in-plane axis of decreasing row (image up); u x v = normal.
    spacing_mm : pixel size in mm (square pixels).
    """

    data: np.ndarray
    origin_mm: np.ndarray
    normal: np.ndarray
    u_axis: np.ndarray
    v_axis: np.ndarray
    spacing_mm: float

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(int(n) for n in self.data.shape)

    @property
    def size_mm(self) -> float:
        """Width (= height) of the slice in mm, pixel edge to pixel edge."""
        return self.data.shape[1] * self.spacing_mm

    @cached_property
    def corners_mm(self) -> np.ndarray:
        """(4, 3) outer corners in RAS mm, counter-clockwise seen from +normal:
        bottom-left, bottom-right, top-right, top-left.  They bound the pixels (not
        their centres), so texture coordinates (0,0), (1,0), (1,1), (0,1) map the
        array onto the quad exactly (bottom-left = ``data[-1, 0]``)."""
        half_u = 0.5 * self.data.shape[1] * self.spacing_mm * self.u_axis
        half_v = 0.5 * self.data.shape[0] * self.spacing_mm * self.v_axis
        o = self.origin_mm
        return np.array([o - half_u - half_v, o + half_u - half_v, o + half_u + half_v, o - half_u + half_v])

    def pixel_to_world(self, rows, cols) -> np.ndarray:
        """World points (..., 3) mm of (fractional) pixel positions ``rows``, ``cols``."""
        rows = np.asarray(rows, dtype=float)
        cols = np.asarray(cols, dtype=float)
        n_rows, n_cols = self.data.shape
        right = (cols - (n_cols - 1) / 2.0) * self.spacing_mm
        up = ((n_rows - 1) / 2.0 - rows) * self.spacing_mm
        return self.origin_mm + right[..., None] * self.u_axis + up[..., None] * self.v_axis

    def world_to_pixel(self, points_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, height_mm) of world points: the fractional pixel position of
        their projection on the plane and their signed distance along the normal."""
        offset = np.asarray(points_mm, dtype=float) - self.origin_mm
        n_rows, n_cols = self.data.shape
        cols = offset @ self.u_axis / self.spacing_mm + (n_cols - 1) / 2.0
        rows = (n_rows - 1) / 2.0 - offset @ self.v_axis / self.spacing_mm
        return rows, cols, offset @ self.normal

    @cached_property
    def points_mm(self) -> np.ndarray:
        """(n, n, 3) world positions of the pixel centres."""
        rows, cols = np.indices(self.data.shape)
        return self.pixel_to_world(rows, cols)

    def value_range(self) -> tuple[float, float]:
        """(min, max) of the finite pixel values; (nan, nan) when the slice misses the image."""
        finite = self.data[np.isfinite(self.data)]
        if finite.size == 0:
            return (float("nan"), float("nan"))
        return (float(finite.min()), float(finite.max()))


def slice_axes(normal, up=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-handed in-plane frame (u, v, n) of a slice.

    Parameters
    ----------
    normal : (3,) slice normal (any length but zero).
    up : (3,) direction that should point up in the slice (projected on the plane);
        default superior (0, 0, 1), or anterior (0, 1, 0) when the normal is within
        45 degrees of the superior-inferior axis.

    Returns
    -------
    u_axis, v_axis, normal : unit vectors with u x v = normal, v along the projected up.

    Raises
    ------
    ImageError : zero or non-finite normal, or ``up`` parallel to the normal.
    """
    normal = np.asarray(normal, dtype=float).reshape(-1)
    length = np.linalg.norm(normal) if normal.size == 3 else 0.0
    if normal.size != 3 or not np.isfinite(length) or length < 1e-12:
        raise ImageError(f"slice normal must be a non-zero 3-vector, got {normal.tolist()}")
    normal = normal / length
    if up is None:
        up = _ANTERIOR if abs(normal @ _SUPERIOR) > _AXIAL_COS else _SUPERIOR
    up = np.asarray(up, dtype=float).reshape(-1)
    if up.size != 3 or not np.all(np.isfinite(up)):
        raise ImageError(f"slice up must be a finite 3-vector, got {up.tolist()}")
    v_axis = up - (up @ normal) * normal
    v_length = np.linalg.norm(v_axis)
    if v_length < 1e-6 * max(np.linalg.norm(up), 1e-300):
        raise ImageError(f"slice up {up.tolist()} is parallel to the normal {normal.tolist()}")
    v_axis = v_axis / v_length
    u_axis = np.cross(v_axis, normal)
    return u_axis, v_axis, normal


def slice(image: Image, origin_mm, normal, size_mm: float = 40.0, spacing_mm: float | None = None,
          up=None, fill: float = np.nan) -> Slice:
    """Sample a square oblique slice of ``image`` (trilinear).

    Parameters
    ----------
    image : the Image.
    origin_mm : (3,) slice centre, RAS mm.
    normal : (3,) slice normal (e.g. the centerline tangent); normalised here.
    size_mm : width and height of the slice in mm (default 40, the paper's default).
    spacing_mm : pixel size in mm; default the image's smallest voxel size.
    up : in-plane vertical direction (see :func:`slice_axes` for the default).
    fill : value of pixels outside the image (default NaN).

    Returns
    -------
    Slice with n x n pixels, n = round(size_mm / spacing_mm) (at least 1).

    Raises
    ------
    ImageError : invalid normal, up, size or spacing.

    Notes
    -----
    The plane's pixel centres are mapped to voxel indices with the inverse affine in
    closed form (index = base + col * du - row * dv), so the cost is one
    ``scipy.ndimage.map_coordinates(order=1)`` call.
    """
    origin = np.asarray(origin_mm, dtype=float).reshape(-1)
    if origin.size != 3 or not np.all(np.isfinite(origin)):
        raise ImageError(f"slice origin must be a finite 3-vector in mm, got {origin.tolist()}")
    u_axis, v_axis, normal = slice_axes(normal, up)
    if spacing_mm is None:
        spacing_mm = float(np.min(image.spacing_mm))
    spacing_mm = float(spacing_mm)
    size_mm = float(size_mm)
    if not (np.isfinite(spacing_mm) and spacing_mm > 0):
        raise ImageError(f"slice spacing must be a positive length in mm, got {spacing_mm}")
    if not (np.isfinite(size_mm) and size_mm > 0):
        raise ImageError(f"slice size must be a positive length in mm, got {size_mm}")
    n = max(1, int(round(size_mm / spacing_mm)))
    if n > _MAX_PIXELS_PER_SIDE:
        raise ImageError(f"slice of {size_mm} mm at {spacing_mm} mm spacing would be {n} x {n} pixels "
                         f"(more than {_MAX_PIXELS_PER_SIDE} per side)")
    offsets_mm = (np.arange(n) - (n - 1) / 2.0) * spacing_mm
    inverse = image.inverse_affine
    base = inverse[:3, :3] @ origin + inverse[:3, 3]
    du = inverse[:3, :3] @ u_axis
    dv = inverse[:3, :3] @ v_axis
    # (3, n, n) voxel coordinates: columns run along +u, rows along -v (row 0 on top)
    up_mm = offsets_mm[::-1]
    coordinates = (base[:, None, None] + du[:, None, None] * offsets_mm[None, None, :]
                   + dv[:, None, None] * up_mm[None, :, None])
    values = sample_indices(image.data, coordinates.reshape(3, -1), fill).reshape(n, n)
    return Slice(values, origin, normal, u_axis, v_axis, spacing_mm)
