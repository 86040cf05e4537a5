"""Fluent mesh writer (ASCII ``.msh``): hexahedra, one face zone per patch, in metres.

Fluent reads a mesh as nodes, a cell zone and face zones whose faces name their
two cells; the file written here follows the layout OpenFOAM's ``foamMeshToFluent``
uses (and ``fluentMeshToFoam`` reads back), with the cell type declared:

- header sections: ``(2 3)`` (3-D), declarations ``(10 (0 1 NP 0 3))``,
  ``(12 (0 1 NC 0))``, ``(13 (0 1 NF 0))``; all indices hexadecimal, 1-based;
- ``(10 (1 1 NP 1 3)(...))``: the node coordinates, metres by default;
- ``(12 (2 1 NC 1 4))``: cell zone 2, active, all hexahedra (element type 4);
- ``(13 (3 1 NI 2 4)(n1 n2 n3 n4 c0 c1 ...))``: the interior faces (bc type 2,
  quadrilateral face type 4); then one zone per patch, ids 4, 5, ...: the wall
  ``3`` (wall), inlets ``10`` (velocity-inlet), outlets ``5`` (pressure-outlet);
- face orientation: the right-hand normal of the node order points into cell
  ``c0``. Interior faces are OpenFOAM's (normal owner -> neighbour) with c0 the
  neighbour and c1 the owner; boundary faces are reversed (normal into the domain)
  with c0 their cell and c1 = 0, as Fluent expects;
- ``(45 (id type name)())``: zone names (``fluid``, ``interior-fluid``, the patch names).

meshio's Fluent writer writes no cell zone and no face zones (Fluent rejects its
files); VMTK's writer handles tetrahedra only. The faces come from
:func:`vascmesh.export.openfoam.to_polymesh`, so they are exactly the OpenFOAM
case's faces. Text is formatted chunk by chunk with one C-level ``%`` call each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh.errors import WriteError
from vascmesh.io._atomic import atomic_path

FLUENT_HEX = 4
FLUENT_QUAD = 4
BC_INTERIOR, BC_WALL, BC_PRESSURE_OUTLET, BC_VELOCITY_INLET = 2, 3, 5, 10
_CHUNK = 1 << 16


def patch_bc(name: str) -> tuple[int, str]:
    """Fluent boundary-condition type code and name of a vascmesh patch."""
    if name.startswith("inlet"):
        return BC_VELOCITY_INLET, "velocity-inlet"
    if name.startswith("outlet"):
        return BC_PRESSURE_OUTLET, "pressure-outlet"
    return BC_WALL, "wall"


def _rows(handle, rows: np.ndarray, row_format: str) -> None:
    for start in range(0, rows.shape[0], _CHUNK):
        chunk = rows[start:start + _CHUNK]
        handle.write((row_format * chunk.shape[0]) % tuple(chunk.ravel().tolist()))


def write(mesh, path, scale: float = 1e-3, scaled_jacobian=None, **options) -> list[Path]:
    """Write ``mesh`` as a Fluent ASCII mesh file.

    Parameters
    ----------
    mesh : HexMesh (mm) or a :class:`~vascmesh.export.openfoam.PolyMesh`.
    path : target file (``.msh``).
    scale : factor from mesh units to the file's (1e-3: metres, Fluent's unit).
    scaled_jacobian : unused; accepted so that all writers share one signature.

    Returns
    -------
    [path].

    Raises
    ------
    WriteError : unknown option, non-positive scale, or I/O failure.
    MeshError : as :func:`~vascmesh.export.openfoam.to_polymesh`.
    """
    from vascmesh import __version__
    from vascmesh.export.openfoam import PolyMesh, to_polymesh

    if options:
        raise WriteError(f"{path}: unknown Fluent option(s) {sorted(options)}")
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0:
        raise WriteError(f"{path}: scale must be positive, got {scale}")
    path = Path(path)
    poly = mesh if isinstance(mesh, PolyMesh) else to_polymesh(mesh)
    n_points, n_cells, n_faces, n_int = poly.points.shape[0], poly.n_cells, poly.n_faces, poly.n_internal_faces
    try:
        with atomic_path(path) as tmp, open(tmp, "w", newline="\n") as f:
            f.write(f'(0 "vascmesh {__version__} Fluent mesh: hexahedra, coordinates in mesh units x {scale:g}")\n')
            f.write("(0 \"Dimension:\")\n(2 3)\n")
            f.write(f"(10 (0 1 {n_points:x} 0 3))\n(12 (0 1 {n_cells:x} 0))\n(13 (0 1 {n_faces:x} 0))\n")
            f.write(f"(10 (1 1 {n_points:x} 1 3)(\n")
            for s in range(0, n_points, _CHUNK):
                _rows(f, poly.points[s:s + _CHUNK] * scale, "%.12e %.12e %.12e\n")
            f.write("))\n")
            f.write(f"(12 (2 1 {n_cells:x} 1 {FLUENT_HEX:x}))\n")
            zones = [(3, "interior", "interior-fluid")]
            f.write(f"(13 (3 1 {n_int:x} {BC_INTERIOR:x} {FLUENT_QUAD:x})(\n")
            for s in range(0, n_int, _CHUNK):
                e = min(n_int, s + _CHUNK)
                quads = poly.face_vertices(slice(s, e)).astype(np.int64) + 1
                rows = np.c_[quads, poly.neighbour[s:e].astype(np.int64) + 1, poly.owner[s:e].astype(np.int64) + 1]
                _rows(f, rows, "%x %x %x %x %x %x\n")
            f.write("))\n")
            for k, (name, start, size) in enumerate(zip(poly.patch_names, poly.patch_start, poly.patch_size)):
                zone = 4 + k
                start, size = int(start), int(size)
                code, kind = patch_bc(name)
                zones.append((zone, kind, name))
                if size == 0:
                    continue
                f.write(f"(13 ({zone:x} {start + 1:x} {start + size:x} {code:x} {FLUENT_QUAD:x})(\n")
                for s in range(start, start + size, _CHUNK):
                    e = min(start + size, s + _CHUNK)
                    quads = poly.face_vertices(slice(s, e))[:, ::-1].astype(np.int64) + 1  # into the domain
                    rows = np.c_[quads, poly.owner[s:e].astype(np.int64) + 1, np.zeros(e - s, dtype=np.int64)]
                    _rows(f, rows, "%x %x %x %x %x %x\n")
                f.write("))\n")
            f.write("(45 (2 fluid fluid)())\n")
            for zone, kind, name in zones:
                f.write(f"(45 ({zone} {kind} {name})())\n")
    except OSError as exc:
        raise WriteError(f"{path}: {exc}") from exc
    return [path]
