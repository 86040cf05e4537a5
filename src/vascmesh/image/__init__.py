"""Medical images in world coordinates (RAS, millimetres) and oblique slices.

>>> from vascmesh import image
>>> cta = image.load("aorta.mha")                       # doctest: +SKIP
>>> values = cta.sample(points_mm)                      # doctest: +SKIP
>>> section = image.slice(cta, origin_mm, tangent)      # doctest: +SKIP
>>> image.write_png(section, "slice.png", window="cta")  # doctest: +SKIP
"""

from vascmesh.image.formats import IMAGE_SUFFIXES, describe, image_suffix, load
from vascmesh.image.image import Image, orientation_code

__all__ = ["IMAGE_SUFFIXES", "Image", "describe", "image_suffix", "load", "orientation_code"]
