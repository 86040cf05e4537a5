"""polyMesh writing speed and memory: an O-grid tube of 400 k cells (the ICA's size), ASCII and binary.

Also times the whole case (``write_case``: polyMesh, the measured non-orthogonality that
picks the schemes, the dictionaries; steady, and pulsatile with a Womersley inlet).

Targets (issue 5): under 1 s for 400 k cells; BraVa P1's 23.6 M cells in under 60 s and within the
meshing budget (4 GB peak RSS for the whole pipeline). Run by hand:

    .venv/bin/python benchmarks/bench_openfoam.py                     # 400 k cells
    .venv/bin/python benchmarks/bench_openfoam.py --cells 2.36e7 --int32 --formats binary

Times are CPU seconds (the machine is shared) beside wall seconds, best of ``--repeat``. The peak
RSS of each write is measured alone (``/proc/self/clear_refs`` resets the high-water mark after the
mesh is built), so it includes the mesh itself but not the building of this synthetic mesh.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _tubes import tube_mesh  # noqa: E402

from vascmesh.export import openfoam  # noqa: E402


def _status_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _reset_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _timed(fn):
    cpu0, t0 = time.process_time(), time.perf_counter()
    result = fn()
    return result, time.perf_counter() - t0, time.process_time() - cpu0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cells", type=float, default=4.0e5)
    parser.add_argument("--int32", action="store_true", help="int32 connectivity (default int64)")
    parser.add_argument("--formats", default="ascii,binary")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    # 48 nodes, 8 rings: 48 * 8 + 144 = 528 hexes per section.
    n_axial = max(1, int(round(args.cells / 528)))
    mesh = tube_mesh(radius_mm=1.5, length_mm=0.3 * n_axial, n_circ=48, n_rings=8, n_axial=n_axial,
                     label_dtype=np.int32 if args.int32 else np.int64)
    mesh_mb = sum(a.nbytes for a in (mesh.points, mesh.hexahedra, mesh.boundary_faces, mesh.boundary_patch,
                                     mesh.cell_region, mesh.cell_section)) / 2**20
    print(f"mesh: {mesh.n_cells} hexahedra ({mesh.hexahedra.dtype}), {mesh.n_points} points, "
          f"{mesh_mb:.0f} MB of arrays; RSS {_status_mb('VmRSS'):.0f} MB")
    repeat = args.repeat if mesh.n_cells < 5e6 else 1
    best = None
    for _ in range(repeat):
        poly, wall, cpu = _timed(lambda: openfoam.to_polymesh(mesh))
        best = (wall, cpu) if best is None or cpu < best[1] else best
    print(f"to_polymesh (face matching, ordering): {best[0]:.3f} s wall, {best[1]:.3f} s CPU, "
          f"{poly.n_faces} faces")
    del poly
    for fmt in args.formats.split(","):
        binary = fmt == "binary"
        best = None
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as tmp:
                reset = _reset_peak()
                _, wall, cpu = _timed(lambda: openfoam.write_polymesh(mesh, tmp, binary=binary))
                peak = _status_mb("VmHWM") if reset else float("nan")
                size = sum(f.stat().st_size for f in (Path(tmp) / "constant/polyMesh").iterdir()) / 1e6
            best = (wall, cpu, peak) if best is None or cpu < best[1] else best
        print(f"write_polymesh {fmt:6s} (HexMesh -> files): {best[0]:.3f} s wall, {best[1]:.3f} s CPU, "
              f"{size:.1f} MB, peak RSS {best[2]:.0f} MB")
    # The whole case on top of the polyMesh: the plan (cap geometry, non-orthogonality of
    # every internal face, flow rates) and the dictionaries.
    from vascmesh.export.foam_case import CaseOptions, non_orthogonality

    poly = openfoam.to_polymesh(mesh)
    (worst, _), wall, cpu = _timed(lambda: non_orthogonality(poly))
    print(f"non_orthogonality (every internal face): {wall:.3f} s wall, {cpu:.3f} s CPU, max {worst:.1f} deg")
    del poly
    for pulsatile in (False, True):
        options = CaseOptions(solver="pimpleFoam", profile="womersley", cycles=1) if pulsatile else CaseOptions()
        with tempfile.TemporaryDirectory() as tmp:
            _, wall, cpu = _timed(lambda: openfoam.write_case(mesh, Path(tmp) / "case", options))
        print(f"write_case {'pimpleFoam womersley' if pulsatile else 'simpleFoam'} (ASCII): {wall:.3f} s wall, "
              f"{cpu:.3f} s CPU")


if __name__ == "__main__":
    main()
