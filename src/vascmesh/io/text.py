"""Plain-text centerline formats: the ideal-network file, and vascularmd's node/edge pair.

A ``.txt`` file whose name ends in ``_nds.txt`` or ``_edg.txt`` is one half of a
vascularmd node/edge pair; any other ``.txt`` file is an ideal-network file.
Blank lines and ``#`` comments are skipped in both; columns are separated by
spaces and/or tabs.

Ideal network: one straight branch per line
-------------------------------------------
``id length radius n_points angle_deg parent_id [azimuth_deg]``

- ``id``: integer, unique.  ``parent_id``: the id of the parent branch, or -1 for
  the root.  Exactly one root; parents may be listed before or after their
  children (the file is read in topological order); a cycle of parents is an error.
- ``length`` (> 0) and ``radius`` (> 0) in the file's length unit (mm by default);
  the radius is uniform along the branch.
- ``n_points`` (integer >= 2) counts the branch's points *including its start
  point*.  The root's points are (0, 0, 0) and n_points - 1 more, evenly spaced;
  a child starts at its parent's end point (shared, with the parent's radius) and
  adds n_points - 1 new points, evenly spaced over its length.
- Frames: the root runs along +x with reference normal u = +y.  Each branch has a
  direction p and a normal u (w = p x u).  A child's direction is
  ``d = cos(angle) p + sin(angle) (cos(azimuth) u + sin(azimuth) w)``, and its
  normal is u rotated by the rotation that takes p to d (about the axis p x d, by
  the angle; when angle = 0, u rotated by the azimuth about p).  With azimuth 0
  (or no 7th column) every branch stays in the z = 0 plane and ``angle`` is a
  rotation about +z, as in vascularmd; the azimuth turns the daughter out of that
  plane, around its parent's axis.
- Reading only; :func:`write` writes node/edge pairs.

vascularmd node/edge pair
-------------------------
``NAME_nds.txt``: ``x y z r`` per line, one point per line (point i is line i);
``NAME_edg.txt``: ``i j`` per line, 0-based point indices.  Reading either file
finds the other.  Edges are undirected: they are oriented away from the inlet, the
end point with the largest radius unless ``inlet`` (a point index) is given.
Repairs (reported): coincident points merged, r = 0 replaced by the neighbours' mean.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vascmesh import limits
from vascmesh.errors import ReadError, WriteError
from vascmesh.io._atomic import atomic_open
from vascmesh.io._files import read_text
from vascmesh.io._parse import check_points, exact_integers, first_non_number
from vascmesh.io.repair import forest_depths, merge_coincident, orient_network, repair_zero_radii
from vascmesh.network import Network

IDEAL_COLUMNS = ("id", "length", "radius", "n_points", "angle_deg", "parent_id", "azimuth_deg")


# ------------------------------------------------------------------ number tables
def read_rows(path, what: str) -> tuple[list[list[str]], np.ndarray]:
    """Tokens of every data line of a text file and their 1-based line numbers.

    Blank lines and ``#`` comments are skipped.  Raises ReadError for a missing or
    empty file (``what`` names the expected content in the message).
    """
    text = read_text(path, ReadError)
    rows, numbers = [], []
    for k, line in enumerate(text.splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if tokens:
            rows.append(tokens)
            numbers.append(k)
    if not rows:
        raise ReadError(path, f"empty file: no {what} line", line=1)
    return rows, np.asarray(numbers, dtype=np.int64)


def parse_numbers(path, rows: list[list[str]], numbers: np.ndarray, columns: tuple[int, ...],
                  names: tuple[str, ...]) -> np.ndarray:
    """Parse rows of numbers into an (n, max(columns)) float table, NaN where an
    optional trailing column is absent.

    Raises ReadError naming the line for a wrong column count, text in a number
    field, or NaN/inf.
    """
    width = max(columns)
    counts = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(~np.isin(counts, columns))
    if bad.size:
        k = int(bad[0])
        expected = " or ".join(str(c) for c in columns)
        raise ReadError(path, f"expected {expected} columns ({' '.join(names[:width])}), found {counts[k]}: "
                              f"{' '.join(rows[k])!r}", line=int(numbers[k]))
    short = np.flatnonzero(counts < width)
    if short.size == len(rows) and (counts == counts[0]).all():
        padded = rows  # every row lacks the same optional columns: padded below, in numpy
    else:
        padded = list(rows)
        for k in short:  # only the rows without the optional trailing columns
            padded[k] = rows[k] + ["nan"] * (width - len(rows[k]))
    try:
        table = np.array(padded, dtype=np.float64)
        if table.shape[1] < width:
            table = np.hstack([table, np.full((table.shape[0], width - table.shape[1]), np.nan)])
    except ValueError:
        bad = first_non_number(rows)
        if bad is None:  # pragma: no cover
            raise ReadError(path, "could not parse the numbers") from None
        k, c, token = bad
        raise ReadError(path, f"not a number in column {c + 1} ({names[c]}): {token!r}",
                        line=int(numbers[k])) from None
    present = np.arange(width)[None, :] < counts[:, None]
    bad_cell = present & ~np.isfinite(table)
    if bad_cell.any():
        k, c = (int(v) for v in np.argwhere(bad_cell)[0])
        raise ReadError(path, f"not a finite number (NaN or inf) in column {c + 1} ({names[c]}): {rows[k][c]!r}",
                        line=int(numbers[k]))
    return table


def _integers(path, values: np.ndarray, numbers: np.ndarray, name: str, rows=None, column: int = 0) -> np.ndarray:
    """Integer column as int64 (exactly, from the text, when ``rows`` is given and values pass 2^53)."""
    bad = np.flatnonzero(values != np.round(values))
    if bad.size:
        raise ReadError(path, f"{name} must be an integer, found {values[bad[0]]:g}", line=int(numbers[bad[0]]))
    if rows is not None:
        return exact_integers(path, values, rows, numbers, column, name)
    big = np.flatnonzero(np.abs(values) >= 2.0**53)
    if big.size:
        raise ReadError(path, f"{name} {values[big[0]]:g} is too large", line=int(numbers[big[0]]))
    return values.astype(np.int64)


# ------------------------------------------------------------------ ideal network
def _rotate(vectors: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of ``vectors`` about the unit ``axis`` by ``angle`` (radians)."""
    c, s = np.cos(angle), np.sin(angle)
    return vectors * c + np.cross(axis, vectors) * s + np.outer(vectors @ axis, axis) * (1.0 - c)


