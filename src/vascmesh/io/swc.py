"""SWC centerlines: ``id type x y z radius parent`` per line, ``#`` comments.

Conventions
-----------
- ids are any integers (0- or 1-based, gaps allowed); parent ``-1`` (any negative
  number) marks a root.  Columns may be separated by tabs and/or spaces.
- Parent links point upstream, so each edge parent -> child is in the flow direction.
- The ``type`` column is read and ignored; written as 3 (1 for roots).
- Written files use 1-based consecutive ids in topological order (parents first).
- Repairs (reported in ``network.warnings``): coincident duplicate points (BraVa
  ``records`` files repeat every furcation point), zero-length edges, r = 0.  A
  point that coincides with a point it is not joined to (merging them would close a
  loop: a directed cycle without inlet) is an error naming both lines.
- ids and parents are read exactly as 64-bit integers: beyond +-(2^63 - 1) is an
  error, never a wrapped value.
"""

from __future__ import annotations

import io
import warnings

import numpy as np

from vascmesh import limits
from vascmesh.errors import ReadError, WriteError
from vascmesh.io._atomic import atomic_open
from vascmesh.io._files import read_text
from vascmesh.io._parse import check_points, exact_integers, first_non_number
from vascmesh.io.repair import forest_depths, merge_coincident, repair_zero_radii
from vascmesh.network import Network


def _data_lines(path) -> tuple[list[str], np.ndarray]:
    text = read_text(path, ReadError)
    lines = text.splitlines()
    keep = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not keep:
        raise ReadError(path, "empty file: no SWC data line")
    numbers = np.fromiter((k for k, _ in keep), dtype=np.int64, count=len(keep))
    return [ln.split("#", 1)[0] for _, ln in keep], numbers


def _parse_table(path, lines: list[str], numbers: np.ndarray, columns: int) -> np.ndarray:
    """Parse whitespace-separated numbers, ``columns`` per line, naming the bad line on error."""
    try:
        # numpy's C parser (loadtxt) is twice as fast as float() on split tokens; any
        # irregularity sends us to the slow path below, which names the line.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = np.loadtxt(io.StringIO("\n".join(lines)), dtype=np.float64, ndmin=2, comments=None)
        if table.shape != (len(lines), columns):
            table = None
    except ValueError:
        table = None
    if table is not None:
        bad = ~np.isfinite(table).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ReadError(path, f"not a finite number (NaN or inf): {lines[k].strip()!r}", line=int(numbers[k]))
        return table
    for k, ln in enumerate(lines):  # slow path, only to name the culprit
        parts = ln.split()
        if len(parts) != columns:
            raise ReadError(path, f"expected {columns} columns, found {len(parts)}: {ln.strip()!r}",
                            line=int(numbers[k]))
        bad = first_non_number([parts])
        if bad is not None:
            raise ReadError(path, f"not a number: {bad[2]!r}", line=int(numbers[k]))
    raise ReadError(path, "could not parse the numbers")  # pragma: no cover


