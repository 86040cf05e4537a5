"""Intensity tools: window/level presets for display, and Otsu's threshold.

Window presets
--------------
- ``"cta"``: level 300 HU, width 800 HU (-100 .. 700 HU): contrast-filled lumen
  (about 250-500 HU) bright, soft tissue grey, calcium white.  Meant for images in
  Hounsfield units; for CTAs with another scaling use ``"auto"`` or explicit bounds.
- ``"mra"``: TOF-MRA has no absolute unit, so the window is relative: from the 50th
  percentile (stationary tissue, suppressed by TOF) to the 99.8th (inflowing blood
  in the arteries, a small fraction of the volume).
- ``"auto"``: 1st to 99th percentile.

Percentile windows are computed on the ``reference`` values when given (e.g. the
whole image, so every slice of a series has the same contrast), else on the slice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vascmesh.errors import ImageError


@dataclass(frozen=True)
class Window:
    """A display window: either absolute (``level``/``width``, image units) or
    relative (``percentiles`` (low, high) of the reference intensities)."""

    name: str
    level: float | None = None
    width: float | None = None
    percentiles: tuple[float, float] | None = None

    def bounds(self, values=None) -> tuple[float, float]:
        """(low, high) intensities mapped to black and white.

        Parameters
        ----------
        values : intensities the percentiles are taken on (ignored for absolute windows).

        Raises
        ------
        ImageError : a percentile window without finite values.
        """
        if self.percentiles is None:
            return (self.level - self.width / 2.0, self.level + self.width / 2.0)
        finite = np.asarray(values, dtype=float).ravel() if values is not None else np.empty(0)
        finite = finite[np.isfinite(finite)]
        if finite.size == 0:
            raise ImageError(f"window {self.name!r}: no finite intensities to take percentiles of")
        low, high = np.percentile(finite, self.percentiles)
        return (float(low), float(high))


WINDOW_PRESETS: dict[str, Window] = {
    "cta": Window("cta", level=300.0, width=800.0),
    "mra": Window("mra", percentiles=(50.0, 99.8)),
    "auto": Window("auto", percentiles=(1.0, 99.0)),
}


def window_bounds(window, values=None) -> tuple[float, float]:
    """Resolve ``window`` (a preset name, a :class:`Window` or a (low, high) pair) into
    (low, high) intensities; percentile windows use ``values``.

    Raises
    ------
    ImageError : unknown preset name, or low >= high.
    """
    if isinstance(window, str):
        key = window.lower()
        if key not in WINDOW_PRESETS:
            raise ImageError(f"unknown window {window!r} (presets: {', '.join(WINDOW_PRESETS)})")
        window = WINDOW_PRESETS[key]
    if isinstance(window, Window):
        low, high = window.bounds(values)
    else:
        try:
            low, high = (float(v) for v in window)
        except (TypeError, ValueError):
            raise ImageError(f"window must be a preset name, a Window or (low, high), got {window!r}") from None
    if not (np.isfinite(low) and np.isfinite(high)):
        raise ImageError(f"window bounds must be finite, got ({low}, {high})")
    if high <= low:
        # a constant image: widen so that it shows as mid-grey instead of failing
        high = low + max(abs(low) * 1e-6, 1e-6)
    return (low, high)


def otsu_threshold(values, bins: int = 256) -> float:
    """Otsu's threshold (Otsu 1979): the intensity that maximises the between-class
    variance w0 w1 (mu0 - mu1)^2 of the histogram.

    Parameters
    ----------
    values : array of intensities (NaNs ignored).
    bins : number of histogram bins.

    Returns
    -------
    The threshold (an intensity): voxels above it form the bright class.

    Raises
    ------
    ImageError : no finite values.
    """
    finite = np.asarray(values, dtype=float).ravel()
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        raise ImageError("Otsu threshold of an empty or all-NaN array")
    low, high = finite.min(), finite.max()
    if high == low:
        return float(low)
    counts, edges = np.histogram(finite, bins=bins, range=(low, high))
    centres = 0.5 * (edges[:-1] + edges[1:])
    weight0 = np.cumsum(counts)[:-1].astype(float)  # class 0 = bins 0..t
    weight1 = finite.size - weight0
    sum0 = np.cumsum(counts * centres)[:-1]
    mean0 = sum0 / np.maximum(weight0, 1)
    mean1 = (np.sum(counts * centres) - sum0) / np.maximum(weight1, 1)
    between = weight0 * weight1 * (mean0 - mean1) ** 2
    # Empty bins between separated classes give a plateau of equal maxima; its middle
    # is the threshold farthest from both classes (argmax alone would hug class 0).
    ties = np.flatnonzero(between >= between.max() * (1.0 - 1e-12))
    run_end = np.flatnonzero(np.diff(ties) > 1)
    plateau = ties[: run_end[0] + 1] if run_end.size else ties
    return float(0.5 * (edges[plateau[0] + 1] + edges[plateau[-1] + 1]))
