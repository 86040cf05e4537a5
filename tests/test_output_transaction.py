"""Outputs (issue 14): umask modes, temporaries that never look like outputs and are cleaned up,
WriteError instead of OSError, and every command's outputs committed together."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vascmesh
from vascmesh.errors import WriteError
from vascmesh.io import _atomic
from vascmesh.io._atomic import atomic_dir, atomic_open, atomic_path, output_transaction, recover

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ideal_bifurcation.txt"


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if ".vascmesh-" in p.name)


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_files_and_folders_get_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        with atomic_open(tmp_path / "a.txt") as handle:
            handle.write("x")
        with atomic_dir(tmp_path / "case") as folder:
            (folder / "f").write_text("y")
        vascmesh.write(vascmesh.read(EXAMPLE), tmp_path / "n.vtp")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == mode
    assert (tmp_path / "n.vtp").stat().st_mode & 0o777 == mode
    assert (tmp_path / "case").stat().st_mode & 0o777 == mode | 0o111 & ~umask


def test_a_temporary_never_ends_in_the_target_suffix(tmp_path):
    with atomic_path(tmp_path / "mesh.vtu") as temp:
        temp.write_bytes(b"half")
        assert temp.name == "mesh.vtu"  # libraries that dispatch on the suffix still see .vtu
        assert list(tmp_path.glob("*.vtu")) == []  # but nothing in the folder looks like an output
        assert _atomic.is_temporary(temp.parent)
    assert (tmp_path / "mesh.vtu").read_bytes() == b"half" and _temporaries(tmp_path) == []


def test_failure_leaves_nothing_and_oserror_becomes_write_error(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_open(tmp_path / "a.swc") as handle:
            handle.write("partial")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(WriteError, match=r"b\.swc: cannot write \(No space left on device\)"):
        with atomic_open(tmp_path / "b.swc") as handle:
            raise OSError(28, "No space left on device")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(WriteError, match="does not exist"):
        with atomic_open(tmp_path / "no" / "c.swc"):
            pass
    (tmp_path / "file").write_text("x")
    with pytest.raises(WriteError, match="is not a folder"):
        vascmesh.write(vascmesh.read(EXAMPLE), tmp_path / "file" / "c.swc")


def test_read_only_folder_is_a_write_error_naming_the_file(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(_atomic.os, "mkdir", refuse)
    with pytest.raises(WriteError, match=r"c\.swc: cannot create a temporary folder beside it \(Permission denied\)"):
        vascmesh.write(vascmesh.read(EXAMPLE), tmp_path / "c.swc")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_for_real(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(WriteError, match="c.swc"):
            vascmesh.write(vascmesh.read(EXAMPLE), folder / "c.swc")
    finally:
        folder.chmod(0o755)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    host = _atomic._host()
    dead = _dead_pid()
    stale = tmp_path / f".mesh.vtu.vascmesh-{host}-{dead}-abcd1234.tmp"
    stale.mkdir()
    (stale / "mesh.vtu").write_bytes(b"x" * 1000)
    live = tmp_path / f".other.vtu.vascmesh-{host}-{os.getpid()}-abcd1234.tmp"
    live.mkdir()
    elsewhere = tmp_path / f".x.vtu.vascmesh-00000000-{dead}-abcd1234.tmp"  # another host's: not ours to judge
    elsewhere.mkdir()
    recover(tmp_path)
    assert not stale.exists() and live.exists() and elsewhere.exists()


def test_an_interrupted_commit_is_completed_by_the_next_process(tmp_path):
    """A journal left by a process killed between its renames: recover() finishes them."""
    host, dead = _atomic._host(), _dead_pid()
    (tmp_path / "out.vtu").write_text("old volume")
    (tmp_path / "out_boundary.vtu").write_text("new boundary")  # already renamed before the kill
    holder = tmp_path / f".out.vtu.vascmesh-{host}-{dead}-00000001.tmp"
    holder.mkdir()
    (holder / "out.vtu").write_text("new volume")
    gone = tmp_path / f".out_boundary.vtu.vascmesh-{host}-{dead}-00000002.tmp"
    case = tmp_path / f".CASE.vascmesh-{host}-{dead}-00000003.tmp"
    case.mkdir()
    (case / "controlDict").write_text("new case")
    journal = tmp_path / f".vascmesh-{host}-{dead}-00000004.commit"
    journal.write_text(json.dumps({"steps": [[str(gone / "out_boundary.vtu"), str(tmp_path / "out_boundary.vtu"),
                                              "file", str(gone)],
                                             [str(holder / "out.vtu"), str(tmp_path / "out.vtu"), "file", str(holder)],
                                             [str(case), str(tmp_path / "CASE"), "dir", None]],
                                   "journals": [str(journal)]}))
    done = recover(tmp_path)
    assert sorted(p.name for p in done) == ["CASE", "out.vtu"]
    assert (tmp_path / "out.vtu").read_text() == "new volume"
    assert (tmp_path / "CASE" / "controlDict").read_text() == "new case"
    assert _temporaries(tmp_path) == []


def test_transaction_commits_together_or_not_at_all(tmp_path):
    (tmp_path / "a.txt").write_text("old a")
    with output_transaction():
        with atomic_open(tmp_path / "a.txt") as handle:
            handle.write("new a")
        with atomic_dir(tmp_path / "case") as folder:
            with atomic_open(folder / "inside.txt") as handle:  # inside a staged folder: written at once
                handle.write("in")
        with output_transaction():  # nested blocks join the outer one
            with atomic_open(tmp_path / "b.txt") as handle:
                handle.write("b")
        assert (tmp_path / "a.txt").read_text() == "old a" and not (tmp_path / "b.txt").exists()
    assert (tmp_path / "a.txt").read_text() == "new a" and (tmp_path / "b.txt").read_text() == "b"
    assert (tmp_path / "case" / "inside.txt").read_text() == "in"
    with pytest.raises(ValueError):
        with output_transaction():
            with atomic_open(tmp_path / "a.txt") as handle:
                handle.write("newer a")
            raise ValueError("the last step failed")
    assert (tmp_path / "a.txt").read_text() == "new a"
    for code, committed in ((0, True), (None, True), (1, False)):
        with pytest.raises(SystemExit):
            with output_transaction():
                with atomic_open(tmp_path / f"exit{code}.txt") as handle:
                    handle.write("x")
                raise SystemExit(code)
        assert (tmp_path / f"exit{code}.txt").exists() == committed
    assert _temporaries(tmp_path) == []


def test_a_folder_output_replaces_the_old_one_whole(tmp_path):
    old = tmp_path / "case"
    old.mkdir()
    (old / "stale.txt").write_text("from the last run")
    with atomic_dir(old) as folder:
        (folder / "new.txt").write_text("this run")
    assert sorted(p.name for p in old.iterdir()) == ["new.txt"] and _temporaries(tmp_path) == []


def test_node_edge_pair_written_together(tmp_path):
    """The second file of the pair cannot be written: the first is not left behind either."""
    from typer.testing import CliRunner

    from vascmesh.cli import app

    (tmp_path / "p_edg.txt").mkdir()  # a folder where the edge file should go
    result = CliRunner().invoke(app, ["convert", str(EXAMPLE), str(tmp_path / "p_nds.txt")])
    assert result.exit_code == 1 and isinstance(result.exception, WriteError)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p_edg.txt"]


def test_mesh_failing_at_its_last_step_writes_nothing(tmp_path):
    """The OpenFOAM writer refuses the case folder last: no VTU, boundary or STL is left behind."""
    case = tmp_path / "notacase"
    case.mkdir()
    (case / "notes.txt").write_text("mine")
    proc = subprocess.run([sys.executable, "-c", "from vascmesh.cli import main; main()", "mesh", str(EXAMPLE),
                           "-o", str(tmp_path / "out.vtu"), "--nodes", "16", "--surface", str(tmp_path / "wall.stl"),
                           "--openfoam", str(case)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1 and "not an OpenFOAM case" in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notacase"]
    assert sorted(p.name for p in case.iterdir()) == ["notes.txt"]


def test_full_disk_gives_a_write_error_for_every_writer(tmp_path):
    """RLIMIT_FSIZE makes every write past 600 bytes fail (EFBIG), like a full disk: exit 1, one line, no file."""
    script = ("import resource, signal, sys\n"
              "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (600, 600))\n"
              "from vascmesh.cli import main\nsys.argv = ['vascmesh'] + sys.argv[1:]\nmain()\n")
    runs = [["model", str(EXAMPLE), "-o", "m.vtp"], ["convert", str(EXAMPLE), "c_nds.txt"],
            ["edit", str(EXAMPLE), "e.swc", "--resample", "0.1"], ["convert", str(EXAMPLE), "c.vtk"]]
    for args in runs:
        proc = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, cwd=tmp_path,
                              timeout=300)
        assert proc.returncode == 1, (args, proc.stderr)
        assert proc.stderr.startswith("error:") and "File too large" in proc.stderr, (args, proc.stderr)
        assert list(tmp_path.iterdir()) == [], (args, list(tmp_path.iterdir()))


def test_write_png_refuses_other_suffixes(tmp_path):
    from vascmesh.image import write_png

    with pytest.raises(WriteError, match="name the file .png"):
        write_png(np.zeros((4, 4)), tmp_path / "s.jpg")
    assert list(tmp_path.iterdir()) == []


def test_a_journal_never_moves_a_file_onto_a_target_elsewhere(tmp_path):
    """A crafted journal in a shared folder naming a target outside it is dropped, the target untouched."""
    host, dead = _atomic._host(), _dead_pid()
    victim = tmp_path / "home" / "important.txt"
    victim.parent.mkdir()
    victim.write_text("mine")
    shared = tmp_path / "shared"
    shared.mkdir()
    holder = shared / f".important.txt.vascmesh-{host}-{dead}-00000001.tmp"
    holder.mkdir()
    (holder / "important.txt").write_text("planted")
    journal = shared / f".vascmesh-{host}-{dead}-00000002.commit"
    journal.write_text(json.dumps({"steps": [[str(holder / "important.txt"), str(victim), "file", str(holder)]],
                                   "journals": [str(journal)]}))
    assert recover(shared) == []
    assert victim.read_text() == "mine" and not journal.exists() and not holder.exists()
