"""Read + topology time of the non-SWC centerline readers on the shared data (run by hand).

    .venv/bin/python benchmarks/bench_io_readers.py
"""

from __future__ import annotations

import time
from pathlib import Path

import vascmesh.io as vio

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "centerlines"
FILES = ["gmsh/centerlinesCEREBRAL.vtk", "vmtk/aorta-centerline.vtp", "graphs/vertices.csv",
         "graphs/vascusynth_tree.gxl.xml", "vascularmd/example_centerline_ICA_nds.txt", "vascularmd/ideal_model.txt"]


def main() -> None:
    vio.read(DATA / FILES[1])  # warm the imports (vtk, scipy)
    for name in FILES:
        best = float("inf")
        for _ in range(5):
            start = time.perf_counter()
            net = vio.read(DATA / name)
            net.topology().n_branches
            best = min(best, time.perf_counter() - start)
        print(f"{name:45s} {net.n_points:6d} points  read+topology {best * 1e3:7.1f} ms")


if __name__ == "__main__":
    main()
