"""Timing of vascmesh.extract.rosa on the shared surfaces; prints seconds and seconds per 10 k vertices.

Run by hand: ``.venv/bin/python benchmarks/bench_extract.py``.  Targets: < 5 s for a 35 k-vertex
surface (aorta-surface-open-ends.stl has 35.7 k raw STL vertices), < 60 s for cerebral.stl.
"""

import time
from pathlib import Path

from vascmesh.extract import rosa

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "surfaces"
CASES = [("vmtk/aorta-surface-open-ends.stl", "mm"), ("vmtk/aorta-surface.vtp", "mm"), ("gmsh/carotid.stl", "m"),
         ("synthetic/y_bifurcation.vtp", "mm"), ("gmsh/cerebral.stl", "mm")]

for name, units in CASES:
    report = {}
    t0 = time.perf_counter()
    net = rosa(DATA / name, units=units, report=report)
    dt = time.perf_counter() - t0
    v_in, v = report["vertices_in"], report["vertices_after_preprocessing"]
    print(f"{name:38s} {v_in:7d} in / {v:6d} merged vertices  {dt:6.2f} s  "
          f"{dt / v_in * 1e4:.3f} s per 10k input vertices  ({net.n_points} points)")
