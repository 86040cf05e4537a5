"""Timing of vascmesh.extract.rosa on the shared surfaces and a generated 190 k-vertex one.

Run by hand: ``.venv/bin/python benchmarks/bench_extract.py [repeats]``; another checkout with
``PYTHONPATH=<checkout>/src``.  Targets: < 5 s for a 35 k-vertex surface (aorta-surface-open-ends.stl
has 35.7 k raw STL vertices), < 60 s for cerebral.stl, no slower per 10 k vertices than before
issue 13, and <= 10 s CPU for a 190 k-vertex surface (``aorto-iliac 190k``: an abdominal aorta with
six branches from ``tests/_surfaces.py``, marching cubes + two Loop subdivisions, generated outside
the timing).  The file is read once, outside the timing; the best of ``repeats`` runs is printed,
wall clock and CPU time (the machine is shared: CPU time is the steadier figure).  Per 10 k vertices
is given for the raw vertices (an STL stores three per facet) and for the merged ones.

Measured (CPU s, best of 3, runs of the two versions interleaved on the shared 2-core machine,
load ~6, so +-15 %; before = 43dc2c7, the commit before issue 13):

================================  ======  ======  ======
surface                           merged  before  after
================================  ======  ======  ======
vmtk/aorta-surface-open-ends.stl    6068    0.36    0.38
vmtk/aorta-surface.vtp              6468    0.44    0.35
gmsh/carotid.stl                    5829    0.35    0.32
synthetic/cylinder.vtp              8348    1.68    1.92
synthetic/curved_tube.vtp          16431    0.59    0.48
synthetic/y_bifurcation.vtp        18086    1.03    0.69
gmsh/cerebral.stl                  40571    2.95    2.48
aorto-iliac 190k                  189911    8.99    7.85
================================  ======  ======  ======

The extra work of issue 13 (cuts retried, gaps re-cut, chords checked against the wall distance)
is paid for by a sort-based unique (numpy 2.4's hashing ``np.unique``: 1.15 s for the 1.1 M edge
keys of the 190 k surface) and 1-D edge keys in the pre-processing.
"""

import sys
import time
from pathlib import Path

from vascmesh.extract import rosa
from vascmesh.io.surface import Surface, read_surface

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "surfaces"
CASES = [("vmtk/aorta-surface-open-ends.stl", "mm"), ("vmtk/aorta-surface.vtp", "mm"), ("gmsh/carotid.stl", "m"),
         ("synthetic/cylinder.vtp", "mm"), ("synthetic/curved_tube.vtp", "mm"),
         ("synthetic/y_bifurcation.vtp", "mm"), ("gmsh/cerebral.stl", "mm"), ("aorto-iliac 190k", None)]
repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 3


def _surface(name, units):
    if units is None:
        sys.path.insert(0, str(ROOT / "tests"))
        from _surfaces import aorto_iliac

        case = aorto_iliac()
        return Surface(case.points, case.faces)
    return read_surface(DATA / name, units=units)


for name, units in CASES:
    if units is not None and not (DATA / name).exists():
        print(f"{name}: not found under {DATA}")
        continue
    surface = _surface(name, units)
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        report = {}
        t0, c0 = time.perf_counter(), time.process_time()
        net = rosa(surface, report=report)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    v_in, v = report["vertices_in"], report["vertices_after_preprocessing"]
    print(f"{name:34s} {v_in:7d} in / {v:6d} merged  wall {best_wall:5.2f} s  cpu {best_cpu:5.2f} s  "
          f"per 10k: {best_cpu / v_in * 1e4:.3f} s raw, {best_cpu / v * 1e4:.3f} s merged  "
          f"({net.n_points} points, {len(net.topology().furcations)} furcations)", flush=True)
