"""The exceptions and warnings of vascmesh.

Every reader raises a :class:`VascmeshError` subclass whose message names the
file, the line or element, and what is wrong, so a user can fix the input.
"""

from __future__ import annotations

from pathlib import Path


class VascmeshError(Exception):
    """Base class of every error vascmesh raises on purpose."""


class ReadError(VascmeshError):
    """A file could not be read: it is missing, malformed or inconsistent.

    Parameters
    ----------
    path : path of the file.
    message : what is wrong.
    line : 1-based line number, when the format is line oriented.
    element : the element (point id, cell, array name) at fault, otherwise.
    """

    def __init__(self, path, message: str, line: int | None = None, element: str | None = None):
        self.path = Path(path) if path is not None else None
        self.line = line
        self.element = element
        self.reason = message
        where = str(self.path) if self.path is not None else "<input>"
        if line is not None:
            where += f", line {line}"
        if element is not None:
            where += f", {element}"
        super().__init__(f"{where}: {message}")


class WriteError(VascmeshError):
    """A file could not be written (unsupported format, invalid content, I/O failure)."""


class FormatError(VascmeshError):
    """The file suffix names no format vascmesh knows."""


class TopologyError(VascmeshError):
    """The network's graph does not allow the requested operation (e.g. a loop where a tree is needed)."""


class EditError(VascmeshError):
    """An edit was given an unknown node or branch, or would produce an invalid network."""


class ModelError(VascmeshError):
    """The network could not be modelled (too few points, unsupported junction)."""


class MeshError(VascmeshError):
    """Meshing failed, or produced cells that are invalid and could not be repaired."""

    def __init__(self, message: str, regions=None):
        self.regions = list(regions or [])
        super().__init__(message)


class ImageError(VascmeshError):
    """An image could not be read or sliced."""


class ExtractionError(VascmeshError):
    """Centerline extraction failed on the given surface."""
