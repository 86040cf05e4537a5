"""Benchmark: the interactive core (issue 11) -- refit / remesh of the touched parts only.

Run by hand: ``.venv/bin/python benchmarks/bench_interactive.py [ica|brava] [--nodes 48] [--density 0.25]``.

For the network (the ICA, or BraVa P1 when ../shared/data is present) it meshes once at the
given resolution (through ``vascmesh.pipeline``, parts kept), then times, in CPU seconds
of this process (one BLAS thread):

- moving one control point in the middle of a vessel and remeshing (``move_control_point``
  + ``vascmesh.mesh.remesh_parts``: the parts a viewer redraws, no assembly of the whole
  mesh), over several vessels (median and max);
- the same for the last control point of a vessel with daughters (its furcation and the
  daughters' first spans follow);
- changing one vessel's smoothing (``refit_vessel`` with 10 x lambda_s) and remeshing;
- rotating a branch by 10 degrees (``vascmesh.model.rotate.rotate_branch``: the parts
  downstream moved, the pivot block built again) and remeshing, on the branches with
  15-25 vessels downstream (any branch leaving a furcation on the ICA);

and with ``--check`` compares each remeshed mesh against a full build of the edited model
(bit for bit; a rotation: the largest node distance).
Targets (issue 11): refit + remesh <= 0.3 s CPU on BraVa P1, <= 50 ms on the ICA; a
rotation of a branch with 20 vessels downstream <= 2 s.

Measured (this 2-core machine, the other core busy with the test suite; medians, max in
brackets): BraVa P1 at the defaults (20.6 M hexahedra, first mesh 58 s CPU): control point
in the middle 31 ms (1.15 s), at the end 165 ms (1.15 s), smoothing x 10 336 ms (1.23 s),
rotation of a branch with 15-23 vessels downstream 311 ms (0.86 s); the ICA: 24 ms
(37 ms), 23 ms (214 ms), 195 ms (221 ms), rotation 178 ms (198 ms); after the faster
checkMesh measures (stop 24): the ICA (idle machine) 31 ms (45 ms), 28 ms (199 ms), 189 ms
(215 ms), rotation 185 ms (209 ms); BraVa P1 (the other core busy; first mesh 38 s CPU) 24 ms
(597 ms), 115 ms (523 ms), 214 ms (555 ms), rotation with 15-23 vessels downstream 184 ms
(538 ms).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "centerlines" / "vascularmd"
CASES = {"ica": "example_centerline_ICA.swc", "brava": "P1_whole_brain_BraVa.swc"}


def main() -> None:
    from threadpoolctl import threadpool_limits

    from vascmesh import pipeline
    from vascmesh.mesh import build, remesh_parts
    from vascmesh.mesh.assembly import assemble
    from vascmesh.model import move_control_point, refit_vessel
    from vascmesh.model.rotate import downstream_vessels, rotate_branch

    parser = argparse.ArgumentParser()
    parser.add_argument("case", nargs="?", default="ica", choices=sorted(CASES))
    parser.add_argument("--nodes", type=int, default=48)
    parser.add_argument("--density", type=float, default=0.25)
    parser.add_argument("--samples", type=int, default=5)
    parser.add_argument("--check", action="store_true", help="compare every remesh with a full build")
    args = parser.parse_args()
    path = DATA / CASES[args.case]
    if not path.exists():
        print(f"{path} not found")
        return
    with threadpool_limits(1):
        t0 = time.process_time()
        model = pipeline.fit(pipeline.load(path))
        result = pipeline.mesh(model, nodes=args.nodes, density=args.density, allow_invalid=True, workers=1)
        print(f"{args.case}: {result.mesh.n_cells} hexahedra, first mesh {time.process_time() - t0:.1f} s CPU, "
              f"{len(result.corrections)} corrections")
        rng = np.random.default_rng(0)
        swept = [v for v in result.model.vessels if v.swept and v.control_points.shape[0] > 6]
        order = rng.permutation(len(swept))[:args.samples]

        def timed(make_edit):
            times = []
            for i in order:
                v = swept[i]
                t0 = time.process_time()
                edit = make_edit(result.model, v)
                parts = remesh_parts(result.mesh.parts, edit)  # what a viewer redraws
                times.append(time.process_time() - t0)
                if args.check:
                    again = assemble(parts, edit.model.vessels)
                    full = build(edit.model, nodes=args.nodes, density=args.density, allow_invalid=True)
                    assert np.array_equal(full.points, again.points), "remesh differs from a full build"
                    assert np.array_equal(full.hexahedra, again.hexahedra)
            return np.median(times), max(times)

        def mid(model, v):
            k = v.control_points.shape[0] // 2
            r = float(v.control_points[k, 3])
            return move_control_point(model, v.id, k, xyz=v.control_points[k, :3] + [0.2 * r, 0.0, 0.0])

        def end(model, v):
            k = v.control_points.shape[0] - 1
            return move_control_point(model, v.id, k, xyz=v.control_points[k, :3] + [0.1, 0.0, 0.0])

        def smoothing(model, v):
            return refit_vessel(model, v.id, lambda_s=10.0 * max(v.lambda_s, 1e-6))

        for name, make in (("control point (middle)", mid), ("control point (end)", end),
                           ("smoothing x 10", smoothing)):
            med, worst = timed(make)
            print(f"  {name:24s} refit + remesh: median {1000 * med:7.1f} ms CPU, max {1000 * worst:7.1f} ms"
                  + ("  (each equal to a full build)" if args.check else ""))

        model = result.model
        below = {v.id: len(downstream_vessels(model, v.id)) for v in model.vessels
                 if v.upstream_furcation >= 0 and v.swept}
        wanted = [v for v, n in below.items() if 15 <= n <= 25] if args.case == "brava" else list(below)
        times, worst_mm = [], 0.0
        for vid in wanted[:args.samples]:
            t0 = time.process_time()
            edit = rotate_branch(model, vid, 10.0)
            parts = remesh_parts(result.mesh.parts, edit)
            times.append(time.process_time() - t0)
            if args.check:
                again = assemble(parts, edit.model.vessels)
                full = build(edit.model, nodes=args.nodes, density=args.density, allow_invalid=True)
                assert np.array_equal(full.hexahedra, again.hexahedra)
                worst_mm = max(worst_mm, float(np.abs(full.points - again.points).max()))
        if times:
            counts = sorted(below[v] for v in wanted[:args.samples])
            print(f"  {'rotation 10 deg':24s} rotate + remesh: median {1000 * np.median(times):7.1f} ms CPU, max "
                  f"{1000 * max(times):7.1f} ms ({counts} vessels downstream)"
                  + (f"  (a full build within {worst_mm:.2g} mm)" if args.check else ""))


if __name__ == "__main__":
    main()
