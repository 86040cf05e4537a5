"""Foundation benchmark: read + topology of BraVa P1, and read + topology + write SWC of a
generated 1,000,000-point tree, with its peak memory.

Run by hand:  .venv/bin/python benchmarks/bench_foundation.py [--points 1000000]

Targets (issue 2): P1 read + topology < 0.2 s (after imports); 1M points read + topology +
write SWC < 15 s and < 2 GB peak memory (peak RSS of a fresh subprocess, imports included).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("VASCMESH_SHARED_DATA", REPO.parent / "shared" / "data"))
P1 = SHARED / "centerlines" / "vascularmd" / "P1_whole_brain_BraVa.swc"

CHILD = r"""
import json, resource, sys, time
import vascmesh.io as io
import vascmesh.io.swc, vascmesh.topology  # the reader is imported lazily by io.read: import it first
rss_after_import = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
c0 = time.process_time()
t0 = time.perf_counter()
net = io.read(sys.argv[1])
t1 = time.perf_counter()
topo = net.topology()
summary = topo.summary()
t2 = time.perf_counter()
io.write(net, sys.argv[2])
t3 = time.perf_counter()
cpu = time.process_time() - c0
print(json.dumps({"cpu_s": cpu, "read_s": t1 - t0, "topology_s": t2 - t1, "write_s": t3 - t2, "total_s": t3 - t0,
                  "points": net.n_points, "summary": summary,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "rss_after_import_mb": rss_after_import / 1024}))
"""


def generated_tree(n_points: int, points_per_branch: int = 120, seed: int = 0):
    """A full binary tree of long branches (heap order: branch b's parent is (b - 1) // 2),
    each a straight run of points 0.5 mm apart in a random direction; SWC-ready arrays."""
    rng = np.random.default_rng(seed)
    n_branches = max(1, n_points // points_per_branch)
    lengths = np.full(n_branches, points_per_branch)
    lengths[: n_points - lengths.sum()] += 1  # spread the remainder so the total is exact
    lengths[-1] += n_points - lengths.sum()
    first = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    last = first + lengths - 1
    branch = np.repeat(np.arange(n_branches), lengths)
    k = np.arange(n_points) - first[branch]
    parent_branch = (np.arange(n_branches) - 1) // 2
    parent = np.where(k > 0, np.arange(n_points) - 1, -1)
    starts = first[1:]
    parent[starts] = last[parent_branch[1:]]
    direction = rng.normal(size=(n_branches, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    # The root branch starts at its first point; the others one step after their parent's end.
    is_root = np.arange(n_branches) == 0
    along_mm = 0.5 * (k + 1 - is_root[branch])
    end_mm = 0.5 * (lengths - is_root)
    offset = np.zeros((n_branches, 3))
    for b in range(1, n_branches):  # over branches in heap order (parents first), not points
        pb = parent_branch[b]
        offset[b] = offset[pb] + direction[pb] * end_mm[pb]
    positions = offset[branch] + direction[branch] * along_mm[:, None]
    radii = np.maximum(0.2, 3.0 * 0.8 ** np.floor(np.log2(branch + 1)))
    return positions, radii, parent


def write_swc(path: Path, positions, radii, parent) -> None:
    n = len(radii)
    ids = np.arange(1, n + 1)
    table = np.column_stack([ids, np.full(n, 3), positions, radii, np.where(parent >= 0, parent + 1, -1)])
    np.savetxt(path, table, fmt=["%d", "%d", "%.6f", "%.6f", "%.6f", "%.6f", "%d"])


def bench_p1(repeats: int) -> None:
    import vascmesh.io as io
    import vascmesh.io.swc  # noqa: F401  (io.read imports it lazily; keep import time out)
    import vascmesh.topology  # noqa: F401

    if not P1.exists():
        print(f"P1: {P1} not found, skipped")
        return
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        net = io.read(P1)
        summary = net.topology().summary()
        times.append(time.perf_counter() - t0)
    print(f"P1 read + topology: first {times[0]:.3f} s, median {statistics.median(times):.3f} s, "
          f"best {min(times):.3f} s over {repeats} runs (target < 0.2 s); {net.n_points} points, {summary}")


def bench_million(n_points: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        source, target = Path(tmp) / "tree.swc", Path(tmp) / "out.swc"
        t0 = time.perf_counter()
        write_swc(source, *generated_tree(n_points))
        print(f"generated {n_points} points ({source.stat().st_size / 1e6:.0f} MB SWC) in "
              f"{time.perf_counter() - t0:.1f} s (not timed below)")
        run = subprocess.run([sys.executable, "-c", CHILD, str(source), str(target)],
                             capture_output=True, text=True, check=False)
        if run.returncode:
            print(run.stderr)
            raise SystemExit(run.returncode)
        r = json.loads(run.stdout)
    print(f"{r['points']} points: read {r['read_s']:.2f} s, topology {r['topology_s']:.2f} s, "
          f"write SWC {r['write_s']:.2f} s, total {r['total_s']:.2f} s wall, {r['cpu_s']:.2f} s CPU "
          f"(target < 15 s; wall time grows when other jobs share the cores)")
    print(f"peak RSS {r['peak_rss_mb']:.0f} MB (after imports {r['rss_after_import_mb']:.0f} MB; "
          f"target < 2048 MB); {r['summary']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    bench_p1(args.repeats)
    bench_million(args.points)


if __name__ == "__main__":
    main()
