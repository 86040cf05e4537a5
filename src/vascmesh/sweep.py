"""Parameter sweeps: a database of meshes (and CFD results) from one network, on a Dask cluster.

A study file (YAML or TOML) names a base network and the axes to vary; every variant
(one point of the grid of the axes, or of their zip) goes through the same pipeline as
``vascmesh mesh`` (:mod:`vascmesh.pipeline`: load, edit, fit, correct, mesh, export),
as one Dask task::

    network: example_centerline_ICA.swc   # relative to the study file
    output: ica-sweep                     # default: <study name>-sweep beside the study file
    mesh: {nodes: 48, density: 0.25}      # every variant's defaults (nodes, density,
                                          # extensions, layers, counts, grading, allow_invalid)
    axes:
      - {kind: rotate, branch: 4, range: [-30, 30, 20]}   # degrees, about the plane normal
      - {kind: radius_scale, branch: 2, values: [0.8, 1.0]}
      - {kind: remove, values: [null, 3]}                 # branch ids removed (null: none)
      - {kind: density, values: [0.25, 0.5]}              # also nodes, extensions
    mode: grid                            # grid (every combination) or zip (axes together)
    cfd: {solve: true, options: {iterations: 500}}        # optional OpenFOAM case + simpleFoam
    plot: [sj_min, hexahedra, inlet_pressure_pa]          # metrics plotted against each axis

Edits use the branch ids of the loaded (conditioned) base network, those ``vascmesh edit``
takes (:func:`vascmesh.edit.branch_angles` lists each furcation's branches): rotations
(:func:`vascmesh.edit.rotate_branch`, about ``axis`` or the normal of the branch's plane
with its parent) and radius scales (:func:`vascmesh.edit.scale_branch_radius`) first, removals
(:func:`vascmesh.edit.remove_branch`, which renumbers branches) last.

Outputs, in the study's output folder: ``variants/<name>/`` per variant (``mesh.vtu``
with its ``_boundary`` file, ``case/`` with the OpenFOAM case when asked, and
``result.json``, written last), ``results.csv`` (one row per variant: its parameters,
hexahedra, minimum / mean scaled Jacobian, corrections and their kinds, CPU and wall
seconds, and with CFD the inlet pressure, each outlet's share of the inflow and the
solver iterations; Parquet would need pyarrow, which vascmesh does not depend on) and
``results.png`` (the chosen metrics against each axis). A variant that fails is a row
with its error; the others go on. A rerun skips every variant whose ``result.json``
holds a success for the same inputs (network file, edits, mesh and CFD options), so an
interrupted study resumes where it stopped.

Where the tasks run: a :class:`dask.distributed.LocalCluster` (one single-threaded worker
process per core, one BLAS thread each) by default, or any Dask cluster given as a
``Client`` or a scheduler address (``tcp://HOST:PORT``; a SLURM, PBS or Kubernetes
cluster is started with dask-jobqueue / dask-kubernetes as their documentation shows,
then passed here). The workers read the network and write the variants' folders
themselves, so on a remote cluster both paths must be on a file system they share; start
its workers without Dask's ``MALLOC_TRIM_THRESHOLD_`` (config
``distributed.nanny.pre-spawn-environ``), which triples a variant's CPU time.

>>> from vascmesh import sweep
>>> table = sweep.run("study.yaml")                        # doctest: +SKIP
>>> table.rows[0]["sj_min"], table.path                     # doctest: +SKIP
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import multiprocessing
import re
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from vascmesh.errors import VascmeshError

#: axis kinds and the default column name of each (``{branch}`` filled in)
AXIS_KINDS = {
    "rotate": "rotate_b{branch}_deg",
    "radius_scale": "radius_scale_b{branch}",
    "remove": "removed",
    "nodes": "nodes",
    "density": "density",
    "extensions": "extensions",
}
#: mesh options a study may set for every variant, with vascmesh mesh's defaults
MESH_DEFAULTS = {"nodes": 48, "density": 0.25, "extensions": None, "layers": [0.2, 0.4, 0.4], "counts": [4, 4],
                 "grading": None, "allow_invalid": False}
#: the most variants one study may have (a typo in a range should not start a million tasks)
MAX_VARIANTS = 100_000
#: the columns of every row, before the axes' and the per-outlet split columns
LEADING_COLUMNS = ("variant", "status")
METRIC_COLUMNS = ("hexahedra", "points", "sj_min", "sj_mean", "sj_nonpositive", "corrections",
                  "correction_kinds", "seconds", "wall_seconds", "cfd", "inlet_pressure_pa", "iterations")
#: columns that differ from run to run (timings): left out when comparing two runs' tables
TIMING_COLUMNS = ("seconds", "wall_seconds")
DEFAULT_PLOT = ("sj_min", "sj_mean", "hexahedra", "seconds")
RESULT_FILE = "result.json"


class StudyError(VascmeshError):
    """A study file (or dict) that cannot be run: names the file and the key at fault."""


@dataclass(frozen=True)
class Axis:
    """One varied parameter: its kind (:data:`AXIS_KINDS`), values, column name, and for
    edits the branch (and a rotation's axis)."""

    kind: str
    values: tuple
    name: str
    branch: int | None = None
    axis: tuple | None = None


@dataclass
class Study:
    """A parsed study (see the module docstring); ``source`` is the file it came from."""

    network: Path
    output: Path
    axes: list
    mode: str = "grid"
    mesh: dict = field(default_factory=lambda: dict(MESH_DEFAULTS))
    cfd: dict | None = None
    plot: tuple = DEFAULT_PLOT
    units: str = "mm"
    inlet: int | None = None
    source: Path | None = None

    def variants(self) -> list[dict]:
        """The variants' parameters, ``{axis name: value}``, in the study's order."""
        values = [axis.values for axis in self.axes]
        if self.mode == "zip":
            combos = list(zip(*values))
        else:
            combos = list(itertools.product(*values))
        return [{axis.name: value for axis, value in zip(self.axes, combo)} for combo in combos]


@dataclass
class SweepTable:
    """The outcome of :func:`run`: one row per variant (dicts, in the study's order), the
    columns, and the files written."""

    rows: list
    columns: list
    path: Path
    plot: Path | None
    skipped: int = 0
    seconds: float = 0.0

    @property
    def failed(self) -> list:
        return [r for r in self.rows if r.get("status") != "ok"]

    def comparable(self) -> list:
        """The rows without the timing columns (:data:`TIMING_COLUMNS`): equal for two runs
        of the same study, whatever the cluster."""
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in self.rows]


