"""Flow extensions: straight cylinders prolonging each inlet and outlet vessel.

Boundary conditions (a fixed inlet profile, a zero-gradient outlet) disturb the
flow near the caps; prolonging the end vessels by a few radii moves them away
from the geometry of interest. Each extension continues the vessel's centreline
along its end tangent, with the end radius, for ``length_in_radii x end radius``.

The extension is made part of the vessel's own B-spline, so the mesher sweeps
the vessel and its extensions as one curve with the same O-grid (a conforming
mesh, no extra patches): with the vessel spline s(u), u in [0, 1], of degree p,

- u < 0: s(0) + u s'(0), u > 1: s(1) + (u - 1) s'(1) (the tangent line, same
  speed: C1 in position), radius constant;
- u spans [-a, 1 + b] with a = L_in / |s'(0)|, b = L_out / |s'(1)|, mapped onto
  t = (u + a) / (1 + a + b) in [0, 1] (for a chord-length spline this keeps t
  proportional to arc length);
- a straight piece is a degree-p Bezier segment with equally spaced colinear
  control points, so the whole curve is one clamped B-spline with knots of
  multiplicity p at the two junctions.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vascmesh.errors import ModelError
from vascmesh.model.base import NetworkModel, VesselModel


def _derivative(spline):
    """Derivative of a B-spline, allowing interior knots of multiplicity degree (where the
    derivative may jump; scipy's ``derivative`` refuses those)."""
    from scipy.interpolate import BSpline

    t, c, k = spline.t, spline.c, spline.k
    n = c.shape[0]
    dt = (t[k + 1:k + n] - t[1:n])[:, None]
    safe = np.where(dt > 0, dt, 1.0)
    # Zero-width basis functions contribute nothing: their coefficient is irrelevant.
    d = np.where(dt > 0, k * (c[1:] - c[:-1]) / safe, 0.0)
    return BSpline(t[1:-1], d, k - 1, extrapolate=False)


@dataclasses.dataclass(eq=False)
class ExtendedVesselModel(VesselModel):
    """A VesselModel whose spline carries straight flow extensions: knots of
    multiplicity ``degree`` at the junctions, where the curve is C1 in position and
    the radius stops tapering (its derivative jumps to 0).

    ``extension_mm``: the (upstream, downstream) lengths added, mm; ``problem`` stays the
    fitting problem of the unextended vessel, so a re-fit extends the new spline again.
    """

    extension_mm: tuple[float, float] = (0.0, 0.0)

    def _splines(self):
        from scipy.interpolate import BSpline

        cache = self._cache
        if cache is None or cache[0] is not self.control_points or cache[1] is not self.knots:
            spline = BSpline(self.knots, self.control_points, self.degree, extrapolate=False)
            first = _derivative(spline)
            cache = (self.control_points, self.knots, [spline, first, _derivative(first)])
            self._cache = cache
        return cache[2]


def _line_controls(start: np.ndarray, end: np.ndarray, degree: int) -> np.ndarray:
    """Control points (degree + 1, 4) of a straight Bezier segment traversed at constant speed."""
    s = np.linspace(0.0, 1.0, degree + 1)[:, None]
    return (1.0 - s) * start[None, :] + s * end[None, :]


def extend_vessel(vessel: VesselModel, length_start_mm: float = 0.0,
                  length_end_mm: float = 0.0) -> VesselModel:
    """A copy of ``vessel`` whose spline continues straight before t = 0 and after t = 1.

    Parameters
    ----------
    vessel : VesselModel with a clamped B-spline (``knots``, ``control_points`` (K, 4),
        ``degree``).
    length_start_mm, length_end_mm : extension lengths upstream of the start and
        downstream of the end, mm (>= 0).

    Returns
    -------
    ExtendedVesselModel (a VesselModel) with the same id, branch, end points and furcations; new
    ``knots`` / ``control_points`` over t in [0, 1]; ``t_start`` / ``t_end`` moved so the
    same points of the original curve are swept (an extended end is swept to the
    new end); ``length_mm`` increased by the extensions.

    Raises
    ------
    ModelError
        The vessel has no B-spline, a negative length, or a zero end tangent.
    """
    if vessel.knots is None or vessel.control_points is None:
        raise ModelError(f"vessel {vessel.id}: no B-spline (knots / control_points) to extend")
    if length_start_mm < 0 or length_end_mm < 0:
        raise ModelError(f"vessel {vessel.id}: extension lengths must be >= 0, got "
                         f"{length_start_mm}, {length_end_mm}")
    p = int(vessel.degree)
    knots = np.asarray(vessel.knots, dtype=np.float64)
    controls = np.asarray(vessel.control_points, dtype=np.float64)
    # Normalise the knot span to [0, 1] (it already is for the model's splines).
    u0, u1 = knots[p], knots[-p - 1]
    knots = (knots - u0) / (u1 - u0)
    ends = vessel.evaluate(np.array([0.0, 1.0]), derivative=0)
    slopes = vessel.evaluate(np.array([0.0, 1.0]), derivative=1)[:, :3]
    speeds = np.linalg.norm(slopes, axis=1)
    if np.any(speeds <= 0) or not np.all(np.isfinite(speeds)):
        raise ModelError(f"vessel {vessel.id}: zero or undefined end tangent, cannot extend it")
    a = length_start_mm / speeds[0]
    b = length_end_mm / speeds[1]
    total = 1.0 + a + b

    pieces, knot_list = [], [np.zeros(p + 1)]
    if a > 0:
        start = np.concatenate([ends[0, :3] - a * slopes[0], ends[0, 3:]])
        pieces.append(_line_controls(start, ends[0], p)[:-1])  # the last one is the spline's first
        knot_list.append(np.full(p, a / total))
    pieces.append(controls)
    knot_list.append((knots[p + 1:-p - 1] + a) / total)
    if b > 0:
        knot_list.append(np.full(p, (1.0 + a) / total))
        finish = np.concatenate([ends[1, :3] + b * slopes[1], ends[1, 3:]])
        pieces.append(_line_controls(ends[1], finish, p)[1:])
    knot_list.append(np.ones(p + 1))
    new_controls = np.concatenate(pieces)
    new_knots = np.concatenate(knot_list)

    def remap(t: float) -> float:
        return (t + a) / total

    t_start = 0.0 if (a > 0 and vessel.t_start <= 0.0) else remap(vessel.t_start)
    t_end = 1.0 if (b > 0 and vessel.t_end >= 1.0) else remap(vessel.t_end)
    values = {f.name: getattr(vessel, f.name) for f in dataclasses.fields(VesselModel) if f.init}
    values.update(knots=new_knots, control_points=new_controls, t_start=t_start, t_end=t_end,
                  length_mm=vessel.length_mm + length_start_mm + length_end_mm,
                  fixed_start=vessel.fixed_start + (p if a > 0 else 0),
                  fixed_end=vessel.fixed_end + (p if b > 0 else 0))
    previous = vessel.extension_mm if isinstance(vessel, ExtendedVesselModel) else (0.0, 0.0)
    return ExtendedVesselModel(**values, extension_mm=(previous[0] + float(length_start_mm),
                                                       previous[1] + float(length_end_mm)))


def add_flow_extensions(model: NetworkModel, length_in_radii: float = 5.0) -> NetworkModel:
    """Prolong every inlet and outlet vessel by a straight cylinder of ``length_in_radii``
    end radii.

    Parameters
    ----------
    model : NetworkModel (``vascmesh.model.fit``).
    length_in_radii : extension length in units of the end radius (> 0; 0 returns the
        model unchanged).

    Returns
    -------
    A new NetworkModel (the input is not modified): the vessels starting at an inlet
    (``upstream_furcation == -1``) and ending at an outlet (``downstream_furcation ==
    -1``) are replaced by :func:`extend_vessel` copies; furcations and the network are
    shared. ``options["flow_extensions_radii"]`` records the length.

    Raises
    ------
    ModelError
        A negative length, or an end vessel without a B-spline.
    """
    length_in_radii = float(length_in_radii)
    if not np.isfinite(length_in_radii) or length_in_radii < 0:
        raise ModelError(f"flow extension length must be >= 0 radii, got {length_in_radii}")
    if length_in_radii == 0:
        return model
    vessels = []
    for vessel in model.vessels:
        at_inlet = vessel.upstream_furcation == -1
        at_outlet = vessel.downstream_furcation == -1
        if not (at_inlet or at_outlet):
            vessels.append(vessel)
            continue
        if vessel.knots is None or vessel.control_points is None:
            raise ModelError(f"vessel {vessel.id}: no B-spline (knots / control_points) to extend")
        radii = vessel.radius(np.array([0.0, 1.0]))
        vessels.append(extend_vessel(vessel,
                                     length_in_radii * radii[0] if at_inlet else 0.0,
                                     length_in_radii * radii[1] if at_outlet else 0.0))
    options = dict(model.options)
    options["flow_extensions_radii"] = length_in_radii
    return dataclasses.replace(model, vessels=vessels, options=options,
                               warnings=list(model.warnings))
