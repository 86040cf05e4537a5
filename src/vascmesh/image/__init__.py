"""Medical images in world coordinates (RAS, millimetres) and oblique slices.

>>> from vascmesh import image
>>> cta = image.load("aorta.mha")                       # doctest: +SKIP
>>> values = cta.sample(points_mm)                      # doctest: +SKIP
>>> section = image.slice(cta, origin_mm, tangent)      # doctest: +SKIP
>>> image.write_png(section, "slice.png", window="cta")  # doctest: +SKIP
"""

from vascmesh.image.formats import IMAGE_SUFFIXES, describe, image_suffix, load
from vascmesh.image.image import Image, orientation_code
from vascmesh.image.intensity import WINDOW_PRESETS, Window, otsu_threshold, window_bounds
from vascmesh.image.oblique import Slice, slice, slice_axes
from vascmesh.image.png import to_uint8, write_png

__all__ = [
    "IMAGE_SUFFIXES", "Image", "Slice", "WINDOW_PRESETS", "Window", "describe", "image_suffix", "load",
    "orientation_code", "otsu_threshold", "slice", "slice_axes", "to_uint8", "window_bounds", "write_png",
]
