"""The Network: a directed spatial graph of centerline points, in the flow direction.

Design note (differs from ../shared/DESIGN.md on purpose): the graph is stored as
arrays (``positions`` (N, 3), ``radii`` (N,), ``edges`` (E, 2) upstream -> downstream)
rather than as a networkx ``DiGraph``.  A million-point tree in a ``DiGraph`` costs
about 1 GB and seconds to build; the arrays cost 40 MB and every later stage
vectorises over them.  :meth:`Network.to_networkx` gives the ``DiGraph`` view for
users who want networkx algorithms.

A Network is immutable: its arrays are read-only and every edit
(:mod:`vascmesh.edit`) returns a new Network.  The derived topology is therefore
cached safely per object, and an edit that only moves points or changes radii
shares the cached topology of its source (branch ids stay stable).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from vascmesh.errors import EditError


def _frozen(array, dtype):
    out = np.array(array, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Network:
    """A vascular network: centerline points with radii, joined by directed edges.

    Parameters
    ----------
    positions : (N, 3) float array, point coordinates in millimetres.
    radii : (N,) float array, lumen radius at each point in millimetres.
    edges : (E, 2) int array of point indices, each edge pointing downstream
        (in the flow direction, from the inlet towards the outlets).
    warnings : repairs and doubts reported by the reader or the last edits.
    source : the file the network was read from, if any.
    point_ids : (N,) int array, the id of each point in its file (SWC ids, VMTK point
        ids, graph vertex ids...), used in every message a user reads; None = the
        0-based point index.  Points made by vascmesh (resampling, model samples) get -1.
    id_name : how the file calls those ids in messages ("SWC id", "point", ...).
    corrections : what input conditioning changed (:class:`vascmesh.corrections.Correction`,
        :func:`vascmesh.condition.condition`); kept by edits, like ``warnings``.
    pathologies : pathology templates declared on the network (:mod:`vascmesh.pathology`:
        stenoses, aneurysms), applied to the model after fitting; kept by edits.

    Examples
    --------
    >>> import numpy as np
    >>> net = Network(np.array([[0, 0, 0], [1, 0, 0.]]), np.array([1., 1.]), np.array([[0, 1]]))
    >>> net.topology().inlets.tolist(), net.topology().outlets.tolist()
    ([0], [1])
    """

    positions: np.ndarray
    radii: np.ndarray
    edges: np.ndarray
    warnings: tuple[str, ...] = ()
    source: str | None = None
    point_ids: np.ndarray | None = None
    id_name: str = "point"
    corrections: tuple = ()
    pathologies: tuple = ()
    _shared_topology: object = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        positions = _frozen(self.positions, np.float64).reshape(-1, 3)
        radii = _frozen(self.radii, np.float64).reshape(-1)
        edges = _frozen(self.edges, np.int64).reshape(-1, 2)
        if radii.shape[0] != positions.shape[0]:
            raise EditError(f"{positions.shape[0]} positions but {radii.shape[0]} radii")
        if edges.size and (edges.min() < 0 or edges.max() >= positions.shape[0]):
            raise EditError("an edge refers to a point that does not exist")
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "warnings", tuple(self.warnings))
        object.__setattr__(self, "pathologies", tuple(self.pathologies))
        if self.point_ids is not None:
            ids = _frozen(self.point_ids, np.int64).reshape(-1)
            if ids.shape[0] != positions.shape[0]:
                raise EditError(f"{positions.shape[0]} positions but {ids.shape[0]} point ids")
            object.__setattr__(self, "point_ids", ids)

    # ------------------------------------------------------------------ views
    @property
    def n_points(self) -> int:
        return self.positions.shape[0]

    @property
    def n_edges(self) -> int:
        return self.edges.shape[0]

    def __len__(self) -> int:
        return self.n_points

    def __repr__(self) -> str:
        topo = self.topology()
        return (
            f"Network({self.n_points} points, {topo.n_branches} branches, "
            f"{len(topo.furcations)} furcations, {len(topo.inlets)} inlets, "
            f"{len(topo.outlets)} outlets, {topo.n_trees} trees)"
        )

    @property
    def file_ids(self) -> np.ndarray:
        """(N,) the file id of every point (:attr:`point_ids`, or the 0-based index)."""
        return self.point_ids if self.point_ids is not None else np.arange(self.n_points)

    def describe_points(self, points, limit: int = 6) -> str:
        """``"SWC ids 12, 40, 41"``: points (indices) named by their file ids for messages."""
        points = np.atleast_1d(np.asarray(points, dtype=np.int64))
        ids = self.file_ids[points]
        names = [str(int(i)) if i >= 0 else "(added)" for i in ids[:limit]]
        more = f" and {points.size - limit} more" if points.size > limit else ""
        plural = "s" if points.size != 1 else ""
        return f"{self.id_name}{plural} {', '.join(names)}{more}"

    def index_of_id(self, file_id: int) -> int:
        """The point index of file id ``file_id``.

        Raises
        ------
        EditError : no point has that id.
        """
        hits = np.flatnonzero(self.file_ids == int(file_id))
        if hits.size == 0:
            raise EditError(f"no point has {self.id_name} {file_id}")
        return int(hits[0])

    def topology(self):
        """The derived topology (cached): inlets, outlets, furcations, branches, trees, loops."""
        return self._topology

    @cached_property
    def _topology(self):
        from vascmesh.topology import Topology

        shared = self._shared_topology
        if shared is not None:
            return shared
        return Topology.of(self)

    @cached_property
    def edge_lengths_mm(self) -> np.ndarray:
        """Length of every edge in millimetres, (E,)."""
        d = self.positions[self.edges[:, 1]] - self.positions[self.edges[:, 0]]
        return np.sqrt(np.einsum("ij,ij->i", d, d))

    @property
    def length_mm(self) -> float:
        """Total centerline length in millimetres."""
        return float(self.edge_lengths_mm.sum())

    # ------------------------------------------------------------- new networks
    def replace(self, positions=None, radii=None, edges=None, warnings=None, source=None,
                point_ids=None) -> "Network":
        """A new Network with some arrays replaced.

        When ``edges`` is not replaced (and the point count is unchanged) the new
        network shares this one's topology, so branch ids stay stable under
        geometric edits.  The point ids are kept while the point count is.
        """
        same_graph = edges is None and (positions is None or len(positions) == self.n_points)
        n_new = self.n_points if positions is None else len(positions)
        if point_ids is None and n_new == self.n_points:
            point_ids = self.point_ids
        return Network(
            self.positions if positions is None else positions,
            self.radii if radii is None else radii,
            self.edges if edges is None else edges,
            self.warnings if warnings is None else tuple(warnings),
            self.source if source is None else source,
            point_ids, self.id_name, self.corrections, self.pathologies,
            _shared_topology=self._topology if same_graph else None,
        )

    def with_warnings(self, *messages: str) -> "Network":
        return self.replace(warnings=self.warnings + tuple(messages))

    def subnetwork(self, keep: np.ndarray) -> tuple["Network", np.ndarray]:
        """The network restricted to the points where ``keep`` (bool (N,)) is true.

        Returns the new network and ``old_to_new`` (N,), -1 for removed points.
        """
        keep = np.asarray(keep, dtype=bool)
        old_to_new = np.full(self.n_points, -1, dtype=np.int64)
        old_to_new[keep] = np.arange(int(keep.sum()))
        e = old_to_new[self.edges]
        e = e[(e >= 0).all(axis=1)]
        ids = None if self.point_ids is None else self.point_ids[keep]
        net = Network(self.positions[keep], self.radii[keep], e, self.warnings, self.source, ids, self.id_name,
                      self.corrections, self.pathologies)
        if self.point_ids is None:
            net = net.replace(point_ids=np.flatnonzero(keep))
        return net, old_to_new

    def to_networkx(self):
        """A networkx ``DiGraph``: node -> ``xyz`` (3,) and ``r``; edges downstream."""
        import networkx as nx

        graph = nx.DiGraph()
        graph.add_nodes_from(
            (i, {"xyz": self.positions[i], "r": float(self.radii[i])}) for i in range(self.n_points)
        )
        graph.add_edges_from(map(tuple, self.edges.tolist()))
        return graph

    def identical(self, other: "Network") -> bool:
        """True when both networks have exactly the same points, radii and edges."""
        return (
            self.positions.shape == other.positions.shape
            and self.edges.shape == other.edges.shape
            and np.array_equal(self.positions, other.positions)
            and np.array_equal(self.radii, other.radii)
            and np.array_equal(self.edges, other.edges)
        )
