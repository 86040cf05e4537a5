"""Resource limits: how much work a file or a parameter may ask of vascmesh.

A hostile or broken file must never make vascmesh allocate without bound, loop for a
count written in the file, or inflate a compressed stream past what it can hold.
Every reader checks the sizes a file declares against the file's own length and
against these limits *before* allocating; every mesh parameter is checked before
the mesher allocates.  A limit that is hit raises a
:class:`~vascmesh.errors.VascmeshError` whose message names the limit and how to
raise it.

The defaults fit the largest real inputs seen (BraVa whole brain: 10^5 points and
2 x 10^7 hexahedra; a 1024^3 CT) with room to spare.  Raise them for one block::

    from vascmesh import limits
    with limits.override(max_points=100_000_000):
        net = vascmesh.read("huge.swc")

for the whole process (``limits.configure(max_voxels=...)``), or from the
environment: ``VASCMESH_MAX_POINTS=100000000 vascmesh info huge.swc`` (the variable
is the limit's name in upper case with a ``VASCMESH_`` prefix).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import os
from collections.abc import Sequence

from vascmesh.errors import MeshError, ModelError


@dataclasses.dataclass(frozen=True)
class Limits:
    """The limits in force (all counts are exclusive upper bounds plus one: ``count <= limit``).

    Attributes
    ----------
    max_points : points (centerline points, surface vertices) one file may hold.
    max_generated_points : points a file may ask to be generated beyond what it holds
        (the ideal-network format's ``n_points``: 23 bytes could otherwise ask for 10^9).
    max_cells : cells (edges, polygons, lines, connectivity entries) one file may hold.
    max_voxels : voxels of one image.
    max_inflated_bytes : bytes one compressed stream may inflate to.
    max_compression_ratio : largest ratio of declared (inflated) size to compressed size
        accepted before inflating; zlib cannot exceed 1032, so a larger claim is a
        wrong header or a decompression bomb.
    max_text_bytes : size of a text file (SWC, CSV, ASCII VTK / STL / PLY, ...) read at once.
    max_file_bytes : size of any other input file.
    max_data_files : data files one MetaImage / NRRD header may name (``LIST`` or a pattern).
    max_coordinate_mm : largest absolute coordinate accepted, mm (a 1 km network is not a vessel).
    max_radius_mm : largest radius accepted, mm.
    max_mesh_cells : hexahedra a mesh may be estimated to have before it is built.
    max_mesh_nodes : nodes on a cross-section circumference.
    max_layer_cells : cells in one O-grid ring (``counts``).
    max_extension_radii : longest flow extension, in radii.
    """

    max_points: int = 20_000_000
    max_generated_points: int = 2_000_000
    max_cells: int = 100_000_000
    max_voxels: int = 2**30
    max_inflated_bytes: int = 8 * 2**30
    max_compression_ratio: float = 10_000.0
    max_text_bytes: int = 2 * 2**30
    max_file_bytes: int = 16 * 2**30
    max_data_files: int = 10_000
    max_coordinate_mm: float = 1e6
    max_radius_mm: float = 1e6
    max_mesh_cells: int = 200_000_000
    max_mesh_nodes: int = 1024
    max_layer_cells: int = 1000
    max_extension_radii: float = 1000.0


def _from_environment() -> Limits:
    values = {}
    for f in dataclasses.fields(Limits):
        text = os.environ.get(f"VASCMESH_{f.name.upper()}")
        if text is None:
            continue
        try:
            number = float(text)
        except ValueError:
            continue  # an unusable setting keeps the default rather than breaking every command
        if math.isfinite(number) and number > 0:
            values[f.name] = int(number) if f.type in (int, "int") else number
    return Limits(**values)


_PROCESS = [_from_environment()]
_CURRENT: contextvars.ContextVar[Limits | None] = contextvars.ContextVar("vascmesh_limits", default=None)


def current() -> Limits:
    """The limits in force here (an :func:`override` block, else the process-wide ones)."""
    value = _CURRENT.get()
    return value if value is not None else _PROCESS[0]


def configure(**changes) -> Limits:
    """Change the process-wide limits (keyword = limit name); returns the new limits."""
    _PROCESS[0] = dataclasses.replace(_PROCESS[0], **changes)
    return _PROCESS[0]


@contextlib.contextmanager
def override(**changes):
    """Limits changed for the duration of a ``with`` block (this thread / task only)."""
    token = _CURRENT.set(dataclasses.replace(current(), **changes))
    try:
        yield current()
    finally:
        _CURRENT.reset(token)


def how_to_raise(name: str) -> str:
    """The sentence telling a user how to raise limit ``name``."""
    return (f"raise it with VASCMESH_{name.upper()}=N in the environment or "
            f"vascmesh.limits.configure({name}=N)")


def exceeds(name: str, value) -> str | None:
    """The message when ``value`` exceeds limit ``name``, else None."""
    limit = getattr(current(), name)
    if value <= limit:
        return None
    return f"{value:,} exceeds the limit {name} = {limit:,} ({how_to_raise(name)})"


# ---------------------------------------------------------------------- mesh parameters
def finite_number(name: str, value, error=MeshError) -> float:
    """``value`` as a finite float, or ``error`` naming ``name`` and what it got."""
    if isinstance(value, bool):
        raise error(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise error(f"{name} must be a finite number, got {value!r}")
    return number


def _integer(name: str, value, low: int, high: int, limit_name: str | None = None) -> int:
    number = finite_number(name, value)
    if number != int(number):
        raise MeshError(f"{name} must be an integer, got {value!r}")
    number = int(number)
    if number < low:
        raise MeshError(f"{name} must be >= {low}, got {number}")
    if number > high:
        extra = f" (the limit {limit_name}; {how_to_raise(limit_name)})" if limit_name else ""
        raise MeshError(f"{name} = {number} is larger than {high}{extra}")
    return number


def cells_per_section(nodes: int, counts: Sequence[int]) -> int:
    """Hexahedra between two consecutive O-grid sections: the rings plus the (nodes/4)^2 core."""
    return int(nodes) * int(sum(counts)) + (int(nodes) // 4) ** 2


def estimated_sections(model, density: float) -> float:
    """Cross sections the mesher will place: sum over vessels of arc length / (density x radius).

    Each vessel is sampled at 65 parameters (its spline, flow extensions included);
    the radius is clipped below at 1e-3 of the vessel's largest radius, so a vessel
    that pinches to 0 cannot make the estimate infinite.
    """
    import numpy as np

    total = 0.0
    t = np.linspace(0.0, 1.0, 65)
    for vessel in getattr(model, "vessels", ()):
        xyzr = np.asarray(vessel.evaluate(t), dtype=float)
        if xyzr.ndim != 2 or xyzr.shape[1] < 4 or not np.isfinite(xyzr).all():
            return math.inf
        step = np.linalg.norm(np.diff(xyzr[:, :3], axis=0), axis=1)
        r = np.abs(xyzr[:, 3])
        r = np.maximum(r, 1e-3 * max(float(r.max()), 1e-12))
        total += float((step / (density * 0.5 * (r[1:] + r[:-1]))).sum()) + 2.0
    return total


def check_mesh_parameters(nodes=48, density=0.25, layers=(0.2, 0.4, 0.4), counts=(4, 4), grading=None,
                          extensions=None, model=None) -> None:
    """Refuse mesh parameters that are malformed or would allocate without bound.

    Called by ``vascmesh mesh`` before reading its input and by
    :func:`vascmesh.mesh.build` before allocating anything.

    Parameters
    ----------
    nodes : nodes on the circumference: an integer multiple of 8, 8 .. ``max_mesh_nodes``.
    density : one section every ``density x radius``: finite, > 0.
    layers : three finite fractions > 0 summing to 1.
    counts : two integers, 1 .. ``max_layer_cells`` (``1.5`` is refused, not truncated).
    grading : None, or a finite ratio > 0.
    extensions : None, or a flow-extension length in radii, 0 .. ``max_extension_radii``.
    model : the NetworkModel about to be meshed; when given, the estimated number of
        hexahedra (:func:`estimated_sections` x :func:`cells_per_section`) must not
        exceed ``max_mesh_cells``.

    Raises
    ------
    MeshError : naming the parameter, its value and the bound (or the limit and how
        to raise it).
    """
    lim = current()
    nodes = _integer("nodes", nodes, 8, lim.max_mesh_nodes, "max_mesh_nodes")
    if nodes % 8:
        raise MeshError(f"nodes must be a multiple of 8, got {nodes}")
    density = finite_number("density", density)
    if density <= 0:
        raise MeshError(f"density must be > 0, got {density!r}")
    layers = list(layers)
    if len(layers) != 3:
        raise MeshError(f"layers needs 3 fractions (wall ring, middle ring, core), got {len(layers)}")
    fractions = [finite_number("layers", v) for v in layers]
    if min(fractions) <= 0 or abs(sum(fractions) - 1.0) > 1e-6:
        raise MeshError(f"layers must be 3 positive fractions summing to 1, got {tuple(layers)}")
    counts = list(counts)
    if len(counts) != 2:
        raise MeshError(f"counts needs 2 integers (wall ring, middle ring), got {len(counts)}")
    counts = [_integer("counts", c, 1, lim.max_layer_cells, "max_layer_cells") for c in counts]
    if grading is not None:
        g = finite_number("grading", grading)
        if g <= 0:
            raise MeshError(f"grading must be > 0, got {grading!r}")
    if extensions is not None:
        e = finite_number("extensions", extensions)
        if not 0 <= e <= lim.max_extension_radii:
            raise MeshError(f"extensions must be 0 .. {lim.max_extension_radii:g} radii, got {extensions!r} "
                            f"(the limit max_extension_radii; {how_to_raise('max_extension_radii')})")
    per_section = cells_per_section(nodes, counts)
    # Even the smallest mesh has two sections: refuse before reading any file.
    sections = 2.0 if model is None else estimated_sections(model, density)
    estimate = per_section * sections
    if not math.isfinite(estimate) or estimate > lim.max_mesh_cells:
        shown = "an unbounded number of" if not math.isfinite(estimate) else f"about {estimate:,.0f}"
        raise MeshError(f"nodes={nodes}, counts={tuple(counts)}, density={density:g} would make {shown} "
                        f"hexahedra ({per_section:,} per section), more than the limit max_mesh_cells = "
                        f"{lim.max_mesh_cells:,} ({how_to_raise('max_mesh_cells')})"
                        + _coarser_density(model, density, sections, per_section, lim.max_mesh_cells))


def _coarser_density(model, density: float, sections: float, per_section: int, limit: int) -> str:
    """The hint of a refusal for size: the --density that would fit the limit, and how long
    the vessels are in radii (thousands of radii suggest radii in another unit)."""
    vessels = len(getattr(model, "vessels", ())) if model is not None else 0
    fixed = 2.0 * vessels  # sections every vessel has whatever the density
    if model is None or not math.isfinite(sections) or limit / per_section <= fixed:
        return ""
    fitting = density * (sections - fixed) / (limit / per_section - fixed)
    fitting = float(f"{fitting * 1.05:.2g}")  # two digits, rounded up past the bound
    radii_long = (sections - fixed) * density / max(vessels, 1)
    return (f"; --density {fitting:g} would fit it (the {vessels} vessels are on average {radii_long:.0f} radii "
            f"long{': radii and positions in different units? see --voxel-size, --units' if radii_long > 200 else ''})")


def check_smoothing(lambda_s=None, lambda_r=None) -> None:
    """Refuse smoothing weights that are not None or a finite number >= 0.

    Raises
    ------
    ModelError : naming the option and its value.
    """
    for name, value in (("lambda_s", lambda_s), ("lambda_r", lambda_r)):
        if value is None:
            continue
        number = finite_number(name, value, ModelError)
        if number < 0:
            raise ModelError(f"{name} must be >= 0, got {value!r}")
