"""Pathology templates applied to a fitted model: local edits of one vessel's spline.

A stenosis or a fusiform aneurysm multiplies a vessel's radius by a smooth profile
g(x) over a stretch of its centerline (x: arc length from the template's centre, mm)

    stenosis:  g = 1 - (1 - sqrt(1 - p)) w(x)      (area reduction p at the throat)
    fusiform:  g = 1 + (D - 1) w(x)                (peak radius D x the healthy one)

with w a bump of height 1: cosine, w = (1 + cos(pi x / h)) / 2 for |x| < h, h = half the
length; or Gaussian, sigma = length / 6, cut at 4 sigma and shifted to 0 there.  An
eccentric stenosis also moves the centerline by e r (1 - g) away from the plaque side,
so with e = 1 the opposite wall stays where it was (the throat area is the same).

The profile must be representable by the vessel's B-spline, whose knots (<= 80 control
points over the whole vessel) are far too coarse for a bump a few radii long.  The spline
is therefore refined locally: knots are added every 1/32 of the template's length over
it (and 3 spans beyond); the old spline lies in the refined space, so its refined control
points reproduce it exactly (least squares on the refined basis, a square well-posed
system); then only the control points whose support meets the template are re-fitted,
by least squares, to old spline x profile.  Outside the template (plus at most three of
the new, short spans) the vessel is unchanged to round-off, and so are its end points,
its junction constraints and every other vessel.  The fit error of the profile is
measured and the refinement doubled (to 128 spans) until the radius is within 0.1 % of
the target.

A saccular aneurysm is a side pouch: an O-grid swept along the centerline cannot carry
it, so it never enters the model; :func:`apply_declared` reports it and
:func:`dome_surface` gives its dome as a closed surface to join to the wall elsewhere.
"""

from __future__ import annotations

import copy

import numpy as np

from vascmesh.errors import ModelError
from vascmesh.geometry import any_perpendicular, unit
from vascmesh.model.base import ModelEdit, NetworkModel
from vascmesh.model.fit import find_hairpins, rebuild_furcations
from vascmesh.model.geometry import arc_at_t, curvature, sample_polyline, t_at_arc, vessel_arc
from vascmesh.model.spline import DEGREE, design_matrix
from vascmesh.pathology import (PROFILES, FusiformAneurysm, SaccularAneurysm, Stenosis, locate,
                                point_on_branch)

#: refined knot spans over a template's length (first try; doubled up to 128)
_SPANS = 32
_MAX_SPANS = 128
#: largest relative radius misfit of the refined spline to the profile
_PROFILE_TOLERANCE = 1e-3
#: the Gaussian profile is cut at this many standard deviations
_GAUSS_CUT = 4.0


def bump(x_mm: np.ndarray, length_mm: float, profile: str) -> np.ndarray:
    """The template profile w(x) in [0, 1] (1 at x = 0) of a template ``length_mm`` long.

    Cosine: (1 + cos(pi x / h)) / 2 for |x| < h = length / 2, else 0 (C1).  Gaussian:
    sigma = length / 6 (the length spans +-3 sigma), cut at +-4 sigma and shifted so that
    it is 0 there (C0, a 3e-4 shift).
    """
    x = np.asarray(x_mm, dtype=np.float64)
    if profile == "cosine":
        h = 0.5 * length_mm
        return np.where(np.abs(x) < h, 0.5 * (1.0 + np.cos(np.pi * np.clip(x / h, -1, 1))), 0.0)
    if profile == "gaussian":
        sigma = length_mm / 6.0
        floor = np.exp(-0.5 * _GAUSS_CUT**2)
        w = (np.exp(-0.5 * (x / sigma) ** 2) - floor) / (1.0 - floor)
        return np.where(np.abs(x) < _GAUSS_CUT * sigma, np.maximum(w, 0.0), 0.0)
    raise ModelError(f"profile must be one of {', '.join(PROFILES)}, got {profile!r}")


def _reach_mm(length_mm: float, profile: str) -> float:
    """Half the stretch a template reshapes."""
    return 0.5 * length_mm if profile == "cosine" else _GAUSS_CUT * length_mm / 6.0


def _refined_knots(knots: np.ndarray, ta: float, tb: float, spans: int) -> np.ndarray:
    """``knots`` plus a uniform grid of ``spans`` spans over [ta, tb] and 3 beyond each side,
    leaving out grid knots closer than a quarter span to an existing knot."""
    step = (tb - ta) / spans
    grid = ta + step * np.arange(-3, spans + 4)
    grid = grid[(grid > 0.0) & (grid < 1.0)]
    interior = knots[DEGREE + 1:-DEGREE - 1]
    if interior.size:
        near = np.abs(grid[:, None] - interior[None, :]).min(axis=1) < 0.25 * step
        grid = grid[~near]
    return np.concatenate([np.zeros(DEGREE + 1), np.sort(np.concatenate([interior, grid])), np.ones(DEGREE + 1)])


