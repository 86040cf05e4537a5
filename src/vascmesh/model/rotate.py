"""Rigid rotation of a branch and everything downstream of it, on the model itself.

A network edit that rotates a branch (:func:`vascmesh.edit.rotate_branch`) moves the
furcation points downstream, so the model would be fitted again from the start, and the
mesh built again.  A rotation is rigid, though: the vessels and furcations downstream of
the rotated vessel keep their shape, and their model is the old one rotated.  Only the
furcation the branch leaves (the pivot) changes shape, and with it the vessels that
meet it.  :func:`rotate_branch` rotates the model so, and its :class:`ModelEdit` says
which parts moved rigidly (:class:`Rigid`), so :func:`vascmesh.mesh.build.remesh_parts`
rotates their mesh parts instead of building them again.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from vascmesh.errors import EditError
from vascmesh.geometry import rotation_matrix
from vascmesh.limits import finite_number
from vascmesh.model.base import Curve4D, ModelEdit, NetworkModel, Section


@dataclasses.dataclass(frozen=True, eq=False)
class Rigid:
    """A rotation ``x -> R (x - center) + center`` and the model entries it moved as a whole.

    Attributes
    ----------
    matrix : (3, 3) rotation matrix R.  center : (3,) mm, a point of the axis.
    axis : (3,) unit axis; angle_deg : the angle, right-handed about it.
    vessels, furcations : ids of the vessels and furcations whose model is the old one
        rotated (their mesh parts may be rotated rather than built again, when the parts
        they join moved with them).
    """

    matrix: np.ndarray
    center: np.ndarray
    axis: np.ndarray
    angle_deg: float
    vessels: tuple = ()
    furcations: tuple = ()

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Rotated copy of ``points`` (..., 3)."""
        return (np.asarray(points, dtype=np.float64) - self.center) @ self.matrix.T + self.center

    def turn(self, vectors: np.ndarray) -> np.ndarray:
        """Rotated copy of direction vectors (..., 3) (no translation)."""
        return np.asarray(vectors, dtype=np.float64) @ self.matrix.T


class RotatedCurve(Curve4D):
    """A 4-D curve rotated rigidly in space (the radius is unchanged)."""

    def __init__(self, curve, rigid: Rigid):
        self.curve = curve
        self.rigid = rigid
        self.length_mm = float(getattr(curve, "length_mm", np.nan))
        self.max_curvature_radius = float(getattr(curve, "max_curvature_radius", np.nan))

    def evaluate(self, t, derivative: int = 0) -> np.ndarray:
        out = np.array(self.curve.evaluate(t, derivative), dtype=np.float64)
        out[:, :3] = self.rigid.apply(out[:, :3]) if derivative == 0 else self.rigid.turn(out[:, :3])
        return out


def _rotated_section(section: Section, rigid: Rigid) -> Section:
    return Section(center=rigid.apply(section.center), normal=rigid.turn(section.normal), radius=section.radius)


def _rotated_vessel(vessel, rigid: Rigid):
    w = copy.copy(vessel)
    P = vessel.control_points.copy()
    P[:, :3] = rigid.apply(P[:, :3])
    w.control_points = P  # a new array: the spline caches are rebuilt
    if vessel.problem is not None:
        problem = copy.copy(vessel.problem)
        data = problem.data.copy()
        data[:, :3] = rigid.apply(data[:, :3])
        problem.data = data
        fixed = {}
        for k, value in problem.fixed.items():
            value = np.array(value, dtype=np.float64)
            if np.isfinite(value[:3]).all():
                value[:3] = rigid.apply(value[:3])
            fixed[k] = value
        problem.fixed = fixed
        w.problem = problem
    return w


def _rotated_furcation(furcation, rigid: Rigid):
    return dataclasses.replace(
        furcation, inlet=_rotated_section(furcation.inlet, rigid),
        outlets=[_rotated_section(s, rigid) for s in furcation.outlets],
        tubes=[RotatedCurve(tube, rigid) for tube in furcation.tubes],
        apex=rigid.apply(furcation.apex) if furcation.apex is not None and len(furcation.apex) else furcation.apex,
        apical_sections=[_rotated_section(s, rigid) for s in furcation.apical_sections])


