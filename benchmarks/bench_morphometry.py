"""Morphometry speed: ``vascmesh.morphometry.measure`` on a BraVa whole-brain tree (data figures
only, and with the model) when ../shared/data is present, else on a generated binary tree.

    .venv/bin/python benchmarks/bench_morphometry.py [FILE.swc]
"""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import numpy as np

from vascmesh import io
from vascmesh.morphometry import measure
from vascmesh.network import Network

BRAVA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "centerlines" / "brava" / "BG0002.CNG.swc"


def binary_tree(generations: int = 10, points_per_branch: int = 20) -> Network:
    """A planar binary tree, 2^generations - 1 branches, daughters at +-30 degrees."""
    positions, radii, edges = [np.zeros(3)], [1.0], []
    stack = [(0, np.array([1.0, 0.0, 0.0]), 10.0, 1.0, 0)]
    while stack:
        start, direction, length, radius, gen = stack.pop()
        s = np.linspace(0.0, length, points_per_branch)[1:]
        first = len(positions)
        positions.extend(positions[start] + s[:, None] * direction)
        radii.extend([radius] * s.size)
        ids = [start] + list(range(first, first + s.size))
        edges.extend(zip(ids[:-1], ids[1:]))
        if gen + 1 < generations:
            for sign in (1.0, -1.0):
                a = np.radians(30.0 * sign)
                rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
                stack.append((ids[-1], rot @ direction, 0.8 * length, 0.79 * radius, gen + 1))
    return Network(np.array(positions), np.array(radii), np.array(edges))


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else BRAVA
    network = io.read(path) if path.exists() else binary_tree()
    name = path.name if path.exists() else "generated binary tree"
    topo = network.topology()
    for fit_model in (False, True):
        t0 = time.process_time()
        m = measure(network, fit_model=fit_model)
        cpu = time.process_time() - t0
        print(f"{name}: {network.n_points} points, {topo.n_branches} branches, {len(m.furcations)} furcations; "
              f"measure(fit_model={fit_model}) {cpu:.2f} s CPU; warnings {len(m.warnings)}")
    print(f"peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
