"""Fuzz campaign: every reader and the CLI on >= 20 000 hostile files, in subprocesses.

Usage::

    .venv/bin/python benchmarks/fuzz_corpus.py [--cases 20000] [--cli 600] [--seed 14] [--memory-gib 3]

Runs the issue-14 reproducers, ``--cases`` mutated files spread over every seed format
(SWC, ideal text, node/edge pairs, VesselGraph CSV, GXL, legacy VTK ASCII / binary /
5.1, VTP appended / zlib, STL, PLY, OBJ, VTP / VTK surfaces, MHA / MHD, NRRD raw /
gzip / bzip2 / text / hex / detached, NIfTI / .nii.gz) through the Python readers, and
``--cli`` mutated files through the console commands (``info``, ``convert``, ``model``,
``mesh``, ``extract``, ``slice``), each case in a worker subprocess under an address-space
limit (RLIMIT_AS) and a time limit (``tests/_fuzz.py``).  Prints per reader and per
command how many cases gave each outcome (ok, error, wrong, traceback, memory, crash,
hang), the slowest cases and every failure; exits 1 if there is any failure.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import _fuzz  # noqa: E402

OUTCOMES = ("ok", "error", "wrong", "traceback", "memory", "crash", "hang")


def _table(title: str, rows: dict) -> None:
    print(f"\n{title}")
    print(f"{'reader / command':34s} " + " ".join(f"{o:>9s}" for o in ("cases",) + OUTCOMES))
    total = dict.fromkeys(OUTCOMES, 0)
    for name in sorted(rows):
        counts = rows[name]
        for o in OUTCOMES:
            total[o] += counts.get(o, 0)
        print(f"{name:34s} {sum(counts.values()):9d} " + " ".join(f"{counts.get(o, 0):9d}" for o in OUTCOMES))
    print(f"{'all':34s} {sum(total.values()):9d} " + " ".join(f"{total[o]:9d}" for o in OUTCOMES))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=20_000, help="mutated files through the readers")
    parser.add_argument("--cli", type=int, default=600, help="mutated files through CLI commands")
    parser.add_argument("--seed", type=int, default=14)
    parser.add_argument("--memory-gib", type=float, default=3.0, help="RLIMIT_AS of the worker")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds per reader case")
    parser.add_argument("--cli-timeout", type=float, default=120.0, help="seconds per CLI case")
    args = parser.parse_args()

    start = time.perf_counter()
    base = _fuzz.seeds()
    runner = _fuzz.Runner(memory_bytes=int(args.memory_gib * 2**30), timeout=args.timeout)
    failures, slow = [], []
    try:
        reproducers = _fuzz.reproducers()
        results = [runner.run(c) for c in reproducers]
        wrong_outcome = [(c, r) for c, r in zip(reproducers, results) if r["outcome"] != c.expect]
        print(f"reproducers: {len(reproducers)}, {len(reproducers) - len(wrong_outcome)} with the required outcome")
        for case, result in wrong_outcome:
            print(f"  REPRODUCER {case.id}: expected {case.expect}, got {result['outcome']}: {result['detail']}")

        cases = base + _fuzz.mutated_cases(args.cases, args.seed, base)
        reader_results = []
        for k, case in enumerate(cases):
            result = runner.run(case)
            reader_results.append(result)
            slow.append((result["seconds"], case.id))
            if result["outcome"] in _fuzz.FAILURES:
                failures.append((case, result))
            if (k + 1) % 2000 == 0:
                print(f"  ... {k + 1} reader cases, {time.perf_counter() - start:.0f} s", flush=True)
        _table(f"readers ({len(cases)} cases: {len(base)} seeds + {args.cases} mutated)",
               _fuzz.summarise(reader_results, cases))

        cli = _fuzz.cli_cases(base, args.cli, args.seed)
        cli_results = []
        for case in cli:
            result = runner.run(case, timeout=args.cli_timeout)
            cli_results.append(result)
            slow.append((result["seconds"], case.id + " " + case.kind))
            if result["outcome"] in _fuzz.FAILURES:
                failures.append((case, result))
        by_command = {}
        for case, result in zip(cli, cli_results):
            import json

            command = "cli " + json.loads(case.kind[4:])[0]
            row = by_command.setdefault(command, {})
            row[result["outcome"]] = row.get(result["outcome"], 0) + 1
        _table(f"CLI ({len(cli)} cases)", by_command)
    finally:
        runner.close()

    total = len(reproducers) + len(cases) + len(cli)
    print(f"\n{total} cases in {time.perf_counter() - start:.0f} s, {runner.restarts} worker start(s), "
          f"memory limit {args.memory_gib:g} GiB")
    print("slowest cases: " + ", ".join(f"{case} {seconds:.2f} s" for seconds, case in sorted(slow)[-5:]))
    for case, result in failures:
        print(f"FAILURE {case.id} [{case.kind}] {result['outcome']}: {result['detail'][-1500:]}")
    print(f"{len(failures)} failure(s); {len(wrong_outcome)} reproducer(s) with the wrong outcome")
    return 1 if failures or wrong_outcome else 0


if __name__ == "__main__":
    raise SystemExit(main())
