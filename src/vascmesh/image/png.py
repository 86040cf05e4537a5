"""PNG output of a slice (8-bit grey, Pillow), written atomically."""

from __future__ import annotations

import numpy as np

from vascmesh.errors import WriteError
from vascmesh.image.intensity import window_bounds
from vascmesh.io._atomic import atomic_path


def to_uint8(values, window="auto", reference=None) -> np.ndarray:
    """Map intensities to 0..255 through a window; NaN (outside the image) -> 0.

    Parameters
    ----------
    values : array of intensities.
    window : preset name (``"cta"``, ``"mra"``, ``"auto"``), a Window, or (low, high).
    reference : intensities for percentile windows (default ``values``).
    """
    values = np.asarray(values, dtype=float)
    low, high = window_bounds(window, values if reference is None else reference)
    scaled = (values - low) * (255.0 / (high - low))
    scaled = np.clip(np.nan_to_num(scaled, nan=0.0, posinf=255.0, neginf=0.0), 0.0, 255.0)
    return np.rint(scaled).astype(np.uint8)


def write_png(slice_, path, window="auto", reference=None, transparent_outside: bool = False):
    """Write a :class:`~vascmesh.image.oblique.Slice` (or a 2-D array) as a PNG.

    Parameters
    ----------
    slice_ : Slice, or (rows, cols) array; row 0 is the top of the picture.
    path : output ``.png`` file (written through a temporary file and renamed, so a
        failure leaves no partial file).
    window : ``"cta"``, ``"mra"``, ``"auto"`` (see :data:`WINDOW_PRESETS`), a Window,
        or explicit (low, high) intensities.
    reference : intensities for percentile windows (e.g. ``image.data``), default the
        slice's own values.
    transparent_outside : write grey + alpha, with pixels outside the image
        (NaN) transparent, for overlays.

    Returns
    -------
    (low, high) : the window that was applied.

    Raises
    ------
    ImageError : unknown window; WriteError : the file cannot be written.
    """
    from PIL import Image as PILImage

    if str(path).lower().endswith((".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".gif", ".webp")):
        raise WriteError(f"{path}: write_png writes PNG; name the file .png")
    values = np.asarray(getattr(slice_, "data", slice_), dtype=float)
    if values.ndim != 2 or values.size == 0:
        raise WriteError(f"{path}: a PNG needs a non-empty 2-D array, got shape {values.shape}")
    low, high = window_bounds(window, values if reference is None else reference)
    grey = to_uint8(values, (low, high))
    if transparent_outside:
        alpha = np.where(np.isfinite(values), 255, 0).astype(np.uint8)
        picture = PILImage.fromarray(np.stack([grey, alpha], axis=-1), mode="LA")
    else:
        picture = PILImage.fromarray(grey, mode="L")
    try:
        with atomic_path(path, suffix=".png") as tmp:
            picture.save(tmp, format="PNG")
    except OSError as exc:
        raise WriteError(f"{path}: cannot write the PNG ({exc})") from None
    return (low, high)
