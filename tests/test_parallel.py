"""Parts built in worker processes (vascmesh.parallel): the same mesh, bit for bit, as a serial build."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import vascmesh.parallel as parallel
from vascmesh import pipeline
from vascmesh.cli import app
from vascmesh.errors import VascmeshError

MESH_ARRAYS = ("points", "hexahedra", "cell_quality", "cell_region", "cell_section", "boundary_faces",
               "boundary_patch")


def test_map_parts_keeps_the_items_order_and_runs_in_workers():
    import os

    items = list(range(12))
    out = parallel.map_parts(lambda x: (x * x, os.getpid()), items, workers=2, order=items[::-1])
    assert [v for v, _ in out] == [x * x for x in items]
    assert {pid for _, pid in out} != {os.getpid()}  # computed in the workers
    seen = []
    parallel.map_parts(abs, items, workers=2, on_result=lambda done, total: seen.append((done, total)))
    assert seen == [(k, 12) for k in range(1, 13)]
    # too few items, or one worker: in this process
    assert parallel.map_parts(lambda x: os.getpid(), [0, 1], workers=2) == [os.getpid()] * 2
    assert parallel.map_parts(lambda x: os.getpid(), items, workers=1) == [os.getpid()] * 12


def test_map_parts_raises_the_first_failing_items_error():
    def fail_some(x):
        if x in (3, 9):
            raise ValueError(f"item {x}")
        return x

    for workers in (1, 2):
        with pytest.raises(ValueError, match="item 3"):
            parallel.map_parts(fail_some, range(12), workers=workers)


def test_workers_use_one_blas_thread():
    from threadpoolctl import threadpool_info

    threads = parallel.map_parts(lambda _: sorted({p["num_threads"] for p in threadpool_info()}), range(8),
                                 workers=2)
    assert all(t in ([], [1]) for t in threads)
    with parallel.blas_threads(1):
        assert all(p["num_threads"] == 1 for p in threadpool_info())


def test_resolve_workers():
    cores = parallel.available_cores()
    assert parallel.resolve_workers(None) == cores == parallel.resolve_workers(0)
    assert parallel.resolve_workers(3) == 3
    assert parallel.resolve_workers(-1) == max(1, cores - 1)
    with pytest.raises(VascmeshError):
        parallel.resolve_workers("two")
    with pytest.raises(VascmeshError):
        parallel.resolve_workers(1.5)


# a planar then an out-of-plane pair of bifurcations below a first one (ideal-network format)
TREE = """0 20 2.0 21 0 -1
1 15 1.6 16 30 0
2 15 1.6 16 -30 0
3 12 1.3 13 30 1
4 12 1.3 13 -30 1
5 12 1.3 13 30 2 90
6 12 1.3 13 -30 2 90
"""


@pytest.mark.parametrize("name", ["tree", "stress_trifurcation_planar.txt"])
def test_parallel_mesh_equals_serial_bit_for_bit(examples, tmp_path, monkeypatch, name):
    """A tree of 3 bifurcations, and a planar trifurcation (an n-furcation block that the
    correction ladder rebuilds: the prebuilt block is replaced by the corrected one)."""
    # every block and sweep through the pool, even for these small networks
    monkeypatch.setattr(parallel, "MIN_PARALLEL_ITEMS", 1)
    source = examples / name
    if name == "tree":
        source = tmp_path / "tree.txt"
        source.write_text(TREE)
    model = pipeline.fit(pipeline.load(source))
    serial = pipeline.mesh(model, nodes=16, density=0.5, workers=1)
    forked = pipeline.mesh(model, nodes=16, density=0.5, workers=2)
    for key in MESH_ARRAYS:
        a, b = getattr(serial.mesh, key), getattr(forked.mesh, key)
        assert a.dtype == b.dtype and np.array_equal(a, b), key
    assert serial.corrections_json() == forked.corrections_json()
    assert serial.mesh.repaired == forked.mesh.repaired
    assert serial.mesh.regions == forked.mesh.regions and serial.mesh.patch_names == forked.mesh.patch_names


def test_cli_workers_option_writes_the_same_file(examples, tmp_path, monkeypatch):
    monkeypatch.setattr(parallel, "MIN_PARALLEL_ITEMS", 1)
    runner = CliRunner()
    outputs = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}.vtu"
        result = runner.invoke(app, ["mesh", str(examples / "ideal_bifurcation.txt"), "-o", str(out), "--nodes", "16",
                                     "--density", "0.5", "--workers", str(workers)])
        assert result.exit_code == 0, result.output
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]
