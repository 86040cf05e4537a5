"""Centerline extraction from a vessel surface: ``vascmesh.extract.rosa(surface) -> Network``.

See :mod:`vascmesh.extract.rosa` for the pipeline (pre-processing of Shi, Guo
et al.; ROSA sections of Tagliasacchi et al. 2009 on a geodesic Reeb skeleton).
"""

from vascmesh.extract.rosa import rosa

__all__ = ["rosa"]
