"""Model fitting speed: BraVa P1 (target < 3 s CPU), ICA (< 0.3 s), move_control_point and
refit_vessel (< 30 ms).  Run by hand: ``.venv/bin/python benchmarks/bench_model.py``."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

import vascmesh.io as vio
from vascmesh.model import fit, move_control_point, refit_vessel, summary

DATA = Path(os.environ.get("VASCMESH_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def cpu(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    return best, out


def main() -> None:
    for name, target in (("example_centerline_ICA.swc", 0.3), ("P1_whole_brain_BraVa.swc", 3.0)):
        net = vio.read(DATA / "centerlines" / "vascularmd" / name)
        seconds, model = cpu(lambda: fit(net))
        s = summary(model)
        print(f"{name}: fit {seconds:.3f} s CPU (target < {target} s); distance/radius median "
              f"{s['distance_over_radius']['median']:.3f} p95 {s['distance_over_radius']['p95']:.3f}")
        # a typical vessel: the median by control-point count, with a furcation downstream if any
        sizes = np.array([v.control_points.shape[0] for v in model.vessels])
        vid = int(np.argsort(sizes)[len(sizes) // 2])
        v = model.vessels[vid]
        K = v.control_points.shape[0]
        times = []
        for step in range(20):
            index = [K // 2, K - 1][step % 2]
            xyz = v.control_points[index, :3] + 0.01
            t = time.perf_counter()
            move_control_point(model, vid, index, xyz=xyz)
            times.append(time.perf_counter() - t)
        print(f"  move_control_point (vessel {vid}, K={K}): median {1e3 * np.median(times):.1f} ms, "
              f"max {1e3 * np.max(times):.1f} ms (target < 30 ms)")
        times = []
        for lam in np.logspace(-3, 2, 10):
            t = time.perf_counter()
            refit_vessel(model, vid, lambda_s=float(lam))
            times.append(time.perf_counter() - t)
        print(f"  refit_vessel: median {1e3 * np.median(times):.1f} ms, max {1e3 * np.max(times):.1f} ms")


if __name__ == "__main__":
    main()
