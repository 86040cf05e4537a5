"""Writing HexMeshes: ``write_mesh(mesh, path, **options)``, dispatched by suffix.

========  ==============================================  =====================
suffix    what is written                                 module
========  ==============================================  =====================
``.vtu``  VTK XML unstructured grid (raw appended) with    :mod:`.vtk`
          cell data, plus ``<stem>_boundary.vtu`` (the
          boundary quads with a ``patch`` cell array)
``.vtk``  legacy VTK (binary), plus ``<stem>_boundary.vtk`` :mod:`.vtk`
``.msh``  Gmsh MSH 2.2 (default) or 4.1, ASCII, physical   :mod:`.gmsh`
          groups per patch and ``fluid`` for the hexes
``.stl``  the wall surface (triangulated), binary STL      :mod:`.surface`
``.vtp``  the wall surface (quads with ``patch``), VTK XML :mod:`.surface`
========  ==============================================  =====================

Formats that a suffix cannot name are picked with ``format=``: ``"fluent"`` (a
Fluent ASCII mesh, :mod:`.fluent`; Fluent's meshes are ``.msh`` too) and
``"svfsi"`` (an svFSI / svMultiPhysics ``mesh-complete`` folder, :mod:`.svfsi`);
``format="gmsh"``, ``"vtu"``, ... force the others. OpenFOAM cases are written
by :func:`vascmesh.export.openfoam.write_case`.

Every writer goes through :func:`vascmesh.io._atomic.atomic_path` (a failure
leaves no half-written file) and refuses a mesh with inverted or degenerate
cells (scaled Jacobian <= 0) unless ``allow_invalid=True``: a mesh is never
written invalid silently.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from vascmesh.errors import FormatError, MeshError

# suffix -> (module, function)
_MESH_FORMATS = {
    ".vtu": ("vtk", "write_vtu"),
    ".vtk": ("vtk", "write_legacy"),
    ".msh": ("gmsh", "write"),
    ".stl": ("surface", "write_surface"),
    ".vtp": ("surface", "write_surface"),
}
# format name -> (module, function), for write_mesh(..., format=NAME)
_NAMED_FORMATS = {
    "vtu": ("vtk", "write_vtu"),
    "vtk": ("vtk", "write_legacy"),
    "gmsh": ("gmsh", "write"),
    "stl": ("surface", "write_surface"),
    "vtp": ("surface", "write_surface"),
    "fluent": ("fluent", "write"),
    "svfsi": ("svfsi", "write"),
}


def check_valid(mesh, path=None, allow_invalid: bool = False, scaled_jacobian=None) -> np.ndarray:
    """Compute (or take) the scaled Jacobian and refuse invalid cells unless allowed.

    Parameters
    ----------
    mesh : HexMesh.
    path : the file about to be written (for the message).
    allow_invalid : when True, invalid cells are accepted.
    scaled_jacobian : (H,) precomputed values, to avoid computing them again.

    Returns
    -------
    (H,) scaled Jacobian per cell.

    Raises
    ------
    MeshError : cells with scaled Jacobian <= 0 exist and ``allow_invalid`` is False;
        ``regions`` lists the (kind, id) of the vessels / furcations holding them.
    """
    from vascmesh.mesh.quality import report

    sj = mesh.scaled_jacobian() if scaled_jacobian is None else np.asarray(scaled_jacobian)
    if sj.shape != (mesh.n_cells,):
        raise MeshError(f"scaled_jacobian has shape {sj.shape}, expected ({mesh.n_cells},)")
    if not allow_invalid and (sj <= 0).any():
        quality = report(mesh, scaled_jacobian_values=sj)
        where = f"{path}: " if path is not None else ""
        raise MeshError(f"{where}refusing to write a mesh with {quality.n_nonpositive} cells of scaled "
                        f"Jacobian <= 0 (min {quality.min:.3g}) in {quality.describe_invalid()}; "
                        "pass allow_invalid=True (CLI: --allow-invalid) to write it anyway",
                        regions=list(quality.invalid_by_region))
    return sj


def write_mesh(mesh, path, allow_invalid: bool = False, scaled_jacobian=None, format: str | None = None,
               **options):
    """Write a HexMesh; the suffix of ``path`` (or ``format``) picks the format (module table).

    Parameters
    ----------
    mesh : HexMesh (points in mm).
    path : target file; folder must exist.
    allow_invalid : write even when cells have scaled Jacobian <= 0.
    scaled_jacobian : (H,) precomputed scaled Jacobian (saves recomputing it).
    format : a format name (``"fluent"``, ``"svfsi"``, ``"gmsh"``, ``"vtu"``, ``"vtk"``,
        ``"stl"``, ``"vtp"``) instead of the suffix.
    **options : format options: ``.msh``: ``version="2.2"|"4.1"``, ``scale`` (factor on the
        coordinates, 1e-3 for metres); ``fluent`` / ``svfsi``: ``scale``; ``.vtu`` / ``.vtk``:
        ``boundary=True`` (also write ``<stem>_boundary.<suffix>``); ``.stl`` / ``.vtp``:
        ``caps=False`` (add the inlet / outlet caps to close the surface).

    Returns
    -------
    list of Path: the files written.

    Raises
    ------
    FormatError : unknown suffix.
    MeshError : the mesh has invalid cells and ``allow_invalid`` is False.
    WriteError : the file could not be written.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if format is not None:
        if format not in _NAMED_FORMATS:
            raise FormatError(f"{path}: unknown mesh format {format!r} (known: {', '.join(sorted(_NAMED_FORMATS))})")
        module_name, function = _NAMED_FORMATS[format]
    elif suffix not in _MESH_FORMATS:
        known = ", ".join(sorted(_MESH_FORMATS))
        raise FormatError(f"{path}: unknown mesh suffix {suffix!r} (known: {known})")
    else:
        module_name, function = _MESH_FORMATS[suffix]
    sj = check_valid(mesh, path, allow_invalid, scaled_jacobian)
    module = importlib.import_module(f"vascmesh.export.{module_name}")
    return getattr(module, function)(mesh, path, scaled_jacobian=sj, **options)


def boundary_path(path) -> Path:
    """``mesh.vtu`` -> ``mesh_boundary.vtu``: where the boundary of a volume file goes."""
    path = Path(path)
    return path.with_name(f"{path.stem}_boundary{path.suffix}")
