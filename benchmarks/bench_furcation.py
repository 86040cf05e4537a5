"""Benchmark: the bifurcation blocks of BraVa P1 and ICA, built one by one.

Run by hand: ``.venv/bin/python benchmarks/bench_furcation.py [brava|ica]``.
Parameters of issue 4: nodes=48, density=0.25, layers=(0.2, 0.4, 0.4), counts=(4, 4).
Prints, per case, the CPU seconds of the block construction (including the choice among
``furcation.CONSTRUCTIONS``) and of the optimisation, the number of blocks with cells of
scaled Jacobian <= 0 and under 0.25, and the worst blocks; then the blocks under 0.25
rebuilt as ``vascmesh.mesh.build`` does, from a model with that furcation's outlets cut
further past the apex (``recut_outlets``, distances ``build.RECUT_OUTLET_RADII``), with
its CPU seconds. Target (issue 4): a few seconds for all 78 BraVa blocks, every block
valid, minimum >= 0.25.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "centerlines" / "vascularmd"
CASES = {"brava": "P1_whole_brain_BraVa.swc", "ica": "example_centerline_ICA.swc"}


def run(name: str) -> None:
    import numpy as np

    import vascmesh.io as vio
    from vascmesh import model as vmodel
    from vascmesh.mesh import furcation as fur
    from vascmesh.mesh.quality import scaled_jacobian
    from vascmesh.mesh.section import ogrid_template

    model = vmodel.fit(vio.read(DATA / CASES[name]))
    template = ogrid_template(48, (0.2, 0.4, 0.4), (4, 4))
    construct_s = optimise_s = 0.0
    minima, cells = [], 0
    for f in model.furcations:
        apex = f.apex[0] if len(f.apex) else None
        t0 = time.process_time()
        block = fur.furcation_block(f.inlet, f.outlets, f.tubes, f.daughters, template, 0.25, apex=apex,
                                    optimise=False)
        t1 = time.process_time()
        tubes = fur._all_tubes(block, f.tubes)
        centers, radii = fur._sphere_samples(tubes)
        fur.optimise_block(block, template, centers, radii)
        t2 = time.process_time()
        construct_s += t1 - t0
        optimise_s += t2 - t1
        store, hexes, _, _ = fur.block_cells(block, template)
        q = scaled_jacobian(store.points(), hexes)
        cells += hexes.shape[0]
        minima.append((float(q.min()), int((q <= 0).sum())))
    mins = np.array([m for m, _ in minima])
    bad = [i for i, (_, n) in enumerate(minima) if n]
    print(f"{name}: {len(minima)} blocks, {cells} hexahedra")
    print(f"  CPU s: construction {construct_s:.2f}, optimisation {optimise_s:.2f}, "
          f"total {construct_s + optimise_s:.2f} ({1000 * (construct_s + optimise_s) / len(minima):.0f} ms/block)")
    print(f"  blocks with cells <= 0: {len(bad)} {bad}; inverted cells {sum(n for _, n in minima)}")
    print(f"  blocks under 0.25: {int((mins < 0.25).sum())}; min {mins.min():.3f}, median {np.median(mins):.3f}")
    worst = np.argsort(mins)[:8]
    print("  worst blocks: " + ", ".join(f"{i} ({mins[i]:.3f})" for i in worst))

    import importlib
    build = importlib.import_module("vascmesh.mesh.build")
    timings = {"furcation blocks": 0.0}
    pieces = [_Piece(m, n) for m, n in minima]
    repaired: list[str] = []
    t0 = time.process_time()
    build._recut_poor_blocks(model, pieces, template, 0.25, timings, repaired)
    recut_s = time.process_time() - t0
    mins = np.array([p.min_quality for p in pieces])
    print(f"  longer outlet cuts: {len(repaired)} blocks, CPU s {recut_s:.2f}; blocks under 0.25 now "
          f"{int((mins < 0.25).sum())}, min {mins.min():.3f}, inverted cells {sum(p.n_bad for p in pieces)}")
    for line in repaired:
        print("    " + line)


class _Piece:
    """The figures build's recut pass reads from a block."""

    def __init__(self, min_quality, n_bad):
        self.min_quality, self.n_bad = min_quality, n_bad


if __name__ == "__main__":
    for case in (sys.argv[1:] or ["ica", "brava"]):
        run(case)