def _samples(knots: np.ndarray, per_span: int = 8) -> np.ndarray:
    """Parameters ``per_span`` per non-empty knot span, plus the knots (least squares samples)."""
    breaks = np.unique(knots)
    frac = np.arange(per_span) / per_span
    u = (breaks[:-1, None] + np.diff(breaks)[:, None] * frac[None, :]).ravel()
    return np.concatenate([u, [1.0]])


def reshape_vessel(vessel, center_mm: float, reach_mm: float, radius_factor, shift=None, spans: int = _SPANS):
    """A copy of ``vessel`` whose radius is multiplied by ``radius_factor(x)`` and whose
    centerline is moved by ``shift(x, u, tangent, radius)`` (optional) around arc length
    ``center_mm``, where x = arc length - ``center_mm`` and |x| < ``reach_mm``.

    Parameters
    ----------
    vessel : VesselModel (left untouched).
    center_mm : arc length of the template's centre from the vessel's start, mm.
    reach_mm : half the stretch changed, mm (the factor is 1 and the shift 0 beyond it).
    radius_factor : callable x (n,) -> g (n,).
    shift : callable (x (n,), tangent (n, 3), radius (n,)) -> (n, 3) centerline moves, mm.
    spans : refined knot spans over the stretch (doubled until the profile fits).

    Returns
    -------
    (VesselModel, largest relative radius misfit to the target inside the stretch).

    Raises
    ------
    ModelError : the stretch reaches the vessel's end control points.
    """
    L = float(vessel_arc(vessel)[1][-1])
    ta, tb = (float(t) for t in t_at_arc(vessel, np.array([center_mm - reach_mm, center_mm + reach_mm])))
    if center_mm - reach_mm <= 0.0 or center_mm + reach_mm >= L or not ta < tb:
        raise ModelError(f"vessel {vessel.id}: the template reaches {reach_mm:.3g} mm each side of {center_mm:.4g} mm, "
                         f"beyond the vessel (0 .. {L:.4g} mm)")
    old_knots = vessel.knots
    while True:
        knots = _refined_knots(old_knots, ta, tb, spans)
        K = knots.size - DEGREE - 1
        u = _samples(knots)
        old = vessel.evaluate(u)
        B = design_matrix(u, knots)
        exact = np.linalg.lstsq(B, old, rcond=None)[0]  # the old spline on the refined knots
        support_lo, support_hi = knots[:K], knots[DEGREE + 1:DEGREE + 1 + K]
        free = (support_hi > ta) & (support_lo < tb)
        if free[0] or free[-1]:
            raise ModelError(f"vessel {vessel.id}: the template at {center_mm:.4g} mm reaches the vessel's end "
                             "control points; move it away from the end")
        x = arc_at_t(vessel, u) - center_mm
        target = old.copy()
        target[:, 3] = old[:, 3] * radius_factor(x)
        if shift is not None:
            tangent = unit(vessel.evaluate(u, 1)[:, :3])
            target[:, :3] += shift(x, tangent, old[:, 3])
        rows = (u > support_lo[free].min()) & (u < support_hi[free].max())
        rhs = target[rows] - B[rows][:, ~free] @ exact[~free]
        control = exact.copy()
        control[free] = np.linalg.lstsq(B[rows][:, free], rhs, rcond=None)[0]
        w = copy.copy(vessel)
        w.knots = knots
        w.control_points = control
        check = np.linspace(ta, tb, 801)
        want = vessel.evaluate(check)[:, 3] * radius_factor(arc_at_t(vessel, check) - center_mm)
        misfit = float(np.max(np.abs(w.evaluate(check)[:, 3] - want) / np.maximum(want, 1e-300)))
        if misfit <= _PROFILE_TOLERANCE or spans >= _MAX_SPANS:
            break
        spans *= 2
    w.length_mm = float(vessel_arc(w)[1][-1])
    return w, misfit


def _vessel_of(model: NetworkModel, vessel: int):
    if isinstance(vessel, bool) or not isinstance(vessel, (int, np.integer)) or not 0 <= vessel < len(model.vessels):
        raise ModelError(f"vessel {vessel} does not exist (the model has {len(model.vessels)})")
    return model.vessels[int(vessel)]


