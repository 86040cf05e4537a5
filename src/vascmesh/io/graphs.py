"""Vessel graphs: VesselVio / VesselGraph CSV tables and VascuSynth GXL (read only).

VesselVio / VesselGraph CSV
---------------------------
Two ``;``-separated tables with a header row (``,`` is accepted when the header has
no ``;``): ``vertices.csv`` (columns ``id``, ``pos_x``, ``pos_y``, ``pos_z``; other
columns ignored) and ``edges.csv`` (``node1id``, ``node2id`` and a radius column:
``avgRadiusAvg`` -- the mean over the edge's voxels of the mean lumen radius -- or
else ``radius``, ``avgRadius``, ``meanRadius``, ``radius_avg``).  Reading either
table finds the other by swapping ``vertices`` <-> ``edges`` (or ``nodes`` <->
``edges``) in the file name.  Positions and radii are taken as written (VesselGraph
tables are in voxels: pass ``voxel_size_mm`` to scale both).

The graph is undirected, may contain loops, parallel edges, self-loops and
isolated vertices.  Self-loops and isolated vertices are dropped and parallel
edges merged (reported); loops are kept and counted in a warning.

VascuSynth GXL (``.gxl``, ``.gxl.xml``)
--------------------------------------
``<node id=..>`` with an attribute ``position`` (a ``tup`` of three floats, in
voxels of VascuSynth's oxygenation map) and ``<edge from=.. to=..>`` with
attributes ``radius`` and ``flow``.  Edges are directed from -> to, in the flow
direction, and are kept so (unless ``inlet`` is given: then they are re-oriented
away from that point).  VascuSynth tests a point against a segment as
``distance_in_voxels x VOXEL_WIDTH <= radius`` (``TreeDrawer::inTube``): the radius
is in the physical unit of ``VOXEL_WIDTH`` (its parameter file), not in voxels.  So
positions are multiplied by ``voxel_width`` (that ``VOXEL_WIDTH``; default 1,
reported) and radii are kept; ``units`` then converts both to mm.

Radii per edge, mapped to points
--------------------------------
Both formats give one radius per edge (a vessel segment between two nodes), and
a Network needs one per point:

- directed trees (GXL): a node takes the radius of the segment that ends at it
  (the mean, at a rare node with several), the root takes the largest radius of
  the segments leaving it.  This is SWC's convention (a point's radius is that of
  the segment joining it to its parent), so a tree round-trips through SWC with
  every segment's radius intact, and a daughter's radius never leaks upstream
  into the furcation point.
- undirected graphs (CSV): a point takes the mean of its incident edges' radii.
  There is no parent segment to prefer; the mean is symmetric, exact along an
  unbranched vessel of uniform radius, and lies between the radii that meet at a
  junction.  The flow direction is then derived from these radii
  (:func:`vascmesh.io.repair.orient_from_inlets`: each component's end point with
  the largest radius is its inlet, unless ``inlet`` is given).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scipy import sparse
from scipy.sparse import csgraph

from vascmesh import limits
from vascmesh.errors import ReadError, WriteError
from vascmesh.io._files import read_bytes, read_text
from vascmesh.io._parse import check_points, exact_integers, first_non_number
from vascmesh.io.repair import orient_from_inlets, repair_zero_radii, with_loop_warning
from vascmesh.io.text import same_case
from vascmesh.network import Network

RADIUS_COLUMNS = ("avgRadiusAvg", "radius", "avgRadius", "meanRadius", "radius_avg", "mean_radius")


# ------------------------------------------------------------------------ CSV
def csv_pair(path) -> tuple[Path, Path]:
    """``(vertices, edges)`` paths of the CSV pair that ``path`` belongs to."""
    path = Path(path)
    name = path.name
    low = name.lower()
    for vertex_word in ("vertices", "nodes"):
        for mine, other in ((vertex_word, "edges"), ("edges", vertex_word)):
            at = low.rfind(mine)
            if at < 0:
                continue
            partner = path.with_name(name[:at] + same_case(name[at:at + len(mine)], other) + name[at + len(mine):])
            if mine == "edges" and not partner.exists():
                continue  # try the other vertex word
            return (path, partner) if mine != "edges" else (partner, path)
    raise ReadError(path, "not a VesselGraph table: the name must contain 'vertices' (or 'nodes') or 'edges'")


def _read_csv(path: Path, needed: dict[str, tuple[str, ...]]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Columns of a delimited table with a header, as floats, and the 1-based line of each row.

    ``needed`` maps a role to the accepted column names (first present wins).
    """
    text = read_text(path, ReadError)
    lines = text.splitlines()
    numbered = [(k, ln) for k, ln in enumerate(lines, start=1) if ln.strip()]
    if not numbered:
        raise ReadError(path, "empty file: no header line", line=1)
    header_line, header = numbered[0]
    sep = ";" if ";" in header else ","
    names = [h.strip() for h in header.split(sep)]
    picked = {}
    for role, accepted in needed.items():
        found = next((names.index(a) for a in accepted if a in names), None)
        if found is None:
            raise ReadError(path, f"no {role} column (expected one of {', '.join(accepted)}; "
                                  f"the header has {', '.join(names)})", line=header_line)
        picked[role] = found
    body = numbered[1:]
    if not body:
        raise ReadError(path, "no data row after the header", line=header_line)
    message = limits.exceeds("max_points", len(body))
    if message is not None:
        raise ReadError(path, f"{len(body):,} data rows: {message}")
    numbers = np.fromiter((k for k, _ in body), dtype=np.int64, count=len(body))
    rows = [ln.split(sep) for _, ln in body]
    counts = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(counts != len(names))
    if bad.size:
        k = int(bad[0])
        raise ReadError(path, f"expected {len(names)} fields like the header, found {counts[k]}",
                        line=int(numbers[k]))
    out = {}
    for role, c in picked.items():
        column = [r[c].strip() for r in rows]
        try:
            values = np.array(column, dtype=np.float64)
        except ValueError:
            bad = first_non_number([token] for token in column)
            if bad is None:  # pragma: no cover
                raise
            k, _, token = bad
            raise ReadError(path, f"not a number in column {names[c]!r}: {token!r}", line=int(numbers[k])) from None
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ReadError(path, f"not a finite number (NaN or inf) in column {names[c]!r}: {column[bad[0]]!r}",
                            line=int(numbers[bad[0]]))
        out[role] = values
        out[role + "_text"] = column
    return out, numbers


