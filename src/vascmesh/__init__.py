"""vascmesh: from vascular centerlines to CFD-ready structured hexahedral meshes.

The pipeline is a chain of plain functions over plain data objects::

    network = vascmesh.read("tree.swc")          # Network
    model = vascmesh.model.fit(network)           # NetworkModel
    mesh = vascmesh.mesh.build(model)             # HexMesh
    vascmesh.write(mesh, "mesh.vtu")
"""

from __future__ import annotations

from vascmesh.errors import VascmeshError
from vascmesh.network import Network

__version__ = "0.1.0"


def read(path, **options):
    """Read any supported file (dispatch by suffix); see :func:`vascmesh.io.read`."""
    from vascmesh import io

    return io.read(path, **options)


def write(obj, path, **options):
    """Write a Network, NetworkModel or HexMesh (dispatch by suffix); see :func:`vascmesh.io.write`."""
    from vascmesh import io

    return io.write(obj, path, **options)


__all__ = ["Network", "VascmeshError", "read", "write", "__version__"]