def _edit(model: NetworkModel, vessel: int, center_mm: float, reach_mm: float, factor, shift, what: str):
    v = _vessel_of(model, vessel)
    w, misfit = reshape_vessel(v, center_mm, reach_mm, factor, shift)
    new = model.copy()
    new.vessels[vessel] = w
    ta, tb = t_at_arc(v, np.array([center_mm - reach_mm, center_mm + reach_mm]))
    rebuilt = []
    if ta < v.t_start or tb > v.t_end:  # the template reaches into a furcation block
        rebuilt = rebuild_furcations(new, [vessel])
    find_hairpins(new)
    lo, hi = max(float(ta), w.t_start), min(float(tb), w.t_end)
    if hi > lo:
        t = np.linspace(lo, hi, 400)
        kr = curvature(w, t) * w.evaluate(t)[:, 3]
        if kr.max() >= 0.9:
            new.warnings.append(f"vessel {vessel}: {what} bends the lumen tighter than it can be swept "
                                f"(curvature x radius {kr.max():.2f}); the mesher will correct or refuse it")
    description = f"vessel {vessel}: {what} (profile fitted within {100 * misfit:.2g} % of the radius)"
    return ModelEdit(new, tuple(sorted({vessel, *(i for i, (a, b) in enumerate(zip(model.vessels, new.vessels))
                                                  if a is not b)})), tuple(rebuilt), description)


def stenosis(model: NetworkModel, vessel: int, position_mm: float, percent: float, length_radii: float = 4.0,
             profile: str = "cosine", eccentricity: float = 0.0, direction=None) -> ModelEdit:
    """Narrow one vessel of the model (a pure edit; see the module docstring).

    Parameters
    ----------
    model : NetworkModel (left untouched).
    vessel : vessel id.
    position_mm : arc length of the throat along the model vessel from its start, mm.
    percent : area reduction at the throat, percent (0 < percent < 100).
    length_radii : length of the narrowing in healthy radii at the throat.
    profile : ``"cosine"`` or ``"gaussian"``.
    eccentricity : 0 (symmetric) .. 1 (the wall opposite the plaque stays in place).
    direction : (3,) towards the plaque; None = a fixed perpendicular of the tangent.

    Returns
    -------
    ModelEdit (the vessel changed, the furcations rebuilt where the stenosis reaches them).

    Raises
    ------
    ModelError : bad parameters, or a stenosis reaching the vessel's ends.
    """
    if not 0 < percent < 100:
        raise ModelError(f"percent (area reduction) must be in (0, 100), got {percent}")
    if not 0 <= eccentricity <= 1:
        raise ModelError(f"eccentricity must be in [0, 1], got {eccentricity}")
    if not length_radii > 0:
        raise ModelError(f"length must be > 0 radii, got {length_radii}")
    v = _vessel_of(model, vessel)
    t0 = float(t_at_arc(v, position_mm))
    r0 = float(v.evaluate(t0)[0, 3])
    length = length_radii * r0
    loss = 1.0 - np.sqrt(1.0 - percent / 100.0)

    def factor(x):
        return 1.0 - loss * bump(x, length, profile)

    shift = None
    if eccentricity > 0:
        d = np.asarray(direction, float) if direction is not None else any_perpendicular(v.tangent(t0)[0])

        def shift(x, tangent, radius):
            side = unit(d[None, :] - (tangent @ d)[:, None] * tangent)
            return -(eccentricity * radius * (1.0 - factor(x)))[:, None] * side

    what = (f"stenosis {percent:g} % at {position_mm:.4g} mm ({length_radii:g} radii, {profile}"
            f"{f', eccentric {eccentricity:g}' if eccentricity else ''})")
    return _edit(model, int(vessel), float(position_mm), _reach_mm(length, profile), factor, shift, what)


def fusiform_aneurysm(model: NetworkModel, vessel: int, position_mm: float, dilation: float,
                      length_radii: float = 4.0, profile: str = "cosine") -> ModelEdit:
    """Dilate one vessel of the model: peak radius ``dilation`` x the healthy one at
    ``position_mm`` (arc length along the model vessel), over ``length_radii`` radii.

    Raises
    ------
    ModelError : dilation <= 1, bad length or profile, or a dilation reaching the vessel's ends.
    """
    if not dilation > 1:
        raise ModelError(f"dilation (peak radius / radius) must be > 1, got {dilation}")
    if not length_radii > 0:
        raise ModelError(f"length must be > 0 radii, got {length_radii}")
    v = _vessel_of(model, vessel)
    r0 = float(v.evaluate(float(t_at_arc(v, position_mm)))[0, 3])
    length = length_radii * r0

    def factor(x):
        return 1.0 + (dilation - 1.0) * bump(x, length, profile)

    what = f"fusiform aneurysm x {dilation:g} at {position_mm:.4g} mm ({length_radii:g} radii, {profile})"
    return _edit(model, int(vessel), float(position_mm), _reach_mm(length, profile), factor, None, what)


