"""polyMesh writing speed: a 400 k-cell O-grid tube (the ICA's size), ASCII and binary.

Target (issue 5): under 1 s for 400 k cells. Run by hand: ``.venv/bin/python benchmarks/bench_openfoam.py``
(``--cells N`` for another size, e.g. 23.6 M for BraVa P1).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_openfoam_polymesh import tube_mesh  # noqa: E402

from vascmesh.export import openfoam  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cells", type=float, default=4.0e5)
    args = parser.parse_args()
    # 48 nodes, 4 + 4 rings: 48 * 8 + 144 = 528 hexes per section.
    n_axial = max(1, int(round(args.cells / 528)))
    mesh = tube_mesh(radius_mm=1.5, length_mm=0.3 * n_axial, n_circ=48, n_rings=8, n_axial=n_axial)
    print(f"mesh: {mesh.n_cells} hexahedra, {mesh.n_points} points")
    t0 = time.perf_counter()
    poly = openfoam.to_polymesh(mesh)
    t_faces = time.perf_counter() - t0
    print(f"to_polymesh (face extraction, ordering): {t_faces:.3f} s, {poly.n_faces} faces")
    for binary in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            cpu0, t0 = time.process_time(), time.perf_counter()
            openfoam.write_polymesh(mesh, tmp, binary=binary)
            wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
            size = sum(f.stat().st_size for f in (Path(tmp) / "constant/polyMesh").iterdir()) / 1e6
            label = "binary" if binary else "ascii "
            print(f"write_polymesh {label}: {wall:.3f} s wall, {cpu:.3f} s CPU, {size:.1f} MB "
                  f"(target < 1 s for 400 k cells)")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
