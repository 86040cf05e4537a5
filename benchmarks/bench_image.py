"""Image benchmarks (run by hand): a 400 x 400 oblique slice (target < 20 ms) and
``Image.sample`` of 1 million world points (target < 1 s).

    .venv/bin/python benchmarks/bench_image.py [IMAGE]

Uses the VMTK aorta CTA from ../shared/data when present (else a generated
256^3 float32 volume), and prints the median of repeated runs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from vascmesh import image as vimage

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "images" / "vmtk" / "aorta.mha"


def median_seconds(function, repeats: int) -> float:
    function()  # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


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
    slice_s = median_seconds(lambda: vimage.slice(img, img.center_mm, normal, size_mm=40.0,
                                                  spacing_mm=spacing_mm), repeats=30)
    print(f"slice 400 x 400 (oblique): {1e3 * slice_s:.1f} ms   target < 20 ms   "
          f"{'OK' if slice_s < 0.020 else 'SLOW'}")
    rng = np.random.default_rng(1)
    low, high = img.bounds_mm
    margin = 0.05 * (high - low)  # 5 % of the points fall outside -> the fill path is timed too
    points = rng.uniform(low - margin, high + margin, size=(1_000_000, 3))
    sample_s = median_seconds(lambda: img.sample(points), repeats=5)
    print(f"sample 1,000,000 points:   {1e3 * sample_s:.0f} ms   target < 1000 ms   "
          f"{'OK' if sample_s < 1.0 else 'SLOW'}")


if __name__ == "__main__":
    main()
