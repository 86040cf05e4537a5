"""ICA mesh convergence: inlet pressure, flow split and wall shear stress at several resolutions.

Runs by hand (it solves several steady cases to convergence: about an hour on two busy
cores for the default series):

    .venv/bin/python benchmarks/bench_cfd.py                      # default series
    .venv/bin/python benchmarks/bench_cfd.py --series 16:0.5:2,2 24:0.4:2,2 --keep /tmp/ica-cases

Each resolution ``NODES:DENSITY:C1,C2`` is meshed from
``../shared/data/centerlines/vascularmd/example_centerline_ICA.swc`` (``vascmesh.mesh.build``
with flow extensions of 5 radii), written with :func:`vascmesh.export.openfoam.write_case`
(steady laminar simpleFoam, the same numerics for every mesh except the laplacian scheme,
which the case picks from each mesh's non-orthogonality; 0.2 m/s mean parabolic inflow,
p = 0 at the outlets, Newtonian blood) and solved with simpleFoam until the residual
controls stop it. The case's function objects are read back with
:func:`vascmesh.export.foam_report.case_report`:

- inlet pressure (Pa, area average at the inlet cap and at the anatomical inlet section);
- flow split (each outlet's share of the inflow, %);
- area-weighted mean wall shear stress over the wall (Pa).

It prints one row per mesh, the differences from the finest mesh, the smallest mesh
within 1 % (pressure) / 0.3 percentage points (split) / 5 % (WSS) of the finest, and a
Richardson extrapolation of the inlet pressure from the three finest meshes (Celik et
al. 2008, J. Fluids Eng. 130:078001: apparent order by fixed-point iteration for
non-uniform refinement ratios r = (N_fine / N_coarse)^(1/3)).

Measured (OpenFOAM v1912, one core of a shared 2-core machine, this script's defaults;
seconds are wall time of simpleFoam):

    resolution       cells  iterations  seconds  p_inlet Pa  p_anat Pa  split % (outlet 0/1/2)   WSS Pa
    16:0.5:2,2       28960     107         21     1779.40    1763.85   58.602 / 16.273 / 25.125  5.6776
    24:0.4:2,2       59928     111         32     1759.39    1744.44   58.532 / 16.320 / 25.149  5.6889
    32:0.3:3,3      154368     132        232     1751.53    1736.85   58.478 / 16.378 / 25.144  5.7611
    48:0.25:4,4     381216     174        919     1748.78    1734.57   58.458 / 16.418 / 25.124  5.7966

    vs the finest: 29 k cells 1.75 % / 0.145 pp / 2.05 %; 60 k cells 0.61 % / 0.099 pp / 1.86 %
    (the smallest within 1 % / 0.3 pp / 5 %); 154 k cells 0.16 % / 0.040 pp / 0.61 %.
    Richardson (three finest): 1747.12 Pa, apparent order 3.25, finest within 0.095 %.
    Flux imbalance 7e-9 to 7e-8; max non-orthogonality 51.8-55.9 degrees (plain corrected).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ICA = ROOT.parent / "shared" / "data" / "centerlines" / "vascularmd" / "example_centerline_ICA.swc"
DEFAULT_SERIES = ["16:0.5:2,2", "24:0.4:2,2", "32:0.3:3,3", "48:0.25:4,4"]


def parse_resolution(text: str) -> tuple[int, float, tuple[int, int]]:
    nodes, density, counts = text.split(":")
    c1, c2 = (int(c) for c in counts.split(","))
    return int(nodes), float(density), (c1, c2)


def richardson(values: list[float], cells: list[int]) -> tuple[float, float] | None:
    """(extrapolated value, apparent order) from the three finest meshes (Celik et al. 2008)."""
    if len(values) < 3:
        return None
    (f3, f2, f1), (n3, n2, n1) = values[-3:], cells[-3:]  # 1 finest
    r21, r32 = (n1 / n2) ** (1 / 3), (n2 / n3) ** (1 / 3)
    e21, e32 = f2 - f1, f3 - f2
    if e21 == 0 or e32 == 0 or e32 / e21 <= 0:
        return None  # oscillatory or exact: no apparent order
    s = 1.0
    order = abs(math.log(abs(e32 / e21))) / math.log(r21)
    for _ in range(100):
        q = math.log((r21 ** order - s) / (r32 ** order - s))
        order = abs(math.log(abs(e32 / e21)) + q) / math.log(r21)
    return f1 + (f1 - f2) / (r21 ** order - 1), order


def run(source: Path, series, folder: Path, velocity: float, extensions: float, iterations: int) -> list[dict]:
    from vascmesh.export import openfoam
    from vascmesh.export.foam_report import case_report
    from vascmesh.io import read
    from vascmesh.mesh import build
    from vascmesh.model import add_flow_extensions, fit

    model = add_flow_extensions(fit(read(source)), extensions)
    rows = []
    for text in series:
        nodes, density, counts = parse_resolution(text)
        mesh = build(model, nodes=nodes, density=density, counts=counts)
        case = folder / f"ica_{nodes}_{density:g}_{counts[0]}_{counts[1]}"
        openfoam.write_case(mesh, case, inlet_velocity=velocity, extension_radii=extensions, iterations=iterations)
        meta = openfoam.read_case_metadata(case)
        start = time.perf_counter()
        solved = openfoam.run_openfoam("simpleFoam", case, timeout=6 * 3600)
        seconds = time.perf_counter() - start
        log = solved.stdout
        (case / "log.simpleFoam").write_text(log + solved.stderr)
        converged = re.search(r"SIMPLE solution converged in (\d+) iterations", log)
        report = case_report(case)
        inlet = meta["inlets"][0]
        row = {
            "resolution": text, "cells": mesh.n_cells, "seconds": seconds,
            "iterations": int(converged.group(1)) if converged else iterations, "converged": bool(converged),
            "p_inlet": report.pressure_pa[inlet],
            "p_anatomical_inlet": report.anatomical_pressure_pa.get(f"anatomical_{inlet}", float("nan")),
            "split": dict(report.split_percent), "wss": report.wss.mean_pa,
            "imbalance": report.flux_imbalance,
            "non_orthogonality": meta["schemes"]["max_non_orthogonality"],
            "laplacian": meta["schemes"]["laplacian"],
        }
        rows.append(row)
        state = "" if converged else " (not converged)"
        print(f"  {text:14s} {mesh.n_cells:8d} cells  {row['iterations']:5d} it{state}"
              f"  {seconds:7.0f} s  p_in {row['p_inlet']:8.2f} Pa  WSS {row['wss']:.4f} Pa  "
              f"split {', '.join(f'{v:.3f}' for v in row['split'].values())} %  "
              f"non-orth {row['non_orthogonality']:.1f} deg", flush=True)
    return rows


def summarise(rows: list[dict]) -> None:
    finest = rows[-1]
    print("\nresolution        cells    p_inlet Pa  dp/p_fine  p_anat Pa  max dsplit pp   WSS Pa  dWSS/WSS_fine")
    ok = None
    for row in rows:
        dp = abs(row["p_inlet"] - finest["p_inlet"]) / abs(finest["p_inlet"])
        dsplit = max(abs(row["split"][k] - finest["split"][k]) for k in finest["split"])
        dwss = abs(row["wss"] - finest["wss"]) / finest["wss"]
        within = dp <= 0.01 and dsplit <= 0.3 and dwss <= 0.05
        if within and ok is None and row is not finest:
            ok = row
        print(f"{row['resolution']:14s} {row['cells']:8d}  {row['p_inlet']:10.2f}  {100 * dp:8.3f} %  "
              f"{row['p_anatomical_inlet']:9.2f}  {dsplit:12.3f}  {row['wss']:8.4f}  {100 * dwss:8.3f} %"
              f"{'  <- within 1 % / 0.3 pp / 5 %' if within and row is not finest else ''}")
    if ok is not None:
        print(f"\nsmallest mesh within 1 % / 0.3 pp / 5 % WSS of the finest: {ok['resolution']} ({ok['cells']} cells)")
    else:
        print("\nno coarser mesh is within 1 % / 0.3 pp / 5 % WSS of the finest")
    extrapolated = richardson([r["p_inlet"] for r in rows], [r["cells"] for r in rows])
    if extrapolated is not None:
        value, order = extrapolated
        print(f"Richardson (three finest): inlet pressure -> {value:.2f} Pa, apparent order {order:.2f}; finest "
              f"within {100 * abs(finest['p_inlet'] - value) / abs(value):.3f} %")
    print("flux imbalance (|sum Q| / inflow): " + ", ".join(f"{r['imbalance']:.1e}" for r in rows))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--series", nargs="+", default=DEFAULT_SERIES, help="NODES:DENSITY:C1,C2 resolutions, "
                        "coarse to fine")
    parser.add_argument("--velocity", type=float, default=0.2, help="mean inlet velocity, m/s")
    parser.add_argument("--extensions", type=float, default=5.0, help="flow extensions, radii")
    parser.add_argument("--iterations", type=int, default=4000, help="most SIMPLE iterations")
    parser.add_argument("--keep", type=Path, default=None, help="keep the cases in this folder")
    parser.add_argument("--input", type=Path, default=ICA, help="centerline file (default: the vascularmd ICA)")
    args = parser.parse_args(argv)
    from vascmesh.export.openfoam import openfoam_environment

    if not args.input.exists():
        print(f"skipped: {args.input} is not there (../shared/data)")
        return 0
    if openfoam_environment() is None:
        print("skipped: OpenFOAM is not installed (make openfoam)")
        return 0
    print(f"ICA convergence: {args.input.name}, {args.velocity:g} m/s mean parabolic inflow, p = 0 outlets, "
          f"extensions {args.extensions:g} radii")
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        rows = run(args.input, args.series, args.keep, args.velocity, args.extensions, args.iterations)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            rows = run(args.input, args.series, Path(tmp), args.velocity, args.extensions, args.iterations)
    summarise(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
