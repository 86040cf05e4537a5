"""Benchmark: the whole pipeline stage by stage, the CLI end to end, BLAS threads (issues 11, 15).

Run by hand (one case per process for honest peak memory):

    .venv/bin/python benchmarks/bench_pipeline.py ica|brava [--workers N] [--cli] [--blas]

- default: ``vascmesh.pipeline`` in this process at the defaults (48 nodes, density 0.25),
  a table of CPU seconds (this process and its finished worker processes) and wall
  seconds per stage: read + condition, fit, corrections (the furcation blocks and the
  correction ladder), vessel sweeps, assembly, quality report, VTU write; then the
  peak RSS of this process and of its largest worker.
- ``--cli``: ``vascmesh mesh FILE -o mesh.vtu --workers N`` as a child process, its CPU
  (user + system), wall and peak RSS from ``wait4`` (what the issue's targets are about:
  BraVa P1 <= 15 s CPU, <= 2 GB, wall <= 10 s with 2 workers; ICA <= 1 s CPU).
- ``--blas``: the ICA fit with one BLAS thread and with OpenBLAS's default pool (CPU and
  wall): on a loaded machine the default pool costs several times the CPU (issue 11).

Measured (this 2-core machine shared with other sessions, load average 4-7, so wall
times are not a machine's own; CPU seconds are):

- BraVa P1 CLI end to end, 20.6 M hexahedra: 74.8 s CPU, 2.30 GB, 157 s wall before
  issue 15's work; 62.1 s CPU, 2.27 GB with ``--workers 1`` and 64.6 s CPU, 2.31 GB with
  ``--workers 2`` after it (64.3 s for the same model code without the kernel speed-ups;
  the second core was never free, so the wall stayed at 128-135 s).
- ICA CLI end to end: 4.4 s CPU before (default BLAS pool), 2.6-2.9 s after (of which
  ~1.1 s importing the command line).
- ICA fit: 0.09 s CPU with one BLAS thread, 0.99 s with OpenBLAS's default pool of 2.
- After the faster checkMesh measures of the blocks (issue 11's stop 21), the other core
  free: BraVa P1 CLI 67.0 s CPU with ``--workers 1``; 68.6 s CPU, 48.2 s wall, 2.31 GB with
  ``--workers 2``; the ICA CLI 2.06 s CPU, 1.85 s wall.
- checkMesh's measures on (x, y, z) arrays (stop 24), ``--workers 1``, the other core busy:
  BraVa P1 stage table 61.8 -> 44.6 s CPU in all (corrections 47.5 -> 30.9 s, of which the
  kept blocks 21.6 -> 16.1 s), 2.26 GB, 15 -> 12 corrections (the freed wall lifts three
  blocks the ladder corrected before).  CLI end to end, the machine idle: BraVa P1 54.5 s
  CPU with ``--workers 1``; 48.3 s CPU, 35.0 s wall, 2.28 GB with ``--workers 2``; the ICA
  1.61-1.75 s CPU, 1.44-1.58 s wall.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "centerlines" / "vascularmd"
CASES = {"ica": DATA / "example_centerline_ICA.swc", "brava": DATA / "P1_whole_brain_BraVa.swc"}


def _clocks():
    from vascmesh.parallel import cpu_seconds

    return cpu_seconds(), time.perf_counter()


def stages(path: Path, workers) -> None:
    from vascmesh import pipeline
    from vascmesh.export import write_mesh

    rows = []
    c0, w0 = _clocks()
    network = pipeline.load(path)
    c1, w1 = _clocks()
    rows.append(("read + condition", c1 - c0, w1 - w0))
    model = pipeline.fit(network)
    c2, w2 = _clocks()
    rows.append(("fit", c2 - c1, w2 - w1))
    result = pipeline.mesh(model, keep_parts=False, workers=workers)
    c3, w3 = _clocks()
    s = result.seconds
    rows.append(("corrections (blocks + ladder)", s["corrections"], float("nan")))
    rows.append(("  the kept blocks' own CPU*", s.get("mesh: furcation blocks", 0.0), float("nan")))
    rows.append(("vessel sweeps*", s.get("mesh: vessel sweeps", 0.0), float("nan")))
    rows.append(("assembly", s.get("mesh: assembly", 0.0), float("nan")))
    rows.append(("mesh stage total (pipeline.mesh)", c3 - c2, w3 - w2))
    with tempfile.TemporaryDirectory() as tmp:
        write_mesh(result.mesh, Path(tmp) / "mesh.vtu", scaled_jacobian=result.quality.scaled_jacobian,
                   allow_invalid=True)
        c4, w4 = _clocks()
    rows.append(("write VTU + boundary", c4 - c3, w4 - w3))
    rows.append(("total", c4 - c0, w4 - w0))
    q = result.quality
    print(f"{path.name}: {result.mesh.n_cells} hexahedra, scaled Jacobian min {q.min:.4f} mean {q.mean:.4f}, "
          f"{q.n_nonpositive} <= 0, {len(result.corrections)} corrections, workers={workers}")
    print(f"  {'stage':36s} {'CPU s':>8s} {'wall s':>8s}")
    for name, cpu, wall in rows:
        print(f"  {name:36s} {cpu:8.2f} {wall:8.2f}")
    print("  (* sums of the parts' own CPU seconds, inside the stage above them)")
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"  peak RSS: this process {own:.0f} MB, largest worker {children:.0f} MB")


def cli(path: Path, workers) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        command = [str(ROOT / ".venv" / "bin" / "vascmesh"), "mesh", str(path), "-o", f"{tmp}/mesh.vtu", "--json"]
        if workers is not None:
            command += ["--workers", str(workers)]
        start = time.perf_counter()
        child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        out = child.stdout.read()
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
    record = json.loads(out) if status == 0 else {}
    # ru_maxrss of wait4: the largest of the command and its (worker) children, KiB
    print(f"CLI {path.name} --workers {workers}: exit {status >> 8}, CPU {usage.ru_utime + usage.ru_stime:.2f} s "
          f"(user {usage.ru_utime:.2f}, sys {usage.ru_stime:.2f}), wall {wall:.2f} s, peak RSS "
          f"{usage.ru_maxrss / 1024:.0f} MB (largest process), command's own peak "
          f"{record.get('peak_memory_mb', float('nan')):.0f} MB, {record.get('hexahedra')} hexahedra")


def blas(path: Path) -> None:
    from threadpoolctl import threadpool_info, threadpool_limits

    from vascmesh import model as vmodel
    from vascmesh import pipeline

    network = pipeline.load(path)
    default = [p["num_threads"] for p in threadpool_info()]
    for label, limit in (("1 BLAS thread", 1), (f"default pool {default}", None)):
        best = None
        for _ in range(3):
            with threadpool_limits(limits=limit):
                c0, w0 = time.process_time(), time.perf_counter()
                vmodel.fit(network)
                c1, w1 = time.process_time(), time.perf_counter()
            best = (c1 - c0, w1 - w0) if best is None or c1 - c0 < best[0] else best
        print(f"fit {path.name} with {label}: CPU {best[0]:.3f} s, wall {best[1]:.3f} s (best of 3)")


if __name__ == "__main__":
    args = sys.argv[1:]
    which = args[0] if args and not args[0].startswith("-") else "ica"
    workers = int(args[args.index("--workers") + 1]) if "--workers" in args else None
    path = CASES[which]
    if not path.exists():
        sys.exit(f"{path} not found (../shared/data)")
    if "--blas" in args:
        blas(CASES["ica"])
    elif "--cli" in args:
        cli(path, workers)
    else:
        stages(path, workers)
