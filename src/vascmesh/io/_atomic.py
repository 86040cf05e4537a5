"""Atomic file writing: write to a temporary file beside the target, then rename.

A failure (an exception, a full disk, a killed process) never leaves a half-written
file at the target path.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from vascmesh.errors import WriteError


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path in the target's folder; on success rename it onto ``path``.

    ``suffix`` (default: the target's) lets libraries that dispatch on the suffix
    (VTK, meshio) write the right format to the temporary file.
    """
    path = Path(path)
    if not path.parent.exists():
        raise WriteError(f"{path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix,
                               dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", **kwargs):
    """Open a temporary file for writing; on success rename it onto ``path``."""
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as handle:
        yield handle
