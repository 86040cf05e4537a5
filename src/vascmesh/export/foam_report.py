"""Reading a solved vascmesh OpenFOAM case back: pressures, flow split, wall shear stress.

:func:`case_report` reads what the case's function objects wrote while the solver ran
(``postProcessing/p_<patch>``, ``Q_<patch>``, ``p_anatomical_<cap>``: one
``surfaceFieldValue.dat`` each) and the wall shear stress of the last written time,
and reports in physical units (Pa = rho x the kinematic values):

- the area-averaged pressure of every inlet and outlet, and of the anatomical sections
  when the mesh has flow extensions;
- the flow rate of every cap, the split (each outlet's share of the inflow) and the
  flux balance |sum of the cap flows| / inflow;
- wall shear stress statistics over the wall: area-weighted mean, maximum, and the
  area where it is below the low-WSS threshold (0.4 Pa by default).

A steady (simpleFoam) case is reported at its last sample. A pulsatile (pimpleFoam)
case is reported over its last cycle: time averages of the sampled pressures and flow
rates (trapezoidal rule over the samples), and the time-averaged WSS (TAWSS, the
last cycle's mean of |tau|) and oscillatory shear index OSI = (1 - |mean tau| /
mean |tau|) / 2 (Ku et al. 1985) from the ``fieldAverage`` function object.

Face areas come from the case's own ``constant/polyMesh`` (ASCII or binary), read here.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vascmesh.errors import FormatError

_TIME = re.compile(r"^[-+]?[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$")


# ----------------------------------------------------------------------------
# OpenFOAM files
# ----------------------------------------------------------------------------

def read_series(case, name: str) -> np.ndarray:
    """(n, 2) rows (time, value) of the function object ``name``, restarts joined in time order.

    Raises
    ------
    FormatError
        The function object wrote nothing.
    """
    root = Path(case) / "postProcessing" / name
    starts = sorted((p for p in root.glob("*") if p.is_dir() and _TIME.match(p.name)), key=lambda p: float(p.name)) \
        if root.is_dir() else []
    rows = []
    for start in starts:
        path = start / "surfaceFieldValue.dat"
        if path.is_file():
            data = np.loadtxt(path, comments="#", ndmin=2)
            if data.size:
                rows.append(data[:, :2])
    if not rows:
        raise FormatError(f"{root}: no samples (has the solver run?)")
    data = np.concatenate(rows)
    # A restart repeats times: keep the last value written for each time.
    _, last = np.unique(data[::-1, 0], return_index=True)
    return data[::-1][np.sort(last)][np.argsort(data[::-1][np.sort(last), 0])]


def _numbers(text: str) -> np.ndarray:
    return np.array(re.sub(r"[()]", " ", text).split(), dtype=np.float64)


def _foam_body(path: Path) -> tuple[str, bytes]:
    """(header text, raw bytes after the FoamFile header) of an OpenFOAM file."""
    raw = path.read_bytes()
    head_end = raw.find(b"}", raw.find(b"FoamFile"))
    if head_end < 0:
        raise FormatError(f"{path}: no FoamFile header")
    return raw[:head_end].decode(errors="replace"), raw[head_end + 1:]


def _binary_list(raw: bytes, dtype, path: Path, start: int = 0) -> tuple[np.ndarray, int]:
    """The first binary ``N(...)`` list at or after ``start``: (values, offset after it)."""
    m = re.compile(rb"(\d+)\s*\(").search(raw, start)
    if m is None:
        raise FormatError(f"{path}: no list found")
    nbytes = int(m.group(1)) * np.dtype(dtype).itemsize
    return np.frombuffer(raw[m.end():m.end() + nbytes], dtype=dtype).copy(), m.end() + nbytes + 1


def read_polymesh(case) -> dict:
    """Points (m), faces and the patch table of ``constant/polyMesh`` (ASCII or binary).

    Returns
    -------
    {"points": (P, 3), "faces": list or (F, 4) array, "patches": {name: (start, size)}}.
    Faces are returned as an (F, 4) array when every face is a quad (vascmesh meshes).

    Raises
    ------
    FormatError
        A file is missing or not an OpenFOAM list.
    """
    folder = Path(case) / "constant" / "polyMesh"
    try:
        header, raw = _foam_body(folder / "points")
        binary = "binary" in header
        if binary:
            points, _ = _binary_list(raw, "<f8", folder / "points")
        else:
            text = raw.decode()
            m = re.search(r"(\d+)\s*\(", text)
            points = _numbers(text[m.end():text.rindex(")")])
        points = points.reshape(-1, 3)
        header, raw = _foam_body(folder / "faces")
        if "faceCompactList" in header:
            binary = "binary" in header
            if binary:
                offsets, end = _binary_list(raw, "<i4", folder / "faces")
                labels, _ = _binary_list(raw, "<i4", folder / "faces", end)
            else:
                text = raw.decode()
                first = re.search(r"(\d+)\s*\(", text)
                close = text.index(")", first.end())
                offsets = _numbers(text[first.end():close]).astype(np.int64)
                second = re.search(r"(\d+)\s*\(", text[close:])
                labels = _numbers(text[close + second.end():text.rindex(")")]).astype(np.int64)
            sizes = np.diff(offsets)
            if np.all(sizes == 4):
                faces = labels.reshape(-1, 4).astype(np.int64)
            else:
                faces = [labels[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
        else:
            text = raw.decode()
            m = re.search(r"(\d+)\s*\(", text)
            body = text[m.end():text.rindex(")")]
            items = re.findall(r"(\d+)\s*\(([^)]*)\)", body)
            sizes = np.array([int(n) for n, _ in items])
            if np.all(sizes == 4):
                faces = np.array(" ".join(v for _, v in items).split(), dtype=np.int64).reshape(-1, 4)
            else:
                faces = [np.array(v.split(), dtype=np.int64) for _, v in items]
        boundary = (folder / "boundary").read_text()
    except OSError as exc:
        raise FormatError(f"{folder}: cannot read the polyMesh ({exc.strerror})") from exc
    except (ValueError, AttributeError) as exc:
        raise FormatError(f"{folder}: not a readable polyMesh ({exc})") from exc
    patches = {m.group(1): (int(m.group(3)), int(m.group(2))) for m in re.finditer(
        r"(\w+)\s*\{[^}]*?nFaces\s+(\d+);[^}]*?startFace\s+(\d+);", boundary)}
    return {"points": points, "faces": faces, "patches": patches}


def face_areas(points: np.ndarray, faces) -> np.ndarray:
    """Face areas (m^2): |sum of the triangles from the vertex average| per face."""
    if isinstance(faces, np.ndarray):
        corners = points[faces]
        centre = corners.mean(axis=1, keepdims=True)
        s = 0.5 * np.cross(corners - centre, np.roll(corners, -1, axis=1) - centre).sum(axis=1)
        return np.linalg.norm(s, axis=1)
    return np.array([face_areas(points, f[None, :])[0] for f in faces])


def time_directories(case) -> list[Path]:
    """The solution time folders of a case (not ``0``), in time order."""
    case = Path(case)
    return sorted((p for p in case.iterdir() if p.is_dir() and _TIME.match(p.name) and float(p.name) > 0),
                  key=lambda p: float(p.name))


def read_patch_field(path: Path, patch: str) -> np.ndarray:
    """Values of one patch of an ASCII OpenFOAM field file: (n,) scalars or (n, 3) vectors.

    Raises
    ------
    FormatError
        The file or the patch entry is missing or has no ``value``.
    """
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from exc
    at = text.find("boundaryField")
    m = re.search(rf"^\s*{re.escape(patch)}\s*\n\s*\{{", text[at:], flags=re.M) if at >= 0 else None
    if m is None:
        raise FormatError(f"{path}: no entry for patch {patch}")
    block = text[at + m.end():]
    v = re.search(r"\bvalue\s+(nonuniform\s+List<(\w+)>\s*(\d+)\s*\(|uniform\s+)", block)
    if v is None or v.start() > block.find("}"):
        raise FormatError(f"{path}: patch {patch} has no value")
    if v.group(1).startswith("uniform"):
        rest = block[v.end():block.index(";", v.end())]
        return _numbers(rest)
    kind, count = v.group(2), int(v.group(3))
    end = block.index(";", v.end())
    values = _numbers(block[v.end():block.rindex(")", v.end(), end)])
    return values.reshape(count, 3) if kind == "vector" else values


# ----------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------

@dataclass
class WallShearStats:
    """Wall shear stress over the wall (Pa; areas mm^2)."""

    mean_pa: float
    max_pa: float
    low_area_mm2: float
    low_fraction: float
    wall_area_mm2: float
    threshold_pa: float
    osi_mean: float | None = None
    osi_max: float | None = None
    time: float = 0.0
    kind: str = "WSS"  # "WSS" (steady) or "TAWSS" (pulsatile, last cycle)


@dataclass
class CaseReport:
    """What :func:`case_report` found. Pressures in Pa, flow rates in m^3/s."""

    case: str
    solver: str
    density: float
    time: float
    averaged_from: float | None
    pressure_pa: dict[str, float]
    flow_m3s: dict[str, float]
    split_percent: dict[str, float]
    flux_imbalance: float
    anatomical_pressure_pa: dict[str, float]
    wss: WallShearStats | None
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    wss_note: str = ""  # why ``wss`` is None

    def to_dict(self) -> dict:
        keys = ("case", "solver", "density", "time", "averaged_from", "pressure_pa", "flow_m3s", "split_percent",
                "flux_imbalance", "anatomical_pressure_pa")
        out = {k: getattr(self, k) for k in keys}
        out["wss"] = None if self.wss is None else dict(self.wss.__dict__)
        if self.wss_note:
            out["wss_note"] = self.wss_note
        return out

    def lines(self) -> list[str]:
        """The report as text lines."""
        out = [f"{self.case}: {self.solver}, " + (f"last cycle t = {self.averaged_from:.4g}-{self.time:.4g} s "
                                                   "(time averages)" if self.averaged_from is not None
                                                   else f"iteration {self.time:g}")]
        for name, p in self.pressure_pa.items():
            q = self.flow_m3s.get(name)
            share = f", {self.split_percent[name]:.2f} % of the inflow" if name in self.split_percent else ""
            out.append(f"  {name:14s} p = {p:10.2f} Pa   Q = {q * 1e6:9.4f} mL/s{share}")
        for name, p in self.anatomical_pressure_pa.items():
            out.append(f"  {name:26s} p = {p:10.2f} Pa (anatomical section)")
        out.append(f"  flux balance |sum Q| / inflow = {self.flux_imbalance:.2e}")
        w = self.wss
        if w is not None:
            out.append(f"  {w.kind}: area-weighted mean {w.mean_pa:.3f} Pa, max {w.max_pa:.3f} Pa, "
                       f"below {w.threshold_pa:g} Pa on {w.low_area_mm2:.2f} mm2 ({100 * w.low_fraction:.2f} % "
                       f"of {w.wall_area_mm2:.1f} mm2)")
            if w.osi_mean is not None:
                out.append(f"  OSI: area-weighted mean {w.osi_mean:.4f}, max {w.osi_max:.4f}")
        elif self.wss_note:
            out.append(f"  wall shear stress: {self.wss_note}")
        return out


def _cycle_mean(data: np.ndarray, start: float) -> float:
    rows = data[data[:, 0] >= start - 1e-12]
    if rows.shape[0] < 2:
        return float(data[-1, 1])
    t, v = rows[:, 0], rows[:, 1]
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def case_report(case, low_wss_pa: float | None = None) -> CaseReport:
    """Read a solved case written by :func:`vascmesh.export.openfoam.write_case` (module docstring).

    Parameters
    ----------
    case : the case folder.
    low_wss_pa : low-WSS threshold, Pa (default: the case's, 0.4 Pa).

    Raises
    ------
    FormatError
        Not a vascmesh case, or the solver has not written results yet.
    """
    from vascmesh.export.openfoam import read_case_metadata

    case = Path(case)
    meta = read_case_metadata(case)
    rho = float(meta["density"])
    threshold = float(meta.get("low_wss_pa", 0.4) if low_wss_pa is None else low_wss_pa)
    caps = list(meta["inlets"]) + list(meta["outlets"])
    series = {}
    for name in caps:
        series[f"p_{name}"] = read_series(case, f"p_{name}")
        series[f"Q_{name}"] = read_series(case, f"Q_{name}")
    for section in meta.get("anatomical_sections") or []:
        series[f"p_{section['zone']}"] = read_series(case, f"p_{section['zone']}")
    end = max(float(s[-1, 0]) for s in series.values())
    pulsatile = meta["solver"] == "pimpleFoam"
    start = None
    if pulsatile:
        start = max(0.0, end - float(meta["period_s"]))

        def value(key):
            return _cycle_mean(series[key], start)
    else:
        def value(key):
            return float(series[key][-1, 1])
    pressure = {n: rho * value(f"p_{n}") for n in caps}
    flow = {n: value(f"Q_{n}") for n in caps}
    inflow = -sum(flow[n] for n in meta["inlets"])
    split = {n: 100.0 * flow[n] / inflow for n in meta["outlets"]} if inflow > 0 else {}
    imbalance = abs(sum(flow.values())) / inflow if inflow > 0 else math.inf
    anatomical = {s["zone"]: rho * value(f"p_{s['zone']}") for s in meta.get("anatomical_sections") or []}
    wss, note = None, ""
    if meta.get("wall"):
        try:
            wss = wall_shear_stats(case, meta, threshold)
        except FormatError as exc:  # no field written yet: report the rest
            note = str(exc)
    return CaseReport(str(case), meta["solver"], rho, end, start, pressure, flow, split, imbalance, anatomical, wss,
                      series, note)


def wall_shear_stats(case, meta: dict, threshold_pa: float) -> WallShearStats:
    """WSS statistics of the last time folder holding the wall shear stress (see module docstring).

    Raises
    ------
    FormatError
        No time folder holds the fields.
    """
    wall = meta["wall"]
    rho = float(meta["density"])
    pulsatile = meta["solver"] == "pimpleFoam"
    wanted = ("magWallShearStressMean", "wallShearStressMean") if pulsatile else ("wallShearStress",)
    times = [t for t in time_directories(case) if all((t / f).is_file() for f in wanted)]
    if not times:
        raise FormatError(f"{case}: no time folder holds {', '.join(wanted)} (has the solver run?)")
    last = times[-1]
    mesh = read_polymesh(case)
    start, size = mesh["patches"][wall]
    faces = mesh["faces"][start:start + size]
    areas = face_areas(mesh["points"], faces)
    osi_mean = osi_max = None
    if pulsatile:
        magnitude = rho * read_patch_field(last / "magWallShearStressMean", wall)
        vector = rho * read_patch_field(last / "wallShearStressMean", wall)
        mean_vector = np.linalg.norm(np.broadcast_to(vector, (size, 3)), axis=1)
        magnitude = np.broadcast_to(magnitude, (size,))
        osi = 0.5 * (1.0 - np.divide(mean_vector, magnitude, out=np.ones(size), where=magnitude > 0))
        osi_mean = float(osi @ areas / areas.sum())
        osi_max = float(osi.max())
        kind = "TAWSS"
    else:
        magnitude = np.linalg.norm(np.broadcast_to(rho * read_patch_field(last / "wallShearStress", wall),
                                                   (size, 3)), axis=1)
        kind = "WSS"
    total = float(areas.sum())
    low = magnitude < threshold_pa
    return WallShearStats(mean_pa=float(magnitude @ areas / total), max_pa=float(magnitude.max()),
                          low_area_mm2=float(areas[low].sum()) * 1e6, low_fraction=float(areas[low].sum() / total),
                          wall_area_mm2=total * 1e6, threshold_pa=threshold_pa, osi_mean=osi_mean,
                          osi_max=osi_max, time=float(last.name), kind=kind)


def plot_report(report: CaseReport, path) -> Path:
    """Plot the sampled cap pressures (Pa) and flow rates (mL/s) against time / iteration to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vascmesh.io._atomic import atomic_path

    path = Path(path)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for key, data in report.series.items():
        if key.startswith("p_"):
            top.plot(data[:, 0], data[:, 1] * report.density, label=key[2:])
        else:
            bottom.plot(data[:, 0], np.abs(data[:, 1]) * 1e6, label=key[2:])
    top.set_ylabel("area-averaged p, Pa")
    bottom.set_ylabel("|Q|, mL/s")
    bottom.set_xlabel("time, s" if report.solver == "pimpleFoam" else "iteration")
    for axis in (top, bottom):
        axis.legend(fontsize=7)
        axis.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
