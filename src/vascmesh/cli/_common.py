"""Helpers shared by the CLI commands: JSON output and comma-separated vectors."""

from __future__ import annotations

import json
import sys

import typer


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
    if count is not None and len(values) != count:
        raise typer.BadParameter(f"{name}: expected {count} comma-separated numbers, got {text!r}")
    return values
