"""Conversions of vascmesh objects to pyvista / VTK data sets, for viewers and for users.

Every function takes a plain vascmesh object (:class:`~vascmesh.network.Network`, a
:class:`~vascmesh.model.NetworkModel`, a :class:`~vascmesh.mesh.HexMesh`) and returns a
``pyvista`` data set (a ``vtkPolyData`` / ``vtkUnstructuredGrid`` subclass, so VTK
mappers take it directly) with the ids a viewer needs to map a picked cell or point back
to the object: point indices, branch ids, vessel and furcation ids, mesh regions.

>>> import vascmesh, pyvista as pv
>>> from vascmesh import views
>>> net = vascmesh.read("examples/ideal_bifurcation.txt")      # doctest: +SKIP
>>> pl = pv.Plotter()                                         # doctest: +SKIP
>>> pl.add_mesh(views.network_lines(net), color="black")       # doctest: +SKIP
>>> pl.add_mesh(views.topology_key_points(net), scalars="kind", point_size=12)  # doctest: +SKIP

The model layers come from the same sampling as the model file the CLI writes
(:mod:`vascmesh.io.model_vtp`), the volume grid from :func:`vascmesh.export.vtk.to_vtk`
and the wall from :func:`vascmesh.export.surface.surface_faces`, so what a viewer shows
is what is exported.

Mesh quality flags follow the editor paper's check display: a vessel section holding
an invalid cell (scaled Jacobian <= 0) is flagged whole, and a furcation holding one is
flagged whole.
"""

from __future__ import annotations

import numpy as np

#: kind codes of :func:`topology_key_points`
KEY_KINDS = ("inlet", "outlet", "furcation", "confluence", "isolated")
#: kind codes of :func:`model_polydata` (those of :mod:`vascmesh.io.model_vtp`)
MODEL_KINDS = ("centerline", "control_polygon", "section", "apex", "tube")
#: kind codes of :func:`model_key_points`
MODEL_KEY_KINDS = ("inlet", "outlet", "furcation")

# VTK hexahedron faces, each listed so that its right-hand normal points out of a
# right-handed cell (VTK order: bottom 0-1-2-3 counter-clockwise seen from the top).
_HEX_FACES = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])


def _pv():
    import pyvista

    return pyvista


def _poly(points, verts=None, lines=None, faces=None):
    """A PolyData with exactly the given cells (pyvista adds a vertex per point to a bare
    point set otherwise)."""
    pv = _pv()
    poly = pv.PolyData()
    poly.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if verts is not None and len(verts):
        poly.verts = verts
    if lines is not None and len(lines):
        poly.lines = lines
    if faces is not None and len(faces):
        poly.faces = faces
    return poly


def _vertex_cells(n: int) -> np.ndarray:
    return np.column_stack([np.ones(n, dtype=np.int64), np.arange(n, dtype=np.int64)]).ravel()


