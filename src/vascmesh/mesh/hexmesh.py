"""HexMesh: the exchange object between meshing and export.

``hexahedra`` and ``boundary_faces`` may be int32 -- ``vascmesh.mesh.build`` makes them
int32 below 2**31 nodes (half the memory: 0.66 GB instead of 1.3 GB of connectivity for
the 21 M cells of BraVa P1); consumers must accept int32 or int64 (cast at their boundary
when they need int64).

Conventions (every producer and consumer relies on them)
--------------------------------------------------------
- ``points`` (P, 3) float64 in millimetres.
- ``hexahedra`` (H, 8) int32 or int64 in VTK order (bottom quad 0-1-2-3, top quad 4-5-6-7,
  node k+4 above node k) and right-handed: the bottom quad 0-1-2-3 seen from the
  top face turns counter-clockwise, so every valid cell has a positive volume.
- ``cell_region`` (H,) int: index into ``regions``, a list of ``(kind, id)`` with
  kind ``"vessel"`` or ``"furcation"`` and the model's vessel / furcation id.
- ``cell_section`` (H,) int: the section (slice along the flow) a cell belongs to
  inside its region, so a GUI can colour one whole section.
- ``boundary_faces`` (F, 4) int (int32 or int64): the boundary quads, ordered so that their
  right-hand normal points out of the domain.
- ``boundary_patch`` (F,) int: index into ``patch_names`` (``"wall"``,
  ``"inlet_0"``, ``"outlet_0"``, ``"outlet_1"``, ...).
- ``cell_quality`` (H,) float64 or None, set by ``vascmesh.mesh.build``: the scaled
  Jacobian of every cell computed during the build; :meth:`HexMesh.scaled_jacobian`, the
  quality report and the writers reuse it (a HexMesh with moved points, e.g. from
  ``deform_to_surface``, is a new object without it).
- ``timings`` dict, set by ``vascmesh.mesh.build``: CPU seconds of its stages.
- ``parts``: the :class:`vascmesh.mesh.parts.MeshParts` the mesh was assembled from
  (one part per furcation block and per swept vessel), for incremental remeshing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class HexMesh:
    points: np.ndarray
    hexahedra: np.ndarray
    cell_region: np.ndarray
    cell_section: np.ndarray
    regions: list[tuple[str, int]]
    boundary_faces: np.ndarray
    boundary_patch: np.ndarray
    patch_names: list[str]
    repaired: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: (H,) scaled Jacobian of every cell as built, or None (a mesh whose points moved)
    cell_quality: np.ndarray | None = None
    #: CPU seconds of the build's stages
    timings: dict = field(default_factory=dict)
    #: the MeshParts it was assembled from (:mod:`vascmesh.mesh.parts`), or None
    parts: object = field(default=None, repr=False)

    @property
    def n_cells(self) -> int:
        return int(self.hexahedra.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    def patch_face_counts(self) -> dict[str, int]:
        """Number of boundary faces in each patch, by name."""
        counts = np.bincount(self.boundary_patch, minlength=len(self.patch_names))
        return {name: int(c) for name, c in zip(self.patch_names, counts)}

    def patch_faces(self, name: str) -> np.ndarray:
        """The boundary quads (outward) of one patch."""
        return self.boundary_faces[self.boundary_patch == self.patch_names.index(name)]

    def scaled_jacobian(self) -> np.ndarray:
        """(H,) scaled Jacobian of every cell: the values ``build`` computed (``cell_quality``)
        when they are there for these cells, else computed now."""
        known = self.cell_quality
        if known is not None and np.shape(known) == (self.n_cells,):
            return np.asarray(known, dtype=np.float64)
        from vascmesh.mesh.quality import scaled_jacobian

        return scaled_jacobian(self.points, self.hexahedra)

    def quality(self):
        """Scaled-Jacobian report; see :func:`vascmesh.mesh.quality.report`."""
        from vascmesh.mesh.quality import report

        return report(self)

    def __repr__(self) -> str:
        return (f"HexMesh({self.n_cells} hexahedra, {self.n_points} points, "
                f"patches {self.patch_face_counts()})")
