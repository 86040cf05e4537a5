"""Property-based: random SWC forests -> read / write / info invariants.

Hypothesis draws a parent array (several roots allowed), the line order, 0- or
1-based ids with gaps, tabs or spaces, comments, and positions/radii; the counts
are computed here from the parent array with a plain walk, independently of
vascmesh's vectorised topology.
"""

from __future__ import annotations

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from vascmesh import io
from vascmesh.cli import app


@st.composite
def swc_forests(draw):
    n = draw(st.integers(1, 60))
    parent = [-1]
    for i in range(1, n):
        root = draw(st.booleans()) and draw(st.integers(0, 9)) == 0
        parent.append(-1 if root else draw(st.integers(max(0, i - 8), i - 1)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # Children grow from their parent by 0.5 to 5 mm in a random direction: no two
    # points coincide (which the reader would merge, on purpose).
    positions = np.empty((n, 3))
    for i in range(n):
        base = positions[parent[i]] if parent[i] >= 0 else rng.uniform(-100, 100, 3)
        step = rng.normal(size=3)
        positions[i] = base + step / np.linalg.norm(step) * rng.uniform(0.5, 5.0) * (parent[i] >= 0)
    # Radii of 0.3 mm or more: smaller ones on a small network trip the (intended) cm warning.
    radii = rng.uniform(0.3, 5.0, n)
    first_id = draw(st.sampled_from([0, 1]))
    ids = first_id + np.cumsum(rng.integers(1, 3, n)) - 1 if draw(st.booleans()) else first_id + np.arange(n)
    order = rng.permutation(n) if draw(st.booleans()) else np.arange(n)
    separators = draw(st.lists(st.sampled_from([" ", "\t", "  ", " \t"]), min_size=1, max_size=3))
    return np.array(parent), positions, radii, ids, order, separators


def swc_text(parent, positions, radii, ids, order, separators) -> str:
    lines = ["# random SWC forest", ""]
    for k, i in enumerate(order):
        sep = separators[k % len(separators)]
        p = ids[parent[i]] if parent[i] >= 0 else -1
        fields = [str(ids[i]), "3", *(repr(float(v)) for v in positions[i]), repr(float(radii[i])), str(p)]
        lines.append(sep.join(fields) + ("  # tip" if k % 7 == 3 else ""))
    return "\n".join(lines) + "\n"


def expected_counts(parent):
    n = len(parent)
    children = [[] for _ in range(n)]
    for i, p in enumerate(parent):
        if p >= 0:
            children[p].append(i)
    roots = [i for i in range(n) if parent[i] < 0]
    out = [len(c) for c in children]
    key = [parent[i] < 0 or out[i] != 1 for i in range(n)]
    furcations = {}
    for d in out:
        if d >= 2:
            furcations[str(d)] = furcations.get(str(d), 0) + 1
    return {
        "points": n,
        "inlets": sum(1 for r in roots if out[r] > 0),
        "outlets": sum(1 for i in range(n) if parent[i] >= 0 and out[i] == 0),
        "furcations": dict(sorted(furcations.items())),
        "branches": sum(out[i] for i in range(n) if key[i]),
        "trees": len(roots),
        "loops": 0,
    }


runner = CliRunner()


@settings(max_examples=60, deadline=None)
@given(swc_forests())
def test_random_swc_read_write_info(tmp_path_factory, forest):
    parent, positions, radii, ids, order, separators = forest
    folder = tmp_path_factory.mktemp("swc")
    path = folder / "forest.swc"
    path.write_text(swc_text(*forest))

    net = io.read(path)
    # The reader keeps the file's line order: line k holds point order[k].
    np.testing.assert_array_equal(net.positions, positions[order])
    np.testing.assert_array_equal(net.radii, radii[order])
    line_of = np.empty(len(order), dtype=np.int64)
    line_of[order] = np.arange(len(order))
    expected_edges = {(int(line_of[p]), int(line_of[i])) for i, p in enumerate(parent) if p >= 0}
    assert {tuple(e) for e in net.edges.tolist()} == expected_edges
    assert net.warnings == ()

    record = json.loads(runner.invoke(app, ["info", str(path), "--json"]).stdout)
    counts = expected_counts(parent)
    assert {k: record[k] for k in counts} == counts
    assert record["radius_mm"] == [float(radii.min()), float(radii.max())]

    # write -> read: the same points, radii and edges (matched by position).
    out = folder / "again.swc"
    io.write(net, out)
    again = io.read(out)
    assert again.n_points == net.n_points
    ka, kb = np.lexsort(net.positions.T), np.lexsort(again.positions.T)
    np.testing.assert_array_equal(again.positions[kb], net.positions[ka])
    np.testing.assert_array_equal(again.radii[kb], net.radii[ka])
    to_again = np.empty(net.n_points, dtype=np.int64)
    to_again[ka] = kb
    assert {tuple(e) for e in to_again[net.edges].tolist()} == {tuple(e) for e in again.edges.tolist()}
    assert again.topology().summary() == net.topology().summary()