def _lines_cells(chains: list[np.ndarray]) -> np.ndarray:
    """VTK legacy cell array ``[n, i0, i1, ..., n, ...]`` of polylines."""
    if not chains:
        return np.zeros(0, dtype=np.int64)
    lengths = np.fromiter((len(c) for c in chains), dtype=np.int64, count=len(chains))
    out = np.empty(int(lengths.sum() + lengths.size), dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    out[starts] = lengths
    mask = np.ones(out.size, dtype=bool)
    mask[starts] = False
    out[mask] = np.concatenate(chains)
    return out


def _segments(pairs: np.ndarray) -> np.ndarray:
    """VTK legacy cell array of two-point lines from (E, 2) point pairs."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    out = np.empty((pairs.shape[0], 3), dtype=np.int64)
    out[:, 0] = 2
    out[:, 1:] = pairs
    return out.ravel()


def _polylines(points: np.ndarray, offsets: np.ndarray):
    """PolyData of consecutive polylines: polyline k joins ``points[offsets[k]:offsets[k+1]]``."""
    lengths = np.diff(offsets)
    chains = [np.arange(a, b) for a, b in zip(offsets[:-1], offsets[1:]) if b - a >= 2]
    return _poly(points, lines=_lines_cells(chains)), lengths


# ----------------------------------------------------------------- networks
def network_points(network):
    """The centerline points as a point cloud (one vertex per point).

    Point arrays: ``radius`` (mm), ``point`` (index in the network), ``branch`` (the
    branch the point lies on, see :attr:`vascmesh.topology.Topology.branch_of_point`).
    A viewer draws a sphere of radius ``radius`` per point (e.g. one glyph or splat
    mapper scaled by ``radius``).
    """
    n = network.n_points
    poly = _poly(network.positions, verts=_vertex_cells(n))
    poly.point_data["radius"] = np.asarray(network.radii, dtype=np.float64)
    poly.point_data["point"] = np.arange(n, dtype=np.int64)
    poly.point_data["branch"] = network.topology().branch_of_point.astype(np.int64)
    return poly


def network_lines(network):
    """The centerline edges as two-point lines (the network's graph, as drawn black in the data pane).

    Point arrays ``radius`` and ``point``; cell array ``edge`` (index in ``network.edges``).
    """
    poly = _poly(network.positions, lines=_segments(network.edges))
    poly.point_data["radius"] = np.asarray(network.radii, dtype=np.float64)
    poly.point_data["point"] = np.arange(network.n_points, dtype=np.int64)
    poly.cell_data["edge"] = np.arange(network.n_edges, dtype=np.int64)
    return poly


def topology_key_points(network):
    """The key points of the topology (inlets, outlets, furcations, confluences, isolated points).

    Point arrays: ``kind`` (index in :data:`KEY_KINDS`), ``point`` (network index),
    ``degree`` (downstream edges), ``radius`` (mm).  A furcation that is also a
    confluence is listed as a furcation.
    """
    topo = network.topology()
    groups = [(0, topo.inlets), (1, topo.outlets), (2, topo.furcations),
              (3, np.setdiff1d(topo.confluences, topo.furcations)), (4, topo.isolated)]
    points = np.concatenate([g for _, g in groups]).astype(np.int64)
    kind = np.concatenate([np.full(g.size, k, dtype=np.int64) for k, g in groups])
    poly = _poly(network.positions[points], verts=_vertex_cells(points.size))
    poly.point_data["kind"] = kind
    poly.point_data["point"] = points
    poly.point_data["degree"] = topo.out_degree[points].astype(np.int64)
    poly.point_data["radius"] = np.asarray(network.radii[points], dtype=np.float64)
    return poly


def topology_branches(network):
    """The branches as polylines, one cell per branch (cell ``k`` is branch ``k``).

    Cell array ``branch``; point array ``point`` (network index of each polyline point;
    key points shared by several branches appear once per branch).
    """
    topo = network.topology()
    bp = topo.branch_points
    poly, _ = _polylines(network.positions[bp], topo.branch_offsets)
    poly.point_data["point"] = bp.astype(np.int64)
    poly.cell_data["branch"] = np.flatnonzero(np.diff(topo.branch_offsets) >= 2).astype(np.int64)
    return poly


def topology_angles(network) -> list[dict]:
    """Topology-method branch angles at each furcation, placed for labels.

    Returns
    -------
    list of dicts: ``furcation`` (point index), ``branch`` (daughter branch id),
    ``angle_deg`` (angle between the parent's direction and the daughter's, or between
    neighbouring daughters at an inlet), ``position`` (3,) mm where a label goes (one
    diameter down the daughter's chord).  See :func:`vascmesh.edit.branch_angles`.
    """
    from vascmesh import edit

    out = []
    topo = network.topology()
    for record in edit.branch_angles(network):
        f = record["furcation"]
        origin = network.positions[f]
        reach = 2.0 * float(network.radii[f])
        for b, angle in zip(record["daughter_branches"], record["parent_angles_deg"]):
            pts = topo.branch(b)
            direction = network.positions[pts[min(len(pts) - 1, 1 + len(pts) // 4)]] - origin
            length = float(np.linalg.norm(direction))
            position = origin + (direction / length * max(reach, 0.25 * length) if length > 0 else 0.0)
            if angle is None:  # no parent: the angle to the next daughter
                pair = next(p for p in record["daughter_pairs"] if p[0] == b)
                angle = record["daughter_angles_deg"][record["daughter_pairs"].index(pair)]
            out.append({"furcation": int(f), "branch": int(b), "angle_deg": float(angle),
                        "position": np.asarray(position, dtype=np.float64)})
    return out


# -------------------------------------------------------------------- models
def model_polydata(model, samples_per_mm: float = 4.0):
    """Every layer of a NetworkModel in one PolyData, as written to the model ``.vtp``.

    Cells (cell array ``kind``, index in :data:`MODEL_KINDS`): ``centerline`` (the vessel
    splines), ``control_polygon``, ``section`` (inlet / outlet / apical circles),
    ``apex`` (vertices), ``tube`` (furcation tube centerlines).  Cell arrays ``vessel``
    and ``furcation`` (id or -1); point array ``radius`` (mm).  Threshold on ``kind`` to
    get one layer, or use :func:`model_curves` and friends.
    """
    from vascmesh.io.model_vtp import _polydata  # the model file's own sampling

    pts, radius, verts, lines = _polydata(model, samples_per_mm)
    # VTK stores verts before lines: the cell arrays follow that order
    poly = _poly(pts, verts=_lines_cells([np.asarray(ids, dtype=np.int64) for *_, ids in verts]),
                 lines=_lines_cells([np.asarray(ids, dtype=np.int64) for *_, ids in lines]))
    meta = np.array([m[:3] for m in verts + lines], dtype=np.int64).reshape(-1, 3)
    for col, name in enumerate(("kind", "vessel", "furcation")):
        poly.cell_data[name] = meta[:, col]
    poly.point_data["radius"] = radius
    return poly


def model_curves(model, samples_per_mm: float = 4.0, min_samples: int = 16, max_samples: int = 2000):
    """The vessel splines as polylines, one cell per vessel (cell ``k`` is vessel ``k``).

    Each vessel is sampled uniformly in its parameter with ``samples_per_mm`` x its
    length samples (clipped to [``min_samples``, ``max_samples``]).  Point arrays
    ``radius`` (mm), ``vessel``, ``t`` (spline parameter); cell array ``vessel``.
    The sample count of each vessel depends only on its length, so a viewer can
    re-evaluate one edited vessel in place: see :func:`model_curve_samples`.
    """
    counts = [model_curve_samples(v, samples_per_mm, min_samples, max_samples) for v in model.vessels]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    pts = np.empty((int(offsets[-1]), 3))
    radius = np.empty(int(offsets[-1]))
    t_all = np.empty(int(offsets[-1]))
    vessel_of = np.repeat(np.arange(len(model.vessels)), counts)
    for v, a, b in zip(model.vessels, offsets[:-1], offsets[1:]):
        t = np.linspace(0.0, 1.0, b - a)
        e = v.evaluate(t)
        pts[a:b], radius[a:b], t_all[a:b] = e[:, :3], e[:, 3], t
    poly, _ = _polylines(pts, offsets)
    poly.point_data["radius"] = radius
    poly.point_data["vessel"] = vessel_of.astype(np.int64)
    poly.point_data["t"] = t_all
    poly.cell_data["vessel"] = np.arange(len(model.vessels), dtype=np.int64)
    poly.field_data["offsets"] = offsets
    return poly


def model_curve_samples(vessel, samples_per_mm: float = 4.0, min_samples: int = 16, max_samples: int = 2000) -> int:
    """Number of samples :func:`model_curves` takes on ``vessel``."""
    return int(np.clip(np.ceil(vessel.length_mm * samples_per_mm), min_samples, max_samples))


def control_points(model):
    """The control points of every vessel spline as a point cloud (one vertex each).

    Point arrays: ``vessel``, ``index`` (control point index in its vessel), ``radius``
    (the control radius, mm), ``pinned`` (1 for the first ``fixed_start`` points, which
    a junction constraint ties to the parent's end, else 0).  Field array ``offsets``:
    vessel ``v``'s points are ``offsets[v]:offsets[v + 1]``.  The polygons joining them
    are :func:`control_polygons`.
    """
    arrays = [np.asarray(v.control_points, dtype=np.float64) for v in model.vessels]
    counts = np.array([a.shape[0] for a in arrays], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    allp = np.vstack(arrays) if arrays else np.zeros((0, 4))
    n = allp.shape[0]
    poly = _poly(allp[:, :3], verts=_vertex_cells(n))
    vessel = np.repeat(np.arange(len(arrays)), counts)
    index = np.arange(n) - offsets[vessel] if n else np.zeros(0, dtype=np.int64)
    fixed = np.array([v.fixed_start for v in model.vessels], dtype=np.int64)
    poly.point_data["vessel"] = vessel.astype(np.int64)
    poly.point_data["index"] = index.astype(np.int64)
    poly.point_data["radius"] = allp[:, 3].copy()
    poly.point_data["pinned"] = (index < fixed[vessel]).astype(np.int64) if n else np.zeros(0, dtype=np.int64)
    poly.field_data["offsets"] = offsets
    return poly


def control_polygons(model):
    """The control polygon of every vessel (its control points joined in order), one cell per vessel.

    Point arrays as :func:`control_points` (``vessel``, ``index``, ``radius``); cell array ``vessel``.
    """
    points = control_points(model)
    offsets = np.asarray(points.field_data["offsets"])
    poly, _ = _polylines(np.asarray(points.points), offsets)
    for name in ("vessel", "index", "radius"):
        poly.point_data[name] = np.asarray(points.point_data[name])
    poly.cell_data["vessel"] = np.flatnonzero(np.diff(offsets) >= 2).astype(np.int64)
    return poly


def model_key_points(model):
    """The model's key points: vessel ends at inlets and outlets, and furcation barycentres.

    The barycentre of a furcation is the mean of its inlet and outlet section centres.
    Point arrays: ``kind`` (index in :data:`MODEL_KEY_KINDS`), ``id`` (vessel id for
    inlets / outlets, furcation id for furcations), ``radius`` (mm).
    """
    rows, kinds, ids, radii = [], [], [], []
    for v in model.vessels:
        if v.upstream_furcation < 0 and not v.fixed_start:
            e = v.evaluate(0.0)[0]
            rows.append(e[:3]), kinds.append(0), ids.append(v.id), radii.append(e[3])
        if v.downstream_furcation < 0 and not _feeds_a_vessel(model, v):
            e = v.evaluate(1.0)[0]
            rows.append(e[:3]), kinds.append(1), ids.append(v.id), radii.append(e[3])
    for f in model.furcations:
        centres = np.array([f.inlet.center] + [s.center for s in f.outlets], dtype=np.float64)
        rows.append(centres.mean(axis=0)), kinds.append(2), ids.append(f.id), radii.append(f.inlet.radius)
    poly = _poly(np.asarray(rows, dtype=np.float64).reshape(-1, 3), verts=_vertex_cells(len(rows)))
    poly.point_data["kind"] = np.asarray(kinds, dtype=np.int64)
    poly.point_data["id"] = np.asarray(ids, dtype=np.int64)
    poly.point_data["radius"] = np.asarray(radii, dtype=np.float64)
    return poly


def _feeds_a_vessel(model, vessel) -> bool:
    return any(w.start_point == vessel.end_point and w.id != vessel.id for w in model.vessels)


def model_sections(model, n: int = 48):
    """The furcations' cross sections (inlet, outlets, apical) as closed circles.

    Cell arrays ``furcation`` and ``role`` (0 inlet, 1 outlet, 2 apical); point array ``radius``.
    """
    from vascmesh.model.furcation import circle_points

    rings, furcation, role, radius = [], [], [], []
    for f in model.furcations:
        for r, sections in ((0, [f.inlet]), (1, f.outlets), (2, f.apical_sections)):
            for sec in sections:
                rings.append(circle_points(sec, n))
                furcation.append(f.id), role.append(r), radius.append(np.full(n, sec.radius))
    pts = np.vstack(rings) if rings else np.zeros((0, 3))
    poly = _poly(pts, lines=_lines_cells([np.r_[np.arange(k * n, (k + 1) * n), k * n] for k in range(len(rings))]))
    poly.cell_data["furcation"] = np.asarray(furcation, dtype=np.int64)
    poly.cell_data["role"] = np.asarray(role, dtype=np.int64)
    poly.point_data["radius"] = np.concatenate(radius) if radius else np.zeros(0)
    return poly


def model_angles(model) -> list[dict]:
    """Model-method branch angles (:func:`vascmesh.model.branch_angles`), placed for labels.

    Returns
    -------
    list of dicts: ``furcation`` (id), ``label`` (text, degrees), ``position`` (3,) mm
    (the furcation's barycentre).
    """
    from vascmesh.model import branch_angles

    out = []
    for f, record in zip(model.furcations, branch_angles(model)):
        centres = np.array([f.inlet.center] + [s.center for s in f.outlets], dtype=np.float64)
        values = _angle_values(record)
        if values:
            out.append({"furcation": int(f.id), "label": " / ".join(f"{a:.0f}" for a in values) + " deg",
                        "position": centres.mean(axis=0)})
    return out


def _angle_values(record) -> list[float]:
    """The angle of each daughter to the parent direction, degrees, of a
    :func:`vascmesh.model.furcation.furcation_angles` record."""
    return [float(a) for a in record.get("daughter_parent_deg", []) if a is not None]


# --------------------------------------------------------------------- meshes
def hex_grid(mesh):
    """The volume mesh as a ``pyvista.UnstructuredGrid`` of hexahedra with the cell arrays
    of the ``.vtu`` export (``region``, ``region_kind``, ``region_id``, ``section``,
    ``scaled_jacobian``)."""
    from vascmesh.export.vtk import to_vtk

    return _pv().wrap(to_vtk(mesh, mesh.scaled_jacobian()))


def boundary_face_cells(mesh) -> np.ndarray:
    """(F,) the hexahedron that owns each boundary quad of ``mesh.boundary_faces`` (-1 if none).

    Only cells with four boundary nodes or more can own a boundary face; their faces
    made of boundary nodes are matched to the boundary quads by their sorted node ids.
    """
    faces = np.asarray(mesh.boundary_faces, dtype=np.int64)
    hexes = np.asarray(mesh.hexahedra)
    on_boundary = np.zeros(mesh.n_points, dtype=bool)
    on_boundary[faces.ravel()] = True
    candidates = np.flatnonzero(np.count_nonzero(on_boundary[hexes], axis=1) >= 4)
    cell_faces = hexes[candidates][:, _HEX_FACES].astype(np.int64)  # (C, 6, 4)
    full = on_boundary[cell_faces].all(axis=2)
    owner = candidates[np.nonzero(full)[0]]
    cell_faces = np.sort(cell_faces[full], axis=1)
    keys = np.concatenate([np.sort(faces, axis=1), cell_faces])
    source = np.concatenate([np.arange(faces.shape[0]), -1 - np.arange(cell_faces.shape[0])])
    order = np.lexsort(keys.T[::-1])
    keys, source = keys[order], source[order]
    same = np.all(keys[1:] == keys[:-1], axis=1)
    out = np.full(faces.shape[0], -1, dtype=np.int64)
    for first, second in ((source[:-1], source[1:]), (source[1:], source[:-1])):
        hit = same & (first >= 0) & (second < 0)
        out[first[hit]] = owner[-1 - second[hit]]
    return out


def quality_flags(mesh, scaled_jacobian=None) -> np.ndarray:
    """(H,) int: 1 for the cells a quality check shows red, else 0.

    A vessel section holding a cell with scaled Jacobian <= 0 is flagged whole (every
    cell of that section of that vessel), and a furcation holding one is flagged whole.
    """
    sj = mesh.scaled_jacobian() if scaled_jacobian is None else np.asarray(scaled_jacobian)
    bad = sj <= 0.0
    flags = np.zeros(mesh.n_cells, dtype=np.int64)
    if not bad.any():
        return flags
    region = np.asarray(mesh.cell_region, dtype=np.int64)
    section = np.asarray(mesh.cell_section, dtype=np.int64)
    is_furcation = np.array([kind == "furcation" for kind, _ in mesh.regions] or [False])
    bad_furcations = np.unique(region[bad & is_furcation[region]])
    width = int(section.max()) + 1 if section.size else 1
    key = region * width + section
    bad_sections = np.unique(key[bad & ~is_furcation[region]])
    flags[np.isin(region, bad_furcations) | np.isin(key, bad_sections)] = 1
    return flags


def mesh_surface(mesh, caps: bool = True, scaled_jacobian=None, face_cells=None):
    """The boundary of a HexMesh as quads, with the data of the cell under each face.

    Parameters
    ----------
    mesh : HexMesh.
    caps : include the inlet / outlet caps (default), not only the ``wall`` patch.
    scaled_jacobian : (H,) values to use (default ``mesh.scaled_jacobian()``).
    face_cells : (F,) :func:`boundary_face_cells` of the mesh when already known.

    Returns
    -------
    pyvista.PolyData of quads (only the boundary nodes).  Cell arrays: ``patch`` (index in
    ``mesh.patch_names``), ``cell`` (owning hexahedron), ``region``, ``region_kind``
    (0 vessel, 1 furcation), ``region_id``, ``section``, ``scaled_jacobian`` and
    ``quality_flag`` (see :func:`quality_flags`) of that hexahedron.  Point array
    ``mesh_node`` (index in ``mesh.points``).
    """
    from vascmesh.export.surface import surface_faces

    faces, patch = surface_faces(mesh, caps)
    all_owner = boundary_face_cells(mesh) if face_cells is None else np.asarray(face_cells, dtype=np.int64)
    if not caps:
        all_owner = all_owner[np.asarray(mesh.boundary_patch) == mesh.patch_names.index("wall")]
    nodes, inverse = np.unique(faces, return_inverse=True)
    quads = inverse.reshape(-1, 4).astype(np.int64)
    poly = _poly(mesh.points[nodes], faces=np.column_stack([np.full(quads.shape[0], 4, dtype=np.int64),
                                                            quads]).ravel())
    sj = mesh.scaled_jacobian() if scaled_jacobian is None else np.asarray(scaled_jacobian)
    owner = np.where(all_owner >= 0, all_owner, 0)
    region = np.asarray(mesh.cell_region, dtype=np.int64)[owner]
    kinds = np.array([0 if kind == "vessel" else 1 for kind, _ in mesh.regions] or [0], dtype=np.int64)
    ids = np.array([rid for _, rid in mesh.regions] or [0], dtype=np.int64)
    poly.cell_data["patch"] = np.asarray(patch, dtype=np.int64)
    poly.cell_data["cell"] = all_owner
    poly.cell_data["region"] = region
    poly.cell_data["region_kind"] = kinds[region]
    poly.cell_data["region_id"] = ids[region]
    poly.cell_data["section"] = np.asarray(mesh.cell_section, dtype=np.int64)[owner]
    poly.cell_data["scaled_jacobian"] = sj[owner]
    poly.cell_data["quality_flag"] = quality_flags(mesh, sj)[owner]
    poly.point_data["mesh_node"] = nodes.astype(np.int64)
    return poly


_FACE_ARRAYS = ("region_kind", "region_id", "section", "scaled_jacobian", "quality_flag", "patch")


def _coarse(index_count: int, stride: int) -> np.ndarray:
    """Every ``stride``-th index of ``range(index_count)``, the last one always included."""
    picked = np.arange(0, index_count, stride)
    return picked if picked[-1] == index_count - 1 else np.append(picked, index_count - 1)


def _part_faces(part, template, stride: int = 1) -> dict:
    """The boundary quads of a part as numpy arrays (see :func:`part_surface`)."""
    wall = np.asarray(template.wall)
    quads = np.asarray(template.quads)
    n_wall = wall.size
    edge_quads = template.wall_quads
    n_nodes = template.n_nodes
    vessel = hasattr(part, "vessel")
    if vessel:
        points = np.asarray(part.points).reshape(-1, 3)
        sweeps = [np.arange(part.points.shape[0] * n_nodes).reshape(-1, n_nodes)]
        qualities = [np.asarray(part.quality)]
    else:
        points = np.asarray(part.points)
        sweeps = [np.asarray(rows) for rows in part.sweeps]
        qualities = [np.asarray(q) for q in part.quality]
    # around the wall: node k to node k + stride (the template's wall edges when stride is 1)
    around = _coarse(n_wall + 1, stride) if stride > 1 else np.arange(n_wall + 1)
    w0, w1 = wall[around[:-1] % n_wall], wall[around[1:] % n_wall]
    faces, sj, section, flag, patch = [], [], [], [], []
    any_bad = any((q <= 0).any() for q in qualities)
    first = 0
    for rows, quality in zip(sweeps, qualities):
        n_pairs = rows.shape[0] - 1
        if n_pairs < 1:
            continue
        keep = _coarse(rows.shape[0], stride)
        a, b = rows[keep[:-1]], rows[keep[1:]]
        faces.append(np.stack([a[:, w0], a[:, w1], b[:, w1], b[:, w0]], axis=-1).reshape(-1, 4))
        # the worst fine cell under each coarse face (its sections, its wall edges)
        fine = quality[:, edge_quads]  # (pairs, n_wall)
        fine = np.minimum.reduceat(fine, keep[:-1], axis=0)
        fine = np.minimum.reduceat(fine, around[:-1], axis=1)
        sj.append(fine.reshape(-1))
        section.append(np.repeat(first + keep[:-1], w0.size))
        bad_section = np.maximum.reduceat((quality <= 0).any(axis=1).astype(np.int64), keep[:-1]) > 0
        flag.append(np.repeat(bad_section if vessel else np.full(keep.size - 1, any_bad), w0.size))
        patch.append(np.zeros((keep.size - 1) * w0.size, dtype=np.int64))
        first += n_pairs
    if vessel and stride == 1:
        rows, quality = sweeps[0], qualities[0]
        for at_end, row, qrow, flip in ((part.upstream is None, rows[0], quality[0], True),
                                        (part.downstream < 0, rows[-1], quality[-1], False)):
            if at_end:
                faces.append(row[quads][:, ::-1] if flip else row[quads])
                sj.append(qrow)
                section.append(np.full(quads.shape[0], 0 if flip else first - 1))
                flag.append(np.full(quads.shape[0], bool((qrow <= 0).any())))
                patch.append(np.ones(quads.shape[0], dtype=np.int64))
    faces = np.concatenate(faces) if faces else np.zeros((0, 4), dtype=np.int64)
    used, inverse = np.unique(faces, return_inverse=True)
    n = faces.shape[0]
    return {"points": points[used], "quads": inverse.reshape(-1, 4).astype(np.int64),
            "region_kind": np.full(n, 0 if vessel else 1, dtype=np.int64),
            "region_id": np.full(n, int(part.vessel if vessel else part.furcation), dtype=np.int64),
            "section": np.concatenate(section).astype(np.int64) if section else np.zeros(0, dtype=np.int64),
            "scaled_jacobian": np.concatenate(sj).astype(np.float64) if sj else np.zeros(0),
            "quality_flag": np.concatenate(flag).astype(np.int64) if flag else np.zeros(0, dtype=np.int64),
            "patch": np.concatenate(patch) if patch else np.zeros(0, dtype=np.int64)}


def _faces_polydata(points, quads, arrays: dict):
    """A PolyData of quads built straight from numpy (no legacy cell-array parsing: 0.5 M
    quads in a few milliseconds instead of ~60)."""
    import vtk
    from vtk.util import numpy_support as ns

    pv = _pv()
    poly = pv.PolyData()
    # VTK arrays share the numpy buffers (no copy); the buffers stay referenced by the
    # arrays' Python wrappers, which numpy_support keeps alive with the data set
    keep = []

    def share(values, array_type=None):
        values = np.ascontiguousarray(values)
        keep.append(values)
        return ns.numpy_to_vtk(values, deep=False, array_type=array_type)

    vtk_points = vtk.vtkPoints()
    vtk_points.SetData(share(np.asarray(points, dtype=np.float64)))
    poly.SetPoints(vtk_points)
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 4 * quads.shape[0] + 1, 4, dtype=np.int64)
    cells.SetData(share(offsets, vtk.VTK_ID_TYPE), share(np.asarray(quads, dtype=np.int64).ravel(), vtk.VTK_ID_TYPE))
    poly.SetPolys(cells)
    for name in _FACE_ARRAYS:
        array = share(arrays[name])
        array.SetName(name)
        poly.GetCellData().AddArray(array)
    poly._numpy_buffers = keep  # noqa: SLF001 - the arrays above point into these
    return poly


def part_surface(part, template, stride: int = 1):
    """The boundary of one mesh part (:mod:`vascmesh.mesh.parts`): its wall faces, and the
    inlet / outlet cap of a vessel part that starts at an inlet / ends at an outlet.

    The faces are those the assembly makes (``[a[e0], a[e1], b[e1], b[e0]]`` between
    consecutive sections over the template's wall edges, outward), on the part's own
    nodes, so a part's surface is known without assembling the whole mesh.

    Parameters
    ----------
    part : a ``VesselPart`` or ``FurcationPart``.
    template : the parts' ``SectionTemplate`` (``MeshParts.template``).
    stride : 1 for the mesh's own faces; k > 1 for a level of detail joining every k-th
        section and every k-th wall node (about k^2 fewer faces, no caps), each coarse face
        carrying the worst scaled Jacobian of the cells under it.

    Returns
    -------
    pyvista.PolyData of quads with cell arrays ``region_kind`` (0 vessel, 1 furcation),
    ``region_id``, ``section``, ``scaled_jacobian`` (of the cell under the face),
    ``quality_flag`` (see :func:`quality_flags`) and ``patch`` (0 wall, 1 cap).
    """
    faces = _part_faces(part, template, stride)
    return _faces_polydata(faces["points"], faces["quads"], faces)


def parts_surface(parts, cache: dict | None = None, stride: int = 1):
    """The boundary of a whole mesh from its parts (:class:`vascmesh.mesh.parts.MeshParts`).

    Parameters
    ----------
    parts : MeshParts (``HexMesh.parts`` of a mesh built with ``keep_parts=True``).
    cache : optional dict reused across calls (keyed by part object and stride): a remesh
        shares its untouched parts with the mesh it came from, so only the new parts are
        converted.  Entries of parts no longer present are dropped.
    stride : see :func:`part_surface` (> 1: a level of detail).

    Returns
    -------
    pyvista.PolyData of quads, the cell arrays of :func:`part_surface`.
    """
    cache = {} if cache is None else cache
    pieces, keep = [], {}
    for part in list(parts.furcations) + list(parts.vessels.values()):
        key = (id(part), stride)
        entry = cache.get(key)
        if entry is None or entry[0] is not part:
            entry = (part, _part_faces(part, parts.template, stride))
        keep[key] = entry
        pieces.append(entry[1])
    for key in [k for k in cache if k[1] == stride and k not in keep]:
        del cache[key]
    cache.update(keep)
    if not pieces:
        return _poly(np.zeros((0, 3)))
    offsets = np.cumsum([0] + [p["points"].shape[0] for p in pieces])
    points = np.concatenate([p["points"] for p in pieces])
    quads = np.concatenate([p["quads"] + off for p, off in zip(pieces, offsets[:-1])])
    arrays = {name: np.concatenate([p[name] for p in pieces]) for name in _FACE_ARRAYS}
    return _faces_polydata(points, quads, arrays)


def _part_quality(part) -> tuple:
    """(cells, min, sum, inverted, centre) of one part's scaled Jacobians."""
    values = [np.asarray(q).ravel() for q in part.quality] if not hasattr(part, "vessel") else \
        [np.asarray(part.quality).ravel()]
    q = np.concatenate(values) if values else np.zeros(0)
    centre = np.asarray(part.points).reshape(-1, 3).mean(axis=0)
    return (int(q.size), float(q.min()) if q.size else np.inf, float(q.sum()), int((q <= 0).sum()), centre)


def parts_quality(parts, cache: dict | None = None) -> dict:
    """Scaled-Jacobian figures of a mesh from its parts: cells, min, mean, inverted cells, and
    the parts holding inverted cells (``[(kind, id, cells, centre (3,))]``).

    ``cache`` (optional dict, part object id -> figures) is reused across calls, as in
    :func:`parts_surface`: after a remesh only the new parts are measured.
    """
    cache = {} if cache is None else cache
    figures, keep = [], {}
    for part in list(parts.furcations) + list(parts.vessels.values()):
        entry = cache.get(id(part))
        if entry is None or entry[0] is not part:
            entry = (part, _part_quality(part))
        keep[id(part)] = entry
        figures.append((part, entry[1]))
    cache.clear()
    cache.update(keep)
    cells = sum(f[0] for _, f in figures)
    total = sum(f[2] for _, f in figures)
    bad = [("vessel" if hasattr(p, "vessel") else "furcation", int(p.vessel if hasattr(p, "vessel") else p.furcation),
            f[3], f[4]) for p, f in figures if f[3]]
    bad.sort(key=lambda b: (b[0] != "furcation", b[1]))
    return {"cells": int(cells), "min": float(min((f[1] for _, f in figures), default=np.nan)),
            "mean": float(total / cells) if cells else float("nan"),
            "inverted": int(sum(f[3] for _, f in figures)), "invalid_parts": bad}


def mesh_part(mesh, vessels=(), furcations=()):
    """The hexahedra of some vessels and furcations as a ``pyvista.UnstructuredGrid``.

    Parameters
    ----------
    vessels, furcations : model vessel / furcation ids to keep.

    Returns
    -------
    UnstructuredGrid with the cell arrays of :func:`hex_grid` (its points are the used
    nodes only); empty when nothing matches.
    """
    from vascmesh.export.vtk import cell_arrays

    pv = _pv()
    wanted = {("vessel", int(v)) for v in vessels} | {("furcation", int(f)) for f in furcations}
    keep_region = np.array([tuple(r) in wanted for r in mesh.regions] or [False])
    keep = keep_region[np.asarray(mesh.cell_region, dtype=np.int64)]
    cells = np.asarray(mesh.hexahedra)[keep].astype(np.int64)
    nodes, inverse = np.unique(cells, return_inverse=True)
    grid = pv.UnstructuredGrid(np.column_stack([np.full(cells.shape[0], 8, dtype=np.int64),
                                                inverse.reshape(-1, 8)]).ravel(),
                               np.full(cells.shape[0], 12, dtype=np.uint8),
                               np.asarray(mesh.points[nodes], dtype=np.float64).reshape(-1, 3))
    for name, array in cell_arrays(mesh, mesh.scaled_jacobian()).items():
        grid.cell_data[name] = np.asarray(array)[keep]
    grid.point_data["mesh_node"] = nodes.astype(np.int64)
    return grid


def plane_cells(mesh, origin, normal, chunk: int = 1 << 20) -> np.ndarray:
    """Indices of the hexahedra that a plane crosses (nodes on both sides of it).

    Parameters
    ----------
    origin : (3,) a point of the plane, mm.  normal : (3,) its normal (any length).
    chunk : cells processed at once (bounds the working memory).
    """
    normal = np.asarray(normal, dtype=np.float64).reshape(3)
    normal = normal / np.linalg.norm(normal)
    height = (np.asarray(mesh.points, dtype=np.float64) - np.asarray(origin, dtype=np.float64)) @ normal
    height = height.astype(np.float32)
    hexes = np.asarray(mesh.hexahedra)
    found = []
    for start in range(0, hexes.shape[0], chunk):
        h = height[hexes[start:start + chunk]]
        found.append(start + np.flatnonzero((h.min(axis=1) <= 0) & (h.max(axis=1) >= 0)))
    return np.concatenate(found) if found else np.zeros(0, dtype=np.int64)


def cells_grid(mesh, cells):
    """Some hexahedra (indices) of a mesh as a ``pyvista.UnstructuredGrid`` with their
    ``scaled_jacobian``, ``region`` and ``quality_flag`` cell arrays."""
    pv = _pv()
    cells = np.asarray(cells, dtype=np.int64)
    conn = np.asarray(mesh.hexahedra)[cells].astype(np.int64)
    nodes, inverse = np.unique(conn, return_inverse=True)
    grid = pv.UnstructuredGrid(np.column_stack([np.full(cells.size, 8, dtype=np.int64),
                                                inverse.reshape(-1, 8)]).ravel(),
                               np.full(cells.size, 12, dtype=np.uint8),
                               np.asarray(mesh.points[nodes], dtype=np.float64).reshape(-1, 3))
    sj = mesh.scaled_jacobian()
    grid.cell_data["scaled_jacobian"] = sj[cells]
    grid.cell_data["region"] = np.asarray(mesh.cell_region, dtype=np.int64)[cells]
    grid.cell_data["quality_flag"] = quality_flags(mesh, sj)[cells]
    return grid


def region_centres(mesh) -> np.ndarray:
    """(R, 3) the mean node position of each region of the mesh (where a viewer looks at it)."""
    region = np.asarray(mesh.cell_region, dtype=np.int64)
    first_nodes = np.asarray(mesh.points)[np.asarray(mesh.hexahedra)[:, 0]]
    counts = np.bincount(region, minlength=len(mesh.regions)).astype(np.float64)
    sums = np.column_stack([np.bincount(region, weights=first_nodes[:, k], minlength=len(mesh.regions))
                            for k in range(3)])
    return sums / np.maximum(counts, 1.0)[:, None]


# --------------------------------------------------------------------- images
def image_slice_plane(slice_, window="auto", reference=None):
    """An oblique image :class:`~vascmesh.image.Slice` as a textured quad.

    Returns
    -------
    (plane, rgba): a ``pyvista.PolyData`` quad spanning the slice's world corners with
    texture coordinates, and the (rows, cols, 4) uint8 RGBA picture to texture it with
    (grey through ``window``, alpha 0 where the plane leaves the image).  Note that VTK
    textures start at the bottom row: pass ``rgba[::-1]`` to ``vtkImageData``.
    """
    from vascmesh.image.png import to_uint8

    grey = to_uint8(slice_.data, window, reference)
    rgba = np.empty(grey.shape + (4,), dtype=np.uint8)
    rgba[..., :3] = grey[..., None]
    rgba[..., 3] = np.where(np.isfinite(slice_.data), 255, 0)
    corners = np.asarray(slice_.corners_mm, dtype=np.float64)
    plane = _poly(corners, faces=np.array([4, 0, 1, 2, 3]))
    plane.active_texture_coordinates = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)
    return plane, rgba


def orientation_labels(u_axis, v_axis) -> dict:
    """Radiological orientation letters at the edges of a slice picture.

    Parameters
    ----------
    u_axis : (3,) RAS direction of increasing column (picture right).
    v_axis : (3,) RAS direction of decreasing row (picture up).

    Returns
    -------
    ``{"right", "left", "top", "bottom"}`` -> letters among R/L, A/P, S/I, the dominant
    RAS direction first (e.g. ``"SA"`` for a direction mostly superior, partly anterior).
    """
    def letters(direction):
        direction = np.asarray(direction, dtype=np.float64)
        names = (("R", "L"), ("A", "P"), ("S", "I"))
        order = np.argsort(-np.abs(direction))
        out = ""
        for axis in order:
            if abs(direction[axis]) >= 0.25 * np.abs(direction).max() and abs(direction[axis]) > 1e-6:
                out += names[axis][0] if direction[axis] > 0 else names[axis][1]
        return out[:2]

    return {"right": letters(u_axis), "left": letters(-np.asarray(u_axis)),
            "top": letters(v_axis), "bottom": letters(-np.asarray(v_axis))}


__all__ = [
    "KEY_KINDS", "MODEL_KINDS", "MODEL_KEY_KINDS",
    "network_points", "network_lines", "topology_key_points", "topology_branches", "topology_angles",
    "model_polydata", "model_curves", "model_curve_samples", "control_points", "control_polygons",
    "model_key_points",
    "model_sections", "model_angles",
    "hex_grid", "boundary_face_cells", "quality_flags", "mesh_surface", "part_surface", "parts_surface",
    "parts_quality", "mesh_part", "plane_cells",
    "cells_grid", "region_centres", "image_slice_plane", "orientation_labels",
]