def _model_position(model: NetworkModel, network, branch: int, position_mm: float) -> tuple[int, float]:
    """The vessel modelling ``branch`` and the arc length along it nearest the network's
    centerline point at ``position_mm``."""
    vessel = next((v for v in model.vessels if v.branch == branch), None)
    if vessel is None:
        raise ModelError(f"branch {branch} has no vessel in the model")
    point, _ = point_on_branch(network, branch, position_mm)
    poly, t = sample_polyline(vessel, 2001)
    _, _, f = poly.nearest(point[None, :])
    return vessel.id, float(arc_at_t(vessel, np.interp(f[0], np.arange(t.size), t)))


def saccular_message(p: SaccularAneurysm) -> str:
    """What the mesher says about a saccular aneurysm it cannot include."""
    return (f"{p.describe()}: not part of the structured mesh (an O-grid swept along the centerline cannot "
            "carry a side pouch); write its dome as a closed surface with `vascmesh edit ... --dome-surface FILE` "
            "(vascmesh.model.pathology.dome_surface) and join it to the wall surface in a surface tool")


def apply(model: NetworkModel, pathology, network=None) -> ModelEdit:
    """Apply one network-level template (:mod:`vascmesh.pathology`) to the model.

    Parameters
    ----------
    model : NetworkModel fitted to ``network``.
    pathology : :class:`~vascmesh.pathology.Stenosis` or
        :class:`~vascmesh.pathology.FusiformAneurysm`.
    network : the network the template is bound to (default ``model.network``).

    Raises
    ------
    ModelError : a saccular aneurysm (see :func:`saccular_message`), or a template that
        does not fit the vessel.
    EditError : a template that no longer sits on the network (:func:`vascmesh.pathology.locate`).
    """
    network = model.network if network is None else network
    p = locate(network, pathology)
    if isinstance(p, SaccularAneurysm):
        raise ModelError(saccular_message(p))
    vessel, s0 = _model_position(model, network, p.branch, p.position_mm)
    if isinstance(p, Stenosis):
        return stenosis(model, vessel, s0, p.percent, p.length_radii, p.profile, p.eccentricity, p.direction)
    if isinstance(p, FusiformAneurysm):
        return fusiform_aneurysm(model, vessel, s0, p.dilation, p.length_radii, p.profile)
    raise ModelError(f"not a pathology template: {pathology!r}")


def apply_declared(model: NetworkModel) -> NetworkModel:
    """The model with every template declared on ``model.network`` applied, in order
    (:func:`vascmesh.pipeline.fit` calls it); a saccular aneurysm is reported in the
    model's warnings, not meshed.

    Returns
    -------
    A new NetworkModel (``model`` itself when the network declares nothing).
    """
    network = model.network
    if network is None or not network.pathologies:
        return model
    current = model
    for p in network.pathologies:
        if isinstance(p, SaccularAneurysm):
            current = current.copy()
            current.warnings.append(saccular_message(locate(network, p)))
            continue
        current = apply(current, p, network).model
    return current