def child_frame(p: np.ndarray, u: np.ndarray, angle_deg: float, azimuth_deg: float = 0.0):
    """Direction and normal of a daughter branch in the ideal-network convention.

    Parameters
    ----------
    p, u : (3,) unit direction and unit normal of the parent (orthogonal).
    angle_deg : angle between the parent's and the daughter's directions, degrees.
    azimuth_deg : out-of-plane angle about the parent's axis, degrees (0: in the
        plane spanned by p and u).

    Returns
    -------
    (d, u_child) : the daughter's unit direction and unit normal.
    """
    a, phi = np.radians(angle_deg), np.radians(azimuth_deg)
    w = np.cross(p, u)
    d = np.cos(a) * p + np.sin(a) * (np.cos(phi) * u + np.sin(phi) * w)
    if angle_deg == 0.0:
        u_child = _rotate(u[None, :], p, phi)[0]
    else:
        # p x d = sin(a) (cos(phi) w - sin(phi) u): a rotation by +a about this unit
        # axis takes p to d for either sign of a.
        axis = np.cos(phi) * w - np.sin(phi) * u
        u_child = _rotate(u[None, :], axis, a)[0]
    d /= np.linalg.norm(d)
    u_child -= (u_child @ d) * d  # remove round-off so the frame stays orthonormal
    return d, u_child / np.linalg.norm(u_child)