def _as_ids(path, values: np.ndarray, numbers: np.ndarray, name: str, text=None) -> np.ndarray:
    """Integer ids as exact int64 (re-parsed from ``text`` beyond 2^53; beyond int64 an error)."""
    bad = np.flatnonzero(values != np.round(values))
    if bad.size:
        raise ReadError(path, f"{name} must be an integer, found {values[bad[0]]:g}", line=int(numbers[bad[0]]))
    rows = [[t] for t in text] if text is not None else [[f"{v:.0f}"] for v in values]
    return exact_integers(path, values, rows, numbers, 0, name)


def _check_voxel_size(path, value, name: str = "voxel_size_mm") -> float:
    try:
        size = float(value)
    except (TypeError, ValueError):
        raise ReadError(path, f"{name} must be a number, got {value!r}", element=name) from None
    if not np.isfinite(size) or size <= 0 or size > limits.current().max_coordinate_mm:
        raise ReadError(path, f"{name} must be a finite number > 0, got {value!r}", element=name)
    return size


#: a segment this many radii long (the median) suggests positions and radii in different units
LONG_SEGMENT_RADII = 50.0


def _voxel_width_note(positions, edges, edge_radius, voxel_width: float) -> str:
    """The warning that says how VascuSynth positions were scaled, with a hint when the
    median segment is so long for its radius that VOXEL_WIDTH was probably not given."""
    note = (f"VascuSynth positions are in map voxels: multiplied by voxel_width = {voxel_width:g} "
            "(VOXEL_WIDTH of its parameter file); radii kept, in VOXEL_WIDTH's unit")
    length = np.linalg.norm(positions[edges[:, 1]] - positions[edges[:, 0]], axis=1)
    positive = edge_radius > 0
    if positive.any():
        ratio = float(np.median(length[positive] / edge_radius[positive]))
        if ratio > LONG_SEGMENT_RADII:
            note += (f"; the median segment is {ratio:.0f} radii long: if VOXEL_WIDTH is not 1, pass it "
                     "(--voxel-size W, with --units for its unit)")
    return note