# ----------------------------------------------------------------------------
# Study files
# ----------------------------------------------------------------------------

def _number(value, where: str, integer: bool = False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise StudyError(f"{where}: expected a finite number, got {value!r}")
    if integer:
        if int(value) != value:
            raise StudyError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    return float(value) if isinstance(value, float) else value


def _axis(data, index: int, where: str) -> Axis:
    at = f"{where}: axes[{index}]"
    if not isinstance(data, dict):
        raise StudyError(f"{at}: expected a table with 'kind' and 'values' (or 'range'), got {data!r}")
    unknown = sorted(set(data) - {"kind", "values", "range", "name", "branch", "axis"})
    if unknown:
        raise StudyError(f"{at}: unknown key(s) {unknown}")
    kind = data.get("kind")
    if kind not in AXIS_KINDS:
        raise StudyError(f"{at}: kind must be one of {', '.join(AXIS_KINDS)}, got {kind!r}")
    branch = None
    if kind in ("rotate", "radius_scale"):
        if "branch" not in data:
            raise StudyError(f"{at}: a {kind} axis needs 'branch' (a branch id of the base network)")
        branch = _number(data["branch"], f"{at}.branch", integer=True)
    elif "branch" in data:
        raise StudyError(f"{at}: 'branch' has no meaning for a {kind} axis")
    if ("values" in data) == ("range" in data):
        raise StudyError(f"{at}: give either 'values' (a list) or 'range' ([start, stop, count])")
    if "range" in data:
        spec = data["range"]
        if not isinstance(spec, (list, tuple)) or len(spec) != 3:
            raise StudyError(f"{at}.range: expected [start, stop, count], got {spec!r}")
        start, stop = (float(_number(v, f"{at}.range")) for v in spec[:2])
        count = _number(spec[2], f"{at}.range count", integer=True)
        if not 1 <= count <= MAX_VARIANTS:
            raise StudyError(f"{at}.range: count must be in 1..{MAX_VARIANTS}, got {count}")
        step = (stop - start) / (count - 1) if count > 1 else 0.0
        values = [round(start + k * step, 12) for k in range(count)]
    else:
        values = data["values"]
        if not isinstance(values, (list, tuple)) or not values:
            raise StudyError(f"{at}.values: expected a non-empty list, got {values!r}")
        values = list(values)
    checked = []
    for k, value in enumerate(values):
        here = f"{at}.values[{k}]"
        if kind == "remove":
            if value is None or (isinstance(value, str) and value.lower() in ("none", "")):
                checked.append(None)
            elif isinstance(value, (list, tuple)):
                checked.append(tuple(sorted({_number(v, here, integer=True) for v in value})) or None)
            else:
                checked.append(_number(value, here, integer=True))
        elif kind == "nodes":
            checked.append(_number(value, here, integer=True))
        elif kind == "extensions":
            checked.append(None if value is None else float(_number(value, here)))
        else:
            checked.append(float(_number(value, here)))
    axis = None
    if "axis" in data:
        if kind != "rotate":
            raise StudyError(f"{at}: 'axis' is for rotate axes only")
        vec = data["axis"]
        if not isinstance(vec, (list, tuple)) or len(vec) != 3:
            raise StudyError(f"{at}.axis: expected [x, y, z], got {vec!r}")
        axis = tuple(float(_number(v, f"{at}.axis")) for v in vec)
    name = data.get("name") or AXIS_KINDS[kind].format(branch=branch)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", name):
        raise StudyError(f"{at}.name: expected a plain column name (letters, digits, _ . -), got {name!r}")
    return Axis(kind=kind, values=tuple(checked), name=name, branch=branch, axis=axis)


def study_from_dict(data: dict, base: Path | None = None, source: Path | None = None) -> Study:
    """A :class:`Study` from the parsed content of a study file.

    Parameters
    ----------
    data : the file's content (see the module docstring).
    base : folder that relative paths are relative to (default: the current folder).
    source : the file it came from (named in errors).

    Raises
    ------
    StudyError : a missing or unknown key, a value out of its range, axes of different
        lengths in ``zip`` mode, or more than :data:`MAX_VARIANTS` variants.
    """
    where = str(source) if source is not None else "study"
    if not isinstance(data, dict):
        raise StudyError(f"{where}: expected a table of keys (network, axes, ...), got {type(data).__name__}")
    known = {"network", "output", "axes", "mode", "mesh", "cfd", "plot", "units", "inlet"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {unknown} (known: {', '.join(sorted(known))})")
    base = Path(base) if base is not None else Path.cwd()
    if not isinstance(data.get("network"), str):
        raise StudyError(f"{where}: 'network' must name the base network file")
    network = Path(data["network"])
    network = network if network.is_absolute() else base / network
    stem = source.stem if source is not None else "study"
    output = data.get("output") or f"{stem}-sweep"
    if not isinstance(output, str):
        raise StudyError(f"{where}: 'output' must be a folder name")
    output = Path(output) if Path(output).is_absolute() else base / output
    axes_data = data.get("axes")
    if not isinstance(axes_data, list) or not axes_data:
        raise StudyError(f"{where}: 'axes' must be a non-empty list of axes")
    axes = [_axis(a, k, where) for k, a in enumerate(axes_data)]
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise StudyError(f"{where}: two axes have the same column name ({names}); give them a 'name'")
    clash = set(names) & (set(METRIC_COLUMNS) | set(LEADING_COLUMNS) | {"error"})
    if clash:
        raise StudyError(f"{where}: axis name(s) {sorted(clash)} are result columns; give them another 'name'")
    mode = data.get("mode", "grid")
    if mode not in ("grid", "zip"):
        raise StudyError(f"{where}: mode must be 'grid' or 'zip', got {mode!r}")
    if mode == "zip" and len({len(a.values) for a in axes}) > 1:
        raise StudyError(f"{where}: in zip mode every axis needs as many values "
                         f"({', '.join(f'{a.name}: {len(a.values)}' for a in axes)})")
    count = len(axes[0].values) if mode == "zip" else math.prod(len(a.values) for a in axes)
    if count > MAX_VARIANTS:
        raise StudyError(f"{where}: {count} variants (at most {MAX_VARIANTS})")
    for k, a in enumerate(axes):
        if mode == "grid" and len(set(a.values)) != len(a.values):
            raise StudyError(f"{where}: axes[{k}]: repeated values {list(a.values)}")
    mesh = dict(MESH_DEFAULTS)
    given = data.get("mesh") or {}
    if not isinstance(given, dict):
        raise StudyError(f"{where}: 'mesh' must be a table of mesh options")
    unknown = sorted(set(given) - set(MESH_DEFAULTS))
    if unknown:
        raise StudyError(f"{where}: mesh: unknown option(s) {unknown} (known: {', '.join(MESH_DEFAULTS)})")
    mesh.update(given)
    cfd = data.get("cfd")
    if cfd is not None:
        if cfd is True:
            cfd = {}
        if not isinstance(cfd, dict):
            raise StudyError(f"{where}: 'cfd' must be a table (solve, options, timeout_s)")
        unknown = sorted(set(cfd) - {"solve", "options", "timeout_s"})
        if unknown:
            raise StudyError(f"{where}: cfd: unknown key(s) {unknown} (known: solve, options, timeout_s)")
        cfd = {"solve": bool(cfd.get("solve", True)), "options": dict(cfd.get("options") or {}),
               "timeout_s": float(_number(cfd.get("timeout_s", 3600.0), f"{where}: cfd.timeout_s"))}
        from vascmesh.export.foam_case import CaseOptions

        try:
            CaseOptions(**cfd["options"])
        except (TypeError, VascmeshError) as exc:
            raise StudyError(f"{where}: cfd.options: {exc}") from None
    plot = data.get("plot", list(DEFAULT_PLOT))
    if isinstance(plot, str):
        plot = [plot]
    if not isinstance(plot, (list, tuple)) or not all(isinstance(p, str) for p in plot):
        raise StudyError(f"{where}: 'plot' must be a list of result columns")
    units = data.get("units", "mm")
    inlet = data.get("inlet")
    if inlet is not None:
        inlet = _number(inlet, f"{where}: inlet", integer=True)
    study = Study(network=network, output=output, axes=axes, mode=mode, mesh=mesh, cfd=cfd, plot=tuple(plot),
                  units=str(units), inlet=inlet, source=source)
    names = [variant_name(v) for v in study.variants()]
    if len(set(names)) != len(names):
        raise StudyError(f"{where}: two variants have the same parameters (zip axes repeat a combination)")
    return study


def load_study(path) -> Study:
    """Read a study file (``.yaml`` / ``.yml`` or ``.toml``); relative paths in it are
    relative to its folder.

    Raises
    ------
    StudyError : unreadable file, unknown suffix, a syntax error, or a bad study
        (:func:`study_from_dict`).
    """
    from vascmesh.errors import ReadError
    from vascmesh.io._files import read_text

    path = Path(path)
    try:
        text = read_text(path, ReadError)
    except ReadError as exc:
        raise StudyError(str(exc)) from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            import tomllib

            data = tomllib.loads(text)
        elif suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            raise StudyError(f"{path}: a study file is .yaml, .yml or .toml, not {suffix or 'without suffix'}")
    except StudyError:
        raise
    except Exception as exc:  # noqa: BLE001 -- tomllib / yaml syntax errors, named with the file
        raise StudyError(f"{path}: {exc}") from None
    return study_from_dict(data, base=path.parent, source=path)


# ----------------------------------------------------------------------------
# One variant (a Dask task)
# ----------------------------------------------------------------------------

def _slug(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, (tuple, list)):
        return "+".join(_slug(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def variant_name(params: dict) -> str:
    """The folder name of a variant: its parameters, e.g. ``rotate_b4_deg=-30__nodes=48``
    (shortened, with a hash, beyond 120 characters)."""
    name = "__".join(f"{k}={_slug(v)}" for k, v in params.items())
    name = re.sub(r"[^A-Za-z0-9._=+-]", "_", name)
    if len(name) > 120:
        digest = hashlib.sha1(name.encode()).hexdigest()[:10]
        name = f"{name[:100]}-{digest}"
    return name


def _file_digest(path: Path) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def variant_specs(study: Study) -> list[dict]:
    """Each variant's task: plain data (paths as text) that :func:`run_variant` needs."""
    digest = _file_digest(study.network) if study.network.is_file() else ""
    specs = []
    for index, params in enumerate(study.variants()):
        mesh = dict(study.mesh)
        edits = []
        for axis in study.axes:
            value = params[axis.name]
            if axis.kind in ("nodes", "density", "extensions"):
                mesh[axis.kind] = value
            elif axis.kind == "remove":
                if value is not None:
                    edits.append({"kind": "remove", "branch": list(value) if isinstance(value, tuple) else value})
            else:
                edits.append({"kind": axis.kind, "branch": axis.branch, "value": value,
                              "axis": None if axis.axis is None else list(axis.axis)})
        # rotations and scales use the base network's branch ids; removals renumber: last
        edits.sort(key=lambda e: e["kind"] == "remove")
        name = variant_name(params)
        spec = {"index": index, "name": name, "params": {k: (list(v) if isinstance(v, tuple) else v)
                                                          for k, v in params.items()},
                "network": str(study.network), "network_sha1": digest, "units": study.units, "inlet": study.inlet,
                "edits": edits, "mesh": mesh, "cfd": study.cfd, "folder": str(study.output / "variants" / name)}
        spec["key"] = hashlib.sha1(json.dumps({k: spec[k] for k in ("params", "network_sha1", "units", "inlet",
                                                                     "edits", "mesh", "cfd")},
                                              sort_keys=True, default=str).encode()).hexdigest()
        specs.append(spec)
    return specs


def _apply_edits(network, edits):
    from vascmesh import edit as edit_ops

    for e in edits:
        if e["kind"] == "rotate":
            network = edit_ops.rotate_branch(network, e["branch"], axis=e.get("axis"), angle_deg=e["value"]).network
        elif e["kind"] == "radius_scale":
            network = edit_ops.scale_branch_radius(network, e["branch"], e["value"]).network
        elif e["kind"] == "remove":
            network = edit_ops.remove_branch(network, e["branch"]).network
    return network


_SIMPLE_CONVERGED = re.compile(r"SIMPLE solution converged in\s+(\d+)\s+iterations")
_TIME_LINE = re.compile(r"^Time = ([0-9.eE+-]+)\s*$", re.MULTILINE)


def _solver_iterations(log: str) -> int | None:
    match = _SIMPLE_CONVERGED.search(log)
    if match:
        return int(match.group(1))
    times = _TIME_LINE.findall(log)
    return int(float(times[-1])) if times else None


def _cfd(mesh, folder: Path, cfd: dict, extensions) -> dict:
    """Write the variant's OpenFOAM case and, when asked and OpenFOAM is installed, solve it."""
    from vascmesh.export.foam_case import CaseOptions
    from vascmesh.export.openfoam import openfoam_environment, run_openfoam, write_case

    options = dict(cfd["options"])
    if extensions and "extension_radii" not in options:
        options["extension_radii"] = float(extensions)
    case = folder / "case"
    case_options = CaseOptions(**options)
    write_case(mesh, case, case_options)
    out = {"cfd": "written"}
    if not cfd.get("solve", True):
        return out
    if openfoam_environment() is None:
        out["cfd"] = "written (OpenFOAM not installed: not solved)"
        return out
    solver = case_options.solver
    run = run_openfoam(solver, case, timeout=float(cfd.get("timeout_s", 3600.0)))
    log = run.stdout + run.stderr
    (case / f"log.{solver}").write_text(log)
    if run.returncode != 0:
        last = [line for line in log.strip().splitlines() if line.strip()][-3:]
        raise VascmeshError(f"{solver} failed (exit {run.returncode}): {' | '.join(last)}")
    from vascmesh.export.foam_report import case_report

    report = case_report(case)
    inlets = [n for n in report.pressure_pa if n.startswith("inlet")]
    out["cfd"] = "solved"
    out["inlet_pressure_pa"] = (sum(report.pressure_pa[n] for n in inlets) / len(inlets)) if inlets else None
    out["iterations"] = _solver_iterations(log)
    for name, share in report.split_percent.items():
        out[f"split_{name}_percent"] = share
    return out


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text[:500]


def run_variant(spec: dict) -> dict:
    """Run one variant (load, edit, fit, mesh, write, optionally CFD) and return its row.

    The variant's folder gets ``mesh.vtu`` (and ``case/``) and, last, ``result.json``
    (the row and the inputs' key, what a rerun checks). Never raises for a failing
    variant: the row then has ``status`` ``"failed"`` and the ``error``, and the folder an
    ``error.txt`` with the traceback.
    """
    import contextvars

    from vascmesh.parallel import blas_threads

    # the variant commits its own files at once, even inside a CLI output transaction
    # (a study must stay resumable if it is stopped half way); one BLAS thread, as many
    # variants run side by side as there are cores
    with blas_threads(1):
        return contextvars.Context().run(_run_variant, spec)


def _run_variant(spec: dict) -> dict:
    from vascmesh import pipeline
    from vascmesh.io._atomic import atomic_open
    from vascmesh.parallel import cpu_seconds

    folder = Path(spec["folder"])
    start_cpu, start_wall = cpu_seconds(), time.perf_counter()
    row = {"variant": spec["name"], "status": "ok", **spec["params"]}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "error.txt").unlink(missing_ok=True)
        network = pipeline.load(spec["network"], units=spec["units"], inlet=spec["inlet"])
        network = _apply_edits(network, spec["edits"])
        model = pipeline.fit(network)
        m = spec["mesh"]
        result = pipeline.mesh(model, nodes=int(m["nodes"]), density=float(m["density"]),
                               layers=tuple(m["layers"]), counts=tuple(m["counts"]), grading=m["grading"],
                               extensions=m["extensions"] or None, allow_invalid=bool(m["allow_invalid"]),
                               keep_parts=False, workers=1)
        from vascmesh.export import write_mesh

        hexmesh, quality = result.mesh, result.quality
        write_mesh(hexmesh, folder / "mesh.vtu", allow_invalid=bool(m["allow_invalid"]),
                   scaled_jacobian=quality.scaled_jacobian)
        row.update({"hexahedra": hexmesh.n_cells, "points": hexmesh.n_points, "sj_min": quality.min,
                    "sj_mean": quality.mean, "sj_nonpositive": quality.n_nonpositive,
                    "corrections": len(result.corrections),
                    "correction_kinds": ";".join(c.kind for c in result.corrections)})
        if spec.get("cfd") is not None:
            row.update(_cfd(hexmesh, folder, spec["cfd"], m["extensions"]))
    except Exception as exc:  # noqa: BLE001 -- a failed variant is a row, the study goes on
        row["status"] = "failed"
        row["error"] = _one_line(exc)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "error.txt").write_text(traceback.format_exc())
        except OSError:
            pass
    row["seconds"] = cpu_seconds() - start_cpu
    row["wall_seconds"] = time.perf_counter() - start_wall
    try:
        with atomic_open(folder / RESULT_FILE) as handle:
            json.dump({"key": spec["key"], "row": row}, handle, indent=1, default=str)
    except (OSError, VascmeshError) as exc:
        row["status"], row["error"] = "failed", _one_line(exc)
    return row


def _done_row(spec: dict) -> dict | None:
    """The row of a variant already done with the same inputs, or None."""
    path = Path(spec["folder"]) / RESULT_FILE
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict):
        return None
    row = record.get("row")
    if record.get("key") != spec["key"] or not isinstance(row, dict) or row.get("status") != "ok":
        return None
    return row


# ----------------------------------------------------------------------------
# The study
# ----------------------------------------------------------------------------

def _check_branches(study: Study) -> None:
    """Refuse edits of branches the base network does not have, before any task starts."""
    from vascmesh import pipeline

    if not any(a.kind in ("rotate", "radius_scale", "remove") for a in study.axes):
        return
    where = str(study.source) if study.source is not None else "study"
    try:
        network = pipeline.load(study.network, units=study.units, inlet=study.inlet)
    except VascmeshError as exc:
        raise StudyError(f"{where}: the base network: {exc}") from None
    n = network.topology().n_branches
    for axis in study.axes:
        if axis.kind not in ("rotate", "radius_scale", "remove"):
            continue
        used = [axis.branch] if axis.branch is not None else [
            b for v in axis.values if v is not None for b in (v if isinstance(v, tuple) else (v,))]
        bad = [b for b in used if not 0 <= b < n]
        if bad:
            raise StudyError(f"{where}: axis {axis.name}: branch {bad[0]} does not exist (the base network "
                             f"{study.network.name} has branches 0..{n - 1}: vascmesh.edit.branch_angles lists them)")


def _columns(study: Study, rows: list) -> list:
    splits = sorted({k for r in rows for k in r if k.startswith("split_")})
    return [*LEADING_COLUMNS, *(a.name for a in study.axes), *METRIC_COLUMNS, *splits, "error"]


def _csv_value(value):
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return "+".join(str(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return value


def write_table(rows: list, columns: list, path) -> Path:
    """Write the rows as CSV (numbers at full precision, lists as ``a+b``, None empty)."""
    from vascmesh.io._atomic import atomic_open

    path = Path(path)
    with atomic_open(path, newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({c: _csv_value(row.get(c)) for c in columns})
    return path


def plot_table(rows: list, study: Study, path, metrics=None) -> Path | None:
    """A PNG of ``metrics`` (default ``study.plot``) against each axis, one panel per
    (metric, axis); categorical axes (removals) on a category scale. None when no
    variant succeeded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vascmesh.io._atomic import atomic_path

    ok = [r for r in rows if r.get("status") == "ok"]
    metrics = [m for m in (metrics or study.plot) if any(isinstance(r.get(m), (int, float)) for r in ok)]
    if not ok or not metrics:
        return None
    axes = study.axes
    fig, grid = plt.subplots(len(metrics), len(axes), figsize=(3.6 * len(axes), 2.6 * len(metrics)),
                             squeeze=False, constrained_layout=True)
    for j, axis in enumerate(axes):
        numeric = axis.kind != "remove"
        labels = [_slug(v) for v in axis.values]
        for i, metric in enumerate(metrics):
            ax = grid[i][j]
            others = [a.name for a in axes if a.name != axis.name]
            groups = {}
            for r in ok:
                if isinstance(r.get(metric), (int, float)):
                    groups.setdefault(tuple(_slug(r.get(o)) for o in others), []).append(r)
            for key, members in groups.items():
                xs = [r[axis.name] if numeric else labels.index(_slug(r[axis.name])) for r in members]
                order = sorted(range(len(xs)), key=lambda k: xs[k])
                ax.plot([xs[k] for k in order], [members[k][metric] for k in order], "o-", ms=3, lw=1,
                        label=", ".join(f"{o}={v}" for o, v in zip(others, key)) if others else None)
            if not numeric:
                ax.set_xticks(range(len(labels)), labels)
            ax.set_xlabel(axis.name)
            ax.set_ylabel(metric)
            ax.grid(alpha=0.3)
            if others and 1 < len(groups) <= 6 and i == 0:
                ax.legend(fontsize=6)
    fig.suptitle(f"{study.network.name}: {len(ok)} of {len(rows)} variants")
    path = Path(path)
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=110)
    plt.close(fig)
    return path


def _as_study(study) -> Study:
    if isinstance(study, Study):
        return study
    if isinstance(study, dict):
        return study_from_dict(study)
    return load_study(study)


def _client(client, workers: int | None):
    """(client, what to close afterwards): a LocalCluster of ``workers`` single-threaded
    processes when ``client`` is None, a Client connected to the scheduler address when it
    is a string, else ``client`` itself (left open: it is the caller's)."""
    from dask.distributed import Client

    if client is None:
        from dask.distributed import LocalCluster

        from vascmesh.parallel import resolve_workers

        n = resolve_workers(workers)
        import dask

        # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers, which turns off
        # glibc's dynamic mmap threshold: every work array over 128 KiB is then mapped and
        # unmapped again, and a variant cost 3x the CPU of the same variant run serially
        # (20 ICA variants: 50 s instead of 17 s). The statistical profiler (a stack sample
        # every 10 ms) is off too. Other clusters: start their workers the same way.
        settings = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                    "distributed.worker.profile.enabled": False}
        # Forked workers start in 1 s (they inherit this process's imports) instead of 5 s
        # spawned ones that import numpy, scipy, dask and vascmesh again: most of a short
        # study's overhead on the cluster. (The progress bar starts after them.)
        if "fork" in multiprocessing.get_all_start_methods():
            settings["distributed.worker.multiprocessing-method"] = "fork"
        with dask.config.set(settings):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        made = Client(cluster)
        return made, [made, cluster]
    if isinstance(client, str):
        made = Client(client)
        return made, [made]
    return client, []


class _Bar:
    """A rich progress bar on stderr (or nothing)."""

    def __init__(self, enabled: bool, total: int, description: str):
        self.progress = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), console=Console(stderr=True), transient=False)
            self.progress.start()
            self.task = self.progress.add_task(description, total=total)

    def advance(self, failed: bool = False):
        if self.progress is not None:
            self.progress.advance(self.task)

    def close(self):
        if self.progress is not None:
            self.progress.stop()


def run(study, client=None, workers: int | None = None, serial: bool = False, progress: bool = True,
        rerun: bool = False) -> SweepTable:
    """Run a study: every variant as a Dask task; the table and the plot written.

    Parameters
    ----------
    study : a study file (``.yaml`` / ``.toml``), its parsed dict, or a :class:`Study`.
    client : a ``dask.distributed.Client``, a scheduler address (``"tcp://HOST:PORT"``),
        or None for a LocalCluster of ``workers`` single-threaded worker processes,
        started and closed here.
    workers : the LocalCluster's workers (None: every core).
    serial : run the variants one after the other in this process, without Dask (the
        same rows; for debugging and for comparing).
    progress : show a progress bar on stderr.
    rerun : run every variant again, even those already done.

    Returns
    -------
    SweepTable (``rows`` in the study's order; ``path`` the CSV, ``plot`` the PNG).

    Raises
    ------
    StudyError : a bad study (before any task starts). A failing variant never raises:
        it is a row with its error.
    """
    start = time.perf_counter()
    study = _as_study(study)
    if not study.network.is_file():
        where = str(study.source) if study.source is not None else "study"
        raise StudyError(f"{where}: network {study.network} not found")
    _check_branches(study)
    specs = variant_specs(study)
    study.output.mkdir(parents=True, exist_ok=True)
    rows: list = [None] * len(specs)
    todo = []
    for spec in specs:
        done = None if rerun else _done_row(spec)
        if done is not None:
            rows[spec["index"]] = done
        else:
            todo.append(spec)
    skipped = len(specs) - len(todo)
    on_dask = bool(todo) and not serial
    # the cluster first: its workers fork from this process before the bar's thread starts
    dask_client, to_close = _client(client, workers) if on_dask else (None, [])
    bar = _Bar(progress and bool(todo), len(todo),
               f"{len(todo)} variant(s) of {study.network.name}" + (f" ({skipped} done before)" if skipped else ""))
    try:
        if on_dask:
            _run_on_dask(todo, rows, dask_client, bar)
        else:
            for spec in todo:
                rows[spec["index"]] = run_variant(spec)
                bar.advance()
    finally:
        bar.close()
        for thing in to_close:
            thing.close()
    columns = _columns(study, rows)
    table_path = write_table(rows, columns, study.output / "results.csv")
    plot_path = plot_table(rows, study, study.output / "results.png")
    return SweepTable(rows=rows, columns=columns, path=table_path, plot=plot_path, skipped=skipped,
                      seconds=time.perf_counter() - start)


def _run_on_dask(todo: list, rows: list, client, bar) -> None:
    from dask.distributed import as_completed

    keys = [f"vascmesh-variant-{spec['key'][:16]}-{spec['index']}" for spec in todo]
    futures = client.map(run_variant, todo, key=keys, pure=False)
    index_of = {f.key: spec["index"] for f, spec in zip(futures, todo)}
    spec_of = {f.key: spec for f, spec in zip(futures, todo)}
    for future in as_completed(futures):
        i = index_of[future.key]
        try:
            rows[i] = future.result()
        except Exception as exc:  # noqa: BLE001 -- a worker lost (killed, out of memory): that row fails
            spec = spec_of[future.key]
            rows[i] = {"variant": spec["name"], "status": "failed", **spec["params"], "error": _one_line(exc)}
        bar.advance()


def read_table(path) -> list[dict]:
    """The rows of a ``results.csv`` (values as text, empty cells as None)."""
    with open(path, newline="") as handle:
        return [{k: (v if v != "" else None) for k, v in row.items()} for row in csv.DictReader(handle)]


__all__ = ["Axis", "Study", "StudyError", "SweepTable", "load_study", "read_table", "run", "run_variant",
           "study_from_dict", "variant_specs", "write_table", "plot_table"]
