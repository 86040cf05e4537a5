"""Image benchmarks (run by hand): a 400 x 400 oblique slice (target < 20 ms) and
``Image.sample`` of 1 million world points (target < 1 s).

    .venv/bin/python benchmarks/bench_image.py [IMAGE]

Uses the VMTK aorta CTA from ../shared/data when present (else a generated
256^3 float32 volume), and prints the median of repeated runs.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from vascmesh import image as vimage

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "images" / "vmtk" / "aorta.mha"


def median_seconds(function, repeats: int) -> tuple[float, float]:
    """Median wall-clock and process-CPU seconds of ``function`` (after one warm-up).

    The CPU time is printed too because the team's 2-core machine is shared: under
    load the wall time inflates while the (single-threaded) CPU time does not.
    """
    function()  # warm-up (imports, caches)
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        function()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return float(np.median(wall)), float(np.median(cpu))


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    if path.exists():
        start = time.perf_counter()
        img = vimage.load(path)
        print(f"load {path.name} {img.shape} {img.data.dtype}: {1e3 * (time.perf_counter() - start):.0f} ms")
    else:
        rng = np.random.default_rng(0)
        img = vimage.Image(rng.random((256, 256, 256), dtype=np.float32), np.diag([0.5, 0.5, 0.5, 1.0]))
        print(f"generated {img.shape} float32 volume (no {path})")
    normal = np.array([0.3, -0.4, 0.87])
    spacing_mm = 40.0 / 400
    section = vimage.slice(img, img.center_mm, normal, size_mm=40.0, spacing_mm=spacing_mm)
    assert section.shape == (400, 400)
    slice_s, slice_cpu = median_seconds(lambda: vimage.slice(img, img.center_mm, normal, size_mm=40.0,
                                                             spacing_mm=spacing_mm), repeats=30)
    print(f"slice 400 x 400 (oblique): {1e3 * slice_s:.1f} ms wall, {1e3 * slice_cpu:.1f} ms CPU   "
          f"target < 20 ms   {'OK' if slice_s < 0.020 else 'SLOW'}")
    rng = np.random.default_rng(1)
    low, high = img.bounds_mm
    margin = 0.05 * (high - low)  # 5 % of the points fall outside -> the fill path is timed too
    points = rng.uniform(low - margin, high + margin, size=(1_000_000, 3))
    sample_s, sample_cpu = median_seconds(lambda: img.sample(points), repeats=5)
    print(f"sample 1,000,000 points:   {1e3 * sample_s:.0f} ms wall, {1e3 * sample_cpu:.0f} ms CPU   "
          f"target < 1000 ms   {'OK' if sample_s < 1.0 else 'SLOW'}")
    if os.getloadavg()[0] > (os.cpu_count() or 1):
        print(f"note: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; wall times are inflated")


if __name__ == "__main__":
    main()