def read_csv(path, inlet: int | None = None, voxel_size_mm: float = 1.0) -> Network:
    """Read a VesselVio / VesselGraph ``vertices.csv`` + ``edges.csv`` pair (either file names the pair).

    Parameters
    ----------
    path : either table.
    inlet : the *id* (``id`` column of the vertex table) of the inlet vertex;
        default: the end point with the largest radius of each component.
    voxel_size_mm : length of one file unit in mm-per-unit, applied to positions
        and radii (1: taken as written).

    Returns
    -------
    Network (edges oriented downstream; may contain loops, reported).

    Raises
    ------
    ReadError : a table is missing or empty; a header lacks a needed column; a row
        has the wrong field count, text or NaN/inf in a number field, a negative
        radius, a duplicate vertex id, or an edge to a vertex that does not exist.
        The message gives the file and line.
    """
    voxel_size_mm = _check_voxel_size(path, voxel_size_mm)
    vertices_path, edges_path = csv_pair(path)
    for p in (vertices_path, edges_path):
        if not p.exists():
            raise ReadError(p, f"the other table of the VesselGraph pair of {Path(path).name} does not exist")
    vertices, vertex_lines = _read_csv(vertices_path, {
        "id": ("id", "node_id"), "x": ("pos_x", "x", "X"), "y": ("pos_y", "y", "Y"), "z": ("pos_z", "z", "Z")})
    edges_table, edge_lines = _read_csv(edges_path, {
        "node1": ("node1id", "node1", "source", "n1"), "node2": ("node2id", "node2", "target", "n2"),
        "radius": RADIUS_COLUMNS})
    ids = _as_ids(vertices_path, vertices["id"], vertex_lines, "id", vertices["id_text"])
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        a, b = sorted(order[dup[0]:dup[0] + 2])
        raise ReadError(vertices_path, f"duplicate vertex id {ids[b]} (first on line {vertex_lines[a]})",
                        line=int(vertex_lines[b]))
    ends = np.stack([_as_ids(edges_path, edges_table["node1"], edge_lines, "node1id", edges_table["node1_text"]),
                     _as_ids(edges_path, edges_table["node2"], edge_lines, "node2id", edges_table["node2_text"])],
                    axis=1)
    where = np.minimum(np.searchsorted(sorted_ids, ends), len(ids) - 1)
    found = sorted_ids[where] == ends
    if not found.all():
        k, c = (int(v) for v in np.argwhere(~found)[0])
        raise ReadError(edges_path, f"vertex {ends[k, c]} does not exist in {vertices_path.name}",
                        line=int(edge_lines[k]))
    edge_radius = edges_table["radius"]
    neg = np.flatnonzero(edge_radius < 0)
    if neg.size:
        raise ReadError(edges_path, f"negative radius {edge_radius[neg[0]]:g}", line=int(edge_lines[neg[0]]))
    edges = order[where]
    positions = np.stack([vertices["x"], vertices["y"], vertices["z"]], axis=1) * voxel_size_mm
    check_points(vertices_path, positions, None, vertex_lines)
    check_points(edges_path, np.zeros((edge_radius.shape[0], 3)), edge_radius * voxel_size_mm, edge_lines)
    warnings = [f"positions and radii taken as written x {voxel_size_mm:g} mm (VesselGraph tables are "
                "usually in voxels: pass voxel_size_mm= to scale)"]
    inlet_index = None
    if inlet is not None:
        at = np.searchsorted(sorted_ids, int(inlet))
        if at >= len(ids) or sorted_ids[at] != int(inlet):
            raise ReadError(vertices_path, f"inlet vertex {inlet} does not exist", element="inlet")
        inlet_index = int(order[at])
    network, notes = _undirected_network(vertices_path, positions, edges, edge_radius * voxel_size_mm, inlet_index)
    return Network(network.positions, network.radii, network.edges, tuple(warnings) + tuple(notes),
                   str(vertices_path))


