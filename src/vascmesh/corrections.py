"""Corrections: what vascmesh changed in the user's data so that it could be modelled and meshed.

A real network nobody tuned the code on has a few local defects (a root in the middle of
a vessel, a back-tracking point, a hairpin tighter than the lumen, a furcation whose
daughter leaves backwards).  Refusing the whole network for one of them leaves the user
with nothing to look at; vascmesh corrects each locally, as little as it can, and lists
every correction as a :class:`Correction`: what was done, where (vessel or furcation and
the file's own point ids), and how far the result departs from the data (mm and radii).
``strict`` runs turn the same list into a refusal (:class:`CorrectionRefused`), and a
bound on the deviation (``max_correction``, in radii) refuses only what exceeds it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vascmesh.errors import VascmeshError


@dataclass(frozen=True)
class Correction:
    """One local correction of the data, the model or the mesh.

    Attributes
    ----------
    kind : what was done, a short identifier: ``"reoriented"``, ``"smoothed_points"``,
        ``"loop_cut"``, ``"bend_smoothed"``, ``"bend_cut"``, ``"radius_bounded"``, ``"radius_shrunk"``,
        ``"outlets_recut"``, ``"inlet_moved"``, ``"furcation_reshaped"``, ...
    stage : ``"input"`` (conditioning), ``"model"`` or ``"mesh"``.
    message : one line for the user, naming the file's point ids and the CLI knob that
        would avoid or bound it.
    vessel, furcation : model vessel / furcation id, or None.
    branch : topology branch id, or None.
    point_ids : the file's ids of the points concerned (SWC ids, VMTK point ids...).
    deviation_mm, deviation_radii : the largest distance between the corrected result and
        the data, in mm and in local radii (0 for a change of orientation).
    length_mm : the length of centerline the correction touches (for the "under 2 % of
        the network's length" budget).
    location : (3,) a point in mm where a viewer can look at it.
    """

    kind: str
    stage: str
    message: str
    vessel: int | None = None
    furcation: int | None = None
    branch: int | None = None
    point_ids: tuple[int, ...] = ()
    deviation_mm: float = 0.0
    deviation_radii: float = 0.0
    length_mm: float = 0.0
    location: tuple[float, float, float] | None = None

    def to_dict(self) -> dict:
        """A JSON-ready dict (what ``--json`` prints)."""
        out = {"kind": self.kind, "stage": self.stage, "message": self.message}
        for name in ("vessel", "furcation", "branch"):
            value = getattr(self, name)
            if value is not None:
                out[name] = int(value)
        out["point_ids"] = [int(i) for i in self.point_ids]
        out["deviation_mm"] = float(self.deviation_mm)
        out["deviation_radii"] = float(self.deviation_radii)
        out["length_mm"] = float(self.length_mm)
        if self.location is not None:
            out["location"] = [float(x) for x in self.location]
        return out


def point_ids_of(network, points, limit: int = 64) -> tuple[int, ...]:
    """The file ids of ``points`` (indices of ``network``), at most ``limit`` of them."""
    points = np.atleast_1d(np.asarray(points, dtype=np.int64))[:limit]
    return tuple(int(i) for i in network.file_ids[points])


class CorrectionRefused(VascmeshError):
    """The network needs corrections that the caller refused (``strict`` or ``max_correction``).

    Attributes
    ----------
    corrections : the corrections that would have been made (all of them, or those over
        the bound).
    """

    def __init__(self, message: str, corrections):
        self.corrections = list(corrections)
        super().__init__(message)


def enforce(corrections, strict: bool = False, max_correction: float | None = None) -> None:
    """Refuse the corrections the caller does not accept.

    Parameters
    ----------
    corrections : every Correction made for one network (input, model and mesh stages).
    strict : refuse if there is any correction at all (the error lists them all: the same
        list the corrections report holds).
    max_correction : refuse the corrections that depart more than this many local radii
        from the data (None: no bound).

    Raises
    ------
    CorrectionRefused : naming the corrections refused.
    """
    corrections = list(corrections)
    if strict and corrections:
        lines = "; ".join(c.message for c in corrections[:8])
        more = f" (and {len(corrections) - 8} more)" if len(corrections) > 8 else ""
        raise CorrectionRefused(f"--strict: the network needs {len(corrections)} correction(s): {lines}{more}",
                                corrections)
    if max_correction is not None:
        over = [c for c in corrections if c.deviation_radii > max_correction]
        if over:
            lines = "; ".join(f"{c.message} ({c.deviation_radii:.2f} radii)" for c in over[:8])
            raise CorrectionRefused(f"{len(over)} correction(s) depart more than --max-correction "
                                    f"{max_correction:g} radii from the data: {lines}", over)
