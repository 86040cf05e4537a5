"""Benchmark: every centerline network of ../shared/data through the pipeline, as a new user runs it.

Run by hand::

    .venv/bin/python benchmarks/bench_corpus.py [--nodes 48] [--density 0.25] [--extensions R]
        [--checkmesh | --parts] [--only SUBSTRING[,...]] [--exclude SUBSTRING[,...]] [--timeout S] [--json OUT]

Each network runs in its own subprocess (a crash or a timeout is a result, not the end of
the benchmark) through :mod:`vascmesh.pipeline` -- load (with input conditioning), fit,
correct, mesh -- as ``vascmesh mesh`` does; with ``--checkmesh`` the OpenFOAM case is
written and ``checkMesh -allGeometry -allTopology`` run on it (OpenFOAM v1912 needed).
Printed per network: hexahedra, min / mean scaled Jacobian, inverted cells, corrections
(count and kinds), the largest in radii, the share of the network's length they touch,
the model's distance to the data outside the corrected places (p95, radii), CPU
seconds, peak memory, the checkMesh verdict; then the success rate.  With ``--parts`` the
mesh is not assembled: the furcation blocks and the vessel sweeps are measured one by one
with the project's own checkMesh measures (:func:`run_parts`), which is how a BraVa
network is checked at the defaults (~28 M hexahedra) on a small machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "centerlines"
#: length units of the files that are not in mm (MANIFEST.tsv)
UNITS = {"centerlinesCAROTID.vtk": "m", "KD_lima_model_2_centerline.vtp": "cm"}
SUFFIXES = (".swc", ".vtk", ".vtp", ".gxl.xml")


def corpus() -> list[Path]:
    files = []
    for path in sorted(DATA.rglob("*")):
        name = path.name
        if path.is_file() and (name.endswith(SUFFIXES) or name == "vertices.csv" or name.endswith("_nds.txt")
                               or name == "ideal_model.txt"):
            files.append(path)
    return files


def _poor_regions(mesh, below: float = 0.3):
    import numpy as np

    mins = np.full(len(mesh.regions), np.inf)
    np.minimum.at(mins, mesh.cell_region, mesh.cell_quality)
    return [mesh.regions[i] for i in np.flatnonzero(mins < below)]


def run_one(path: str, nodes: int, density: float, extensions, checkmesh: bool) -> dict:
    """The pipeline on one file, in this process; returns the figures."""
    from threadpoolctl import threadpool_limits

    from vascmesh import pipeline

    start = time.process_time()
    units = UNITS.get(Path(path).name, "mm")
    with threadpool_limits(1):
        network = pipeline.load(path, units=units)
        model = pipeline.fit(network)
        result = pipeline.mesh(model, nodes=nodes, density=density, extensions=extensions, allow_invalid=True,
                               keep_parts=False, workers=1)
    cpu = time.process_time() - start
    report = result.report()
    within = pipeline.corrections_within(result.corrections, network)
    record = {
        "file": str(Path(path).relative_to(DATA)),
        "hexahedra": report["hexahedra"],
        "sj_min": report["scaled_jacobian"]["min"],
        "sj_mean": report["scaled_jacobian"]["mean"],
        "inverted": report["scaled_jacobian"]["n_nonpositive"],
        "corrections": len(result.corrections),
        "kinds": sorted({c.kind for c in result.corrections}),
        "poor_regions": [f"{k} {i}" for k, i in _poor_regions(result.mesh)],
        "largest_correction_radii": report["largest_correction_radii"],
        "corrected_length_fraction": within["fraction"],
        "fit_p95_radii": pipeline.fit_accuracy(result)["p95"] if extensions is None else None,
        "cpu_s": cpu,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    if checkmesh:
        import shutil
        import tempfile

        from vascmesh.export.openfoam import write_case

        case = Path(tempfile.mkdtemp(prefix="vascmesh-corpus-")) / "case"
        try:
            if record["inverted"]:
                raise RuntimeError("not written: inverted cells")
            write_case(result.mesh, case)
            env = dict(os.environ, WM_PROJECT_DIR="/usr/share/openfoam")
            out = subprocess.run(["checkMesh", "-allGeometry", "-allTopology", "-case", str(case)],
                                 capture_output=True, text=True, env=env).stdout
            failed = [line.strip() for line in out.splitlines() if "***" in line]
            record["checkmesh"] = "OK" if ("Mesh OK" in out and not failed) else "; ".join(failed)[:300] or "no verdict"
        except Exception as exc:  # the case writer's refusal is a result of this network
            record["checkmesh"] = f"case not written: {exc}"[:200]
        finally:
            shutil.rmtree(case.parent, ignore_errors=True)
    return record


def run_parts(path: str, nodes: int, density: float) -> dict:
    """The corrections and every part, each measured on its own with checkMesh's measures
    (:mod:`vascmesh.mesh.solver_quality`), without assembling the mesh: a BraVa network at
    the defaults is ~28 M hexahedra, too many to assemble and checkMesh on a small machine.
    The faces between a block and a vessel are not measured."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    from vascmesh import pipeline
    from vascmesh.mesh.correct import correct
    from vascmesh.mesh.parts import MeshOptions, MeshParts, is_swept, sweep_vessel
    from vascmesh.mesh.section import swept_hexahedra
    from vascmesh.mesh.solver_quality import MAX_SKEWNESS, NON_ORTHOGONALITY_ERROR, solver_quality

    start = time.process_time()
    units = UNITS.get(Path(path).name, "mm")
    with threadpool_limits(1):
        network = pipeline.load(path, units=units)
        model = pipeline.fit(network)
        options = MeshOptions(nodes, density)
        corrected = correct(model, options, workers=1)
        blocks = corrected.furcation_parts
        meshed = corrected.model
        parts = MeshParts(options, options.template, furcations=[blocks[f] for f in range(len(meshed.furcations))])
        outlet_of = parts.outlet_of()
        quads = options.template.quads
        measures = [block.solver for block in blocks.values()]
        qualities = [np.concatenate(block.quality) for block in blocks.values()]
        regions = [("furcation", fid) for fid in blocks]
        for v in meshed.vessels:
            if not is_swept(v):
                continue
            up = outlet_of.get(v.id)
            part = sweep_vessel(v, options.template, density, None if up is None else (blocks[up[0]], up[1]),
                                blocks[v.downstream_furcation] if v.downstream_furcation >= 0 else None)
            sections, n, _ = part.points.shape
            rows = np.arange(sections * n).reshape(sections, n)
            hexes = swept_hexahedra(rows, quads)
            interface = np.zeros(sections * n, dtype=bool)
            interface[rows[0]] = interface[rows[-1]] = True
            measures.append(solver_quality(part.points.reshape(-1, 3), hexes, interface))
            qualities.append(part.quality.ravel())
            regions.append(("vessel", v.id))
    cpu = time.process_time() - start
    corrections = list(network.corrections) + list(corrected.corrections)
    mins = [float(q.min()) for q in qualities]
    tets = sum(m.tet_errors for m in measures)
    pyramids = sum(m.pyramid_errors for m in measures)
    skew = max(m.max_skewness for m in measures)
    orth = max(m.max_non_orthogonality_deg for m in measures)
    failed = [f"{tets} face tets"] if tets else []
    failed += [f"{pyramids} face pyramids"] if pyramids else []
    failed += [f"max skewness {skew:.2f}"] if skew >= MAX_SKEWNESS else []
    failed += [f"non-orthogonality {orth:.1f} deg"] if orth >= NON_ORTHOGONALITY_ERROR else []
    return {
        "file": str(Path(path).relative_to(DATA)),
        "hexahedra": int(sum(q.size for q in qualities)),
        "sj_min": min(mins),
        "sj_mean": float(sum(q.sum() for q in qualities) / sum(q.size for q in qualities)),
        "inverted": int(sum((q <= 0).sum() for q in qualities)),
        "corrections": len(corrections),
        "kinds": sorted({c.kind for c in corrections}),
        "poor_regions": [f"{k} {i}" for (k, i), m in zip(regions, mins) if m < 0.3],
        "largest_correction_radii": float(max((c.deviation_radii for c in corrections), default=0.0)),
        "corrected_length_fraction": pipeline.corrections_within(corrections, network)["fraction"],
        "fit_p95_radii": None,
        "cpu_s": cpu,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "checkmesh": "OK" if not failed else "; ".join(failed),
        "max_skewness": skew,
        "max_non_orthogonality_deg": orth,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=48)
    parser.add_argument("--density", type=float, default=0.25)
    parser.add_argument("--extensions", type=float, default=None)
    parser.add_argument("--checkmesh", action="store_true")
    parser.add_argument("--only", default=None, help="run the files whose path contains this (or one of these, "
                        "comma-separated)")
    parser.add_argument("--exclude", default=None, help="skip the files whose path contains this (or one of "
                        "these, comma-separated)")
    parser.add_argument("--timeout", type=float, default=1800.0)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--parts", action="store_true",
                        help="measure every part on its own (checkMesh's measures), no assembly, no checkMesh")
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.parts and (args.checkmesh or args.extensions is not None):
        parser.error("--parts measures the parts of the mesh without extensions; leave out --checkmesh / --extensions")
    if args.one:
        record = (run_parts(args.one, args.nodes, args.density) if args.parts
                  else run_one(args.one, args.nodes, args.density, args.extensions, args.checkmesh))
        print(json.dumps(record))
        return
    if not DATA.is_dir():
        print(f"no shared data at {DATA}")
        return
    rows = []
    for path in corpus():
        if (args.only and not any(part in str(path) for part in args.only.split(","))) or (args.exclude and any(
                part in str(path) for part in args.exclude.split(","))):
            continue
        cmd = [sys.executable, __file__, "--one", str(path), "--nodes", str(args.nodes), "--density", str(args.density)]
        if args.extensions is not None:
            cmd += ["--extensions", str(args.extensions)]
        if args.checkmesh:
            cmd.append("--checkmesh")
        if args.parts:
            cmd.append("--parts")
        t0 = time.perf_counter()
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
            line = next((ln for ln in run.stdout.splitlines()[::-1] if ln.startswith("{")), None)
            row = json.loads(line) if line else {"file": str(path.relative_to(DATA)),
                                                  "error": (run.stderr.strip().splitlines() or ["?"])[-1][:300]}
        except subprocess.TimeoutExpired:
            row = {"file": str(path.relative_to(DATA)), "error": f"timeout after {args.timeout:.0f} s"}
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
        if "error" in row:
            print(f"{row['file']:55s} ERROR {row['error']}", flush=True)
        else:
            print(f"{row['file']:55s} {row['hexahedra']:>10d} hex  SJ min {row['sj_min']:.3f} mean {row['sj_mean']:.3f}"
                  f"  inv {row['inverted']}  corr {row['corrections']:3d} (max {row['largest_correction_radii']:.2f} r,"
                  f" {100 * row['corrected_length_fraction']:.1f} % of length)"
                  f"  fit p95 {row['fit_p95_radii'] if row['fit_p95_radii'] is None else round(row['fit_p95_radii'], 3)} r"
                  f"  {row['cpu_s']:.0f} s CPU {row['peak_mb']:.0f} MB"
                  + (f"  checkMesh{' (measured on the parts)' if args.parts else ''} {row['checkmesh']}"
                     if "checkmesh" in row else "")
                  + f"  [{', '.join(row['kinds'])}]"
                  + (f"  under 0.3: {', '.join(row['poor_regions'][:8])}" if row.get("poor_regions") else ""), flush=True)
    ok = [r for r in rows if "error" not in r and r["inverted"] == 0]
    good = [r for r in ok if r["sj_min"] >= 0.3 and r.get("checkmesh", "OK") == "OK"]
    print(f"\n{len(ok)}/{len(rows)} meshed without an inverted cell; {len(good)}/{len(rows)} also with min scaled "
          f"Jacobian >= 0.3{' and checkMesh OK' if args.checkmesh else ''}"
          f"{' and checkMesh measures OK on every part' if args.parts else ''}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
