"""Gmsh MSH writer (ASCII 2.2 and 4.1) with one physical group per patch.

Layout (both versions)
----------------------
- physical surface k+1 named ``patch_names[k]`` (``wall``, ``inlet_0``, ...): the
  boundary quads of that patch, as 4-node quadrangles (element type 3), outward;
- physical volume ``n_patches + 1`` named ``fluid``: the hexahedra (type 5; Gmsh's
  8-node hexahedron has the same node order as VTK's);
- elementary entities: surface k+1 for patch k, volume 1 for the hexahedra.

This is what ``gmshToFoam`` (OpenFOAM) needs to create one boundary patch per
physical surface (MSH 2.2 is the version it reads everywhere) and what meshio
maps to ``cell_data["gmsh:physical"]`` and ``field_data`` (name -> [tag, dim]).
Coordinates are written in mm (times ``scale``: 1e-3 writes metres) with 17
significant digits (exact round trip).

Units: MSH files carry no unit, and ``gmshToFoam`` keeps the numbers as they are,
so a mm file gives a case 1000 times too large. Each file therefore starts with a
``$Comments`` section (Gmsh, meshio and gmshToFoam skip sections they do not know)
saying its unit and the OpenFOAM command that converts it:
``transformPoints -scale '(0.001 0.001 0.001)'`` (v1912 syntax) for a mm file.

The text is produced chunk by chunk with one C-level ``%`` formatting call per
chunk: no Python loop over nodes or cells.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh.errors import WriteError
from vascmesh.io._atomic import atomic_path

GMSH_QUAD = 3
GMSH_HEXAHEDRON = 5
_CHUNK_ROWS = 1 << 16


def _write_rows(handle, rows: np.ndarray, row_format: str) -> None:
    """Write a 2-D array as text, one row per line, with ``row_format`` (e.g. ``"%d %d\\n"``)."""
    for start in range(0, rows.shape[0], _CHUNK_ROWS):
        chunk = rows[start:start + _CHUNK_ROWS]
        handle.write((row_format * chunk.shape[0]) % tuple(chunk.ravel().tolist()))


def _node_rows(points: np.ndarray) -> np.ndarray:
    return np.c_[np.arange(1, len(points) + 1, dtype=np.float64), points]


def _grouped_faces(mesh):
    """Boundary faces sorted by patch (stable): (faces (F, 4), patch (F,))."""
    patch = np.asarray(mesh.boundary_patch)
    order = np.argsort(patch, kind="stable")
    return np.asarray(mesh.boundary_faces)[order], patch[order]


def _physical_names(mesh) -> str:
    lines = [f'2 {k + 1} "{name}"' for k, name in enumerate(mesh.patch_names)]
    lines.append(f'3 {len(mesh.patch_names) + 1} "fluid"')
    return "$PhysicalNames\n" + f"{len(lines)}\n" + "\n".join(lines) + "\n$EndPhysicalNames\n"


def _scaled(points, scale: float) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    return points if scale == 1.0 else points * scale  # no copy of a large mesh at scale 1


def unit_note(scale: float) -> str:
    """The ``$Comments`` section naming the unit of coordinates written as mm x ``scale``."""
    if scale == 1.0:
        unit = "millimetres"
    elif scale == 1e-3:
        unit = "metres"
    else:
        unit = f"millimetres x {scale:g}"
    lines = [f"vascmesh: coordinates in {unit} (mm x {scale:g})."]
    if scale != 1e-3:
        factor = 1e-3 / scale
        lines.append(f"For OpenFOAM (SI): gmshToFoam, then transformPoints -scale "
                     f"'({factor:g} {factor:g} {factor:g})' (or write with vascmesh mesh --scale 1e-3).")
    return "$Comments\n" + "\n".join(lines) + "\n$EndComments\n"


def _write_22(handle, mesh, scale: float = 1.0) -> None:
    faces, patch = _grouped_faces(mesh)
    n_faces, n_cells = len(faces), mesh.n_cells
    fluid = len(mesh.patch_names) + 1
    handle.write("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n")
    handle.write(unit_note(scale))
    handle.write(_physical_names(mesh))
    handle.write(f"$Nodes\n{mesh.n_points}\n")
    _write_rows(handle, _node_rows(_scaled(mesh.points, scale)), "%d %.17g %.17g %.17g\n")
    handle.write("$EndNodes\n")
    handle.write(f"$Elements\n{n_faces + n_cells}\n")
    # elm-number elm-type number-of-tags physical elementary node-list
    for start in range(0, n_faces, _CHUNK_ROWS):
        f = faces[start:start + _CHUNK_ROWS]
        p = patch[start:start + _CHUNK_ROWS] + 1
        ids = np.arange(start + 1, start + 1 + len(f))
        rows = np.c_[ids, np.full(len(f), GMSH_QUAD), np.full(len(f), 2), p, p, f + 1]
        _write_rows(handle, rows, "%d %d %d %d %d %d %d %d %d\n")
    for start in range(0, n_cells, _CHUNK_ROWS):
        h = np.asarray(mesh.hexahedra[start:start + _CHUNK_ROWS])
        ids = np.arange(n_faces + start + 1, n_faces + start + 1 + len(h))
        rows = np.c_[ids, np.full(len(h), GMSH_HEXAHEDRON), np.full(len(h), 2),
                     np.full(len(h), fluid), np.ones(len(h), dtype=np.int64), h + 1]
        _write_rows(handle, rows, "%d %d %d %d %d" + " %d" * 8 + "\n")
    handle.write("$EndElements\n")


def _bounding_box(points: np.ndarray) -> str:
    if len(points) == 0:
        return "0 0 0 0 0 0"
    lo, hi = points.min(axis=0), points.max(axis=0)
    return " ".join(f"{v:.17g}" for v in (*lo, *hi))


def _write_41(handle, mesh, scale: float = 1.0) -> None:
    faces, patch = _grouped_faces(mesh)
    n_faces, n_cells = len(faces), mesh.n_cells
    n_patches = len(mesh.patch_names)
    fluid = n_patches + 1
    points = _scaled(mesh.points, scale)
    handle.write("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n")
    handle.write(unit_note(scale))
    handle.write(_physical_names(mesh))
    # Entities: one surface per patch (its physical group), one volume bounded by them.
    handle.write(f"$Entities\n0 0 {n_patches} 1\n")
    counts = np.bincount(patch, minlength=n_patches)
    starts = np.r_[0, np.cumsum(counts)]
    for k in range(n_patches):  # one line per patch, not per face
        nodes = np.unique(faces[starts[k]:starts[k + 1]])
        handle.write(f"{k + 1} {_bounding_box(points[nodes])} 1 {k + 1} 0\n")
    surfaces = " ".join(str(k + 1) for k in range(n_patches))
    handle.write(f"1 {_bounding_box(points)} 1 {fluid} {n_patches} {surfaces}\n$EndEntities\n")
    # Nodes: one block, classified on the volume.
    n = mesh.n_points
    handle.write(f"$Nodes\n1 {n} 1 {n}\n3 1 0 {n}\n")
    _write_rows(handle, np.arange(1, n + 1)[:, None], "%d\n")
    _write_rows(handle, points, "%.17g %.17g %.17g\n")
    handle.write("$EndNodes\n")
    blocks = int(np.count_nonzero(counts)) + 1
    handle.write(f"$Elements\n{blocks} {n_faces + n_cells} 1 {n_faces + n_cells}\n")
    for k in range(n_patches):
        if counts[k] == 0:
            continue
        handle.write(f"2 {k + 1} {GMSH_QUAD} {counts[k]}\n")
        ids = np.arange(starts[k] + 1, starts[k + 1] + 1)
        _write_rows(handle, np.c_[ids, faces[starts[k]:starts[k + 1]] + 1], "%d %d %d %d %d\n")
    handle.write(f"3 1 {GMSH_HEXAHEDRON} {n_cells}\n")
    for start in range(0, n_cells, _CHUNK_ROWS):
        h = np.asarray(mesh.hexahedra[start:start + _CHUNK_ROWS])
        ids = np.arange(n_faces + start + 1, n_faces + start + 1 + len(h))
        _write_rows(handle, np.c_[ids, h + 1], "%d" + " %d" * 8 + "\n")
    handle.write("$EndElements\n")


def write(mesh, path, version: str = "2.2", scaled_jacobian=None, scale: float = 1.0, **options) -> list[Path]:
    """Write ``mesh`` as a Gmsh ``.msh`` file (ASCII).

    Parameters
    ----------
    mesh : HexMesh (coordinates written in mm, as they are).
    path : target file.
    version : ``"2.2"`` (default; read by gmshToFoam and every solver's converter)
        or ``"4.1"`` (current Gmsh format, with ``$Entities``).
    scaled_jacobian : unused (the MSH format has no cell data here); accepted so
        that all writers share one signature.
    scale : factor on the coordinates (mm x scale; 1e-3 writes metres). The file's
        ``$Comments`` section says which unit it is in.

    Returns
    -------
    [path].

    Raises
    ------
    WriteError : unknown version or option, a non-positive scale, or I/O failure.
    """
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0:
        raise WriteError(f"{path}: scale must be positive, got {scale}")
    if options:
        raise WriteError(f"{path}: unknown .msh option(s) {sorted(options)}")
    version = str(version)
    writers = {"2.2": _write_22, "2": _write_22, "4.1": _write_41, "4": _write_41}
    if version not in writers:
        raise WriteError(f"{path}: unsupported Gmsh version {version!r} (use '2.2' or '4.1')")
    path = Path(path)
    try:
        with atomic_path(path) as tmp, open(tmp, "w", newline="\n") as handle:
            writers[version](handle, mesh, scale)
    except OSError as exc:
        raise WriteError(f"{path}: {exc}") from exc
    return [path]
