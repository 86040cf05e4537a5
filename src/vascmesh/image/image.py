"""The Image: a 3-D voxel array placed in world coordinates (RAS, millimetres).

Conventions (shared with the centerlines, surfaces and meshes)
--------------------------------------------------------------
- World coordinates are millimetres in **RAS+**: x increases towards the patient's
  Right, y towards Anterior, z towards Superior (nibabel, 3D Slicer and VMTK
  surfaces use it).  Formats that store LPS (MetaImage = ITK physical space, most
  NRRD files) are converted by negating x and y.
- ``data[i, j, k]`` is the voxel with index (i, j, k); ``i`` is the fastest axis on
  disk (the first ``DimSize`` / ``sizes`` entry, the first NIfTI dimension), so the
  axis order is the one of nibabel's arrays.
- ``affine`` (4, 4) maps homogeneous voxel indices (i, j, k, 1) to RAS millimetres;
  a voxel index is the voxel *centre*.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from vascmesh.errors import ImageError

# Points whose voxel index lies outside [0, n - 1] by less than this (in voxels) are
# still inside: world -> index round-off must not turn the last voxel plane into NaN.
_INSIDE_TOLERANCE_VOXELS = 1e-6


def orientation_code(affine) -> tuple[str, str, str]:
    """Anatomical direction each voxel axis points to, as nibabel's ``aff2axcodes``.

    Parameters
    ----------
    affine : (4, 4) or (3, 3) array, voxel index -> RAS millimetres.

    Returns
    -------
    tuple of three letters, e.g. ``('L', 'A', 'S')``: axis i runs towards the
    patient's left, j towards anterior, k towards superior.  For an oblique matrix
    each axis is matched to the world axis it is closest to, one world axis per
    voxel axis (the assignment with the largest total alignment).  This agrees with
    nibabel for tilts up to about 30 degrees (tested); beyond that the label is
    ambiguous and nibabel's greedy choice may differ.
    """
    rotation_zoom = np.asarray(affine, dtype=float)[:3, :3]
    columns = rotation_zoom / np.linalg.norm(rotation_zoom, axis=0, keepdims=True)
    # All 6 assignments of voxel axes to world axes; pick the best aligned one, which
    # cannot give two voxel axes the same world axis (a greedy argmax could).
    permutations = np.array([[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]])
    alignment = np.abs(columns[permutations, np.arange(3)]).sum(axis=1)
    world_axis = permutations[int(np.argmax(alignment))]
    signs = np.sign(columns[world_axis, np.arange(3)])
    letters = (("L", "R"), ("P", "A"), ("I", "S"))
    return tuple(letters[w][1 if s > 0 else 0] for w, s in zip(world_axis, signs))


@dataclass(frozen=True, eq=False)
class Image:
    """A scalar 3-D image in world coordinates (RAS, mm).

    Parameters
    ----------
    data : (I, J, K) array of voxel values, ``data[i, j, k]``; stored read-only in
        native byte order.
    affine : (4, 4) float array, homogeneous voxel index (i, j, k, 1) -> RAS mm.
    path : file the image was read from (None for an image built in memory).
    format : ``"nifti"``, ``"metaimage"``, ``"nrrd"`` or ``"memory"``.

    Notes
    -----
    Derived views (``spacing_mm``, ``orientation``, ``bounds_mm``, the inverse
    affine) are computed once.  Build one with :func:`vascmesh.image.load`, or
    directly from arrays for generated cases.
    """

    data: np.ndarray
    affine: np.ndarray
    path: Path | None = None
    format: str = "memory"

    def __post_init__(self):
        data = np.asarray(self.data)
        if data.ndim != 3:
            raise ImageError(f"{self._where()}: expected a 3-D image, got {data.ndim}-D shape {data.shape}")
        if not data.dtype.isnative:
            # big-endian files: map_coordinates and every consumer want native order
            data = data.astype(data.dtype.newbyteorder("="))
        if not (np.issubdtype(data.dtype, np.integer) or np.issubdtype(data.dtype, np.floating)
                or data.dtype == bool):
            raise ImageError(f"{self._where()}: voxel type {data.dtype} is not a real scalar "
                             "(RGB, complex and vector images are not supported)")
        if data.dtype == bool:
            data = data.astype(np.uint8)
        # A read-only view: no copy of a large volume, and no side effect on the caller's array.
        data = data.view()
        data.setflags(write=False)
        affine = np.array(self.affine, dtype=np.float64)
        if affine.shape != (4, 4) or not np.all(np.isfinite(affine)):
            raise ImageError(f"{self._where()}: the voxel-to-world matrix must be a finite 4x4 array")
        if abs(np.linalg.det(affine[:3, :3])) < 1e-12:
            raise ImageError(f"{self._where()}: the voxel-to-world matrix is singular (zero spacing or "
                             "parallel direction vectors)")
        affine.setflags(write=False)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "affine", affine)
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))

    def _where(self) -> str:
        return str(self.path) if self.path is not None else "<image>"

    # ------------------------------------------------------------------ derived views
    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.data.shape)

    @cached_property
    def spacing_mm(self) -> np.ndarray:
        """(3,) voxel size along i, j, k in mm (lengths of the affine's columns)."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @cached_property
    def direction(self) -> np.ndarray:
        """(3, 3) unit direction of each voxel axis in RAS (columns)."""
        return self.affine[:3, :3] / self.spacing_mm

    @cached_property
    def inverse_affine(self) -> np.ndarray:
        """(4, 4) RAS mm -> voxel index."""
        inverse = np.linalg.inv(self.affine)
        inverse.setflags(write=False)
        return inverse

    @cached_property
    def orientation(self) -> tuple[str, str, str]:
        """Axis codes as nibabel's ``aff2axcodes``, e.g. ``('L', 'A', 'S')``."""
        return orientation_code(self.affine)

    @cached_property
    def corners_mm(self) -> np.ndarray:
        """(8, 3) world positions of the 8 corner voxel centres."""
        extent = np.array(self.shape, dtype=float) - 1.0
        corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T * extent
        return corners @ self.affine[:3, :3].T + self.affine[:3, 3]

    @cached_property
    def bounds_mm(self) -> np.ndarray:
        """(2, 3) world bounding box ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` of the
        voxel centres (the region where :meth:`sample` is defined)."""
        corners = self.corners_mm
        return np.array([corners.min(axis=0), corners.max(axis=0)])

    @cached_property
    def center_mm(self) -> np.ndarray:
        """(3,) world position of the image centre."""
        return self.corners_mm.mean(axis=0)

    # ------------------------------------------------------------------ geometry
    def world_to_index(self, points_mm) -> np.ndarray:
        """Continuous voxel indices (..., 3) of world points (..., 3) in mm."""
        points = np.asarray(points_mm, dtype=np.float64)
        inverse = self.inverse_affine
        return points @ inverse[:3, :3].T + inverse[:3, 3]

    def index_to_world(self, indices) -> np.ndarray:
        """World points (..., 3) in mm of continuous voxel indices (..., 3)."""
        indices = np.asarray(indices, dtype=np.float64)
        return indices @ self.affine[:3, :3].T + self.affine[:3, 3]

    def contains(self, points_mm) -> np.ndarray:
        """Boolean (...) mask: the world points lie inside the hull of voxel centres."""
        indices = self.world_to_index(points_mm)
        return _inside(np.moveaxis(indices, -1, 0), self.shape)

    # ------------------------------------------------------------------ sampling
    def sample(self, points_mm, fill: float = np.nan) -> np.ndarray:
        """Trilinear interpolation of the image at world points.

        Parameters
        ----------
        points_mm : (..., 3) array of RAS points in millimetres.
        fill : value returned for points outside the hull of voxel centres
            (default NaN).

        Returns
        -------
        (...) float64 array of interpolated values.

        Raises
        ------
        ImageError : ``points_mm`` is not an array of 3-vectors.
        """
        points = np.asarray(points_mm, dtype=np.float64)
        if points.shape[-1:] != (3,):
            raise ImageError(f"{self._where()}: sample points must have shape (..., 3), got {points.shape}")
        flat = points.reshape(-1, 3)
        inverse = self.inverse_affine
        # (3, N) voxel coordinates straight from the (N, 3) points: one matrix product
        coordinates = inverse[:3, :3] @ flat.T + inverse[:3, 3:4]
        return sample_indices(self.data, coordinates, fill).reshape(points.shape[:-1])

    def intensity_range(self) -> tuple[float, float]:
        """(min, max) of the finite voxel values."""
        finite = self.data if np.issubdtype(self.data.dtype, np.integer) else self.data[np.isfinite(self.data)]
        if finite.size == 0:
            return (float("nan"), float("nan"))
        return (float(finite.min()), float(finite.max()))



def _inside(coordinates: np.ndarray, shape) -> np.ndarray:
    """Mask (N,) of voxel coordinates (3, N) inside the hull of voxel centres.

    One comparison pass per axis on contiguous rows: a reduction over a trailing
    axis of length 3 is several times slower.
    """
    tol = _INSIDE_TOLERANCE_VOXELS
    inside = None
    for axis, size in enumerate(shape):
        row = coordinates[axis]
        ok = (row >= -tol) & (row <= size - 1 + tol)
        inside = ok if inside is None else inside & ok
    return inside


def sample_indices(data: np.ndarray, coordinates: np.ndarray, fill: float = np.nan,
                   dtype=np.float64) -> np.ndarray:
    """Trilinear interpolation of ``data`` at continuous voxel coordinates (3, N).

    Points outside the hull of voxel centres get ``fill``.  All points go through one
    ``scipy.ndimage.map_coordinates(order=1, mode="nearest")`` call (the clamped
    values of outside points are then overwritten): cheaper than gathering the
    inside points first, and ``mode="nearest"`` keeps round-off at the border from
    mixing ``fill`` into edge values, which ``mode="constant"`` would.
    """
    from scipy import ndimage

    coordinates = np.ascontiguousarray(coordinates, dtype=np.float64)
    out = np.empty(coordinates.shape[1], dtype=dtype)
    if out.size:
        ndimage.map_coordinates(data, coordinates, output=out, order=1, mode="nearest", prefilter=False)
        out[~_inside(coordinates, data.shape)] = fill
    return out
