"""The GUI's sandbox: every file the browser names is read from or written to one working folder.

The server runs with the user's rights and listens on a socket; a browser page (or
anything that reaches the port) must not be able to read ``/etc/passwd`` or write
``~/.bashrc`` through an import or export field.  Names coming from the page are
therefore plain relative names resolved inside the working folder chosen at start
(``vascmesh gui --workdir``): absolute paths, ``..`` components, drive letters, NUL
bytes and symbolic links leading out are refused with a
:class:`~vascmesh.errors.VascmeshError` before any file is opened.
"""

from __future__ import annotations

import os
import re
from pathlib import Path, PurePosixPath

from vascmesh.errors import VascmeshError

#: the folder (inside the working folder) holding the autosaved session
SESSION_FOLDER = ".vascmesh"
#: largest upload accepted from the browser, bytes
MAX_UPLOAD_BYTES = 512 * 1024 * 1024

_NAME = re.compile(r"^[\w .()+,=@%#~-]+$")


class WorkdirError(VascmeshError):
    """A file name from the browser that would leave the working folder, or a bad upload."""


class Workdir:
    """A working folder and the only paths the GUI may touch.

    Parameters
    ----------
    root : the folder (created if missing).

    Examples
    --------
    >>> wd = Workdir(tmp_path)                      # doctest: +SKIP
    >>> wd.resolve("cases/mesh.vtu")                # doctest: +SKIP
    PosixPath('/.../cases/mesh.vtu')
    >>> wd.resolve("../x")                          # doctest: +SKIP
    Traceback (most recent call last):
    WorkdirError: '../x' leaves the working folder
    """

    def __init__(self, root):
        root = Path(root).expanduser()
        root.mkdir(parents=True, exist_ok=True)
        self.root = root.resolve()

    def __repr__(self) -> str:
        return f"Workdir({str(self.root)!r})"

    def resolve(self, name: str, must_exist: bool = False) -> Path:
        """The absolute path of a relative ``name`` inside the working folder.

        Parameters
        ----------
        name : a relative name with ``/`` separators (sub-folders allowed).
        must_exist : raise when the file does not exist.

        Raises
        ------
        WorkdirError : empty, absolute, with ``..`` or odd characters, or resolving
            (through symbolic links) outside the working folder; missing when
            ``must_exist``.
        """
        if not isinstance(name, str) or not name.strip():
            raise WorkdirError("no file name given")
        if "\x00" in name or "\\" in name or ":" in name:
            raise WorkdirError(f"{name!r}: file names may not hold '\\', ':' or NUL")
        pure = PurePosixPath(name.strip())
        if pure.is_absolute():
            raise WorkdirError(f"{name!r}: give a name inside the working folder, not an absolute path")
        parts = pure.parts
        if any(part in ("..", ".") for part in parts):
            raise WorkdirError(f"{name!r} leaves the working folder")
        if not all(_NAME.match(part) for part in parts):
            raise WorkdirError(f"{name!r}: use letters, digits, spaces and . _ - ( ) + , = @ % # ~ only")
        path = self.root.joinpath(*parts)
        real = Path(os.path.realpath(path))
        if real != self.root and self.root not in real.parents:
            raise WorkdirError(f"{name!r} leads outside the working folder")
        if must_exist and not path.exists():
            raise WorkdirError(f"{name!r} does not exist in the working folder")
        return path

    def relative(self, path) -> str:
        """The name of an absolute ``path`` inside the folder (``/`` separators).

        Raises
        ------
        WorkdirError : the path is not inside the folder.
        """
        real = Path(os.path.realpath(path))
        if real != self.root and self.root not in real.parents:
            raise WorkdirError(f"{path} is not inside the working folder")
        return real.relative_to(self.root).as_posix()

    def files(self, suffixes=None, limit: int = 2000) -> list[str]:
        """Names of the files in the folder (recursive, hidden folders skipped), sorted.

        Parameters
        ----------
        suffixes : keep only names ending with one of these (lower case, with the dot;
            ``.nii.gz`` works), or None for all.
        limit : at most this many names.
        """
        out = []
        for dirpath, dirnames, filenames in os.walk(self.root, followlinks=False):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            for filename in sorted(filenames):
                if filename.startswith("."):
                    continue
                lower = filename.lower()
                if suffixes is not None and not any(lower.endswith(s) for s in suffixes):
                    continue
                out.append(Path(dirpath, filename).relative_to(self.root).as_posix())
                if len(out) >= limit:
                    return out
        return out

    def save_upload(self, name: str, content: bytes) -> Path:
        """Write bytes received from the browser's file picker to ``name`` (its base name only).

        Raises
        ------
        WorkdirError : a bad name, or more than :data:`MAX_UPLOAD_BYTES`.
        """
        base = PurePosixPath(str(name).replace("\\", "/")).name
        if len(content) > MAX_UPLOAD_BYTES:
            raise WorkdirError(f"{base}: uploads are limited to {MAX_UPLOAD_BYTES // 2**20} MiB")
        path = self.resolve(base)
        tmp = path.with_name(f".{path.name}.part")
        tmp.write_bytes(content)
        os.replace(tmp, path)
        return path

    @property
    def session_folder(self) -> Path:
        """Where the autosaved session lives (created on demand)."""
        folder = self.root / SESSION_FOLDER
        folder.mkdir(exist_ok=True)
        return folder


__all__ = ["Workdir", "WorkdirError", "SESSION_FOLDER", "MAX_UPLOAD_BYTES"]