def _undirected_network(path, positions, edges, edge_radius, inlet_index):
    """Network from undirected edges with per-edge radii: drop self-loops and isolated
    points, merge parallel edges, point radius = mean of incident edges, orient."""
    notes = []
    n = positions.shape[0]
    self_loop = edges[:, 0] == edges[:, 1]
    if self_loop.any():
        notes.append(f"dropped {int(self_loop.sum())} self-loop edge(s) (an edge from a vertex to itself)")
        edges, edge_radius = edges[~self_loop], edge_radius[~self_loop]
    key = np.sort(edges, axis=1)
    unique_key, first = np.unique(key, axis=0, return_index=True)
    if len(unique_key) < len(key):
        notes.append(f"merged {len(key) - len(unique_key)} parallel edge(s) joining the same two vertices")
    sums = np.bincount(edges.ravel(), weights=np.repeat(edge_radius, 2), minlength=n)
    counts = np.bincount(edges.ravel(), minlength=n)
    radii = sums / np.maximum(counts, 1)
    edges = edges[np.sort(first)]
    network = Network(positions, radii, edges)
    isolated = counts == 0
    if inlet_index is not None and isolated[inlet_index]:
        raise ReadError(path, f"the inlet vertex (row {inlet_index}) has no edge", element="inlet")
    if isolated.any():
        network, old_to_new = network.subnetwork(~isolated)
        notes.append(f"dropped {int(isolated.sum())} isolated vertices (no edge)")
        inlet_index = None if inlet_index is None else int(old_to_new[inlet_index])
    repaired = repair_zero_radii(network, None, path)
    notes.extend(repaired.warnings[len(network.warnings):])
    network = repaired
    directed, more = orient_from_inlets(network.positions, network.radii, network.edges, inlet_index)
    out = Network(network.positions, network.radii, directed)
    return out, notes + list(more) + list(with_loop_warning(out).warnings)


# ------------------------------------------------------------------------ GXL
def _attr_value(attr):
    """The value of a GXL ``<attr>``: a float, a string, or a tuple of floats."""
    child = next(iter(attr), None)
    if child is None:
        return None
    if child.tag == "tup":
        return [c.text for c in child]
    return child.text


