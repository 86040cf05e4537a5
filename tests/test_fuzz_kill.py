"""kill -9 of ``vascmesh mesh ... -o out.vtu --openfoam CASE`` at random moments (issue 14): the folder
holds no outputs, or the complete outputs of one run (volume, boundary and case from the same
mesh), never a mix or a half file; temporaries of killed runs are removed by the next run."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vascmesh.io._atomic import recover

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ideal_bifurcation.txt"
OUTPUTS = ("out.vtu", "out_boundary.vtu", "CASE")


def _command(folder: Path, nodes: int) -> list[str]:
    return [sys.executable, "-c", "from vascmesh.cli import main; main()", "mesh", str(EXAMPLE), "-o",
            str(folder / "out.vtu"), "--nodes", str(nodes), "--openfoam", str(folder / "CASE")]


def _cells(path: Path) -> int:
    import meshio

    mesh = meshio.read(path)
    return sum(len(block.data) for block in mesh.cells)


def _state(folder: Path) -> str:
    """``"none"``, or ``"complete N"`` with N hexahedra; fails on a partial or mixed set."""
    present = [name for name in OUTPUTS if (folder / name).exists()]
    if not present:
        return "none"
    assert present == list(OUTPUTS), f"outputs of an interrupted run: only {present}"
    hexes = _cells(folder / "out.vtu")
    quads = _cells(folder / "out_boundary.vtu")
    poly = folder / "CASE" / "constant" / "polyMesh"
    owner = (poly / "owner").read_text()
    n_cells = int(owner.split("nCells:")[1].split()[0])
    boundary = (poly / "boundary").read_text()
    n_boundary = sum(int(line.split()[1].rstrip(";")) for line in boundary.splitlines() if "nFaces" in line)
    for name in ("points", "faces", "owner", "neighbour", "boundary"):
        assert (poly / name).read_bytes().rstrip().endswith(b")") or name == "boundary"
    for name in ("system/controlDict", "system/fvSchemes", "system/fvSolution", "0/U", "0/p"):
        assert (folder / "CASE" / name).stat().st_size > 0
    assert n_cells == hexes and n_boundary == quads, f"mixed runs: {hexes} hexes, case {n_cells}, {quads} / {n_boundary}"
    return f"complete {hexes}"


def _wait_for_writing(proc, folder: Path, limit: float) -> float | None:
    """Seconds until the first temporary appears in ``folder`` (the write phase), None if the run ended first."""
    start = time.monotonic()
    while time.monotonic() - start < limit:
        if any(".vascmesh-" in p.name for p in folder.iterdir()):
            return time.monotonic() - start
        if proc.poll() is not None:
            return None
        time.sleep(0.002)
    return None


@pytest.mark.slow
def test_kill_9_leaves_no_output_or_complete_outputs(tmp_path):
    rng = random.Random(14)
    # One complete run (in another folder) measures the run and its write phase.
    probe = tmp_path / "probe"
    probe.mkdir()
    start = time.monotonic()
    proc = subprocess.Popen(_command(probe, 16), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    writing_at = _wait_for_writing(proc, probe, 300) or 0.0
    proc.wait(timeout=300)
    total = time.monotonic() - start
    assert proc.returncode == 0 and _state(probe).startswith("complete")
    write_phase = max(total - writing_at, 0.05)

    folder = tmp_path / "run"
    folder.mkdir()
    states, recovered, during_write = [], 0, 0
    for k in range(22):
        nodes = (16, 24)[k % 2]  # consecutive runs make different meshes: a mix would show
        proc = subprocess.Popen(_command(folder, nodes), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if k % 2 == 0:
            time.sleep(rng.uniform(0.2, 1.0) * total)
        else:  # aim at the write phase and the commit
            if _wait_for_writing(proc, folder, 300) is not None:
                time.sleep(rng.uniform(0.0, 1.2) * write_phase)
                during_write += 1
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        if any(p.name.endswith(".commit") for p in folder.iterdir()):
            recover(folder)  # what the next vascmesh process writing here does first
            recovered += 1
        states.append(_state(folder))
    assert during_write >= 5
    assert all(s == "none" or s.startswith("complete") for s in states)
    # A run to completion removes what the killed runs left, and its outputs are complete.
    done = subprocess.run(_command(folder, 16), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert _state(folder).startswith("complete")
    assert [p.name for p in folder.iterdir() if ".vascmesh-" in p.name] == []
    print(f"{len(states)} kills ({during_write} in the write phase, {recovered} interrupted commits completed): "
          f"{sorted(set(states))}")
