"""The NetworkModel data contract between modeling (``vascmesh.model``) and meshing (``vascmesh.mesh``).

A NetworkModel describes the lumen as smooth pieces that join C1-continuously:

- one :class:`VesselModel` per topology branch (plus any virtual vessels): a 4-D
  curve (x, y, z, r) over a normalised chord-length parameter ``t`` in [0, 1],
  from the branch's upstream key point (t = 0) to its downstream key point (t = 1);
- one :class:`FurcationModel` per furcation: where the parent vessel and its
  daughters meet, the vessels are cut (the parent at ``t_end``, each daughter at
  ``t_start``) and the furcation surface between the cuts is the union of
  :attr:`FurcationModel.tubes`, one tube per daughter, from the inlet section to
  that daughter's outlet section (Zakaria et al. 2008; Decroocq et al. 2023).

Meshing sweeps each vessel over ``[t_start, t_end]`` and builds a dedicated block
for each furcation from its sections, tubes and apex points.

Additions made by the modeling side (no existing name changed its meaning):

- :class:`VesselModel` carries its B-spline (``knots``, ``control_points`` (K, 4),
  ``degree``) and implements ``evaluate``; ``fixed_start`` / ``fixed_end`` say how
  many control points at each end are pinned by a junction constraint.
- A merged n-furcation (two furcations too close to be cut apart) lists the
  vessels that lie entirely inside it in :attr:`FurcationModel.internal`; such a
  vessel has ``upstream_furcation == downstream_furcation`` (the merged one) and
  ``swept`` False (``t_start == t_end``): the mesher must not sweep it, the
  furcation block covers it (its tubes run through it).
- :meth:`NetworkModel.sample` gives the model centerline back as a Network.
- Curvature bound (second pass): every vessel is fitted with curvature x radius <=
  ``options["max_curvature_radius"]`` (0.5) along its whole length, relaxed per vessel
  only where the data need it (recorded on the vessel's fitting problem), and every
  furcation tube stays under 0.48; a swept tube folds at 1.
  :attr:`NetworkModel.hairpins` lists the places where the data bend tighter than the
  bound can follow (the model departs from them by more than the tolerance in the swept
  part); ``vascmesh.model.check_model`` reports them with any fold made by edits, and the
  mesh CLI refuses such a model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class Section:
    """A circular cross section of the lumen.

    ``center`` (3,) mm; ``normal`` (3,) unit vector pointing downstream (in the
    flow direction); ``radius`` mm.
    """

    center: np.ndarray
    normal: np.ndarray
    radius: float


class Curve4D:
    """Anything with ``evaluate(t, derivative=0) -> (n, 4)`` over t in [0, 1]: (x, y, z, r) and their
    derivatives with respect to t."""

    def evaluate(self, t, derivative: int = 0) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def points(self, t) -> np.ndarray:
        """Centerline positions (n, 3) at parameters ``t``."""
        return self.evaluate(np.atleast_1d(t))[:, :3]

    def radius(self, t) -> np.ndarray:
        """Lumen radius (n,) at parameters ``t``."""
        return self.evaluate(np.atleast_1d(t))[:, 3]

    def tangent(self, t) -> np.ndarray:
        """Unit tangents (n, 3) at parameters ``t``, downstream."""
        d = self.evaluate(np.atleast_1d(t), derivative=1)[:, :3]
        return d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass(eq=False)
class VesselModel(Curve4D):
    """A vessel: the model of one branch between two key points.

    Attributes
    ----------
    id : index in ``NetworkModel.vessels``.
    branch : the topology branch it models, or -1 for a virtual vessel made by the
        model (e.g. when an n-furcation is decomposed into successive bifurcations).
    start_point, end_point : network point indices of the branch ends.
    upstream_furcation, downstream_furcation : furcation ids at the ends, or -1
        (inlet / outlet).
    t_start, t_end : the part of the vessel swept as a plain tube; outside it
        (at furcation ends) the furcation block takes over.
    length_mm : arc length of the centerline over [0, 1].
    lambda_s, lambda_r : the smoothing weights used (space, radius).
    """

    id: int
    branch: int
    start_point: int
    end_point: int
    upstream_furcation: int = -1
    downstream_furcation: int = -1
    t_start: float = 0.0
    t_end: float = 1.0
    length_mm: float = 0.0
    lambda_s: float = 0.0
    lambda_r: float = 0.0
    knots: np.ndarray | None = None
    control_points: np.ndarray | None = None
    degree: int = 3
    fixed_start: int = 0
    fixed_end: int = 0
    #: the penalized least-squares problem the spline was fitted from (data, knots,
    #: junction constraints, curvature record); a re-fit starts from it
    problem: object = field(default=None, repr=False)
    #: whether the vessel ends at a furcation (its downstream cut must leave room there)
    feeds_furcation: bool = False
    # cached BSplines and arc-length table, rebuilt when ``control_points`` is replaced
    _cache: tuple | None = field(default=None, init=False, repr=False, compare=False)
    _arc_cache: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def swept(self) -> bool:
        """False for a vessel that lies entirely inside a merged furcation."""
        return self.t_end > self.t_start

    def _splines(self):
        # Cached scipy BSplines for derivatives 0..2, rebuilt when the control points change.
        from scipy.interpolate import BSpline

        # The cache keeps the arrays themselves (compared by identity), so a replaced
        # array can never be confused with a freed one at the same address.
        cache = self._cache
        if cache is None or cache[0] is not self.control_points or cache[1] is not self.knots:
            spline = BSpline(self.knots, self.control_points, self.degree, extrapolate=False)
            cache = (self.control_points, self.knots, [spline, spline.derivative(1), spline.derivative(2)])
            self._cache = cache
        return cache[2]

    def evaluate(self, t, derivative: int = 0) -> np.ndarray:
        """(x, y, z, r) or its ``derivative``-th derivative (0, 1, 2) w.r.t. t, shape (n, 4).

        ``t`` is clipped to [0, 1].
        """
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=np.float64)), 0.0, 1.0)
        return self._splines()[derivative](t)


@dataclass(eq=False)
class FurcationModel:
    """The parametric model of one furcation.

    Attributes
    ----------
    id : furcation id (index in ``NetworkModel.furcations``).
    point : network point index of the furcation.
    parent : id of the vessel that flows in; ``daughters``: ids of the vessels that
        flow out, ordered around the parent's axis.
    inlet : the inlet section (the parent vessel at its ``t_end``).
    outlets : the outlet sections, one per daughter (each daughter at its ``t_start``).
    tubes : one 4-D curve per daughter, from the inlet centre (t = 0, tangent along
        ``inlet.normal``, radius ``inlet.radius``) to that outlet's centre (t = 1,
        tangent along its normal, its radius); the furcation surface is the union
        of these tubes.
    apex : (degree - 1, 3) or (degree, 3) apex points, where neighbouring
        daughters separate (apex k between daughters k and k+1 in ``daughters`` order).
    apical_sections : one Section per apex, the cross sections there.
    internal : the vessels inside a merged furcation (their tubes run through them).
    """

    id: int
    point: int
    parent: int
    daughters: list[int]
    inlet: Section
    outlets: list[Section]
    tubes: list[Curve4D]
    apex: np.ndarray
    apical_sections: list[Section] = field(default_factory=list)
    internal: list[int] = field(default_factory=list)

    @property
    def degree(self) -> int:
        return len(self.daughters)


@dataclass(eq=False)
class NetworkModel:
    """The model of a whole network.

    Attributes
    ----------
    network : the Network that was fitted.
    vessels : the VesselModels, ``vessels[i].id == i``; those with ``branch >= 0`` model
        topology branches, ``branch == -1`` marks virtual vessels.
    furcations : the FurcationModels.
    options : the fitting options used.
    warnings : what the fitting reported.
    hairpins : where the data bend tighter than the curvature bound lets the model
        follow, in the swept part of a vessel (see :func:`vascmesh.model.check_model`).
    """

    network: object
    vessels: list[VesselModel]
    furcations: list[FurcationModel]
    options: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    # [{"vessel", "t" (parameters of the data points left too far), "departure_radii"}]
    hairpins: list[dict] = field(default_factory=list)
    #: the furcation groups (parent, daughters, merged internal vessels, cuts) that
    #: ``furcations`` were built from, in the same order; local edits rebuild from them
    groups: list = field(default_factory=list, repr=False)
    #: CPU seconds of the fit
    seconds: float = 0.0
    #: what the modelling corrected (:class:`vascmesh.corrections.Correction`)
    corrections: list = field(default_factory=list)

    def sample(self, spacing_mm: float = 0.5):
        """The model centerline as a Network: points every ``spacing_mm`` (at most) along
        each vessel, with the model radii; a daughter's first point is its parent's last
        (they coincide by the junction constraint).

        Parameters
        ----------
        spacing_mm : largest distance between consecutive points, mm (> 0).

        Returns
        -------
        Network, edges in the flow direction.
        """
        from vascmesh.model.fit import sample_model

        return sample_model(self, spacing_mm)

    def copy(self) -> "NetworkModel":
        """A new model sharing every vessel and furcation object with this one (lists
        copied): edits replace the entries they change, so both stay valid."""
        return dataclasses.replace(self, vessels=list(self.vessels), furcations=list(self.furcations),
                                   warnings=list(self.warnings), hairpins=list(self.hairpins),
                                   groups=list(self.groups), corrections=list(self.corrections))

    def __repr__(self) -> str:
        return f"NetworkModel({len(self.vessels)} vessels, {len(self.furcations)} furcations)"


@dataclass(frozen=True, eq=False)
class ModelEdit:
    """The outcome of one model edit, like :class:`vascmesh.edit.EditResult` for networks.

    Attributes
    ----------
    model : the new NetworkModel (the edited one is left untouched; unchanged vessels and
        furcations are the same objects in both).
    vessels : ids of the vessels whose spline or cut parameters changed.
    furcations : ids of the furcations rebuilt.
    description : one line saying what was done.
    rigid : a :class:`vascmesh.model.rotate.Rigid` when some of those vessels and
        furcations only moved rigidly (their mesh parts can be moved, not rebuilt), or None.
    """

    model: NetworkModel
    vessels: tuple[int, ...] = ()
    furcations: tuple[int, ...] = ()
    description: str = ""
    rigid: object = None