def read_gxl(path, inlet: int | None = None, voxel_width: float = 1.0) -> Network:
    """Read a VascuSynth GXL tree (``.gxl`` or ``.gxl.xml``).

    Parameters
    ----------
    path : the GXL file.
    inlet : index of the inlet node in file order (0-based); default: the
        file's edge directions are kept (flow from the root).
    voxel_width : VascuSynth's ``VOXEL_WIDTH``: one map voxel in the radius's unit;
        positions are multiplied by it, radii kept (default 1: positions as written).

    Returns
    -------
    Network, nodes in file order, edges from -> to, in the radius's unit.

    Raises
    ------
    ReadError : empty file, malformed XML (with its line), a node without a
        3-float position, an edge without ``from``/``to`` or radius, an edge to an
        unknown node, a duplicate node id, NaN/inf, a negative radius; the
        message names the line or the node/edge id.
    """
    import xml.etree.ElementTree as ET

    path = Path(path)
    voxel_width = _check_voxel_size(path, voxel_width, "voxel_width")
    data = read_bytes(path, ReadError, text=True)
    if not data.strip():
        raise ReadError(path, "empty file", line=1)
    if b"<!ENTITY" in data:
        # entity expansion is how an XML bomb inflates a few kB into gigabytes
        raise ReadError(path, "XML entity declarations (<!ENTITY) are refused", line=data[:data.find(b"<!ENTITY")]
                        .count(b"\n") + 1)
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        line, column = exc.position
        reason = str(exc).split(": line ", 1)[0]
        raise ReadError(path, f"malformed XML, column {column}: {reason}", line=line) from None
    graph = root.find("graph") if root.tag == "gxl" else None
    if graph is None:
        raise ReadError(path, f"not a GXL graph (root element <{root.tag}>, expected <gxl><graph>)", element="<gxl>")
    index: dict[str, int] = {}
    positions = []
    for node in graph.iter("node"):
        nid = node.get("id")
        if nid is None:
            raise ReadError(path, "a <node> without an id", element=f"node #{len(positions)}")
        if nid in index:
            raise ReadError(path, "duplicate node id", element=f"node {nid}")
        attrs = {a.get("name", "").strip(): a for a in node.iter("attr")}
        value = _attr_value(attrs["position"]) if "position" in attrs else None
        if not isinstance(value, list) or len(value) != 3:
            raise ReadError(path, "no position (a tup of three floats)", element=f"node {nid}")
        try:
            xyz = [float(v) for v in value]
        except (TypeError, ValueError):
            raise ReadError(path, f"position is not three numbers: {value}", element=f"node {nid}") from None
        if not np.isfinite(xyz).all():
            raise ReadError(path, f"position is not finite: {xyz}", element=f"node {nid}")
        if np.abs(np.asarray(xyz) * voxel_width).max() > limits.current().max_coordinate_mm:
            raise ReadError(path, f"position {xyz} is beyond the limit max_coordinate_mm = "
                                  f"{limits.current().max_coordinate_mm:g} ({limits.how_to_raise('max_coordinate_mm')})",
                            element=f"node {nid}")
        index[nid] = len(positions)
        positions.append(xyz)
    if not positions:
        raise ReadError(path, "no <node> in the graph", element="<graph>")
    edges, edge_radius, edge_ids = [], [], []
    for edge in graph.iter("edge"):
        eid = edge.get("id", f"#{len(edges)}")
        ends = edge.get("from"), edge.get("to")
        if None in ends:
            raise ReadError(path, "an edge needs 'from' and 'to'", element=f"edge {eid}")
        for end in ends:
            if end not in index:
                raise ReadError(path, f"node {end} does not exist", element=f"edge {eid}")
        attrs = {a.get("name", "").strip(): a for a in edge.iter("attr")}
        value = _attr_value(attrs["radius"]) if "radius" in attrs else None
        try:
            r = float(value)
        except (TypeError, ValueError):
            raise ReadError(path, f"no numeric radius (found {value!r})", element=f"edge {eid}") from None
        if not np.isfinite(r):
            raise ReadError(path, f"radius is not finite: {r}", element=f"edge {eid}")
        if r < 0:
            raise ReadError(path, f"negative radius {r:g}", element=f"edge {eid}")
        if r > limits.current().max_radius_mm:
            raise ReadError(path, f"radius {r:g} is beyond the limit max_radius_mm = "
                                  f"{limits.current().max_radius_mm:g} ({limits.how_to_raise('max_radius_mm')})",
                            element=f"edge {eid}")
        edges.append((index[ends[0]], index[ends[1]]))
        edge_radius.append(r)
        edge_ids.append(f"edge {eid}")
    if not edges:
        raise ReadError(path, "no <edge> in the graph", element="<graph>")
    positions = np.asarray(positions) * voxel_width
    edges = np.asarray(edges, dtype=np.int64)
    edge_radius = np.asarray(edge_radius)
    n = positions.shape[0]
    warnings = [_voxel_width_note(positions, edges, edge_radius, voxel_width)]
    if inlet is not None:
        if not 0 <= int(inlet) < n:
            raise ReadError(path, f"inlet {inlet} is not a node index (0..{n - 1})", element="inlet")
        network, notes = _undirected_network(path, positions, edges, edge_radius, int(inlet))
        return Network(network.positions, network.radii, network.edges, tuple(warnings + notes), str(path))
    return _directed_tree(path, positions, edges, edge_radius, edge_ids, warnings)


