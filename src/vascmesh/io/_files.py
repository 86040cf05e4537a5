"""Opening input files safely: regular files only, bounded sizes, data files kept inside a folder.

Every reader opens its input through :func:`read_bytes` (or :func:`read_text`):

- the file is opened with ``O_NONBLOCK`` and checked with ``fstat`` on the open
  descriptor, so a FIFO, a socket or a device (``/dev/zero``) is refused at once
  instead of blocking forever or streaming without end;
- its size is checked against :mod:`vascmesh.limits` before it is read;
- a data file named inside a header (MetaImage ``ElementDataFile``, NRRD
  ``data file``) goes through :func:`resolve_inside`: no absolute path, no ``..``,
  and after following symlinks it must still lie in the header's own folder, so a
  header handed to a server can never make vascmesh read ``/etc/passwd``.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from vascmesh import limits

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def not_regular(mode: int) -> str | None:
    """What a non-regular file is (``"a FIFO (named pipe)"``, ...) or None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def check_regular(path, error) -> os.stat_result:
    """``os.stat`` of ``path``; ``error(path, message)`` is raised unless it is an existing regular file."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(path, "file does not exist") from None
    except (OSError, ValueError) as exc:
        raise error(path, f"cannot open: {getattr(exc, 'strerror', None) or exc}") from None
    kind = not_regular(info.st_mode)
    if kind is not None:
        raise error(path, f"is {kind}, not a regular file")
    return info


def read_bytes(path, error, text: bool = False, limit: str | None = None) -> bytes:
    """The whole content of the regular file ``path``.

    Parameters
    ----------
    path : the file.
    error : ``error(path, message)`` builds the exception to raise (e.g. ReadError).
    text : the file is parsed as text (bounded by ``max_text_bytes``, else ``max_file_bytes``).
    limit : name of the limit bounding the size, overriding ``text``.

    Raises
    ------
    the ``error`` type : missing file, not a regular file, larger than the limit, I/O error.
    """
    name = limit or ("max_text_bytes" if text else "max_file_bytes")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise error(path, "file does not exist") from None
    except IsADirectoryError:
        raise error(path, "is a folder, not a file") from None
    except (OSError, ValueError) as exc:
        raise error(path, f"cannot open: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        info = os.fstat(fd)
        kind = not_regular(info.st_mode)
        if kind is not None:
            raise error(path, f"is {kind}, not a regular file")
        message = limits.exceeds(name, info.st_size)
        if message is not None:
            raise error(path, f"file of {info.st_size:,} bytes: {message}")
        # A regular file never blocks; clear O_NONBLOCK anyway so reads behave as usual.
        with open(fd, "rb", closefd=False) as handle:
            data = handle.read(info.st_size + 1)
    except OSError as exc:
        raise error(path, f"cannot read: {exc.strerror or exc}") from None
    except MemoryError:
        raise error(path, f"not enough memory to read {info.st_size:,} bytes") from None
    finally:
        os.close(fd)
    if len(data) > info.st_size:
        raise error(path, "the file grew while it was read")
    return data


def read_text(path, error) -> str:
    """The text of ``path`` (UTF-8, undecodable bytes replaced), read as :func:`read_bytes`."""
    return read_bytes(path, error, text=True).decode("utf-8", errors="replace")


def resolve_inside(folder, name: str, error, where: str) -> Path:
    """The path of data file ``name`` named by a header in ``folder``, checked to stay inside it.

    Parameters
    ----------
    folder : the header's folder.
    name : the file name as written in the header.
    error : ``error(message)`` builds the exception to raise.
    where : the header and line, for the message (``"a.mhd, line 9"``).

    Raises
    ------
    the ``error`` type : an absolute name, a ``..`` component, a control character, or a
        name that resolves (through symlinks) outside ``folder``.
    """
    if not name or any(ord(c) < 32 for c in name):
        raise error(f"{where}: data file name {name!r} is empty or holds control characters")
    relative = Path(name)
    if relative.is_absolute() or name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
        raise error(f"{where}: data file {name!r} is an absolute path; a header may only name files in its "
                    "own folder")
    if ".." in relative.parts or ".." in name.replace("\\", "/").split("/"):
        raise error(f"{where}: data file {name!r} leaves the header's folder ('..'); a header may only name "
                    "files in its own folder")
    base = os.path.realpath(folder)
    real = os.path.realpath(os.path.join(folder, name))
    try:
        inside = os.path.commonpath([base, real]) == base
    except ValueError:
        inside = False
    if not inside:
        raise error(f"{where}: data file {name!r} resolves to {real}, outside the header's folder {base} "
                    "(a symlink out of the folder is refused)")
    return Path(real)
