"""Hexahedral meshing: O-grid sections swept along the vessels, furcation blocks, one conforming mesh.

``build(model, ...)`` makes a :class:`HexMesh`; ``quality`` and ``deform_to_surface``
(from the mesh-I/O modules) are re-exported when present.
"""

from vascmesh.mesh.build import build
from vascmesh.mesh.hexmesh import HexMesh

__all__ = ["build", "HexMesh"]

try:  # written concurrently by the mesh-I/O engineer
    from vascmesh.mesh import quality  # noqa: F401
    __all__.append("quality")
except ImportError:  # pragma: no cover
    pass
try:
    from vascmesh.mesh.deform import deform_to_surface  # noqa: F401
    __all__.append("deform_to_surface")
except ImportError:  # pragma: no cover
    pass