def _parents_first(path, ids: np.ndarray, parents: np.ndarray, numbers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row of each branch's parent (-1 for the root) and an order with parents first."""
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        a, b = sorted(order[dup[0]:dup[0] + 2])
        raise ReadError(path, f"duplicate branch id {ids[b]} (first on line {numbers[a]})", line=int(numbers[b]))
    is_root = parents < 0
    bad = np.flatnonzero(is_root & (parents != -1))
    if bad.size:
        raise ReadError(path, f"parent_id {parents[bad[0]]}: use -1 for the root", line=int(numbers[bad[0]]))
    roots = np.flatnonzero(is_root)
    if roots.size == 0:
        raise ReadError(path, "no root branch (a line with parent_id -1)", line=int(numbers[0]))
    if roots.size > 1:
        raise ReadError(path, f"a second root branch (parent_id -1; the first is on line {numbers[roots[0]]}): "
                              "an ideal network has one root", line=int(numbers[roots[1]]))
    where = np.minimum(np.searchsorted(sorted_ids, parents), len(ids) - 1)
    found = (sorted_ids[where] == parents) | is_root
    if not found.all():
        k = int(np.flatnonzero(~found)[0])
        raise ReadError(path, f"parent branch {parents[k]} of branch {ids[k]} does not exist", line=int(numbers[k]))
    parent_row = np.where(is_root, -1, order[where])
    self_parent = np.flatnonzero(parent_row == np.arange(len(ids)))
    if self_parent.size:
        raise ReadError(path, f"branch {ids[self_parent[0]]} is its own parent", line=int(numbers[self_parent[0]]))
    depth, cyclic = forest_depths(parent_row)  # a row that never reaches the root lies on a cycle
    if cyclic.size:
        k = int(cyclic[0])
        raise ReadError(path, f"cycle: following the parents of branch {ids[k]} never reaches the root",
                        line=int(numbers[k]))
    return parent_row, np.argsort(depth, kind="stable")


def read_ideal(path) -> Network:
    """Read an ideal-network file (see the module docstring for the geometry).

    Parameters
    ----------
    path : the text file.

    Returns
    -------
    Network, edges downstream; points numbered branch after branch, parents first.

    Raises
    ------
    ReadError : empty file, not 6 or 7 columns, text or NaN/inf in a number field,
        non-integer id / n_points / parent_id, length or radius <= 0,
        n_points < 2, duplicate id, missing parent, no root or two roots, a cycle
        of parents.  The message gives the line.
    """
    rows, numbers = read_rows(path, "branch")
    table = parse_numbers(path, rows, numbers, (6, 7), IDEAL_COLUMNS)
    ids = _integers(path, table[:, 0], numbers, "id", rows, 0)
    big = np.flatnonzero(table[:, 3] > limits.current().max_generated_points)
    if big.size:
        raise ReadError(path, f"n_points {table[big[0], 3]:g}: "
                              f"{limits.exceeds('max_generated_points', int(table[big[0], 3]))}", line=int(numbers[big[0]]))
    n_points = _integers(path, table[:, 3], numbers, "n_points")
    parents = _integers(path, table[:, 5], numbers, "parent_id", rows, 5)
    length, radius, angle = table[:, 1], table[:, 2], table[:, 4]
    check_points(path, np.stack([length, np.zeros_like(length), np.zeros_like(length)], axis=1), radius, numbers)
    azimuth = np.nan_to_num(table[:, 6], nan=0.0)
    for values, name in ((length, "length"), (radius, "radius")):
        bad = np.flatnonzero(values <= 0)
        if bad.size:
            raise ReadError(path, f"{name} must be positive, found {values[bad[0]]:g}", line=int(numbers[bad[0]]))
    bad = np.flatnonzero(n_points < 2)
    if bad.size:
        raise ReadError(path, f"n_points must be at least 2 (start and end), found {n_points[bad[0]]}",
                        line=int(numbers[bad[0]]))
    parent_row, order = _parents_first(path, ids, parents, numbers)

    new_count = np.where(parent_row < 0, n_points, n_points - 1)
    total = int(new_count.sum())
    message = limits.exceeds("max_generated_points", total)
    if message is not None:
        raise ReadError(path, f"the branches ask for {total:,} points in all: {message}")
    frames = _branch_frames(parent_row, angle, azimuth)
    direction = frames[:, :, 0]
    # end of each branch: the sum of length x direction over the branch and its ancestors
    ends = _sum_over_ancestors(parent_row, length[:, None] * direction)
    check_points(path, ends, None, numbers)
    starts = np.zeros_like(ends)
    child = parent_row >= 0
    starts[child] = ends[parent_row[child]]
    # points numbered branch after branch in ``order`` (parents first), as the file's tree
    first_new = np.zeros(len(ids), dtype=np.int64)
    first_new[order] = np.concatenate([[0], np.cumsum(new_count[order])[:-1]])
    owner = np.repeat(order, new_count[order])
    k = np.arange(total) - first_new[owner]
    s = np.where(parent_row[owner] < 0, k, k + 1) / (n_points[owner] - 1)
    positions = starts[owner] + (s * length[owner])[:, None] * direction[owner]
    radii = radius[owner].astype(np.float64)
    end_point = first_new + new_count - 1
    # every point but the root's first has one upstream edge: the previous point of its
    # branch, or its parent's end point for the first new point of a child
    upstream = np.arange(total) - 1
    first_of_child = (k == 0) & (parent_row[owner] >= 0)
    upstream[first_of_child] = end_point[parent_row[owner[first_of_child]]]
    has_edge = ~((k == 0) & (parent_row[owner] < 0))
    edges = np.stack([upstream[has_edge], np.arange(total)[has_edge]], axis=1)
    return Network(positions, radii, edges, (), str(path))


def _local_frames(angle_deg: np.ndarray, azimuth_deg: np.ndarray) -> np.ndarray:
    """(B, 3, 3) frame of each daughter in its parent's frame: columns d, u, w (the
    convention of :func:`child_frame`, written in the parent's (p, u, w) coordinates)."""
    a, phi = np.radians(angle_deg), np.radians(azimuth_deg)
    ca, sa, cp, sp = np.cos(a), np.sin(a), np.cos(phi), np.sin(phi)
    d = np.stack([ca, sa * cp, sa * sp], axis=1)
    # u rotated by a about (cos(phi) w - sin(phi) u) (Rodrigues, in local coordinates)
    u = np.stack([-cp * sa, ca + sp**2 * (1 - ca), -sp * cp * (1 - ca)], axis=1)
    flat = angle_deg == 0.0
    u[flat] = np.stack([np.zeros(int(flat.sum())), cp[flat], sp[flat]], axis=1)  # u rotated by phi about p
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u -= np.einsum("ij,ij->i", u, d)[:, None] * d
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.stack([d, u, np.cross(d, u)], axis=2)


def _branch_frames(parent_row: np.ndarray, angle: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """(B, 3, 3) world frame (columns: direction, normal, binormal) of every branch.

    A branch's frame is its parent's frame times its local frame; the products along
    every ancestor chain are formed by pointer doubling (log2(depth) vectorised steps),
    so a file of 10^5 branches costs no Python loop over its branches.
    """
    n = parent_row.shape[0]
    local = _local_frames(angle, azimuth)
    local[parent_row < 0] = np.eye(3)  # the root runs along +x with normal +y
    product = np.concatenate([local, np.eye(3)[None]])  # index n: identity sentinel
    ancestor = np.append(np.where(parent_row < 0, n, parent_row), n)
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 1):
        if (ancestor == n).all():
            break
        product = np.matmul(product[ancestor], product)
        ancestor = ancestor[ancestor]
    return product[:n]


def _sum_over_ancestors(parent_row: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Sum of ``values`` over each row's ancestors and itself (pointer doubling)."""
    n = parent_row.shape[0]
    total = np.concatenate([values, np.zeros((1,) + values.shape[1:])])
    ancestor = np.append(np.where(parent_row < 0, n, parent_row), n)
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 1):
        if (ancestor == n).all():
            break
        total = total + total[ancestor]
        total[n] = 0.0
        ancestor = ancestor[ancestor]
    return total[:n]


# --------------------------------------------------------------- node/edge pair
def pair_paths(path) -> tuple[Path, Path]:
    """``(nodes, edges)`` paths of the vascularmd pair that ``path`` belongs to."""
    path = Path(path)
    name = path.name
    low = name.lower()
    for mine, other in (("_nds.txt", "_edg.txt"), ("_edg.txt", "_nds.txt")):
        if low.endswith(mine):
            partner = path.with_name(name[: -len(mine)] + same_case(name[-len(mine):], other))
            return (path, partner) if mine == "_nds.txt" else (partner, path)
    raise ReadError(path, "not a node/edge pair file (the name must end in _nds.txt or _edg.txt)")


def same_case(model: str, word: str) -> str:
    """``word`` with the letter case of ``model`` character by character (``_NDS.TXT`` -> ``_EDG.TXT``)."""
    return "".join(w.upper() if m.isupper() else w.lower() for m, w in zip(model, word)) + word[len(model):]


def read_pair(path, inlet: int | None = None) -> Network:
    """Read a vascularmd ``*_nds.txt`` / ``*_edg.txt`` pair (either file names the pair).

    Parameters
    ----------
    path : either file of the pair.
    inlet : 0-based index of the inlet point; default: the end point with the
        largest radius in each tree.

    Returns
    -------
    Network with edges oriented downstream.

    Raises
    ------
    ReadError : the partner file is missing; a file is empty; a line has the wrong
        column count, text, NaN/inf, a negative radius, a non-integer index or an
        index outside 0..N-1, or joins a point to itself.  The message gives the
        file and line.
    """
    nodes_path, edges_path = pair_paths(path)
    for p in (nodes_path, edges_path):
        if not p.exists():
            raise ReadError(p, f"the other file of the node/edge pair of {Path(path).name} does not exist")
    rows, node_lines = read_rows(nodes_path, "node (x y z r)")
    nodes = parse_numbers(nodes_path, rows, node_lines, (4,), ("x", "y", "z", "r"))
    neg = np.flatnonzero(nodes[:, 3] < 0)
    if neg.size:
        raise ReadError(nodes_path, f"negative radius {nodes[neg[0], 3]:g}", line=int(node_lines[neg[0]]))
    check_points(nodes_path, nodes[:, :3], nodes[:, 3], node_lines)
    rows, edge_lines = read_rows(edges_path, "edge (i j)")
    table = parse_numbers(edges_path, rows, edge_lines, (2,), ("i", "j"))
    n = nodes.shape[0]
    big = np.flatnonzero((np.abs(table) >= n + 1).any(axis=1))
    if big.size:  # before any integer conversion: 1e30 must not wrap into a valid index
        raise ReadError(edges_path, f"point index out of range 0..{n - 1} (the node file has {n} points): "
                                    f"{' '.join(rows[big[0]])}", line=int(edge_lines[big[0]]))
    flat = _integers(edges_path, table.ravel(), np.repeat(edge_lines, 2), "a point index")
    edges = flat.reshape(-1, 2)
    bad = np.flatnonzero(((edges < 0) | (edges >= n)).any(axis=1))
    if bad.size:
        raise ReadError(edges_path, f"point index out of range 0..{n - 1} (the node file has {n} points): "
                                    f"{edges[bad[0]].tolist()}", line=int(edge_lines[bad[0]]))
    loop = np.flatnonzero(edges[:, 0] == edges[:, 1])
    if loop.size:
        raise ReadError(edges_path, f"edge joins point {edges[loop[0], 0]} to itself", line=int(edge_lines[loop[0]]))
    if inlet is not None and not 0 <= int(inlet) < n:
        raise ReadError(nodes_path, f"inlet {inlet} is not a point of the file (0..{n - 1})", element="inlet")
    network = Network(nodes[:, :3], nodes[:, 3], edges, (), str(nodes_path))
    network = repair_zero_radii(network, node_lines, nodes_path)
    inlet_xyz = network.positions[int(inlet)] if inlet is not None else None
    # undirected: a loop the merge closes is reported, then oriented from the inlet
    network = merge_coincident(network, what="coincident points", on_loop="warn", path=nodes_path,
                               lines=node_lines)
    return orient_network(network, inlet_xyz, nodes_path)


# ----------------------------------------------------------------------- dispatch
def _is_pair(path: Path) -> bool:
    low = path.name.lower()
    return low.endswith("_nds.txt") or low.endswith("_edg.txt")


def read(path, inlet: int | None = None) -> Network:
    """Read a ``.txt`` centerline: a node/edge pair (``*_nds.txt`` / ``*_edg.txt``) or an ideal network.

    Parameters
    ----------
    path : the file.
    inlet : for a node/edge pair, the 0-based inlet point; an ideal network's
        inlet is always the start of its root branch (passing ``inlet`` is an error).

    Raises
    ------
    ReadError : see :func:`read_ideal` and :func:`read_pair`.
    """
    path = Path(path)
    if _is_pair(path):
        return read_pair(path, inlet=inlet)
    if inlet is not None:
        raise ReadError(path, "an ideal network's inlet is the start of its root branch; inlet= is not accepted",
                        element="inlet")
    return read_ideal(path)


def write(network: Network, path, precision: int = 17) -> None:
    """Write ``network`` as a vascularmd node/edge pair.

    Parameters
    ----------
    network : the network (mm).
    path : ``NAME_nds.txt`` or ``NAME_edg.txt``; both files are written, each
        atomically.  Edges are written upstream -> downstream, 0-based.

    Raises
    ------
    WriteError : ``path`` is not a pair name (the ideal format is read-only:
        write ``.swc`` instead), or the folder does not exist.
    """
    path = Path(path)
    if not _is_pair(path):
        raise WriteError(f"{path}: the ideal-network format is read-only; write NAME_nds.txt (node/edge pair) "
                         "or .swc")
    nodes_path, edges_path = pair_paths(path)
    fmt = f"%.{precision}g"
    table = np.column_stack([network.positions, network.radii])
    with atomic_open(nodes_path, "w") as handle:
        np.savetxt(handle, table, fmt=fmt, delimiter="\t")
    with atomic_open(edges_path, "w") as handle:
        np.savetxt(handle, network.edges, fmt="%d", delimiter="\t")
