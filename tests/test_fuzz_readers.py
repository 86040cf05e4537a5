"""Fuzz sample (issue 14): every reader and the CLI on mutated files, in a subprocess under a memory
and a time limit, so a crash, a hang or a memory blow-up is caught instead of killing pytest.

This is a seeded sample sized for the test suite (about 35 s); ``benchmarks/fuzz_corpus.py`` runs
the full campaign (>= 20 000 cases).  ``VASCMESH_FUZZ_SEED=N`` draws another sample.
"""

from __future__ import annotations

import os

import pytest

import _fuzz

SEED = int(os.environ.get("VASCMESH_FUZZ_SEED", "14"))


@pytest.fixture(scope="module")
def runner():
    run = _fuzz.Runner(memory_bytes=3 << 30, timeout=60.0)
    yield run
    run.close()


def _failures(cases, results):
    return [f"{c.id} [{c.kind}] {r['outcome']}: {r['detail'][-600:]}" for c, r in zip(cases, results)
            if r["outcome"] in _fuzz.FAILURES]


def test_reproducers_in_a_subprocess(runner):
    """Each hostile file of the issue under the memory limit: the required outcome, no crash."""
    cases = _fuzz.reproducers()
    results = [runner.run(c) for c in cases]
    wrong = [f"{c.id}: expected {c.expect}, got {r['outcome']} ({r['detail'][:300]})"
             for c, r in zip(cases, results) if r["outcome"] != c.expect]
    assert not wrong, "\n".join(wrong)


def test_seeds_are_read(runner):
    """The unmutated seeds of every format are accepted (the mutations start from valid files)."""
    cases = _fuzz.seeds()
    results = [runner.run(c) for c in cases]
    assert [c.id for c, r in zip(cases, results) if r["outcome"] != "ok"] == []


def test_mutated_files_through_every_reader(runner):
    cases = _fuzz.mutated_cases(2000, SEED)
    results = [runner.run(c) for c in cases]
    assert not _failures(cases, results), "\n".join(_failures(cases, results))
    table = _fuzz.summarise(results, cases)
    assert len(table) == len(_fuzz.seeds())  # every reader was exercised
    assert sum(row.get("ok", 0) for row in table.values()) > 50  # and the sample reaches the accepting paths


def test_mutated_files_through_the_cli(runner):
    commands = {
        "network": [["info", "{file}"], ["convert", "{file}", "{dir}/out.swc"],
                    ["mesh", "{file}", "-o", "{dir}/o.vtu", "--nodes", "8", "--density", "1"]],
        "surface": [["extract", "{file}", "-o", "{dir}/c.swc"]],
        "image": [["info", "{file}"], ["slice", "{file}", "--origin", "0,0,0", "--normal", "0,0,1", "-o",
                                       "{dir}/s.png"]],
    }
    cases = _fuzz.cli_cases(_fuzz.seeds(), 40, SEED, commands)
    results = [runner.run(c, timeout=120.0) for c in cases]
    assert not _failures(cases, results), "\n".join(_failures(cases, results))
