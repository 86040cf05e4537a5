"""vascmesh.sweep / ``vascmesh sweep``: study files, variants through the pipeline, a LocalCluster
run equal to a serial one, failures recorded, resumable reruns, the CSV and the plot."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from vascmesh import sweep
from vascmesh.cli import app


def study_text(examples, output="out", nodes=16):
    # 4 variants of the bundled bifurcation: 3 rotations of one daughter, and one
    # variant that cannot mesh (nodes not a multiple of 8) to check a failure is a row
    return f"""
network: {examples / 'ideal_bifurcation.txt'}
output: {output}
mesh: {{nodes: {nodes}, density: 1.0}}
mode: zip
axes:
  - {{kind: rotate, branch: 1, values: [-10, 0, 10, 20]}}
  - {{kind: nodes, values: [{nodes}, {nodes}, {nodes}, 12], name: ring_nodes}}
plot: [sj_min, hexahedra]
"""


@pytest.fixture()
def study_file(examples, tmp_path):
    path = tmp_path / "study.yaml"
    path.write_text(study_text(examples))
    return path


def test_study_files_yaml_and_toml_parse_the_same(examples, tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text(f"""
network = "{examples / 'ideal_bifurcation.txt'}"
[mesh]
nodes = 16
[[axes]]
kind = "rotate"
branch = 1
range = [-30, 30, 5]
[[axes]]
kind = "remove"
values = ["none", 2, [1, 2]]
""")
    study = sweep.load_study(toml)
    assert study.output == tmp_path / "s-sweep" and study.mesh["nodes"] == 16 and study.mesh["density"] == 0.25
    assert study.axes[0].values == (-30.0, -15.0, 0.0, 15.0, 30.0) and study.axes[0].name == "rotate_b1_deg"
    assert study.axes[1].values == (None, 2, (1, 2))
    variants = study.variants()
    assert len(variants) == 15 and variants[0] == {"rotate_b1_deg": -30.0, "removed": None}
    yaml = tmp_path / "s.yaml"
    yaml.write_text(f"""
network: {examples / 'ideal_bifurcation.txt'}
mesh: {{nodes: 16}}
axes:
  - {{kind: rotate, branch: 1, range: [-30, 30, 5]}}
  - {{kind: remove, values: [null, 2, [2, 1]]}}