def dome_surface(model: NetworkModel, pathology: SaccularAneurysm, network=None, n: int = 32):
    """The dome of a saccular aneurysm as a closed triangulated surface (mm).

    The neck is a circle of ``neck_radius_mm`` on the model wall where the dome points
    out (on a vessel: the wall point in ``direction`` from the centerline; at an apex:
    the model's apex point of the furcation, the dome along the parent's flow by
    default); the dome is the sphere of ``dome_radius_mm`` through that circle, on the
    outer side; a short cylinder from the neck into the lumen (as deep as the neck is
    wide) and a disc inside close it, so a surface union with the wall joins them.

    Returns
    -------
    (vertices (V, 3), triangles (T, 3) int), outward-facing.

    Raises
    ------
    ModelError : the furcation or branch is not in the model.
    """
    network = model.network if network is None else network
    p = locate(network, pathology)
    if p.furcation >= 0:
        point = int(network.topology().furcations[p.furcation])
        f = next((f for f in model.furcations if f.point == point), None)
        if f is None:
            raise ModelError(f"furcation {p.furcation} (point {point}) is not modelled")
        axis = unit(np.asarray(p.direction, float)) if p.direction is not None else unit(f.inlet.normal)
        apex = np.atleast_2d(f.apex)
        base = apex[int(np.argmax(apex @ axis))]  # the apex furthest along the dome's direction
    else:
        vid, s0 = _model_position(model, network, p.branch, p.position_mm)
        v = model.vessels[vid]
        t0 = float(t_at_arc(v, s0))
        e = v.evaluate(t0)[0]
        tangent = v.tangent(t0)[0]
        d = np.asarray(p.direction, float) if p.direction is not None else any_perpendicular(tangent)
        axis = unit(d - (d @ tangent) * tangent)
        base = e[:3] + e[3] * axis
    rd, rn = p.dome_radius_mm, p.neck_radius_mm
    e1 = any_perpendicular(axis)
    e2 = np.cross(axis, e1)
    # Sphere through the neck circle, its centre outside: polar angle from the axis to the neck.
    height = np.sqrt(max(rd * rd - rn * rn, 0.0))
    centre = base + height * axis
    neck_polar = np.pi - np.arcsin(min(rn / rd, 1.0)) if rd > rn else 0.5 * np.pi
    phi = 2.0 * np.pi * np.arange(n) / n
    ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    polar = np.linspace(0.0, neck_polar, max(n // 2, 4) + 1)[1:]
    rings = [centre + rd * (np.cos(a) * axis + np.sin(a) * ring) for a in polar]
    depth = max(rn, 1e-3)
    rings.append(base - depth * axis + rn * ring)
    top = centre + rd * axis
    bottom = base - depth * axis
    vertices = np.vstack([top[None, :], *rings, bottom[None, :]])
    tris = []
    first = 1
    nxt = (np.arange(n) + 1) % n
    tris.append(np.column_stack([np.zeros(n, int), first + np.arange(n), first + nxt]))
    for k in range(len(rings) - 1):
        a, b = first + k * n, first + (k + 1) * n
        tris.append(np.column_stack([a + np.arange(n), b + np.arange(n), b + nxt]))
        tris.append(np.column_stack([a + np.arange(n), b + nxt, a + nxt]))
    last = first + (len(rings) - 1) * n
    tris.append(np.column_stack([np.full(n, vertices.shape[0] - 1), last + nxt, last + np.arange(n)]))
    triangles = np.vstack(tris)
    # orient outward: signed volume positive
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        triangles = triangles[:, ::-1]
    return vertices, triangles


def write_domes(network, path) -> dict:
    """Fit ``network`` and write the domes of its saccular aneurysms as one surface file
    (``.stl`` binary, or ``.vtp``), atomically.

    Returns
    -------
    A record for the command's report: the file, the domes, triangles.

    Raises
    ------
    ModelError : the network declares no saccular aneurysm.
    WriteError : an unknown suffix or a failed write.
    """
    from pathlib import Path

    from vascmesh.errors import WriteError
    from vascmesh.io._atomic import atomic_path
    from vascmesh.model.fit import fit

    path = Path(path)
    saccular = [p for p in network.pathologies if isinstance(p, SaccularAneurysm)]
    if not saccular:
        raise ModelError(f"{path}: no saccular aneurysm declared (--aneurysm saccular:... or apex:...)")
    suffix = path.suffix.lower()
    if suffix not in (".stl", ".vtp"):
        raise WriteError(f"{path}: the dome surface is written as .stl or .vtp, not {suffix!r}")
    model = fit(network)
    parts, offset = [], 0
    for p in saccular:
        v, t = dome_surface(model, p, network)
        parts.append((v, t + offset))
        offset += v.shape[0]
    vertices = np.vstack([v for v, _ in parts])
    triangles = np.vstack([t for _, t in parts])
    with atomic_path(path) as temp:
        if suffix == ".stl":
            corners = vertices[triangles]
            normal = unit(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
            record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
            rows = np.zeros(len(triangles), dtype=record)
            rows["normal"], rows["vertices"] = normal, corners
            with open(temp, "wb") as handle:
                handle.write(b"vascmesh saccular aneurysm domes (mm)".ljust(80, b" "))
                handle.write(np.uint32(len(rows)).tobytes())
                handle.write(rows.tobytes())
        else:
            import pyvista as pv

            faces = np.column_stack([np.full(len(triangles), 3), triangles]).ravel()
            pv.PolyData(vertices, faces).save(temp)
    return {"edit": "dome_surface", "file": str(path), "domes": len(saccular), "triangles": int(len(triangles))}


__all__ = ["apply", "apply_declared", "bump", "dome_surface", "fusiform_aneurysm", "reshape_vessel",
           "saccular_message", "stenosis", "write_domes"]
