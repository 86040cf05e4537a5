"""Benchmark: model + mesh + VTU write, CPU seconds per stage and peak RSS, on ICA and BraVa P1.

Run by hand: ``.venv/bin/python benchmarks/bench_mesh.py [ica|brava|all] [--profile]``.
Targets (issue 4): BraVa P1 (nodes=48, density=0.25, counts=(4, 4)) model + mesh + VTU
write < 40 s CPU and < 4 GB peak RSS (vascularmd: 813 s CPU, 11.9 GB, 23.6 M hexes);
ICA < 1 s CPU (vascularmd: 20.8 s).

Prints a table of where the CPU time goes: read, model, the build's own stages
(``mesh.timings``: furcation blocks, vessel sections, vessel sweeps, quality,
assembly) and the VTU write; peak RSS from ``resource.getrusage`` (the whole
process, so run one case per process for the BraVa figure: ``... brava``).
``--profile`` also prints the top of a cProfile of the build.

Measured (BraVa P1, this 2-core shared machine, CPU s): before the issue-4 speed work
49.1 total (furcation blocks 28.9, quality 5.7, assembly 5.1, write 6.0); after it
38.1 (read 0.01, model 1.6, furcation blocks 19.8, vessel sections 0.2, vessel sweeps
0.9, quality 4.8, assembly 4.6, other 0.2, write 5.9), peak RSS 2252 MB, the mesh
bit-identical (min scaled Jacobian 0.267, 0 cells <= 0, 8 outlet recuts). The figures
vary by ~10 % with the load of the machine.
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "centerlines" / "vascularmd"


def run(name: str, path: Path, write: bool = True, profile: bool = False) -> None:
    import numpy as np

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
    profiler = None
    if profile:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    mesh = build(model, nodes=48, density=0.25, counts=(4, 4), allow_invalid=True)
    if profiler is not None:
        profiler.disable()
    mesh_total = time.process_time() - t
    for stage, seconds in mesh.timings.items():
        stages[f"mesh: {stage}"] = seconds
    stages["mesh: other"] = mesh_total - sum(mesh.timings.values())
    if write:
        from vascmesh.export import write_mesh

        t = time.process_time()
        with tempfile.TemporaryDirectory() as tmp:
            write_mesh(mesh, Path(tmp) / "mesh.vtu", scaled_jacobian=mesh.cell_quality, allow_invalid=True)
        stages["write (VTU + boundary)"] = time.process_time() - t
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    sj = mesh.cell_quality
    n_furcations = sum(1 for kind, _ in mesh.regions if kind == "furcation")
    print(f"{name}: {mesh.n_cells} hexahedra ({mesh.hexahedra.dtype}), {mesh.n_points} points, "
          f"{n_furcations} furcation blocks; scaled Jacobian min {sj.min():.3f}, mean {sj.mean():.3f}, "
          f"{int((sj <= 0).sum())} cells <= 0; {len(mesh.repaired)} repairs")
    bad = np.unique(mesh.cell_region[sj <= 0])
    if bad.size:
        print("  inverted cells in: " + ", ".join(f"{k} {i}" for k, i in (mesh.regions[b] for b in bad[:20])))
    print(f"  {'stage':28s} {'CPU s':>8s}")
    for stage, seconds in stages.items():
        print(f"  {stage:28s} {seconds:8.2f}")
    print(f"  {'total (model+mesh+write)':28s} {sum(stages.values()):8.2f}")
    print(f"  peak RSS {peak_mb:.0f} MB")
    if profiler is not None:
        import pstats

        pstats.Stats(profiler).sort_stats("cumulative").print_stats(25)


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else "all"
    profile = "--profile" in sys.argv
    if which in ("ica", "all"):
        run("ICA", DATA / "example_centerline_ICA.swc", profile=profile)
    if which in ("brava", "all"):
        run("BraVa P1", DATA / "P1_whole_brain_BraVa.swc", profile=profile)
