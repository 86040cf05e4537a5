"""Timing of vascmesh.extract.rosa on the shared surfaces; prints seconds and seconds per 10 k vertices.

Run by hand: ``.venv/bin/python benchmarks/bench_extract.py [repeats]``.  Targets: < 5 s for a
35 k-vertex surface (aorta-surface-open-ends.stl has 35.7 k raw STL vertices), < 60 s for
cerebral.stl, ~0.5 s per 10 k vertices on surfaces with long sliver triangles (the synthetic
cylinder and Y bifurcation).  The file is read once, outside the timing; the best of
``repeats`` runs is printed, wall clock and CPU time (the machine is shared: CPU time is the
steadier figure).  Per 10 k vertices is given for the raw vertices (an STL stores three per
facet) and for the merged ones.
"""

import sys
import time
from pathlib import Path

from vascmesh.extract import rosa
from vascmesh.io.surface import read_surface

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "surfaces"
CASES = [("vmtk/aorta-surface-open-ends.stl", "mm"), ("vmtk/aorta-surface.vtp", "mm"), ("gmsh/carotid.stl", "m"),
         ("synthetic/cylinder.vtp", "mm"), ("synthetic/curved_tube.vtp", "mm"),
         ("synthetic/y_bifurcation.vtp", "mm"), ("gmsh/cerebral.stl", "mm")]
repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 3

for name, units in CASES:
    surface = read_surface(DATA / name, units=units)
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        report = {}
        t0, c0 = time.perf_counter(), time.process_time()
        net = rosa(surface, report=report)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    v_in, v = report["vertices_in"], report["vertices_after_preprocessing"]
    print(f"{name:34s} {v_in:7d} in / {v:6d} merged  wall {best_wall:5.2f} s  cpu {best_cpu:5.2f} s  "
          f"per 10k: {best_wall / v_in * 1e4:.3f} s raw, {best_wall / v * 1e4:.3f} s merged  "
          f"({net.n_points} points, {len(net.topology().furcations)} furcations)")