""")
    assert sweep.load_study(yaml).variants() == variants
    names = {sweep.variant_name(v) for v in variants}
    assert len(names) == 15 and "rotate_b1_deg=-30__removed=1+2" in names


@pytest.mark.parametrize("body, message", [
    ("axes: [{kind: twist, values: [1]}]", "kind must be one of"),
    ("axes: [{kind: rotate, values: [1]}]", "needs 'branch'"),
    ("axes: [{kind: rotate, branch: 1, values: [1, 1]}]", "repeated values"),
    ("axes: [{kind: nodes, values: [16]}]\ncolour: red", "unknown key"),
    ("mode: zip\naxes: [{kind: nodes, values: [16, 24]}, {kind: density, values: [1]}]", "as many values"),
    ("axes: [{kind: density, range: [0.1, 1, 0]}]", "count must be"),
    ("axes: [{kind: nodes, values: [16]}]\ncfd: {options: {solver: nope}}", "cfd.options"),
    ("axes: [{kind: rotate, branch: 7, values: [5]}]", "branch 7 does not exist"),
])
def test_bad_studies_are_refused_before_any_task(examples, tmp_path, body, message):
    path = tmp_path / "bad.yaml"
    path.write_text(f"network: {examples / 'ideal_bifurcation.txt'}\n{body}\n")
    with pytest.raises(sweep.StudyError, match=message):
        sweep.run(path, serial=True, progress=False)
    assert not (tmp_path / "bad-sweep" / "results.csv").exists()


def test_serial_study_rows_failures_files_and_resume(study_file, monkeypatch):
    table = sweep.run(study_file, serial=True, progress=False)
    rows = table.rows
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "failed"]
    assert "multiple of 8" in rows[3]["error"]
    for row in rows[:3]:
        assert row["hexahedra"] > 0 and 0 < row["sj_min"] <= row["sj_mean"] <= 1 and row["seconds"] > 0
        folder = study_file.parent / "out" / "variants" / row["variant"]
        assert (folder / "mesh.vtu").is_file() and (folder / "result.json").is_file()
    assert (study_file.parent / "out" / "variants" / rows[3]["variant"] / "error.txt").is_file()
    # rotations change the mesh; the table holds the parameters
    assert [r["rotate_b1_deg"] for r in rows] == [-10.0, 0.0, 10.0, 20.0]
    assert len({r["points"] for r in rows[:3]}) >= 1 and rows[0]["sj_min"] != rows[2]["sj_min"]
    csv_rows = sweep.read_table(table.path)
    assert [r["variant"] for r in csv_rows] == [r["variant"] for r in rows]
    assert float(csv_rows[0]["sj_min"]) == rows[0]["sj_min"]  # full precision
    assert table.plot is not None and table.plot.stat().st_size > 1000

    # a rerun skips the variants done (the failed one is tried again)
    calls = []
    real = sweep.run_variant
    monkeypatch.setattr(sweep, "run_variant", lambda spec: calls.append(spec["name"]) or real(spec))
    again = sweep.run(study_file, serial=True, progress=False)
    assert again.skipped == 3 and calls == [rows[3]["variant"]]
    assert again.comparable() == table.comparable()
    # a changed mesh option makes every variant new
    study_file.write_text(study_file.read_text().replace("density: 1.0", "density: 1.25"))
    calls.clear()
    sweep.run(study_file, serial=True, progress=False)
    assert len(calls) == 4


def test_local_cluster_table_equals_the_serial_table(examples, tmp_path):
    """The `make test` LocalCluster run: 2 workers, 4 small variants."""
    serial_file = tmp_path / "serial.yaml"
    serial_file.write_text(study_text(examples, output="serial"))
    cluster_file = tmp_path / "cluster.yaml"
    cluster_file.write_text(study_text(examples, output="cluster"))
    serial = sweep.run(serial_file, serial=True, progress=False)
    dask = sweep.run(cluster_file, workers=2, progress=False)
    assert dask.comparable() == serial.comparable()
    assert [r["status"] for r in dask.rows] == ["ok", "ok", "ok", "failed"]
    for row in dask.rows[:3]:  # the same meshes, written by the workers
        a = (tmp_path / "serial" / "variants" / row["variant"] / "mesh.vtu").read_bytes()
        b = (tmp_path / "cluster" / "variants" / row["variant"] / "mesh.vtu").read_bytes()
        assert a == b


def test_cli_sweep_json(study_file):
    result = CliRunner().invoke(app, ["sweep", str(study_file), "--serial", "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["variants"] == 4 and record["failed"] == 1 and record["table"].endswith("results.csv")
    assert CliRunner().invoke(app, ["sweep", str(study_file), "--serial", "--workers", "0"]).exit_code != 0


@pytest.mark.openfoam
def test_cfd_variant_reports_pressure_split_and_iterations(examples, tmp_path):
    from vascmesh.export.openfoam import openfoam_environment

    if openfoam_environment() is None:
        pytest.skip("OpenFOAM is not installed")
    study = {"network": str(examples / "ideal_bifurcation.txt"), "output": str(tmp_path / "cfd"),
             "mesh": {"nodes": 16, "density": 1.0}, "cfd": {"options": {"iterations": 40}},
             "axes": [{"kind": "rotate", "branch": 1, "values": [0.0]}]}
    row = sweep.run(study, serial=True, progress=False).rows[0]
    assert row["status"] == "ok" and row["cfd"] == "solved", row
    assert row["iterations"] == 40 and row["inlet_pressure_pa"] > 0
    # a symmetric bifurcation splits the flow evenly
    assert row["split_outlet_0_percent"] + row["split_outlet_1_percent"] == pytest.approx(100, abs=0.01)
    assert np.isclose(row["split_outlet_0_percent"], 50, atol=1.0)
