"""Pathology templates declared on a Network: stenoses and aneurysms as parameters.

A template does not change the network's points: it is a small frozen record in
:attr:`vascmesh.network.Network.pathologies`, applied to the *model* after fitting
(:func:`vascmesh.model.pathology.apply_declared`, called by :func:`vascmesh.pipeline.fit`),
where it reshapes only the vessel it sits on.  Removing the record undoes the edit;
changing one parameter and meshing again sweeps it.

- :class:`Stenosis`: percent *area* reduction at the throat, length in healthy radii,
  cosine or Gaussian profile, symmetric or eccentric (the lumen narrows from one side).
- :class:`FusiformAneurysm`: a spindle-shaped dilation (peak radius / healthy radius).
- :class:`SaccularAneurysm`: a side pouch (dome and neck radii, direction) on a vessel
  wall or at a furcation apex.  A structured O-grid sweep cannot carry a side pouch:
  it is kept, reported, and its dome can be written as a separate surface
  (:func:`vascmesh.model.pathology.dome_surface`).

Where a template sits
---------------------
A template names its branch and the arc length of its centre from the branch's upstream
end (``position_mm``), as the user typed them, plus an anchor set when it is placed: the
centre point (``center_mm``) and the branch's length.  Branch ids change when a file is
written and read back in another point order, or when branches are cropped; the anchor
finds the template again (:func:`locate`).

Saved with the network
----------------------
Every format keeps its points as it always did; the templates go into a sidecar file
``<network file>.pathologies.json`` beside it (:func:`write_saved`, :func:`read_saved`,
called by :func:`vascmesh.io.write` / :func:`vascmesh.io.read`), described in
docs/formats.md.  This module imports numpy only, so reading a network stays cheap.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from vascmesh.errors import EditError, ReadError

PROFILES = ("cosine", "gaussian")
#: suffix of the sidecar file holding a network file's templates
SAVED_SUFFIX = ".pathologies.json"
_FORMAT_VERSION = 1
#: a template's anchor is trusted within this many local radii of the centerline
_ANCHOR_RADII = 0.25


@dataclass(frozen=True)
class Stenosis:
    """A narrowing of one vessel.

    Attributes
    ----------
    branch : branch id (of the network it was placed on).
    position_mm : arc length of the throat from the branch's upstream end, mm.
    percent : area reduction at the throat, percent (0 < percent < 100): the throat
        radius is ``r sqrt(1 - percent / 100)``, r the healthy radius there.
    length_radii : length of the narrowing in healthy radii at the throat (cosine: the
        whole bump; Gaussian: six standard deviations).
    profile : ``"cosine"`` or ``"gaussian"``.
    eccentricity : 0 = symmetric; 1 = the wall opposite ``direction`` stays where it was
        and the plaque grows from the ``direction`` side (between: the centreline moves
        by ``eccentricity x`` the radius loss, away from the plaque).
    direction : (3,) world vector towards the plaque (projected normal to the vessel);
        None = a fixed perpendicular of the vessel's tangent at the throat.
    center_mm, branch_length_mm : the anchor (set by :func:`place`).
    """

    branch: int
    position_mm: float
    percent: float
    length_radii: float = 4.0
    profile: str = "cosine"
    eccentricity: float = 0.0
    direction: tuple | None = None
    center_mm: tuple | None = None
    branch_length_mm: float | None = None
    kind: ClassVar[str] = "stenosis"

    def describe(self) -> str:
        shape = f"eccentric {self.eccentricity:g}" if self.eccentricity else "symmetric"
        return (f"stenosis {self.percent:g} % (area) on branch {self.branch} at {self.position_mm:g} mm, "
                f"{self.length_radii:g} radii, {self.profile}, {shape}")

    def half_length_radii(self) -> float:
        """Half of the length the template reshapes, in radii (the Gaussian's tails: 4 sigma)."""
        return 0.5 * self.length_radii * (4.0 / 3.0 if self.profile == "gaussian" else 1.0)


@dataclass(frozen=True)
class FusiformAneurysm:
    """A spindle-shaped dilation of one vessel.

    Attributes
    ----------
    branch, position_mm : where its widest section is (as for :class:`Stenosis`).
    dilation : peak radius over the healthy radius there (> 1).
    length_radii, profile : as for :class:`Stenosis`.
    center_mm, branch_length_mm : the anchor (set by :func:`place`).
    """

    branch: int
    position_mm: float
    dilation: float
    length_radii: float = 4.0
    profile: str = "cosine"
    center_mm: tuple | None = None
    branch_length_mm: float | None = None
    kind: ClassVar[str] = "fusiform"

    def describe(self) -> str:
        return (f"fusiform aneurysm x {self.dilation:g} (radius) on branch {self.branch} at "
                f"{self.position_mm:g} mm, {self.length_radii:g} radii, {self.profile}")

    def half_length_radii(self) -> float:
        return 0.5 * self.length_radii * (4.0 / 3.0 if self.profile == "gaussian" else 1.0)


@dataclass(frozen=True)
class SaccularAneurysm:
    """A side pouch: a spherical dome joined to the wall by a circular neck.

    On a vessel wall (``branch`` >= 0, ``position_mm``) or at the apex of a furcation
    (``furcation`` >= 0: its index in ``network.topology().furcations``).

    Attributes
    ----------
    dome_radius_mm, neck_radius_mm : dome and neck radii, mm (dome >= neck > 0).
    direction : (3,) world vector the dome points to; None = a fixed perpendicular of the
        vessel (on a wall) or the parent's flow direction (at an apex).
    center_mm : the anchor (the centreline point, or the furcation point).
    """

    dome_radius_mm: float
    neck_radius_mm: float
    branch: int = -1
    position_mm: float = 0.0
    furcation: int = -1
    direction: tuple | None = None
    center_mm: tuple | None = None
    branch_length_mm: float | None = None
    kind: ClassVar[str] = "saccular"

    def describe(self) -> str:
        where = (f"at the apex of furcation {self.furcation}" if self.furcation >= 0 else
                 f"on branch {self.branch} at {self.position_mm:g} mm")
        return f"saccular aneurysm (dome {self.dome_radius_mm:g} mm, neck {self.neck_radius_mm:g} mm) {where}"


KINDS = {cls.kind: cls for cls in (Stenosis, FusiformAneurysm, SaccularAneurysm)}


# --------------------------------------------------------------------------- branch geometry
def _branch_polyline(network, branch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (m, 3), radii (m,) and cumulative arc length (m,) of one branch."""
    pts = network.topology().branch(branch)
    xyz = network.positions[pts]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    return xyz, network.radii[pts], s


def point_on_branch(network, branch: int, position_mm: float) -> tuple[np.ndarray, float]:
    """The centerline point (3,) and radius at arc length ``position_mm`` along a branch."""
    xyz, r, s = _branch_polyline(network, branch)
    at = float(np.clip(position_mm, 0.0, s[-1]))
    return np.array([np.interp(at, s, xyz[:, k]) for k in range(3)]), float(np.interp(at, s, r))


def _check_branch(network, branch) -> int:
    if isinstance(branch, bool) or not isinstance(branch, (int, np.integer)):
        raise EditError(f"branch id must be an integer, got {branch!r}")
    n = network.topology().n_branches
    if not 0 <= int(branch) < n:
        raise EditError(f"branch {branch} does not exist (the network has {n} branches, 0..{n - 1})")
    return int(branch)


def _number(value, name: str, low: float | None = None, high: float | None = None, open_low=True,
            open_high=True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise EditError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise EditError(f"{name} must be finite, got {value!r}")
    if low is not None and (v <= low if open_low else v < low):
        raise EditError(f"{name} must be {'>' if open_low else '>='} {low:g}, got {v:g}")
    if high is not None and (v >= high if open_high else v > high):
        raise EditError(f"{name} must be {'<' if open_high else '<='} {high:g}, got {v:g}")
    return v


def _direction(value, name: str = "direction") -> tuple | None:
    if value is None:
        return None
    try:
        d = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise EditError(f"{name} must be three numbers, got {value!r}") from None
    n = float(np.linalg.norm(d))
    if not np.isfinite(d).all() or n == 0.0:
        raise EditError(f"{name} must be a finite non-zero vector, got {d.tolist()}")
    return tuple(float(x) for x in d / n)


def _validated(network, p):
    """``p`` with checked parameters and its anchor on ``network``.

    Raises
    ------
    EditError : a parameter out of range, an unknown branch or furcation, or a template
        that does not fit inside its branch.
    """
    if isinstance(p, SaccularAneurysm):
        dome = _number(p.dome_radius_mm, "dome radius (mm)", 0.0)
        neck = _number(p.neck_radius_mm, "neck radius (mm)", 0.0)
        if neck > dome:
            raise EditError(f"the neck radius ({neck:g} mm) must not exceed the dome radius ({dome:g} mm)")
        direction = _direction(p.direction)
        if p.furcation >= 0:
            furcations = network.topology().furcations
            if not (isinstance(p.furcation, (int, np.integer)) and p.furcation < furcations.size):
                raise EditError(f"furcation {p.furcation} does not exist (the network has {furcations.size}, "
                                f"0..{furcations.size - 1}, in point order as `vascmesh measure` lists them)")
            center = network.positions[furcations[int(p.furcation)]]
            return dataclasses.replace(p, dome_radius_mm=dome, neck_radius_mm=neck, direction=direction,
                                       branch=-1, center_mm=tuple(float(x) for x in center))
        branch = _check_branch(network, p.branch)
        _, _, s = _branch_polyline(network, branch)
        position = _number(p.position_mm, "position (mm)", 0.0, float(s[-1]), open_low=False, open_high=False)
        center, _ = point_on_branch(network, branch, position)
        return dataclasses.replace(p, dome_radius_mm=dome, neck_radius_mm=neck, direction=direction,
                                   branch=branch, position_mm=position,
                                   center_mm=tuple(float(x) for x in center), branch_length_mm=float(s[-1]))
    branch = _check_branch(network, p.branch)
    _, _, s = _branch_polyline(network, branch)
    length = float(s[-1])
    position = _number(p.position_mm, "position (mm)", 0.0, length, open_low=False, open_high=False)
    if p.profile not in PROFILES:
        raise EditError(f"profile must be one of {', '.join(PROFILES)}, got {p.profile!r}")
    length_radii = _number(p.length_radii, "length (radii)", 0.0)
    changes = {}
    if isinstance(p, Stenosis):
        changes["percent"] = _number(p.percent, "percent (area reduction)", 0.0, 100.0)
        changes["eccentricity"] = _number(p.eccentricity, "eccentricity", 0.0, 1.0, open_low=False,
                                          open_high=False)
        changes["direction"] = _direction(p.direction)
    else:
        changes["dilation"] = _number(p.dilation, "dilation (peak radius / radius)", 1.0)
    center, radius = point_on_branch(network, branch, position)
    p = dataclasses.replace(p, branch=branch, position_mm=position, length_radii=length_radii,
                            center_mm=tuple(float(x) for x in center), branch_length_mm=length, **changes)
    half = p.half_length_radii() * radius
    if position - half < 0.0 or position + half > length:
        raise EditError(f"{p.describe()}: reaches {half:.3g} mm each side of its centre, beyond the branch "
                        f"(0 .. {length:.4g} mm); move it or shorten it")
    return p


# --------------------------------------------------------------------------- placing
def place(network, pathology):
    """Declare ``pathology`` on ``network`` (a pure edit: the points are unchanged).

    Parameters
    ----------
    network : Network.
    pathology : a :class:`Stenosis`, :class:`FusiformAneurysm` or :class:`SaccularAneurysm`.

    Returns
    -------
    :class:`vascmesh.edit.EditResult` whose network has the template (with its anchor)
    appended to ``pathologies``; branch ids and points unchanged.

    Raises
    ------
    EditError : see :func:`_validated`.
    """
    from vascmesh.edit import EditResult

    if type(pathology) not in KINDS.values():
        raise EditError(f"not a pathology template: {pathology!r}")
    p = _validated(network, pathology)
    new = dataclasses.replace(network, pathologies=tuple(network.pathologies) + (p,),
                              _shared_topology=network.topology())
    return EditResult(new, description=f"place {p.describe()}")


def stenosis(network, branch: int, position_mm: float, percent: float, length_radii: float = 4.0,
             profile: str = "cosine", eccentricity: float = 0.0, direction=None):
    """Declare a stenosis (see :class:`Stenosis`); returns an EditResult.

    >>> net = stenosis(net, branch=0, position_mm=15, percent=50).network   # doctest: +SKIP
    """
    return place(network, Stenosis(branch, position_mm, percent, length_radii, profile, eccentricity,
                                   None if direction is None else tuple(np.asarray(direction, float).tolist())))


def fusiform_aneurysm(network, branch: int, position_mm: float, dilation: float, length_radii: float = 4.0,
                      profile: str = "cosine"):
    """Declare a fusiform aneurysm (see :class:`FusiformAneurysm`); returns an EditResult."""
    return place(network, FusiformAneurysm(branch, position_mm, dilation, length_radii, profile))


def saccular_aneurysm(network, dome_radius_mm: float, neck_radius_mm: float, branch: int = -1,
                      position_mm: float = 0.0, furcation: int = -1, direction=None):
    """Declare a saccular aneurysm on a branch wall or at a furcation apex (see
    :class:`SaccularAneurysm`); returns an EditResult.

    Raises
    ------
    EditError : neither or both of ``branch`` and ``furcation`` given, or bad parameters.
    """
    if (branch >= 0) == (furcation >= 0):
        raise EditError("a saccular aneurysm sits either on a branch (branch, position_mm) or at a furcation "
                        "apex (furcation): give exactly one")
    return place(network, SaccularAneurysm(dome_radius_mm, neck_radius_mm, branch, position_mm, furcation,
                                           None if direction is None else tuple(np.asarray(direction, float))))


def remove(network, index: int | None = None):
    """Remove one declared template (by its index in ``network.pathologies``) or all of them
    (``index`` None): the undo of :func:`place`.

    Raises
    ------
    EditError : no template with that index.
    """
    from vascmesh.edit import EditResult

    items = list(network.pathologies)
    if index is None:
        kept, what = [], f"remove {len(items)} pathology template(s)"
    else:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < len(items):
            raise EditError(f"no pathology template {index} (the network has {len(items)})")
        what = f"remove {items[int(index)].describe()}"
        kept = items[:int(index)] + items[int(index) + 1:]
    new = dataclasses.replace(network, pathologies=tuple(kept), _shared_topology=network.topology())
    return EditResult(new, description=what)


def _nearest_on_branches(network, point: np.ndarray) -> tuple[int, float, float, float]:
    """(branch, arc length along it, distance, radius there) of the centerline point nearest
    ``point``: one vectorised segment projection over every branch."""
    topo = network.topology()
    bp, off = topo.branch_points, topo.branch_offsets
    xyz = network.positions[bp]
    seg_start = np.ones(bp.size, dtype=bool)
    seg_start[off[1:] - 1] = False
    first = np.flatnonzero(seg_start[:-1]) if bp.size > 1 else np.zeros(0, int)
    a, b = xyz[first], xyz[first + 1]
    ab = b - a
    w = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    d = np.linalg.norm(a + w[:, None] * ab - point, axis=1)
    k = int(np.argmin(d))
    branch = int(np.searchsorted(off, first[k], side="right") - 1)
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = float(cum[first[k]] - cum[off[branch]] + w[k] * np.linalg.norm(ab[k]))
    r = float((1 - w[k]) * network.radii[bp[first[k]]] + w[k] * network.radii[bp[first[k] + 1]])
    return branch, s, float(d[k]), r


def locate(network, pathology):
    """``pathology`` bound to ``network``: its branch id and position there.

    Rules, in order: the recorded branch and position when they still lie on the anchor
    (within a quarter radius); else the centreline point nearest the anchor, when within a
    quarter radius (a file read back in another point order, a cropped network, a
    re-oriented branch); else the recorded branch and position when that branch kept its
    length (a branch rotated about its furcation).

    Returns
    -------
    The template (a new record when its branch or position changed).

    Raises
    ------
    EditError : the template fits none of the rules (the network was edited where it sits).
    """
    if pathology.center_mm is None:
        return _validated(network, pathology)
    center = np.asarray(pathology.center_mm, float)
    topo = network.topology()
    if isinstance(pathology, SaccularAneurysm) and pathology.furcation >= 0:
        furcations = topo.furcations
        if furcations.size:
            d = np.linalg.norm(network.positions[furcations] - center, axis=1)
            k = int(np.argmin(d))
            if d[k] <= _ANCHOR_RADII * network.radii[furcations[k]] + 1e-9:
                return dataclasses.replace(pathology, furcation=k)
        raise EditError(f"{pathology.describe()}: no furcation at its anchor {np.round(center, 3).tolist()} any more")
    branch = pathology.branch
    if 0 <= branch < topo.n_branches:
        xyz, r = point_on_branch(network, branch, pathology.position_mm)
        if np.linalg.norm(xyz - center) <= _ANCHOR_RADII * r + 1e-9:
            return pathology
    if topo.n_branches:
        b, s, d, r = _nearest_on_branches(network, center)
        if d <= _ANCHOR_RADII * r + 1e-9:
            length = float(_branch_polyline(network, b)[2][-1])
            return dataclasses.replace(pathology, branch=b, position_mm=s, branch_length_mm=length)
    if 0 <= branch < topo.n_branches and pathology.branch_length_mm is not None:
        length = float(_branch_polyline(network, branch)[2][-1])
        if abs(length - pathology.branch_length_mm) <= 1e-6 * max(length, 1.0):
            center, _ = point_on_branch(network, branch, pathology.position_mm)
            return dataclasses.replace(pathology, center_mm=tuple(float(x) for x in center))
    raise EditError(f"{pathology.describe()}: its anchor {np.round(center, 3).tolist()} mm lies on no branch of "
                    "this network any more (the network was edited there); place it again")


def rebind(network):
    """``network`` with every template re-bound by :func:`locate` (branch ids of this network)."""
    if not network.pathologies:
        return network
    bound = tuple(locate(network, p) for p in network.pathologies)
    return dataclasses.replace(network, pathologies=bound, _shared_topology=network.topology())


# --------------------------------------------------------------------------- saving
def to_dict(pathology) -> dict:
    """A JSON-ready dict: ``{"kind": ..., field: value, ...}``."""
    out = {"kind": pathology.kind}
    for f in dataclasses.fields(pathology):
        value = getattr(pathology, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def from_dict(record: dict, where: str = "<pathology>"):
    """The template a :func:`to_dict` record describes.

    Raises
    ------
    EditError : unknown kind or field, or a missing or mistyped value.
    """
    if not isinstance(record, dict):
        raise EditError(f"{where}: expected an object, got {type(record).__name__}")
    kind = record.get("kind")
    if kind not in KINDS:
        raise EditError(f"{where}: unknown pathology kind {kind!r} (known: {', '.join(KINDS)})")
    cls = KINDS[kind]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(record) - names - {"kind"}
    if unknown:
        raise EditError(f"{where}: unknown field(s) {', '.join(sorted(unknown))} for a {kind}")
    values = {}
    for name, value in record.items():
        if name == "kind":
            continue
        if name in ("direction", "center_mm"):
            if value is not None:
                if not (isinstance(value, list) and len(value) == 3
                        and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                                for x in value)):
                    raise EditError(f"{where}: {name} must be three finite numbers or null, got {value!r}")
                value = tuple(float(x) for x in value)
        elif name in ("branch", "furcation"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise EditError(f"{where}: {name} must be an integer, got {value!r}")
        elif name == "profile":
            if value not in PROFILES:
                raise EditError(f"{where}: profile must be one of {', '.join(PROFILES)}, got {value!r}")
        elif value is not None or name != "branch_length_mm":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise EditError(f"{where}: {name} must be a finite number, got {value!r}")
            value = float(value)
        values[name] = value
    try:
        return cls(**values)
    except TypeError:
        missing = [f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING
                   and f.name not in values]
        raise EditError(f"{where}: missing field(s) {', '.join(missing)} for a {kind}") from None


def saved_path(path) -> Path:
    """The sidecar file that holds the templates of the network file ``path``."""
    path = Path(path)
    return path.with_name(path.name + SAVED_SUFFIX)


def write_saved(network, path) -> Path | None:
    """Write the templates of ``network`` beside the network file ``path`` (atomically).

    Written when the network has templates, and also when a sidecar is already there
    (then with an empty list), so a stale file never outlives the network it described.

    Returns
    -------
    The sidecar path, or None when nothing was written.
    """
    from vascmesh.io._atomic import atomic_open

    target = saved_path(path)
    if not network.pathologies and not target.exists():
        return None
    payload = {"vascmesh_pathologies": _FORMAT_VERSION, "network": Path(path).name,
               "pathologies": [to_dict(p) for p in network.pathologies]}
    with atomic_open(target, "w", encoding="utf-8") as handle:
        json.dump(payload, handle, indent=1)
        handle.write("\n")
    return target


def read_saved(network, path):
    """``network`` (read from ``path``) with the templates of its sidecar file, if any,
    re-bound to its branch ids (:func:`locate`).

    Raises
    ------
    ReadError : the sidecar is not valid (naming it and the entry), or a template no
        longer fits the network.
    """
    from vascmesh.io._files import read_text  # regular files only, bounded size (every reader's way in)

    target = saved_path(path)
    if not target.exists():
        return network
    text = read_text(target, ReadError)
    try:
        data = json.loads(text)
    except (RecursionError, json.JSONDecodeError) as exc:
        raise ReadError(target, f"not a vascmesh pathology file: {exc}") from None
    if not isinstance(data, dict) or data.get("vascmesh_pathologies") != _FORMAT_VERSION \
            or not isinstance(data.get("pathologies"), list):
        raise ReadError(target, f"not a vascmesh pathology file (version {_FORMAT_VERSION} with a "
                        "'pathologies' list expected)")
    items = []
    for k, record in enumerate(data["pathologies"]):
        try:
            items.append(locate(network, from_dict(record, f"pathology {k}")))
        except EditError as exc:
            raise ReadError(target, str(exc), element=f"pathology {k}") from None
    return dataclasses.replace(network, pathologies=tuple(items), _shared_topology=network.topology())


# --------------------------------------------------------------------------- command line
def _fields(text: str, option: str, low: int, high: int) -> list[str]:
    parts = text.split(":")
    if not low <= len(parts) <= high:
        raise EditError(f"{option}: expected {low} to {high} ':'-separated fields, got {text!r}")
    return parts


def _int(text: str, option: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise EditError(f"{option}: {what} must be an integer, got {text!r}") from None


def _vector_text(text: str, option: str) -> tuple:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise EditError(f"{option}: direction must be AX,AY,AZ, got {text!r}")
    return tuple(values)


def parse_stenosis(text: str) -> Stenosis:
    """``BRANCH:POSITION_MM:PERCENT:LENGTH_RADII[:PROFILE[:ECCENTRICITY[:AX,AY,AZ]]]`` ->
    :class:`Stenosis` (unvalidated: :func:`place` checks it against the network).

    Raises
    ------
    EditError : wrong field count or a field that is not a number.
    """
    opt = "--stenosis"
    parts = _fields(text, opt, 4, 7)
    branch = _int(parts[0], opt, "BRANCH")
    position, percent, length = (_number(v, f"{opt} {name}")
                                 for v, name in zip(parts[1:4], ("POSITION_MM", "PERCENT", "LENGTH")))
    profile = parts[4] if len(parts) > 4 and parts[4] else "cosine"
    ecc = _number(parts[5], f"{opt} ECCENTRICITY") if len(parts) > 5 and parts[5] else 0.0
    direction = _vector_text(parts[6], opt) if len(parts) > 6 else None
    return Stenosis(branch, position, percent, length, profile, ecc, direction)


def parse_aneurysm(text: str):
    """``fusiform:BRANCH:POSITION_MM:DILATION:LENGTH_RADII[:PROFILE]``,
    ``saccular:BRANCH:POSITION_MM:DOME_MM:NECK_MM[:AX,AY,AZ]`` or
    ``apex:FURCATION:DOME_MM:NECK_MM[:AX,AY,AZ]`` -> the template (unvalidated).

    Raises
    ------
    EditError : unknown kind, wrong field count or a field that is not a number.
    """
    opt = "--aneurysm"
    kind, _, rest = text.partition(":")
    if kind == "fusiform":
        parts = _fields(rest, f"{opt} fusiform", 4, 5)
        return FusiformAneurysm(_int(parts[0], opt, "BRANCH"), _number(parts[1], f"{opt} POSITION_MM"),
                                _number(parts[2], f"{opt} DILATION"), _number(parts[3], f"{opt} LENGTH"),
                                parts[4] if len(parts) > 4 and parts[4] else "cosine")
    if kind == "saccular":
        parts = _fields(rest, f"{opt} saccular", 4, 5)
        return SaccularAneurysm(_number(parts[2], f"{opt} DOME_MM"), _number(parts[3], f"{opt} NECK_MM"),
                                branch=_int(parts[0], opt, "BRANCH"),
                                position_mm=_number(parts[1], f"{opt} POSITION_MM"),
                                direction=_vector_text(parts[4], opt) if len(parts) > 4 else None)
    if kind == "apex":
        parts = _fields(rest, f"{opt} apex", 3, 4)
        furcation = _int(parts[0], opt, "FURCATION")
        if furcation < 0:
            raise EditError(f"{opt}: FURCATION must be >= 0, got {furcation}")
        return SaccularAneurysm(_number(parts[1], f"{opt} DOME_MM"), _number(parts[2], f"{opt} NECK_MM"),
                                furcation=furcation,
                                direction=_vector_text(parts[3], opt) if len(parts) > 3 else None)
    raise EditError(f"{opt}: expected fusiform:..., saccular:... or apex:..., got {text!r}")


def declare(network, stenoses=(), aneurysms=(), clear: bool = False):
    """Templates from command-line texts (:func:`parse_stenosis`, :func:`parse_aneurysm`)
    placed on ``network``, after removing its own when ``clear``.

    Returns
    -------
    (network, list of records for the command's report).

    Raises
    ------
    EditError : a text that does not parse or a template that does not fit.
    """
    records = []
    if clear and network.pathologies:
        records.append({"edit": "clear_pathologies", "removed": len(network.pathologies)})
        network = remove(network).network
    for template in [parse_stenosis(t) for t in stenoses] + [parse_aneurysm(t) for t in aneurysms]:
        network = place(network, template).network
        placed = network.pathologies[-1]
        record = {"edit": placed.kind, **{k: v for k, v in to_dict(placed).items() if k != "kind"}}
        if isinstance(placed, SaccularAneurysm):
            record["note"] = ("not meshed: a structured O-grid sweep cannot carry a side pouch; "
                              "--dome-surface FILE writes its dome")
        records.append(record)
    return network, records


__all__ = ["FusiformAneurysm", "KINDS", "PROFILES", "SaccularAneurysm", "Stenosis", "declare", "fusiform_aneurysm",
           "from_dict", "locate", "parse_aneurysm", "parse_stenosis", "place", "point_on_branch", "read_saved",
           "rebind", "remove", "saccular_aneurysm", "saved_path", "stenosis", "to_dict", "write_saved"]