def downstream_vessels(model: NetworkModel, vessel: int) -> list[int]:
    """``vessel`` and every vessel downstream of it, in flow order."""
    starts: dict = {}
    for v in model.vessels:
        starts.setdefault(v.start_point, []).append(v.id)
    out, todo = [], [vessel]
    while todo:
        vid = todo.pop(0)
        out.append(vid)
        todo += [w for w in starts.get(model.vessels[vid].end_point, []) if w != vid and w not in out]
    return out


def rotate_branch(model: NetworkModel, vessel: int, angle_deg: float, axis=None, network=None) -> ModelEdit:
    """Rotate vessel ``vessel`` and everything downstream rigidly about the point it starts from.

    The model is rotated, not fitted again: the downstream vessels and furcations are the
    old ones rotated (listed in the edit's :class:`Rigid`), and only the furcation the
    vessel leaves is built again (its cuts from a warm start).

    Parameters
    ----------
    model : the NetworkModel (left untouched).
    vessel : the vessel (branch) to rotate; it must leave a furcation.
    angle_deg : rotation angle in degrees, right-handed about ``axis``.
    axis : (3,) rotation axis; default :func:`vascmesh.edit.default_rotation_axis` of the
        branch in the model's network (the normal of its plane with its parent).
    network : the network already rotated (e.g. by :func:`vascmesh.edit.rotate_branch` with
        the same branch, axis and angle), or None to rotate the model's network here.

    Returns
    -------
    ModelEdit with ``rigid`` set: its vessels and furcations list every entry changed
    (the rotated ones included), so a consumer that ignores ``rigid`` rebuilds them.

    Raises
    ------
    EditError : unknown vessel, a vessel inside a merged furcation or without an
        upstream furcation, a non-finite angle or a zero axis.
    """
    from vascmesh import edit as netedit
    from vascmesh.model.fit import rebuild_furcation_ids

    if isinstance(vessel, bool) or not isinstance(vessel, (int, np.integer)) or not 0 <= vessel < len(model.vessels):
        raise EditError(f"vessel {vessel} does not exist (the model has {len(model.vessels)})")
    v = model.vessels[int(vessel)]
    if v.upstream_furcation < 0:
        raise EditError(f"vessel {vessel} leaves no furcation: there is no point to rotate it about")
    if not v.swept:
        raise EditError(f"vessel {vessel} lies inside merged furcation {v.upstream_furcation}: rotate a daughter of it")
    angle = finite_number("angle_deg", angle_deg, EditError)
    if axis is None:
        if model.network is None or v.branch < 0:
            raise EditError(f"vessel {vessel}: no network to find the rotation axis in; give the axis")
        axis = netedit.default_rotation_axis(model.network, v.branch)
    axis = np.asarray(axis, dtype=np.float64).reshape(-1)
    if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) == 0:
        raise EditError(f"rotation axis must be 3 finite numbers, not all zero, got {axis.tolist()}")
    if network is None and model.network is not None:
        network = netedit.rotate_branch(model.network, v.branch, axis=axis, angle_deg=angle).network
    pivot = int(v.upstream_furcation)
    moved = downstream_vessels(model, int(vessel))
    moved_set = set(moved)
    furcations = [f.id for f in model.furcations if f.parent in moved_set and f.id != pivot]
    axis = axis / np.linalg.norm(axis)
    rigid = Rigid(matrix=rotation_matrix(axis, angle), center=v.evaluate(0.0)[0, :3].copy(), axis=axis, angle_deg=angle,
                  vessels=tuple(sorted(moved)), furcations=tuple(sorted(furcations)))
    new = model.copy()
    new.network = network
    for vid in moved:
        new.vessels[vid] = _rotated_vessel(model.vessels[vid], rigid)
    for fid in furcations:
        new.furcations[fid] = _rotated_furcation(model.furcations[fid], rigid)
    rebuild_furcation_ids(new, [pivot])
    # the pivot's rebuild may move the rotated vessel's cut: it is then no rigid copy
    # (the vessel is swept again anyway, it joins the rebuilt block)
    changed = tuple(i for i, (a, b) in enumerate(zip(model.vessels, new.vessels)) if a is not b)
    return ModelEdit(new, changed, tuple(sorted({pivot, *furcations})),
                     f"rotate vessel {vessel} by {angle:g} deg about {np.round(axis, 6).tolist()}",
                     rigid=rigid)
