"""Writing a NetworkModel for ParaView: one ``.vtp`` whose cells carry a ``kind`` array.

Cells (``kind`` values, also stored as the field array ``kind_names``):

0 ``centerline``      the vessel splines (polyline per vessel, over [0, 1]);
1 ``control_polygon`` the control points of each vessel joined in order;
2 ``section``         the inlet / outlet / apical cross sections (closed circles);
3 ``apex``            the apex points (vertices);
4 ``tube``            the furcation tubes' centerlines.

Point arrays: ``radius`` (mm; the model radius on centerlines, tubes and sections, the
control radius on control points).  Cell arrays: ``kind``, ``vessel`` (vessel id or -1),
``furcation`` (furcation id or -1).  Threshold on ``kind`` in ParaView to show one
layer; "Tube" with "vary radius by scalar" on ``radius`` shows the lumen.
"""

from __future__ import annotations

import numpy as np

from vascmesh.errors import WriteError
from vascmesh.io import _vtkfile
from vascmesh.io._atomic import atomic_open

KINDS = ("centerline", "control_polygon", "section", "apex", "tube")


def _polydata(model, samples_per_mm: float = 4.0):
    from vascmesh.model.furcation import circle_points

    points, radius = [], []
    lines, verts = [], []  # (kind, vessel, furcation, point ids)
    count = 0

    def add(pts, rad, kind, vessel=-1, furcation=-1, closed=False, vertex=False):
        nonlocal count
        ids = list(range(count, count + len(pts)))
        points.append(np.asarray(pts, float))
        radius.append(np.asarray(rad, float))
        count += len(pts)
        if vertex:
            verts.extend((kind, vessel, furcation, [i]) for i in ids)
        else:
            lines.append((kind, vessel, furcation, ids + ids[:1] if closed else ids))

    for v in model.vessels:
        n = int(np.clip(v.length_mm * samples_per_mm, 16, 5000))
        e = v.evaluate(np.linspace(0, 1, n))
        add(e[:, :3], e[:, 3], 0, vessel=v.id)
        add(v.control_points[:, :3], v.control_points[:, 3], 1, vessel=v.id)
    for f in model.furcations:
        for sec in [f.inlet, *f.outlets, *f.apical_sections]:
            add(circle_points(sec, 48), np.full(48, sec.radius), 2, furcation=f.id, closed=True)
        apex = np.atleast_2d(f.apex)
        if apex.size:
            add(apex, np.zeros(len(apex)), 3, furcation=f.id, vertex=True)
        for tube in f.tubes:
            e = tube.evaluate(np.linspace(0, 1, 64))
            add(e[:, :3], e[:, 3], 4, furcation=f.id)
    return np.vstack(points), np.concatenate(radius), verts, lines


def write(model, path, **options) -> None:
    """Write ``model`` to ``path`` (``.vtp``) for ParaView.

    Parameters
    ----------
    model : NetworkModel.
    path : output file, suffix ``.vtp``.

    Raises
    ------
    WriteError : another suffix, or the file cannot be written (read-only folder,
        full disk).  The file is written with numpy (:func:`vascmesh.io._vtkfile.write_vtp`):
        VTK's XML writer crashed the process on a full disk.
    """
    from pathlib import Path

    path = Path(path)
    if path.suffix.lower() != ".vtp":
        raise WriteError(f"{path}: a NetworkModel is written as .vtp (got {path.suffix!r})")
    pts, rad, verts, lines = _polydata(model)
    # VTK numbers verts before lines: the cell arrays run in that order.
    cells = {}
    meta = []
    for group, items in (("verts", verts), ("lines", lines)):
        sizes = np.array([len(ids) for *_, ids in items], dtype=np.int64)
        conn = np.concatenate([np.asarray(ids, dtype=np.int64) for *_, ids in items]) if items else \
            np.zeros(0, np.int64)
        cells[group] = (np.concatenate([[0], np.cumsum(sizes)]), conn) if items else None
        meta.extend((kind, vessel, furcation) for kind, vessel, furcation, _ in items)
    meta = np.array(meta, dtype=np.int32).reshape(-1, 3)
    cell_data = {name: meta[:, col].copy() for col, name in enumerate(("kind", "vessel", "furcation"))}
    with atomic_open(path, "wb") as handle:
        _vtkfile.write_vtp(handle, pts, lines=cells["lines"], verts=cells["verts"],
                           point_data={"radius": np.asarray(rad, dtype=np.float64)}, cell_data=cell_data,
                           string_fields={"kind_names": list(KINDS)})
