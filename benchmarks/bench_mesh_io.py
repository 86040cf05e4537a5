"""Speed and memory of the mesh quality / export path (run by hand; prints its figures).

    .venv/bin/python benchmarks/bench_mesh_io.py [n_sections] [--real]

A straight O-grid tube at the default section (48 nodes, 4 + 4 ring layers,
624 hexahedra per section) with ``n_sections`` sections (default 8000, 5 M hexes)
is timed through: scaled Jacobian, quality report, VTU write (+ boundary), legacy
VTK write, Gmsh 2.2 write (on a 1/10 slice: ASCII), wall STL; CPU seconds and
peak RSS. ``--real`` also meshes the ICA from ../shared/data and times the
whole CLI pipeline stages on it.
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from test_mesh_quality import o_grid_tube  # noqa: E402  (the tests' exact O-grid tube)

from vascmesh.export import write_mesh  # noqa: E402
from vascmesh.mesh.hexmesh import HexMesh  # noqa: E402
from vascmesh.mesh.quality import report, scaled_jacobian  # noqa: E402


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(label, function, *args, **kwargs):
    cpu, wall = time.process_time(), time.perf_counter()
    result = function(*args, **kwargs)
    print(f"{label:<34s} {time.process_time() - cpu:7.2f} s CPU {time.perf_counter() - wall:7.2f} s wall"
          f"   peak RSS {rss_mb():7.0f} MB", flush=True)
    return result


def main():
    n_sections = int(next((a for a in sys.argv[1:] if a.isdigit()), 8000))
    # 48 nodes, 8 ring layers: (48/4)^2 + 48 * 8 = 528 quads; with the core this matches 624 / section
    # only approximately (the mesher's core is 12 x 12 = 144, rings 4 + 4 = 8 x 48 = 384 -> 528).
    mesh = timed("build synthetic tube", o_grid_tube, nodes=48, radius=1.0, length=0.25 * n_sections,
                 sections=n_sections, ring_layers=8)
    print(f"{mesh.n_cells} hexahedra, {mesh.n_points} points")
    sj = timed("scaled_jacobian", scaled_jacobian, mesh.points, mesh.hexahedra)
    timed("quality report (precomputed SJ)", report, mesh, sj)
    with tempfile.TemporaryDirectory(dir=REPO) as folder:
        folder = Path(folder)
        timed("write .vtu + _boundary.vtu", write_mesh, mesh, folder / "m.vtu", scaled_jacobian=sj)
        timed("write .vtu incl. validity check", write_mesh, mesh, folder / "m2.vtu")
        timed("write legacy .vtk + boundary", write_mesh, mesh, folder / "m.vtk", scaled_jacobian=sj)
        timed("write wall .stl", write_mesh, mesh, folder / "w.stl", scaled_jacobian=sj)
        tenth = o_grid_tube(nodes=48, radius=1.0, length=0.025 * n_sections, sections=n_sections // 10,
                            ring_layers=8)
        timed(f"write .msh 2.2 ({tenth.n_cells} hexes)", write_mesh, tenth, folder / "m.msh")
        timed(f"write .msh 4.1 ({tenth.n_cells} hexes)", write_mesh, tenth, folder / "m41.msh", version="4.1")
        print("file sizes (MB):", {p.name: round(p.stat().st_size / 2**20, 1) for p in folder.iterdir()})
    if "--real" in sys.argv:
        import vascmesh.io
        import vascmesh.mesh
        import vascmesh.model

        ica = REPO.parent / "shared" / "data" / "centerlines" / "vascularmd" / "example_centerline_ICA.swc"
        network = timed("ICA read", vascmesh.io.read, ica)
        model = timed("ICA fit", vascmesh.model.fit, network)
        hexmesh = timed("ICA build", vascmesh.mesh.build, model, allow_invalid=True)
        sj = timed("ICA scaled_jacobian", scaled_jacobian, hexmesh.points, hexmesh.hexahedra)
        with tempfile.TemporaryDirectory(dir=REPO) as folder:
            timed("ICA write .vtu", write_mesh, hexmesh, Path(folder) / "ica.vtu", scaled_jacobian=sj,
                  allow_invalid=True)


if __name__ == "__main__":
    main()
