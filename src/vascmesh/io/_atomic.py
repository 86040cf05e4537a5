"""Atomic outputs: every file is written to a temporary beside its target and renamed.

- **One file.** :func:`atomic_path` / :func:`atomic_open` write to a temporary and
  rename it onto the target only when the writer finished without error, so a
  failure (an exception, a full disk, a killed process) never leaves a half file at
  the target.  Write failures (read-only folder, full disk) raise
  :class:`~vascmesh.errors.WriteError` naming the target, never a bare ``OSError``.
- **Modes.** Temporaries are created with mode 0666 (0777 for folders) minus the
  user's umask, as ``open()`` would: outputs are 0644 under the usual umask 022
  (``tempfile.mkstemp`` would make them 0600, unreadable by collaborators and
  containers).
- **Names.** A temporary is a hidden folder ``.NAME.vascmesh-HOST-PID-TOKEN.tmp``
  holding the file under its real name (so libraries that dispatch on the suffix
  still see it), never a file ending in the target's suffix: ``*.vtu`` globs do not
  pick up half-written meshes.  HOST is a hash of the host name, PID the writing
  process.
- **Stale temporaries.** The first time a process writes into a folder it removes
  the temporaries that processes of this host which no longer run left there (a
  ``kill -9``, a power cut), after completing their interrupted commits (below).
- **Transactions.** Inside ``with output_transaction():`` (every CLI command runs in
  one) a finished file is *staged*, not renamed; folders (an OpenFOAM case) are
  staged as a whole with :func:`atomic_dir`.  When the block exits without error,
  a commit journal ``.vascmesh-HOST-PID-TOKEN.commit`` listing the renames is
  written (atomically) into every target folder, the renames are made and the
  journals removed; when it exits with an error every staged temporary is removed
  and no target is touched.  A process killed between the first and the last rename
  leaves its journal: the next vascmesh process writing into that folder completes
  the renames (or call :func:`recover`), so a command's outputs are always all old or
  all new.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import hashlib
import json
import os
import re
import secrets
import shutil
import socket
from pathlib import Path

from vascmesh.errors import WriteError

_MARK = ".vascmesh-"
_TEMP = re.compile(r"^\..*\.vascmesh-(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[0-9a-z]+\.(?P<kind>tmp|old)$")
_JOURNAL = re.compile(r"^\.vascmesh-(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[0-9a-z]+\.commit(?P<part>\.part)?$")


def _host() -> str:
    return hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]


def _absolute(path) -> Path:
    return Path(os.path.abspath(path))


def _temp_name(target: Path, kind: str = "tmp") -> Path:
    target = _absolute(target)
    stem = target.name[:180]  # keep the whole name under 255 bytes whatever the target's length
    return target.parent / f".{stem}{_MARK}{_host()}-{os.getpid()}-{secrets.token_hex(4)}.{kind}"


def is_temporary(path) -> bool:
    """True for a name vascmesh gives its temporaries and commit journals."""
    name = Path(path).name
    return bool(_TEMP.match(name) or _JOURNAL.match(name))


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # exists, owned by another user
    return True


def _remove(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink()


def _os_error(target, exc: OSError, doing: str = "cannot write") -> WriteError:
    reason = exc.strerror or str(exc)
    return WriteError(f"{target}: {doing} ({reason})")


# ----------------------------------------------------------------------- cleaning up
_CLEANED: set[str] = set()


def recover(folder) -> list[Path]:
    """Complete the commits that dead vascmesh processes of this host left in ``folder``,
    then remove their temporaries.  Returns the targets whose commit was completed.

    Runs automatically the first time a process writes into a folder.
    """
    folder = Path(folder)
    done: list[Path] = []
    host = _host()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return done
    for entry in entries:
        match = _JOURNAL.match(entry.name)
        if match is None or match.group("host") != host or _alive(int(match.group("pid"))) or \
                not _ours(Path(entry.path)):
            continue
        if match.group("part"):  # a journal being written when its process died: nothing was renamed
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
            continue
        done.extend(_roll_forward(Path(entry.path)))
    for entry in entries:
        match = _TEMP.match(entry.name)
        if match is None or match.group("host") != host or _alive(int(match.group("pid"))) or \
                not _ours(Path(entry.path)):
            continue
        _remove(Path(entry.path))
    return done


def _ours(path: Path) -> bool:
    try:
        return os.lstat(path).st_uid == os.getuid()
    except OSError:
        return False


def _roll_forward(journal: Path) -> list[Path]:
    """Complete the renames a journal lists.  Only a journal and temporaries of this user,
    each temporary beside its target, are trusted: in a shared folder another user's
    file must never be moved onto one of ours."""
    try:
        if not _ours(journal):
            raise ValueError("another user's journal")
        record = json.loads(journal.read_text())
        steps = [_Step(Path(t), Path(d), str(k), Path(h) if h else None) for t, d, k, h in record["steps"]]
        for s in steps:
            folder = s.temp if s.kind == "dir" else s.holder
            if folder is None or not is_temporary(folder) or folder.parent != s.target.parent or \
                    (s.kind != "dir" and s.temp.parent != folder) or (folder.exists() and not _ours(folder)):
                raise ValueError("not a vascmesh journal")
        journals = [Path(p) for p in record["journals"]]
        if any(not _JOURNAL.match(p.name) for p in journals):
            raise ValueError("not a vascmesh journal")
    except (OSError, ValueError, KeyError, TypeError):
        if _ours(journal):  # unusable: drop it, touching nothing it names
            with contextlib.suppress(OSError):
                journal.unlink()
        return []
    done = []
    for step in steps:
        with contextlib.suppress(OSError):
            if step.temp.exists() or step.temp.is_symlink():
                step.apply()
                done.append(step.target)
    for step in steps:
        step.discard()
    for path in journals:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
    return done


def _clean_once(folder: Path) -> None:
    key = os.path.realpath(folder)
    if key in _CLEANED:
        return
    _CLEANED.add(key)
    recover(folder)


# --------------------------------------------------------------------- transactions
@dataclasses.dataclass
class _Step:
    """One rename of a commit: ``temp`` onto ``target`` (a file, or a folder swapped in);
    ``holder`` is the temporary folder holding a staged file, removed afterwards."""

    temp: Path
    target: Path
    kind: str
    holder: Path | None = None

    def __post_init__(self):
        self.temp, self.target = _absolute(self.temp), _absolute(self.target)
        self.holder = _absolute(self.holder) if self.holder is not None else None

    def apply(self) -> None:
        if self.kind == "dir":
            if self.target.exists() or self.target.is_symlink():
                old = _temp_name(self.target, "old")
                os.replace(self.target, old)
                os.replace(self.temp, self.target)
                _remove(old)
            else:
                os.replace(self.temp, self.target)
        else:
            os.replace(self.temp, self.target)
        self.discard()

    def discard(self) -> None:
        if self.holder is not None:
            _remove(self.holder)
        if self.kind == "dir":
            _remove(self.temp)


class Transaction:
    """The outputs staged by one command (see the module docstring)."""

    def __init__(self):
        self.steps: list[_Step] = []

    def stage(self, step: _Step) -> None:
        """Add ``step`` to the commit (replacing an earlier staging of the same target)."""
        for old in [s for s in self.steps if s.target == step.target]:
            self.steps.remove(old)  # written twice: the last version wins
            _remove(old.temp)
            old.discard()
        self.steps.append(step)

    def commit(self) -> None:
        if not self.steps:
            return
        folders = sorted({str(s.target.parent) for s in self.steps})
        token = f"{_host()}-{os.getpid()}-{secrets.token_hex(4)}"
        journals = [Path(f) / f"{_MARK}{token}.commit" for f in folders]
        record = {"steps": [[str(s.temp), str(s.target), s.kind, str(s.holder) if s.holder else None]
                            for s in self.steps], "journals": [str(j) for j in journals]}
        text = json.dumps(record)
        written = []
        try:
            for journal in journals:
                part = journal.with_name(journal.name + ".part")
                part.write_text(text)
                os.replace(part, journal)
                written.append(journal)
        except OSError as exc:
            for journal in written:
                with contextlib.suppress(OSError):
                    journal.unlink()
            with contextlib.suppress(OSError):
                part.unlink()
            self.abort()
            raise _os_error(journals[0].parent, exc, "cannot commit the outputs") from exc
        try:
            for step in self.steps:
                step.apply()
        except OSError as exc:
            raise _os_error(step.target, exc, "cannot move the finished file into place") from exc
        finally:
            # The renames either all happened or the journals stay for recover().
            if all(not (s.temp.exists() or s.temp.is_symlink()) for s in self.steps):
                for journal in journals:
                    with contextlib.suppress(OSError):
                        journal.unlink()
        self.steps = []

    def abort(self) -> None:
        for step in self.steps:
            _remove(step.temp)
            step.discard()
        self.steps = []


_CURRENT: contextvars.ContextVar[Transaction | None] = contextvars.ContextVar("vascmesh_output_transaction",
                                                                              default=None)


def _success(exc: BaseException | None) -> bool:
    if exc is None:
        return True
    if isinstance(exc, SystemExit):
        return exc.code in (None, 0)
    code = getattr(exc, "exit_code", None)  # click / typer Exit(0)
    return type(exc).__name__ == "Exit" and code == 0


@contextlib.contextmanager
def output_transaction(detached: bool = False):
    """Stage every output written inside the block; commit them together when it succeeds.

    Nested blocks join the outermost one, unless ``detached``: then the block's outputs
    are committed when it succeeds, whatever becomes of the enclosing one (the inspection
    file of a refused mesh, which a failing command leaves on purpose).  Exiting with
    ``SystemExit(0)`` (or click's ``Exit(0)``) counts as success.  Yields the
    :class:`Transaction`.
    """
    if _CURRENT.get() is not None and not detached:
        yield _CURRENT.get()
        return
    transaction = Transaction()
    token = _CURRENT.set(transaction)
    try:
        yield transaction
    except BaseException as exc:
        _CURRENT.reset(token)
        if _success(exc):
            transaction.commit()
        else:
            transaction.abort()
        raise
    else:
        _CURRENT.reset(token)
        transaction.commit()


def current_transaction() -> Transaction | None:
    """The transaction of the enclosing :func:`output_transaction` block, or None."""
    return _CURRENT.get()


# --------------------------------------------------------------------------- files
def _check_folder(path: Path) -> None:
    folder = path.parent
    if not folder.is_dir():
        if folder.exists():
            raise WriteError(f"{path}: {folder} is not a folder")
        raise WriteError(f"{path}: folder {folder} does not exist")
    if path.is_dir() and not path.is_symlink():
        raise WriteError(f"{path}: is a folder; give a file name")


def _inside_temporary(path) -> bool:
    """True when ``path`` lies in a temporary folder (a case being built, or staged): such a
    file is written at once, since its folder is renamed into place as a whole."""
    return any(_TEMP.match(parent.name) for parent in _absolute(path).parents)


def new_temp_dir(target) -> Path:
    """A new temporary folder beside ``target`` (mode 0777 minus the umask), named as a vascmesh temporary."""
    target = Path(target)
    if not target.parent.is_dir():
        raise WriteError(f"{target}: folder {target.parent} does not exist")
    _clean_once(target.parent)
    temp = _temp_name(target)
    try:
        os.mkdir(temp, 0o777)
    except OSError as exc:
        raise _os_error(target, exc, "cannot create a temporary folder beside it") from exc
    return temp


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path for ``path``; when the block succeeds, rename it onto ``path``
    (or stage it, inside an :func:`output_transaction`).

    The temporary is ``<hidden folder>/<name>`` (see the module docstring), so it has the
    target's name and suffix for libraries that dispatch on it; ``suffix`` replaces that
    suffix when given.

    Raises
    ------
    WriteError : the folder does not exist, or the file cannot be written (read-only
        folder, full disk); nothing is left at ``path`` then.
    """
    path = Path(path)
    _check_folder(path)
    holder = new_temp_dir(path)
    temp = holder / (path.name if suffix is None else Path(path.name).stem + suffix)
    try:
        yield temp
        if not (temp.exists() or temp.is_symlink()):
            # the writer wrote nothing: an empty file, as before
            os.close(os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    except OSError as exc:
        _remove(holder)
        raise _os_error(path, exc) from exc
    except BaseException:
        _remove(holder)
        raise
    transaction = _CURRENT.get()
    if transaction is not None and not _inside_temporary(path):
        transaction.stage(_Step(temp, path, "file", holder))
        return
    try:
        os.replace(temp, path)
    except OSError as exc:
        _remove(holder)
        raise _os_error(path, exc, "cannot move the finished file into place") from exc
    _remove(holder)


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", **kwargs):
    """Open a temporary file for writing; when the block succeeds it replaces ``path``
    (see :func:`atomic_path`).  The file is created 0666 minus the umask."""
    with atomic_path(path) as temp:
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
        with open(fd, mode, **kwargs) as handle:
            yield handle


def commit_dir(temp, target) -> None:
    """Put the finished folder ``temp`` (from :func:`new_temp_dir`) in place of ``target``
    (replacing an older folder there), or stage it inside an :func:`output_transaction`.

    Raises
    ------
    WriteError : the rename failed (the temporary is removed).
    """
    step = _Step(Path(temp), Path(target), "dir")
    transaction = _CURRENT.get()
    if transaction is not None and not _inside_temporary(target):
        transaction.stage(step)
        return
    try:
        step.apply()
    except OSError as exc:
        _remove(Path(temp))
        raise _os_error(target, exc, "cannot move the finished folder into place") from exc


@contextlib.contextmanager
def atomic_dir(target):
    """Yield a temporary folder for ``target``; when the block succeeds it replaces
    ``target`` (see :func:`commit_dir`), else it is removed.

    Raises
    ------
    WriteError : the folder cannot be created or written.
    """
    temp = new_temp_dir(target)
    try:
        yield temp
    except OSError as exc:
        _remove(temp)
        raise _os_error(target, exc) from exc
    except BaseException:
        _remove(temp)
        raise
    commit_dir(temp, target)


__all__ = ["atomic_path", "atomic_open", "atomic_dir", "new_temp_dir", "commit_dir", "output_transaction",
           "current_transaction", "recover", "is_temporary", "Transaction"]