def read(path, inlet=None, repair: bool = True) -> Network:
    """Read an SWC file.

    Parameters
    ----------
    path : the ``.swc`` file.
    inlet : ignored (SWC parent links give the flow direction).
    repair : merge coincident points and fix zero radii (default), else keep them.

    Raises
    ------
    ReadError : empty file, wrong column count, text in a number field, NaN/inf,
        negative radius, non-integer or duplicate id, missing parent, cycle.
    """
    lines, numbers = _data_lines(path)
    message = limits.exceeds("max_points", len(lines))
    if message is not None:
        raise ReadError(path, f"{len(lines):,} data lines: {message}")
    table = _parse_table(path, lines, numbers, 7)
    ids_f, parents_f = table[:, 0], table[:, 6]
    bad = np.flatnonzero((ids_f != np.round(ids_f)) | (parents_f != np.round(parents_f)))
    if bad.size:
        raise ReadError(path, "id and parent must be integers", line=int(numbers[bad[0]]))
    ids = exact_integers(path, ids_f, lines, numbers, 0, "id")
    parents = exact_integers(path, parents_f, lines, numbers, 6, "parent")
    radii = table[:, 5]
    neg = np.flatnonzero(radii < 0)
    if neg.size:
        raise ReadError(path, f"negative radius {radii[neg[0]]:g}", line=int(numbers[neg[0]]))
    check_points(path, table[:, 2:5], radii, numbers)

    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        a, b = order[dup[0]], order[dup[0] + 1]
        raise ReadError(path, f"duplicate id {ids[b]} (first on line {numbers[a]})", line=int(numbers[b]))
    has_parent = parents >= 0
    pos_in_sorted = np.searchsorted(sorted_ids, parents[has_parent])
    pos_in_sorted = np.minimum(pos_in_sorted, len(sorted_ids) - 1)
    found = sorted_ids[pos_in_sorted] == parents[has_parent]
    if not found.all():
        k = np.flatnonzero(has_parent)[np.flatnonzero(~found)[0]]
        raise ReadError(path, f"parent {parents[k]} of point {ids[k]} does not exist", line=int(numbers[k]))
    parent_index = np.full(len(ids), -1, dtype=np.int64)
    parent_index[has_parent] = order[pos_in_sorted]
    self_parent = np.flatnonzero(parent_index == np.arange(len(ids)))
    if self_parent.size:
        raise ReadError(path, f"point {ids[self_parent[0]]} is its own parent", line=int(numbers[self_parent[0]]))
    _check_acyclic(path, parent_index, ids, numbers)

    children = np.flatnonzero(has_parent)
    edges = np.stack([parent_index[children], children], axis=1)
    network = Network(table[:, 2:5], radii, edges, (), str(path), point_ids=ids, id_name="SWC id")
    if repair:
        network = repair_zero_radii(network, numbers, path)
        # SWC is directed: a merge that closes a loop would leave a cycle without inlet
        network = merge_coincident(network, what="coincident duplicate points", on_loop="raise", path=path,
                                   lines=numbers)
    return network


def _check_acyclic(path, parent_index: np.ndarray, ids: np.ndarray, numbers: np.ndarray) -> None:
    """Raise when following parents from some point never reaches a root."""
    _, cyclic = forest_depths(parent_index)
    if cyclic.size:
        k = int(cyclic[0])
        raise ReadError(path, f"cycle: following the parents of point {ids[k]} never reaches a root",
                        line=int(numbers[k]))


def write(network: Network, path, precision: int = 17) -> None:
    """Write ``network`` as SWC (1-based ids, parents before children, full precision).

    Raises
    ------
    WriteError : the network has a point with two upstream edges (SWC is a forest).
    """
    topo = network.topology()
    if topo.confluences.size:
        raise WriteError(f"{path}: SWC holds trees only; point {int(topo.confluences[0])} has "
                         f"{int(topo.in_degree[topo.confluences[0]])} upstream edges (a loop)")
    n = network.n_points
    parent = np.full(n, -1, dtype=np.int64)
    parent[network.edges[:, 1]] = network.edges[:, 0]
    order = _parents_first(parent, path)
    new_id = np.empty(n, dtype=np.int64)
    new_id[order] = np.arange(1, n + 1)
    p = parent[order]
    out_parent = np.where(p >= 0, new_id[np.maximum(p, 0)], -1)
    kind = np.where(p >= 0, 3, 1)
    xyz = network.positions[order]
    r = network.radii[order]
    fmt = f"%.{precision}g"
    with atomic_open(path, "w") as handle:
        handle.write("# vascmesh SWC: id type x y z radius parent (mm)\n")
        table = np.column_stack([new_id[order], kind, xyz, r, out_parent])
        np.savetxt(handle, table, fmt=["%d", "%d", fmt, fmt, fmt, fmt, "%d"], delimiter=" ")


def _parents_first(parent: np.ndarray, path=None) -> np.ndarray:
    """Point order with every parent before its children (by depth, stable)."""
    depth, cyclic = forest_depths(parent)
    if cyclic.size:
        raise WriteError(f"{path}: SWC holds trees only; point {int(cyclic[0])} lies on a directed cycle")
    return np.argsort(depth, kind="stable")
