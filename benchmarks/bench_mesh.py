"""Benchmark: model + mesh (+ VTU write) CPU seconds and peak RSS on ICA and BraVa P1.

Run by hand: ``.venv/bin/python benchmarks/bench_mesh.py [ica|brava|all]``.
Targets (issue 4): BraVa P1 model + mesh + VTU write < 40 s CPU and < 4 GB peak RSS;
ICA < 1 s. Prints where the time goes (furcation blocks, vessel frames, assembly).
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "centerlines" / "vascularmd"


def run(name: str, path: Path, write: bool) -> None:
    import vascmesh.io as vio
    from vascmesh import model as vmodel
    from vascmesh.mesh import build

    stages = {}
    t = time.process_time()
    net = vio.read(path)
    stages["read"] = time.process_time() - t
    t = time.process_time()
    model = vmodel.fit(net)
    stages["model"] = time.process_time() - t
    t = time.process_time()
    timings = {}
    try:
        mesh = build(model, nodes=48, density=0.25, counts=(4, 4),
                     progress=lambda stage, frac: timings.setdefault(stage, time.process_time()))
    except Exception as err:  # report and go on: a benchmark prints what it measured
        print(f"{name}: build failed after {time.process_time() - t:.1f} s CPU: {err}")
        return
    stages["mesh"] = time.process_time() - t
    marks = [(k, v) for k, v in timings.items()]
    prev = t
    detail = []
    for k, v in marks:
        detail.append(f"{k} {v - prev:.2f}")
        prev = v
    if write:
        from vascmesh.export import write_mesh  # noqa: F401  (mesh-I/O engineer's writer)
        t = time.process_time()
        with tempfile.TemporaryDirectory() as tmp:
            write_mesh(mesh, Path(tmp) / "mesh.vtu", scaled_jacobian=mesh.cell_quality)
        stages["write"] = time.process_time() - t
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    sj = mesh.cell_quality
    print(f"{name}: {mesh.n_cells} hexahedra, {mesh.n_points} points, min SJ {sj.min():.3f}, "
          f"{int((sj <= 0).sum())} <= 0, repaired {len(mesh.repaired)}")
    print("  CPU s: " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items())
          + f"; total {sum(stages.values()):.2f}; peak RSS {peak_mb:.0f} MB")
    print("  mesh stages (CPU s, cumulative marks): " + ", ".join(detail))


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else "all"
    if which in ("ica", "all"):
        run("ICA", DATA / "example_centerline_ICA.swc", write=True)
    if which in ("brava", "all"):
        run("BraVa P1", DATA / "P1_whole_brain_BraVa.swc", write=True)