def _directed_tree(path, positions, edges, edge_radius, edge_ids, warnings) -> Network:
    """The directed GXL graph as a Network: self-loops dropped, parallel edges merged
    (mean radius), r = 0 repaired, isolated nodes dropped (all reported); a directed
    cycle (flow without a root) is an error naming one of its nodes."""
    n = positions.shape[0]
    warnings = list(warnings)
    self_loop = edges[:, 0] == edges[:, 1]
    if self_loop.any():
        warnings.append(f"dropped {int(self_loop.sum())} self-loop edge(s) (an edge from a node to itself), "
                        f"first {edge_ids[int(np.flatnonzero(self_loop)[0])]}")
        keep = ~self_loop
        edges, edge_radius, edge_ids = edges[keep], edge_radius[keep], [e for e, k in zip(edge_ids, keep) if k]
    if edges.shape[0] == 0:
        raise ReadError(path, "no edge joins two different nodes", element="<graph>")
    unique, first, inverse = np.unique(edges, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if unique.shape[0] < edges.shape[0]:
        warnings.append(f"merged {edges.shape[0] - unique.shape[0]} parallel edge(s) joining the same two nodes "
                        "(radius: their mean)")
        edge_radius = np.bincount(inverse, weights=edge_radius) / np.bincount(inverse)
        order = np.argsort(first, kind="stable")
        edges, edge_radius = unique[order], edge_radius[order]
        edge_ids = [edge_ids[i] for i in np.sort(first)]
    # a directed cycle: a strongly connected component of more than one node
    graph = sparse.coo_matrix((np.ones(edges.shape[0]), (edges[:, 0], edges[:, 1])), shape=(n, n))
    count, component = csgraph.connected_components(graph, directed=True, connection="strong")
    if count < n:
        sizes = np.bincount(component)
        node = int(np.flatnonzero(sizes[component] > 1)[0])
        raise ReadError(path, f"directed cycle: following the flow from node {node} (file order) comes back to it; "
                              "a VascuSynth tree has a root and no cycle", element=f"node #{node}")
    # Directed: radius of the segment ending at a node; roots take their largest outgoing segment.
    dst, src = edges[:, 1], edges[:, 0]
    in_sum = np.bincount(dst, weights=edge_radius, minlength=n)
    in_count = np.bincount(dst, minlength=n)
    out_max = np.zeros(n)
    np.maximum.at(out_max, src, edge_radius)
    radii = np.where(in_count > 0, in_sum / np.maximum(in_count, 1), out_max)
    network = Network(positions, radii, edges, tuple(warnings), str(path))
    isolated = (in_count == 0) & (np.bincount(src, minlength=n) == 0)
    if isolated.any():
        network, _ = network.subnetwork(~isolated)
        network = network.with_warnings(f"dropped {int(isolated.sum())} isolated nodes (no edge)")
    network = repair_zero_radii(network, None, path)
    return with_loop_warning(network)


# ------------------------------------------------------------------- dispatch
def read(path, inlet: int | None = None, voxel_size: float | None = None, **options) -> Network:
    """Read a vessel graph: ``.csv`` (VesselGraph pair) or ``.gxl`` / ``.gxl.xml`` (VascuSynth).

    ``voxel_size`` (the CLI's ``--voxel-size``) is each format's voxel: VesselGraph's
    ``voxel_size_mm`` (positions and radii in voxels) or VascuSynth's ``voxel_width``
    (positions in voxels, radii in VOXEL_WIDTH's unit).  See :func:`read_csv` and
    :func:`read_gxl` for the other parameters and the errors.
    """
    path = Path(path)
    low = path.name.lower()
    if low.endswith(".csv"):
        if voxel_size is not None:
            options["voxel_size_mm"] = voxel_size
        return read_csv(path, inlet=inlet, **options)
    if low.endswith(".gxl") or low.endswith(".xml"):
        if voxel_size is not None:
            options["voxel_width"] = voxel_size
        return read_gxl(path, inlet=inlet, **options)
    raise ReadError(path, "not a vessel-graph file (.csv, .gxl, .gxl.xml)")


def write(network: Network, path) -> None:
    """Graph formats are read only.

    Raises
    ------
    WriteError : always; write ``.swc`` or ``.vtp`` instead.
    """
    raise WriteError(f"{path}: VesselGraph CSV and GXL are read-only in vascmesh; write .swc or .vtp instead")
