"""Hexahedral meshing: O-grid sections swept along the vessels, furcation blocks, one conforming mesh.

``build(model, ...)`` makes a :class:`HexMesh` from its parts (one per furcation block and
per swept vessel); ``remesh(mesh, model_edit)`` rebuilds only the parts an edit touched;
``correct(model, ...)`` makes the local model corrections that let any network mesh.
"""

from vascmesh.mesh import quality
from vascmesh.mesh.build import build, build_with, remesh, remesh_parts
from vascmesh.mesh.deform import deform_to_surface
from vascmesh.mesh.hexmesh import HexMesh
from vascmesh.mesh.parts import MeshOptions, MeshParts

__all__ = ["build", "build_with", "remesh", "remesh_parts", "HexMesh", "MeshOptions", "MeshParts", "quality", "deform_to_surface"]
