"""Benchmark: a sweep of 20 ICA variants (one branch rotated -30..+30 degrees), serial vs a
2-worker LocalCluster (issue 15: the cluster run in under 0.6x the serial wall time, with
the same table).

Run by hand: ``.venv/bin/python benchmarks/bench_sweep.py [--variants 20] [--workers 2]
[--nodes 48] [--density 0.25] [--branch 4]``. Both runs start from empty output folders;
the cluster's time includes starting and closing it. Prints the wall and CPU seconds of
each run, their ratio, whether the tables (without the timing columns) are equal, and
the variants that failed.

Measured (2-core machine shared with other sessions): serial 29.9 s wall, 19.6 s CPU; the
2-worker LocalCluster 29.2 s wall, 22.0 s CPU, the same table (the second core was
never free; before the cluster's workers were started without Dask's
MALLOC_TRIM_THRESHOLD_ the same 20 variants cost 50 s of worker CPU instead of 19 s).
With both cores free (stop 21): serial 18.8 s wall, 18.9 s CPU; the LocalCluster 10.8 s
wall, 19.9 s CPU: ratio 0.58, the same table.
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ICA = ROOT.parent / "shared" / "data" / "centerlines" / "vascularmd" / "example_centerline_ICA.swc"


def _option(name: str, default):
    return type(default)(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else default


def main() -> None:
    from vascmesh import sweep

    if not ICA.exists():
        sys.exit(f"{ICA} not found (../shared/data)")
    n, workers = _option("--variants", 20), _option("--workers", 2)
    nodes, density, branch = _option("--nodes", 48), _option("--density", 0.25), _option("--branch", 4)
    with tempfile.TemporaryDirectory() as tmp:
        tables = {}
        for label, kwargs in (("serial", {"serial": True}), (f"LocalCluster({workers})", {"workers": workers})):
            study = {"network": str(ICA), "output": f"{tmp}/{label}", "mesh": {"nodes": nodes, "density": density},
                     "axes": [{"kind": "rotate", "branch": branch, "range": [-30, 30, n]}]}
            children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            c0, w0 = time.process_time(), time.perf_counter()
            table = sweep.run(study, progress=False, **kwargs)
            wall = time.perf_counter() - w0
            children = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = time.process_time() - c0 + (children.ru_utime + children.ru_stime
                                              - children0.ru_utime - children0.ru_stime)
            tasks = sum(r.get("seconds") or 0.0 for r in table.rows)
            tables[label] = (table, wall)
            print(f"{label:16s} wall {wall:7.1f} s, CPU {cpu:7.1f} s (the variants' own CPU {tasks:.1f} s), "
                  f"{len(table.failed)} failed of {len(table.rows)}")
        (serial, t_serial), (cluster, t_cluster) = tables.values()
        print(f"cluster / serial wall: {t_cluster / t_serial:.2f} (target < 0.6); tables equal: "
              f"{serial.comparable() == cluster.comparable()}")
        for row in serial.failed:
            print(f"  failed: {row['variant']}: {row.get('error')}")


if __name__ == "__main__":
    main()
