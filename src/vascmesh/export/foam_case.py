"""What an OpenFOAM case says: :class:`CaseOptions` and the plan of a case built from a mesh.

One frozen options object (:class:`CaseOptions`, validated on construction) holds
every choice a CFD user makes about a vascmesh case; :func:`plan_case` turns it and
a :class:`~vascmesh.export.openfoam.PolyMesh` into a :class:`CasePlan` (per-patch
flow rates, outlet conditions, measured non-orthogonality and the schemes it
selects, the anatomical sections of flow extensions), and :func:`case_files` renders
the plan into the case's dictionaries. :func:`vascmesh.export.openfoam.write_case`
writes them.

Boundary conditions
-------------------
- Inlets: a velocity profile (``plug``, ``parabolic``, ``womersley``) carrying each
  inlet's flow rate exactly (the discrete flux sum(u . S) is rescaled to Q). Steady:
  a ``fixedValue`` nonuniform list. Pulsatile: ``timeVaryingMappedFixedValue`` reading
  ``constant/boundaryData/<inlet>/<time>/U``, sampled from the waveform at the face
  centres (``mapMethod nearest``: the points are the face centres, so no spatial
  interpolation), linearly interpolated in time by OpenFOAM.
- Outlets: ``pressure``: p = ``outlet_pressure_pa`` / rho on every outlet (U
  zeroGradient). ``murray`` / ``area``: a fixed flow split (Q_k proportional to r_k^3,
  Murray 1926, or to the cap area A_k) imposed with ``flowRateOutletVelocity`` on all
  outlets but the largest, which keeps p fixed and receives the rest (the split is
  then exact, and the pressure level is defined).
- Wall: noSlip.
- A three-element (RCR) Windkessel outlet is not offered: OpenFOAM v1912 has no
  Windkessel boundary condition and Debian's build cannot compile ``coded`` ones.
  v1912's ``exprFixedValue`` with ``storedVariables`` can integrate the RCR equation
  explicitly (tried on a pulsatile tube: it runs and follows the ODE within 2 %, but the
  explicit coupling makes the outlet pressure oscillate from one time step to the next),
  so it is left out until it can be made stable.

Numerics chosen from the mesh
-----------------------------
The non-orthogonality of every internal face (the angle between its area vector and
the line joining its cells' centres, with vertex-mean cell centres) decides the
laplacian / snGrad schemes and the non-orthogonal correctors, following the usual
OpenFOAM guidance: below 60 degrees plain ``corrected`` (0 correctors below 30
degrees, 1 below 60), 60-75 ``limited corrected 0.5`` with 2 correctors, above that
``limited corrected 0.33`` with 2.

Extensions and anatomical sections
----------------------------------
With flow extensions (``extension_radii``), each cap sits ``extension_radii`` cap
radii beyond the anatomical inlet / outlet along its normal. The case gets one
``faceZone`` per cap, ``anatomical_<cap>``: the section of internal faces nearest to
that plane, found by walking from the cap through the cell layers of the (straight,
structured) extension. The distance of the chosen layer from the plane is recorded.
The pressure there is sampled by a function object.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence, Union

import numpy as np

from vascmesh.errors import WriteError
from vascmesh.export import foam_templates as templates
from vascmesh.export.waveform import Waveform, default_ica_waveform, womersley_profile

PROFILES = ("plug", "parabolic", "womersley")
SOLVERS = ("simpleFoam", "pimpleFoam")
OUTLET_RULES = ("pressure", "murray", "area")
SPLIT_RULES = ("area", "murray", "equal")
RHEOLOGIES = ("newtonian", "carreau-yasuda")

PerPatch = Union[float, Sequence[float], Mapping[str, float], None]


@dataclass(frozen=True)
class CarreauYasuda:
    """Carreau-Yasuda viscosity nu = nu_inf + (nu_0 - nu_inf) (1 + (lambda g)^a)^((n - 1) / a).

    g is the strain rate (1/s). OpenFOAM's ``BirdCarreau`` model with its Yasuda
    exponent ``a``. The defaults are Cho and Kensey's (1991, Biorheology 28:241) blood
    fit as Carreau (a = 2): mu_0 = 0.056 Pa s, mu_inf = 0.00345 Pa s, lambda = 3.313 s,
    n = 0.3568, divided by rho = 1060 kg/m^3.

    Attributes
    ----------
    nu0, nu_inf : kinematic viscosities at zero and infinite shear, m^2/s.
    lambda_s : relaxation time, s.
    n : power-law index (0 < n <= 1 for shear thinning).
    a : Yasuda exponent (2: Carreau).
    """

    nu0: float = 0.056 / 1060.0
    nu_inf: float = 0.00345 / 1060.0
    lambda_s: float = 3.313
    n: float = 0.3568
    a: float = 2.0

    def __post_init__(self):
        for name in ("nu0", "nu_inf", "lambda_s", "n", "a"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise WriteError(f"Carreau-Yasuda {name} must be positive and finite, got {value!r}")
        if self.nu0 < self.nu_inf:
            raise WriteError(f"Carreau-Yasuda nu0 ({self.nu0:g}) must be >= nu_inf ({self.nu_inf:g})")

    def viscosity(self, strain_rate) -> np.ndarray:
        """nu (m^2/s) at strain rates ``strain_rate`` (1/s)."""
        g = np.asarray(strain_rate, dtype=np.float64)
        return self.nu_inf + (self.nu0 - self.nu_inf) * (1.0 + (self.lambda_s * g) ** self.a) ** (
            (self.n - 1.0) / self.a)


@dataclass(frozen=True)
class CaseOptions:
    """Every choice of an OpenFOAM case written by vascmesh (SI units), validated on construction.

    Inflow (one of ``flow_rate``, ``total_flow_rate``, ``inlet_velocity``; none: a mean
    velocity of 0.2 m/s for ``simpleFoam``, the waveform's own flow for ``pimpleFoam``)

    Attributes
    ----------
    solver : ``"simpleFoam"`` (steady laminar) or ``"pimpleFoam"`` (pulsatile, laminar).
    profile : inlet profile ``"plug"``, ``"parabolic"`` or ``"womersley"`` (pimpleFoam only).
    flow_rate : flow rate per inlet, m^3/s (the cycle mean for pimpleFoam): one value for
        every inlet, one per inlet in patch order, or ``{"inlet_0": ...}``.
    total_flow_rate : total inflow, m^3/s, split among the inlets by ``inlet_split``.
    inlet_split : ``"area"`` (Q proportional to the cap area), ``"murray"`` (to r^3) or ``"equal"``.
    inlet_velocity : mean velocity per inlet, m/s (same forms as ``flow_rate``).
    viscosity : kinematic viscosity nu, m^2/s (Newtonian; blood 3.3e-6).
    density : rho, kg/m^3 (pressures are reported in Pa = rho x the kinematic p).
    rheology : ``"newtonian"`` or ``"carreau-yasuda"`` (parameters in ``carreau``).
    carreau : :class:`CarreauYasuda` parameters.
    outlets : ``"pressure"`` (fixed p at every outlet), ``"murray"`` or ``"area"`` (fixed
        flow split by r^3 or by cap area; the largest outlet keeps p fixed).
    outlet_pressure_pa : the fixed outlet pressure, Pa.
    waveform : inflow waveform for pimpleFoam (None: :func:`default_ica_waveform`); its
        shape is scaled to each inlet's mean flow when a flow is given, else its own
        flow rates are the total inflow, split by ``inlet_split``.
    cycles : cardiac cycles to run (pimpleFoam).
    time_step : fixed time step, s, rounded to a whole number of steps per cycle; None:
        adjustable, with ``max_courant``.
    max_courant : largest Courant number of the adjustable time step.
    samples_per_cycle : inlet samples per cycle in ``constant/boundaryData``.
    writes_per_cycle : field writes per cycle (pimpleFoam).
    iterations : most SIMPLE iterations (simpleFoam; the residual controls usually stop earlier).
    p_residual, u_residual : SIMPLE convergence thresholds (initial residuals).
    function_interval : function objects (patch pressures, flow rates) write every N
        iterations / time steps.
    low_wss_pa : threshold of the low wall shear stress area in reports, Pa (0.4 Pa,
        Malek, Alper and Izumo 1999, JAMA 282:2035).
    extension_radii : flow extension length in cap radii when the mesh has extensions
        (None: no anatomical sections).
    non_orthogonal_correctors : override of the correctors chosen from the mesh.
    laplacian : override of the laplacian scheme (e.g. ``"Gauss linear corrected"``).
    scale : factor from mesh units to metres (1e-3 for mm).
    binary : polyMesh lists in binary.
    digits : significant digits of ASCII coordinates.

    Raises
    ------
    WriteError
        An option out of range or two flow specifications at once.
    """

    solver: str = "simpleFoam"
    profile: str = "parabolic"
    flow_rate: PerPatch = None
    total_flow_rate: float | None = None
    inlet_split: str = "area"
    inlet_velocity: PerPatch = None
    viscosity: float = 3.3e-6
    density: float = 1060.0
    rheology: str = "newtonian"
    carreau: CarreauYasuda = field(default_factory=CarreauYasuda)
    outlets: str = "pressure"
    outlet_pressure_pa: float = 0.0
    waveform: Waveform | None = None
    cycles: float = 3.0
    time_step: float | None = None
    max_courant: float = 0.8
    samples_per_cycle: int = 100
    writes_per_cycle: int = 10
    iterations: int = 2000
    p_residual: float = 1e-5
    u_residual: float = 1e-6
    function_interval: int = 10
    low_wss_pa: float = 0.4
    extension_radii: float | None = None
    non_orthogonal_correctors: int | None = None
    laplacian: str | None = None
    scale: float = 1e-3
    binary: bool = False
    digits: int = 12

    def __post_init__(self):
        aliases = {"simple": "simpleFoam", "pimple": "pimpleFoam", "simplefoam": "simpleFoam",
                   "pimplefoam": "pimpleFoam"}
        solver = aliases.get(str(self.solver).lower(), self.solver)
        object.__setattr__(self, "solver", solver)
        object.__setattr__(self, "rheology", str(self.rheology).lower().replace("_", "-"))
        for name, allowed in (("solver", SOLVERS), ("profile", PROFILES), ("outlets", OUTLET_RULES),
                              ("inlet_split", SPLIT_RULES), ("rheology", RHEOLOGIES)):
            if getattr(self, name) not in allowed:
                raise WriteError(f"case option {name}={getattr(self, name)!r}: use one of {', '.join(allowed)}")
        if self.profile == "womersley" and self.solver != "pimpleFoam":
            raise WriteError("the Womersley inlet profile is pulsatile: it needs solver='pimpleFoam'")
        given = [n for n in ("flow_rate", "total_flow_rate", "inlet_velocity") if getattr(self, n) is not None]
        if len(given) > 1:
            raise WriteError(f"give one inflow specification, not {' and '.join(given)}")
        if self.total_flow_rate is not None:
            _positive(self.total_flow_rate, "total_flow_rate")
        for name in ("viscosity", "density", "cycles", "max_courant", "scale", "low_wss_pa"):
            _positive(getattr(self, name), name)
        for name in ("samples_per_cycle", "writes_per_cycle", "iterations", "function_interval", "digits"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise WriteError(f"case option {name} must be a positive integer, got {value!r}")
        if self.samples_per_cycle < 4:
            raise WriteError("case option samples_per_cycle must be at least 4")
        for name in ("p_residual", "u_residual"):
            _positive(getattr(self, name), name)
        if self.time_step is not None:
            _positive(self.time_step, "time_step")
        if self.extension_radii is not None and self.extension_radii != 0:
            _positive(self.extension_radii, "extension_radii")
        if not math.isfinite(self.outlet_pressure_pa):
            raise WriteError("case option outlet_pressure_pa must be finite")
        if self.non_orthogonal_correctors is not None and (
                isinstance(self.non_orthogonal_correctors, bool) or int(self.non_orthogonal_correctors) < 0):
            raise WriteError("case option non_orthogonal_correctors must be >= 0")
        if not isinstance(self.carreau, CarreauYasuda):
            raise WriteError("case option carreau must be a CarreauYasuda")
        if self.waveform is not None and not isinstance(self.waveform, Waveform):
            raise WriteError("case option waveform must be a vascmesh.export.waveform.Waveform")

    @property
    def pulsatile(self) -> bool:
        return self.solver == "pimpleFoam"

    def with_overrides(self, **overrides) -> "CaseOptions":
        """A copy with some fields replaced (validated again).

        Raises
        ------
        WriteError
            An unknown option name.
        """
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise WriteError(f"unknown case option(s) {unknown} (known: {sorted(known)})")
        inflow = ("flow_rate", "total_flow_rate", "inlet_velocity")
        if any(overrides.get(n) is not None for n in inflow):  # a new inflow replaces the old one
            overrides = {**{n: None for n in inflow}, **overrides}
        return dataclasses.replace(self, **overrides)


def _positive(value, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value) or value <= 0:
        raise WriteError(f"case option {name} must be positive and finite, got {value!r}")


# ----------------------------------------------------------------------------
# Geometry of the caps
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Cap:
    """An inlet or outlet patch, in metres.

    Attributes
    ----------
    name : patch name.
    area_m2 : total face area.
    centre : (3,) area-weighted centre.
    normal : (3,) unit outward normal (mean of the face area vectors).
    radius_m : largest in-plane distance of the patch's vertices from the centre (the
        O-grid's wall radius).
    face_centres : (m, 3) face centres; face_areas : (m,) face areas.
    """

    name: str
    area_m2: float
    centre: np.ndarray
    normal: np.ndarray
    radius_m: float
    face_centres: np.ndarray
    face_areas: np.ndarray

    @property
    def equivalent_radius_m(self) -> float:
        """sqrt(A / pi)."""
        return math.sqrt(self.area_m2 / math.pi)

    def radial_fraction(self) -> np.ndarray:
        """(m,) in-plane distance of each face centre from the centre, / radius_m."""
        v = self.face_centres - self.centre
        v = v - np.outer(v @ self.normal, self.normal)
        return np.linalg.norm(v, axis=1) / self.radius_m


def cap_geometry(poly, name: str, scale: float) -> Cap:
    """The :class:`Cap` of patch ``name`` of ``poly`` (mesh units times ``scale`` = metres).

    Raises
    ------
    WriteError
        The patch has no faces.
    """
    faces = poly.patch_faces(name)
    if faces.shape[0] == 0:
        raise WriteError(f"patch {name} has no faces")
    corners = poly.points[faces] * scale
    s = poly.face_area_vectors(faces) * scale**2
    areas = np.linalg.norm(s, axis=1)
    normal = s.sum(axis=0)
    normal /= np.linalg.norm(normal)
    face_centres = corners.mean(axis=1)
    centre = (face_centres * areas[:, None]).sum(axis=0) / areas.sum()
    v = corners.reshape(-1, 3) - centre
    v = v - np.outer(v @ normal, normal)
    radius = float(np.linalg.norm(v, axis=1).max())
    return Cap(name, float(areas.sum()), centre, normal, radius, face_centres, areas)


def split_fractions(caps: Sequence[Cap], rule: str) -> np.ndarray:
    """Fractions (summing to 1) of a total flow shared by ``caps`` under ``rule``.

    ``area``: proportional to the cap areas; ``murray``: to r^3 with r the equivalent
    radius sqrt(A / pi) (Murray 1926, PNAS 12:207: minimum work puts the flow of a
    vessel in proportion to the cube of its radius); ``equal``: the same for all.
    """
    areas = np.array([c.area_m2 for c in caps])
    if rule == "area":
        weights = areas
    elif rule == "murray":
        weights = (areas / np.pi) ** 1.5
    elif rule == "equal":
        weights = np.ones(len(caps))
    else:
        raise WriteError(f"unknown split rule {rule!r} (use {', '.join(SPLIT_RULES)})")
    return weights / weights.sum()


def per_patch(value: PerPatch, names: list[str], what: str) -> dict[str, float]:
    """A scalar, a sequence (one per patch, in order) or a mapping by name -> {name: value} (> 0)."""
    if isinstance(value, Mapping):
        missing = [n for n in names if n not in value]
        extra = sorted(set(value) - set(names))
        if missing or extra:
            raise WriteError(f"{what}: no value for inlet(s) {missing} (given {sorted(value)})" if missing else
                             f"{what}: {extra} are not inlets of this mesh ({names})")
        out = {n: float(value[n]) for n in names}
    elif np.ndim(value) == 0:
        out = {n: float(value) for n in names}
    else:
        values = list(np.asarray(value, dtype=float).ravel())
        if len(values) != len(names):
            raise WriteError(f"{what}: {len(values)} values for {len(names)} inlets {names}")
        out = dict(zip(names, values))
    bad = {n: v for n, v in out.items() if not np.isfinite(v) or v <= 0}
    if bad:
        raise WriteError(f"{what} must be positive and finite, got {bad}")
    return out


# ----------------------------------------------------------------------------
# Non-orthogonality
# ----------------------------------------------------------------------------

def non_orthogonality(poly, chunk: int = 1 << 18) -> tuple[float, float]:
    """(max, mean) non-orthogonality of the internal faces, degrees.

    The angle between each face's area vector and the vector from its owner's centre to
    its neighbour's. Cell centres are vertex means, computed once (float32: the angle
    needs no more); OpenFOAM's volume-weighted centres differ by a fraction of a degree
    on these hexahedra. A quad's area vector is half the cross product of its diagonals
    (exactly the vector area OpenFOAM's triangle fan sums to). Chunked: 12 bytes per
    cell and bounded working memory (400 k cells: 0.5 s).
    """
    n = poly.n_internal_faces
    if n == 0:
        return 0.0, 0.0
    cells, points = poly.cells, poly.points
    centres = np.empty((poly.n_cells, 3), dtype=np.float32)
    for start in range(0, poly.n_cells, chunk):
        centres[start:start + chunk] = points[cells[start:start + chunk]].mean(axis=1)
    worst, total = 0.0, 0.0
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        q = points[poly.face_vertices(slice(start, stop))]
        s = np.cross(q[:, 2] - q[:, 0], q[:, 3] - q[:, 1])
        d = (centres[poly.neighbour[start:stop]] - centres[poly.owner[start:stop]]).astype(np.float64)
        cos = np.einsum("ij,ij->i", s, d) / np.sqrt(np.einsum("ij,ij->i", s, s) * np.einsum("ij,ij->i", d, d))
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        worst = max(worst, float(angle.max()))
        total += float(angle.sum())
    return worst, total / n


@dataclass(frozen=True)
class Schemes:
    """The laplacian / snGrad schemes and the non-orthogonal correctors chosen for a mesh."""

    laplacian: str
    sn_grad: str
    correctors: int
    max_non_orthogonality: float
    mean_non_orthogonality: float
    reason: str


def choose_schemes(max_angle: float, mean_angle: float, laplacian: str | None = None,
                   correctors: int | None = None) -> Schemes:
    """Schemes for a mesh of maximum non-orthogonality ``max_angle`` degrees (module docstring)."""
    if max_angle < 60.0:
        lap, sn, k, why = "Gauss linear corrected", "corrected", (0 if max_angle < 30.0 else 1), \
            "below 60 degrees: full non-orthogonal correction"
    elif max_angle < 75.0:
        lap, sn, k, why = "Gauss linear limited corrected 0.5", "limited corrected 0.5", 2, \
            "60-75 degrees: correction limited to 0.5"
    else:
        lap, sn, k, why = "Gauss linear limited corrected 0.33", "limited corrected 0.33", 2, \
            "above 75 degrees: correction limited to 0.33"
    if laplacian is not None:
        lap = laplacian
        sn = laplacian.replace("Gauss linear", "").strip() or "corrected"
        why = "set by the user"
    if correctors is not None:
        k = int(correctors)
    return Schemes(lap, sn, k, max_angle, mean_angle, why)


# ----------------------------------------------------------------------------
# Anatomical sections of flow extensions
# ----------------------------------------------------------------------------

# Local index of the opposite face of each face of a VTK hexahedron (HEX_FACES order:
# bottom, top, then the four sides 0-1, 1-2, 2-3, 3-0).
_OPPOSITE = np.array([1, 0, 4, 5, 2, 3])


@dataclass(frozen=True)
class Section:
    """The internal faces of one anatomical section: a cap's ``faceZone``."""

    zone: str
    cap: str
    faces: np.ndarray  # (k,) face labels, sorted
    flip: np.ndarray  # (k,) bool: face normal against the cap's outward normal
    target_mm: float  # distance of the anatomical plane from the cap
    found_mm: float  # distance of the chosen face layer from the cap

    @property
    def offset_mm(self) -> float:
        return self.found_mm - self.target_mm


def anatomical_sections(poly, caps: Sequence[Cap], extension_radii: float, scale: float) -> list[Section]:
    """One :class:`Section` per cap: the internal-face layer nearest to the anatomical plane.

    The plane lies ``extension_radii x radius`` inside the cap along its normal. From the
    cap faces' cells, each step crosses a cell to its opposite face, giving the next
    layer of internal faces; the walk stops past the plane (or where the layer stops
    being a plane section normal to the cap), and the layer closest to the plane is kept.

    Raises
    ------
    WriteError
        A cap whose cell layers cannot be followed (the mesh has no straight extension there).
    """
    sections = []
    for cap in caps:
        target = extension_radii * cap.radius_m / scale  # mesh units
        normal = cap.normal
        centre = cap.centre / scale
        sl = poly.patch_slice(cap.name)
        cells = poly.owner[sl].astype(np.int64)
        local = poly.face_local[sl].astype(np.int64)
        n_faces = cells.size
        best = None
        passed = False
        while True:
            faces = poly.internal_face_index(poly.cell_faces(cells, _OPPOSITE[local]))
            if np.any(faces < 0):
                break  # reached the boundary: the other end of the vessel
            quads = poly.face_vertices(faces)
            s = poly.face_area_vectors(quads)
            along = np.abs(s @ normal) / np.linalg.norm(s, axis=1)
            depth = -(poly.points[quads].mean(axis=1) - centre) @ normal
            # A swept straight extension has plane sections normal to the cap; a wall moved
            # onto a surface (deform_to_surface) may tilt its outer faces a little.
            if along.min() < 0.995 or np.ptp(depth) > 0.02 * cap.radius_m / scale:
                break  # no longer a plane section normal to the cap: past the extension
            layer = float(depth.mean())
            if best is None or abs(layer - target) < abs(best[0] - target):
                best = (layer, faces, (s @ normal) < 0)
            if layer >= target:
                passed = True
                break
            owner = poly.owner[faces].astype(np.int64)
            other = np.where(owner == cells, poly.neighbour[faces].astype(np.int64), owner)
            # The local index of each face in the cell across it.
            six = poly.internal_face_index(poly.cell_faces(np.repeat(other, 6), np.tile(np.arange(6), other.size)))
            match = six.reshape(-1, 6) == faces[:, None]
            if not np.all(match.sum(axis=1) == 1):
                break
            cells, local = other, match.argmax(axis=1)
        if best is None or not passed:
            reached = 0.0 if best is None else best[0]
            raise WriteError(f"cap {cap.name}: no section of internal faces normal to the cap was found "
                             f"{target:.3g} mm inside it (the straight part ends {reached:.3g} mm in); is the mesh "
                             "built with flow extensions of that length?")
        depth, faces, flip = best
        if faces.size != n_faces:
            raise WriteError(f"cap {cap.name}: the section found has {faces.size} faces, the cap {n_faces}")
        order = np.argsort(faces)
        sections.append(Section(f"anatomical_{cap.name}", cap.name, faces[order], flip[order], target, depth))
    return sections


# ----------------------------------------------------------------------------
# The plan
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class CasePlan:
    """Everything :func:`case_files` renders: the options, the caps and what was derived.

    Attributes
    ----------
    options : the CaseOptions.
    inlets, outlets : Caps, in patch order.
    flow_rates : inlet name -> mean flow rate, m^3/s.
    waveforms : inlet name -> Waveform carrying that inlet's flow (pimpleFoam), else empty.
    outlet_fractions : outlet name -> imposed fraction of the total inflow (fixed split),
        else empty.
    pressure_outlets : the outlets with fixed p.
    schemes : Schemes chosen from the mesh.
    sections : anatomical sections (with extensions), else empty.
    time_step : initial (or fixed) time step, s (pimpleFoam), else None.
    """

    options: CaseOptions
    inlets: list[Cap]
    outlets: list[Cap]
    flow_rates: dict[str, float]
    waveforms: dict[str, Waveform]
    outlet_fractions: dict[str, float]
    pressure_outlets: list[str]
    schemes: Schemes
    sections: list[Section]
    time_step: float | None
    wall: str | None
    patch_names: list[str]


def plan_case(poly, options: CaseOptions) -> CasePlan:
    """Derive the case from a PolyMesh and the options (no files written).

    Raises
    ------
    WriteError
        The mesh lacks inlet or outlet patches or has empty ones; inflow values do not
        fit the inlets; anatomical sections cannot be found.
    """
    names = list(poly.patch_names)
    inlet_names = [n for n in names if n.startswith("inlet")]
    outlet_names = [n for n in names if n.startswith("outlet")]
    if not inlet_names or not outlet_names:
        raise WriteError(f"the mesh needs inlet and outlet patches, has {names}")
    empty = [n for n in inlet_names + outlet_names if poly.patch_size[names.index(n)] == 0]
    if empty:
        raise WriteError(f"patches {empty} have no faces")
    scale = options.scale
    inlets = [cap_geometry(poly, n, scale) for n in inlet_names]
    outlets = [cap_geometry(poly, n, scale) for n in outlet_names]

    waveform = options.waveform
    if options.pulsatile and waveform is None:
        waveform = default_ica_waveform()
    if options.flow_rate is not None:
        rates = per_patch(options.flow_rate, inlet_names, "flow_rate")
    elif options.total_flow_rate is not None:
        fractions = split_fractions(inlets, options.inlet_split)
        rates = {c.name: float(options.total_flow_rate * f) for c, f in zip(inlets, fractions)}
    elif options.inlet_velocity is not None or not options.pulsatile:
        speeds = per_patch(0.2 if options.inlet_velocity is None else options.inlet_velocity, inlet_names,
                           "inlet_velocity")
        rates = {c.name: speeds[c.name] * c.area_m2 for c in inlets}
    else:  # pulsatile, no flow given: the waveform's own values are the total inflow
        fractions = split_fractions(inlets, options.inlet_split)
        if waveform.mean <= 0:
            raise WriteError(f"waveform {waveform.source}: mean flow {waveform.mean:g} m3/s is not positive")
        rates = {c.name: float(waveform.mean * f) for c, f in zip(inlets, fractions)}
    waveforms = {n: waveform.scaled(q) for n, q in rates.items()} if options.pulsatile else {}

    outlet_fractions: dict[str, float] = {}
    pressure_outlets = list(outlet_names)
    if options.outlets in ("murray", "area"):
        fractions = split_fractions(outlets, options.outlets)
        largest = outlet_names[int(np.argmax([c.area_m2 for c in outlets]))]
        outlet_fractions = {c.name: float(f) for c, f in zip(outlets, fractions)}
        pressure_outlets = [largest]

    if options.laplacian is None:
        worst, mean = non_orthogonality(poly)
    else:
        worst, mean = float("nan"), float("nan")
    schemes = choose_schemes(worst, mean, options.laplacian, options.non_orthogonal_correctors)

    sections: list[Section] = []
    if options.extension_radii:
        sections = anatomical_sections(poly, inlets + outlets, float(options.extension_radii), scale)

    time_step = None
    if options.pulsatile:
        if options.time_step is not None:
            period = waveform.period_s
            steps = max(1, int(round(period / options.time_step)))
            time_step = period / steps
        else:
            time_step = _courant_time_step(poly, inlets, waveforms, options)
    wall = "wall" if "wall" in names else None
    return CasePlan(options, inlets, outlets, rates, waveforms, outlet_fractions, pressure_outlets, schemes,
                    sections, time_step, wall, names)


def _courant_time_step(poly, inlets, waveforms, options) -> float:
    """Initial time step: the Courant limit of the peak inflow in the smallest inlet cells."""
    worst = 0.0
    for cap in inlets:
        peak_flow = waveforms[cap.name].samples(256)[1].max()
        peak_speed = 2.0 * peak_flow / cap.area_m2  # parabolic centreline
        # Cell length along the flow: the inlet cells' volume over their cap face area.
        sl = poly.patch_slice(cap.name)
        cells = poly.cells[poly.owner[sl]]
        corners = poly.points[cells] * options.scale
        length = np.linalg.norm(corners[:, 4:].mean(axis=1) - corners[:, :4].mean(axis=1), axis=1)
        worst = max(worst, peak_speed / max(float(length.min()), 1e-12))
    period = next(iter(waveforms.values())).period_s
    dt = options.max_courant / worst if worst > 0 else period / 100
    return float(min(dt, period / 50))


# ----------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------

def inlet_speed_shape(cap: Cap, profile: str) -> np.ndarray:
    """(m,) relative axial speed on the inlet faces for a steady ``plug`` / ``parabolic`` profile."""
    if profile == "plug":
        return np.ones(cap.face_areas.size)
    if profile == "parabolic":
        return np.clip(1.0 - cap.radial_fraction() ** 2, 0.0, None)
    raise WriteError(f"unknown steady inlet profile {profile!r} (use 'parabolic' or 'plug')")


def inlet_velocities(cap: Cap, flow_rate_m3s: float, profile: str) -> np.ndarray:
    """Face velocities (m, 3), m/s, on ``cap`` carrying ``flow_rate_m3s`` into the domain.

    Direction: the cap's inward normal. The speeds are rescaled so that the discrete flux
    sum(u . (-S)) is exactly the flow rate (parabolic: Poiseuille's 1 - (d/R)^2, d the
    in-plane distance of each face centre from the cap centre, R the rim radius).
    """
    speed = inlet_speed_shape(cap, profile)
    speed = speed * (flow_rate_m3s / float(speed @ cap.face_areas))
    return speed[:, None] * (-cap.normal)[None, :]


def pulsatile_speeds(cap: Cap, waveform: Waveform, profile: str, nu: float, times: np.ndarray) -> np.ndarray:
    """(k, m) axial speeds, m/s, at ``times`` on the inlet faces: exact flux Q(t) at each time."""
    if profile == "womersley":
        return womersley_profile(cap.radial_fraction(), cap.face_areas, waveform, cap.radius_m, nu, times)
    shape = inlet_speed_shape(cap, profile)
    shape = shape / float(shape @ cap.face_areas)
    return np.outer(waveform.flow(times), shape)


def _vector_list(values: np.ndarray) -> str:
    rows = "\n".join(f"({x:.10g} {y:.10g} {z:.10g})" for x, y, z in values)
    return f"{values.shape[0]}\n(\n{rows}\n)\n"


def _nonuniform_vectors(values: np.ndarray) -> str:
    return "nonuniform List<vector>\n" + _vector_list(values).rstrip("\n")


def _time_name(t: float) -> str:
    """A time-directory name OpenFOAM parses back to ``t`` (12 significant digits)."""
    return f"{t:.12g}"


def sample_times(plan: CasePlan) -> np.ndarray:
    """Times of the inlet samples: ``samples_per_cycle`` per cycle over the whole run, plus the end."""
    o = plan.options
    period = next(iter(plan.waveforms.values())).period_s
    n = int(math.ceil(o.cycles * o.samples_per_cycle))
    return np.arange(n + 1) * (period / o.samples_per_cycle)


def _patch_entry(name: str, body: str) -> str:
    lines = "".join(f"        {line}\n" for line in body.strip("\n").split("\n"))
    return f"    {name}\n    {{\n{lines}    }}"


def case_files(plan: CasePlan, version: str) -> dict[str, str]:
    """Text of every case file but the polyMesh (relative path -> contents).

    ``constant/boundaryData`` files (pulsatile inlets) are included; they have no
    FoamFile header (OpenFOAM reads them as bare lists).
    """
    o = plan.options
    rho = o.density
    files: dict[str, str] = {}

    def put(relative: str, cls: str, body: str) -> None:
        location, name = relative.rsplit("/", 1)
        files[relative] = templates.header(name, cls, location, version) + body

    u_entries, p_entries = [], []
    outlet_p = o.outlet_pressure_pa / rho
    if plan.options.pulsatile:
        times = sample_times(plan)
    for name in plan.patch_names:
        inlet = next((c for c in plan.inlets if c.name == name), None)
        if inlet is not None:
            if o.pulsatile:
                u_entries.append(_patch_entry(name, "type            timeVaryingMappedFixedValue;\n"
                                                    "offset          (0 0 0);\nsetAverage      false;\n"
                                                    "mapMethod       nearest;\nvalue           uniform (0 0 0);"))
                speeds = pulsatile_speeds(inlet, plan.waveforms[name], o.profile, o.viscosity, times)
                files[f"constant/boundaryData/{name}/points"] = "// Face centres, m\n" + \
                    _vector_list(inlet.face_centres)
                inward = -inlet.normal
                for t, row in zip(times, speeds):
                    files[f"constant/boundaryData/{name}/{_time_name(t)}/U"] = \
                        _vector_list(row[:, None] * inward[None, :])
            else:
                values = inlet_velocities(inlet, plan.flow_rates[name], o.profile)
                u_entries.append(_patch_entry(name, "type            fixedValue;\n"
                                                    f"value           {_nonuniform_vectors(values)};"))
            p_entries.append(_patch_entry(name, "type            zeroGradient;"))
        elif name in plan.outlet_fractions and name not in plan.pressure_outlets:
            fraction = plan.outlet_fractions[name]
            total = sum(plan.flow_rates.values())
            if o.pulsatile:
                table = _flow_table(plan, fraction)
                rate = f"volumetricFlowRate table\n(\n{table}\n);"
            else:
                rate = f"volumetricFlowRate constant {fraction * total:.10g};"
            u_entries.append(_patch_entry(name, "type            flowRateOutletVelocity;\n" + rate +
                                          "\nvalue           uniform (0 0 0);"))
            p_entries.append(_patch_entry(name, "type            zeroGradient;"))
        elif name.startswith("outlet"):
            u_entries.append(_patch_entry(name, "type            zeroGradient;"))
            p_entries.append(_patch_entry(name, "type            fixedValue;\n"
                                                f"value           uniform {outlet_p:.10g};"))
        else:
            u_entries.append(_patch_entry(name, "type            noSlip;"))
            p_entries.append(_patch_entry(name, "type            zeroGradient;"))
    put("0/U", "volVectorField", "dimensions      [0 1 -1 0 0 0 0];\n\n"
        "internalField   uniform (0 0 0);\n\nboundaryField\n{\n" + "\n".join(u_entries) + "\n}\n")
    put("0/p", "volScalarField", "// Kinematic pressure p / rho, m2/s2.\n"
        "dimensions      [0 2 -2 0 0 0 0];\n\n"
        f"internalField   uniform {outlet_p:.10g};\n\nboundaryField\n{{\n" + "\n".join(p_entries) + "\n}\n")
    put("constant/transportProperties", "dictionary",
        templates.transport_properties(o.viscosity, rho, None if o.rheology == "newtonian" else o.carreau))
    put("constant/turbulenceProperties", "dictionary", templates.TURBULENCE_PROPERTIES)
    put("system/controlDict", "dictionary", _control_dict(plan))
    put("system/fvSchemes", "dictionary",
        templates.fv_schemes(plan.schemes.laplacian, plan.schemes.sn_grad, o.pulsatile))
    if o.pulsatile:
        put("system/fvSolution", "dictionary", templates.fv_solution_pimple(plan.schemes.correctors))
    else:
        put("system/fvSolution", "dictionary",
            templates.fv_solution(o.p_residual, o.u_residual, plan.schemes.correctors))
    files["vascmesh.json"] = json.dumps(case_metadata(plan, version), indent=2) + "\n"
    files["README.md"] = _readme(plan, version)
    return files


def _flow_table(plan: CasePlan, fraction: float) -> str:
    """``(t Q)`` rows of the total inflow times ``fraction`` over the whole run."""
    times = sample_times(plan)
    total = sum(w.flow(times) for w in plan.waveforms.values())
    return "\n".join(f"    ({t:.12g} {q * fraction:.10g})" for t, q in zip(times, total))


def face_zones_text(plan: CasePlan, version: str) -> str | None:
    """``constant/polyMesh/faceZones`` with the anatomical sections, or None without them."""
    if not plan.sections:
        return None
    blocks = []
    for sec in plan.sections:
        labels = " ".join(str(int(f)) for f in sec.faces)
        flips = " ".join("1" if f else "0" for f in sec.flip)
        blocks.append(f"{sec.zone}\n{{\n    type faceZone;\n"
                      f"    faceLabels List<label> {sec.faces.size}({labels});\n"
                      f"    flipMap List<bool> {sec.flip.size}({flips});\n}}")
    body = f"{len(blocks)}\n(\n" + "\n".join(blocks) + "\n)\n"
    return templates.header("faceZones", "regIOobject", "constant/polyMesh", version) + body


def _control_dict(plan: CasePlan) -> str:
    o = plan.options
    n = o.function_interval
    functions = []
    for name in plan.patch_names:
        if name == plan.wall:
            continue
        functions.append(templates.surface_field_value(f"p_{name}", "patch", name, "areaAverage", "p", n))
        functions.append(templates.surface_field_value(f"Q_{name}", "patch", name, "sum", "phi", n))
    if plan.sections:
        functions.append(templates.surface_interpolate("p", "pFaces", n))
    for sec in plan.sections:
        functions.append(templates.surface_field_value(f"p_{sec.zone}", "faceZone", sec.zone, "areaAverage",
                                                       "pFaces", n))
    if plan.wall is not None:
        functions.append(templates.wall_shear_stress(plan.wall, every_step=o.pulsatile))
        if o.pulsatile:
            period = next(iter(plan.waveforms.values())).period_s
            last_cycle = max(0.0, (math.ceil(o.cycles) - 1) * period) if o.cycles > 1 else 0.0
            functions.append(templates.wss_average(last_cycle))
    if o.pulsatile:
        period = next(iter(plan.waveforms.values())).period_s
        end_time = o.cycles * period
        # Whole write intervals up to the end: the last time is always written.
        writes = max(1, int(round(o.cycles * o.writes_per_cycle)))
        return templates.control_dict_pimple(
            end_time=end_time, time_step=plan.time_step, adjustable=o.time_step is None,
            max_courant=o.max_courant, write_interval=end_time / writes, functions=functions)
    return templates.control_dict(int(o.iterations), 10, functions)


def case_metadata(plan: CasePlan, version: str) -> dict:
    """What ``vascmesh report`` needs to read the case back (written as ``vascmesh.json``)."""
    o = plan.options
    period = next(iter(plan.waveforms.values())).period_s if plan.waveforms else None
    return {
        "written_by": f"vascmesh {version}",
        "solver": o.solver,
        "density": o.density,
        "viscosity": o.viscosity,
        "rheology": o.rheology,
        "carreau": dataclasses.asdict(o.carreau) if o.rheology != "newtonian" else None,
        "profile": o.profile,
        "inlets": [c.name for c in plan.inlets],
        "outlets": [c.name for c in plan.outlets],
        "wall": plan.wall,
        "cap_areas_m2": {c.name: c.area_m2 for c in plan.inlets + plan.outlets},
        "inlet_flow_m3s": plan.flow_rates,
        "outlet_rule": o.outlets,
        "outlet_fractions": plan.outlet_fractions,
        "pressure_outlets": plan.pressure_outlets,
        "outlet_pressure_pa": o.outlet_pressure_pa,
        "low_wss_pa": o.low_wss_pa,
        "period_s": period,
        "cycles": o.cycles if o.pulsatile else None,
        "waveform": next(iter(plan.waveforms.values())).source if plan.waveforms else None,
        "time_step_s": plan.time_step,
        "schemes": dataclasses.asdict(plan.schemes),
        "extension_radii": o.extension_radii,
        "anatomical_sections": [{"zone": s.zone, "cap": s.cap, "faces": int(s.faces.size),
                                 "target_mm": s.target_mm, "found_mm": s.found_mm} for s in plan.sections],
    }


def _readme(plan: CasePlan, version: str) -> str:
    o = plan.options
    total = sum(plan.flow_rates.values())
    rates = "\n".join(f"- {n}: Q = {q:.6g} m3/s ({q * 1e6:.4g} mL/s), {o.profile} profile"
                      for n, q in plan.flow_rates.items())
    if plan.outlet_fractions:
        outlets = "\n".join(
            f"- {n}: {100 * f:.2f} % of the inflow ({f * total * 1e6:.4g} mL/s), "
            + ("p fixed, receives the remainder" if n in plan.pressure_outlets else "flowRateOutletVelocity")
            for n, f in plan.outlet_fractions.items())
        rule = {"murray": "Murray's law (Q ~ r^3, r = sqrt(A/pi))", "area": "cap area (Q ~ A)"}[o.outlets]
        outlet_text = f"Outlets: fixed flow split by {rule}:\n{outlets}"
    else:
        outlet_text = f"Outlets: p = {o.outlet_pressure_pa:g} Pa, zeroGradient velocity."
    if o.rheology == "newtonian":
        fluid = f"Newtonian, nu = {o.viscosity:g} m2/s"
    else:
        c = o.carreau
        fluid = (f"Carreau-Yasuda (OpenFOAM BirdCarreau): nu0 = {c.nu0:.4g}, nuInf = {c.nu_inf:.4g} m2/s, "
                 f"lambda = {c.lambda_s:g} s, n = {c.n:g}, a = {c.a:g}")
    s = plan.schemes
    if math.isnan(s.max_non_orthogonality):
        ortho = "laplacian set by the user"
    else:
        ortho = (f"measured non-orthogonality max {s.max_non_orthogonality:.1f}, mean "
                 f"{s.mean_non_orthogonality:.1f} degrees ({s.reason})")
    if o.pulsatile:
        wave = next(iter(plan.waveforms.values()))
        step = (f"fixed time step {plan.time_step:.4g} s" if o.time_step is not None else
                f"adjustable time step (max Courant {o.max_courant:g}, first {plan.time_step:.3g} s)")
        solver = (f"Solver: laminar pimpleFoam, {o.cycles:g} cycles of {wave.period_s:g} s from the waveform "
                  f"{wave.source}; {step}; fields written {o.writes_per_cycle} times per cycle; the last "
                  "cycle's mean wall shear stress vector and magnitude are averaged (fieldAverage).")
        run = "pimpleFoam -case ."
    else:
        solver = (f"Solver: steady laminar simpleFoam (SIMPLEC), GAMG for p; it stops when the initial "
                  f"residuals fall below p {o.p_residual:g}, U {o.u_residual:g} (or after {o.iterations} "
                  "iterations).")
        run = "simpleFoam -case ."
    sections = ""
    if plan.sections:
        rows = "\n".join(f"- {sec.zone}: {sec.faces.size} faces, {sec.found_mm:.3g} mm inside {sec.cap} "
                         f"(anatomical plane at {sec.target_mm:.3g} mm)" for sec in plan.sections)
        sections = ("\nAnatomical sections (faceZones, flow extensions of "
                    f"{o.extension_radii:g} radii; pressure sampled by function objects):\n{rows}\n")
    return f"""\
# OpenFOAM case written by vascmesh {version}

Made with `vascmesh.export.openfoam.write_case` (or `vascmesh mesh ... --openfoam`)
from a structured hexahedral vascmesh mesh.

Units: SI. Points in metres (mesh units x {o.scale:g}); velocity m/s; `p` is the
kinematic pressure p/rho in m2/s2 (multiply by rho = {o.density:g} kg/m3 for Pa).
Fluid: {fluid}.

Inlets (wall noSlip):
{rates}
{outlet_text}
{sections}
Schemes: laplacian `{s.laplacian}`, {s.correctors} non-orthogonal correctors; {ortho}.
{solver}

Function objects (postProcessing/): `p_<patch>` area-averaged p, `Q_<patch>` flow
rate (sum of phi) every {o.function_interval} iterations / time steps, `wallShearStress`
(kinematic, m2/s2: x rho for Pa) at each write. `vascmesh report .` reads them back.

Run, with Debian's OpenFOAM v1912:

    export WM_PROJECT_DIR=/usr/share/openfoam
    checkMesh -case . && {run}
"""
