"""Helpers shared by the CLI commands: JSON output, comma-separated vectors, input protection."""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from pathlib import Path

import typer


#: ``--voxel-size`` of every command that reads a centerline file
VOXEL_SIZE_HELP = ("VesselGraph CSV / VascuSynth GXL only: one voxel in the file's length unit (VascuSynth: "
                   "VOXEL_WIDTH of its parameter file; positions are scaled, its radii are already in that unit).")


def print_json(payload: dict) -> None:
    """Print ``payload`` as JSON on stdout (numpy scalars converted)."""

    def convert(obj):
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        raise TypeError(f"not JSON serialisable: {type(obj).__name__}")

    json.dump(payload, sys.stdout, default=convert, indent=2)
    sys.stdout.write("\n")


def parse_floats(text: str, count: int | None = None, name: str = "value") -> list[float]:
    """Parse ``"1,2,3"`` into floats; a clear usage error otherwise."""
    try:
        values = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise typer.BadParameter(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(f"{name}: expected finite numbers (no nan or inf), got {text!r}")
    if count is not None and len(values) != count:
        raise typer.BadParameter(f"{name}: expected {count} comma-separated numbers, got {text!r}")
    return values


def parse_ints(text: str, count: int | None = None, name: str = "value") -> list[int]:
    """Parse ``"4,4"`` into integers; ``"1.5,2"`` is a usage error, never truncated to 1."""
    values = parse_floats(text, count, name)
    for v in values:
        if not math.isfinite(v) or v != int(v):
            raise typer.BadParameter(f"{name}: expected comma-separated integers, got {text!r}")
    return [int(v) for v in values]


def _related(path: Path) -> list[Path]:
    """``path`` and the files read or written with it: the partner of a node/edge pair or
    of a VesselGraph table pair, the ``_boundary`` file of a volume mesh."""
    out = [path]
    low = path.name.lower()
    if low.endswith(("_nds.txt", "_edg.txt")):
        from vascmesh.io.text import pair_paths

        out.extend(pair_paths(path))
    elif low.endswith(".csv") and any(w in low for w in ("vertices", "nodes", "edges")):
        from vascmesh.errors import ReadError
        from vascmesh.io.graphs import csv_pair

        with contextlib.suppress(ReadError):
            out.extend(csv_pair(path))
    if low.endswith((".vtu", ".vtk")):
        out.append(path.with_name(f"{path.stem}_boundary{path.suffix}"))
    return out


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def refuse_overwriting_inputs(inputs, outputs) -> None:
    """Refuse to run when an output would replace an input (or an input's partner file),
    or when an output folder (an OpenFOAM case) holds an input.

    Parameters
    ----------
    inputs, outputs : paths (None entries are skipped).

    Raises
    ------
    WriteError : naming the output and the input it would destroy.
    """
    from vascmesh.errors import WriteError

    sources = [p for path in inputs if path is not None for p in _related(Path(path)) if p.exists()]
    for output in outputs:
        if output is None:
            continue
        for target in _related(Path(output)):
            for source in sources:
                if _same_file(source, target):
                    raise WriteError(f"{output}: refusing to overwrite the input {source}; choose another output "
                                     "name")
                if target.is_dir() and os.path.realpath(target) in Path(os.path.realpath(source)).parents:
                    raise WriteError(f"{output}: refusing to replace the folder holding the input {source}")


def read_model_options(path: Path | None) -> dict:
    """Per-vessel smoothing overrides from a small options file (``--model-options``).

    The file (``.toml``, ``.yaml`` / ``.yml`` or ``.json``) holds
    ``vessels = {ID = {lambda_s = .., lambda_r = ..}}``; returns ``{vessel id: (lambda_s,
    lambda_r)}`` (None where a weight is not given).

    Raises
    ------
    ReadError : unreadable file, unknown suffix, or a value that is not a number >= 0.
    """
    from vascmesh.errors import ReadError

    if path is None:
        return {}
    from vascmesh.io._files import read_text

    path = Path(path)
    text = read_text(path, ReadError)  # a regular file of bounded size (a FIFO would block)
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            import tomllib

            data = tomllib.loads(text)
        elif suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        elif suffix == ".json":
            data = json.loads(text)
        else:
            raise ReadError(path, f"unknown suffix {suffix!r} (use .toml, .yaml or .json)")
    except ReadError:
        raise
    except Exception as exc:  # the parsers' own error types differ; each names the place
        raise ReadError(path, f"not valid {suffix[1:].upper()}: {exc}") from None
    vessels = (data or {}).get("vessels", {}) if isinstance(data, dict) else None
    if not isinstance(vessels, dict):
        raise ReadError(path, "expected a 'vessels' table: {ID: {lambda_s: .., lambda_r: ..}}")
    out = {}
    for key, value in vessels.items():
        if not isinstance(value, dict) or not str(key).lstrip("-").isdigit():
            raise ReadError(path, f"vessel {key!r}: expected an integer id and a table of lambda_s / lambda_r")
        pair = []
        for name in ("lambda_s", "lambda_r"):
            v = value.get(name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ReadError(path, f"vessel {key}: {name} must be a number >= 0, got {v!r}")
            pair.append(None if v is None else float(v))
        out[int(key)] = tuple(pair)
    return out
