"""The foundation CLI: ``vascmesh info``, ``convert`` and ``edit`` (typer's CliRunner, and
once through the installed console script for exit codes and error messages)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import REPO, data_file
from vascmesh import edit, io
from vascmesh.cli import app
from vascmesh.errors import EditError

runner = CliRunner()
KEYS = {"points", "branches", "furcations", "inlets", "outlets", "trees", "loops", "length_mm",
        "radius_mm", "warnings"}


def write_y_swc(path: Path, angle_deg=30.0) -> Path:
    """A planar Y: parent 0..10 mm along x, daughters at +-angle, 1 mm point spacing, 1-based ids."""
    rows, n = [], 0
    for k in range(11):
        n += 1
        rows.append((n, k - 10.0, 0.0, 0.0, 1.0, n - 1 if n > 1 else -1))
    fork = n
    for sign in (1, -1):
        d = np.array([np.cos(np.radians(angle_deg)), sign * np.sin(np.radians(angle_deg)), 0.0])
        prev = fork
        for k in range(1, 9):
            n += 1
            x, y, z = (float(v) for v in k * d)
            rows.append((n, x, y, z, 0.7, prev))
            prev = n
    path.write_text("# test Y\n" + "".join(f"{i} 3 {x!r} {y!r} {z!r} {r!r} {p}\n" for i, x, y, z, r, p in rows))
    return path


def assert_same_network(a, b, rtol=0.0):
    """Same points (matched by position), radii and directed edges, whatever the point order."""
    assert a.n_points == b.n_points and a.n_edges == b.n_edges
    ka, kb = np.lexsort(a.positions.T), np.lexsort(b.positions.T)
    np.testing.assert_allclose(a.positions[ka], b.positions[kb], rtol=rtol, atol=1e-12 if rtol else 0)
    np.testing.assert_allclose(a.radii[ka], b.radii[kb], rtol=rtol)
    a_to_b = np.empty(a.n_points, dtype=np.int64)
    a_to_b[ka] = kb
    assert {tuple(e) for e in a_to_b[a.edges].tolist()} == {tuple(e) for e in b.edges.tolist()}


def invoke_json(*args):
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


# ------------------------------------------------------------------------ info
def test_info_json_on_brava_p1_has_exactly_the_keys_and_counts(shared_data):
    path = data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc")
    record = invoke_json("info", str(path))
    assert set(record) == KEYS
    assert (record["points"], record["branches"], record["inlets"], record["outlets"],
            record["trees"], record["loops"]) == (2541, 157, 1, 79, 1, 0)
    assert record["furcations"] == {"2": 78}
    # length and radius range computed here straight from the file's columns
    table = np.loadtxt(path, comments="#")
    index = {int(i): k for k, i in enumerate(table[:, 0])}
    child = np.flatnonzero(table[:, 6] >= 0)
    parent = np.array([index[int(p)] for p in table[child, 6]])
    length = np.linalg.norm(table[child, 2:5] - table[parent, 2:5], axis=1).sum()
    assert record["length_mm"] == pytest.approx(length, rel=1e-12)
    assert record["radius_mm"] == [table[:, 5].min(), table[:, 5].max()]
    assert record["warnings"] == []


def test_info_json_and_table_on_a_generated_file(tmp_path):
    path = write_y_swc(tmp_path / "y.swc")
    record = invoke_json("info", str(path))
    assert set(record) == KEYS
    assert record["points"] == 27 and record["branches"] == 3 and record["furcations"] == {"2": 1}
    assert record["inlets"] == 1 and record["outlets"] == 2 and record["trees"] == 1
    assert record["length_mm"] == pytest.approx(10.0 + 2 * 8.0, rel=1e-12)
    assert record["radius_mm"] == [0.7, 1.0]
    table = runner.invoke(app, ["info", str(path)])
    assert table.exit_code == 0
    for word in ("points", "27", "branches", "furcations", "degree 2: 1", "outlets"):
        assert word in table.stdout


def test_info_reports_warnings_and_passes_units(tmp_path):
    metres = tmp_path / "m.swc"
    rows = "".join(f"{i + 1} 3 {i * 0.001!r} 0 0 0.0015 {i if i else -1}\n" for i in range(6))
    metres.write_text(rows)
    record = invoke_json("info", str(metres))
    assert any("metres" in w for w in record["warnings"])
    record = invoke_json("info", str(metres), "--units", "m")
    assert record["radius_mm"] == pytest.approx([1.5, 1.5])
    assert record["length_mm"] == pytest.approx(5.0)


def test_info_dispatches_images_to_image_describe(tmp_path, monkeypatch):
    import vascmesh.image

    seen = []

    def fake_describe(path, *args, **kwargs):
        seen.append(Path(path))
        return {"shape": [3, 4, 5], "spacing_mm": [0.5, 0.5, 1.0]}

    monkeypatch.setattr(vascmesh.image, "describe", fake_describe)
    for name in ("a.nii.gz", "b.MHA", "c.nrrd", "d.nhdr", "e.mhd", "f.nii"):
        record = invoke_json("info", str(tmp_path / name))
        assert record == {"shape": [3, 4, 5], "spacing_mm": [0.5, 0.5, 1.0]}
    assert [p.name for p in seen] == ["a.nii.gz", "b.MHA", "c.nrrd", "d.nhdr", "e.mhd", "f.nii"]
    table = runner.invoke(app, ["info", str(tmp_path / "a.nii.gz")])
    assert table.exit_code == 0 and "spacing_mm" in table.stdout


def test_info_on_a_real_image(shared_data):
    import vascmesh.image

    path = data_file(shared_data, "images/vmtk/aorta.mha")
    record = invoke_json("info", str(path))
    assert record == json.loads(json.dumps(vascmesh.image.describe(path)))


# --------------------------------------------------------------------- convert
def test_convert_swc_to_swc_and_vtp_keeps_the_network(tmp_path):
    source = write_y_swc(tmp_path / "y.swc")
    original = io.read(source)
    out = invoke_json("convert", str(source), str(tmp_path / "copy.swc"))
    assert out["info"]["points"] == 27 and Path(out["output"]).exists()
    assert_same_network(io.read(tmp_path / "copy.swc"), original)
    pytest.importorskip("vascmesh.io.vmtk")
    result = runner.invoke(app, ["convert", str(source), str(tmp_path / "y.vtp")])
    assert result.exit_code == 0, result.output
    back = invoke_json("convert", str(tmp_path / "y.vtp"), str(tmp_path / "back.swc"))
    assert back["info"]["branches"] == 3 and back["info"]["furcations"] == {"2": 1}
    assert_same_network(io.read(tmp_path / "back.swc"), original, rtol=1e-9)


# ------------------------------------------------------------------------ edit
def test_edit_rotate_branch_changes_the_angle_by_the_given_amount(tmp_path):
    source = write_y_swc(tmp_path / "y.swc", angle_deg=30.0)
    out = invoke_json("edit", str(source), str(tmp_path / "r.swc"), "--rotate-branch", "1:12.5")
    assert out["edits"][0]["edit"] == "rotate_branch" and out["edits"][0]["angle_deg"] == 12.5
    rec = edit.branch_angles(io.read(tmp_path / "r.swc"))[0]
    assert sorted(rec["parent_angles_deg"]) == pytest.approx([30.0, 42.5], abs=1e-9)
    assert rec["daughter_angles_deg"][0] == pytest.approx(72.5, abs=1e-9)
    # explicit axis: -z turns the +30 deg daughter towards the parent direction
    invoke_json("edit", str(source), str(tmp_path / "r2.swc"), "--rotate-branch", "1:10:0,0,-1")
    rec = edit.branch_angles(io.read(tmp_path / "r2.swc"))[0]
    assert sorted(rec["parent_angles_deg"]) == pytest.approx([20.0, 30.0], abs=1e-9)


def test_edit_remove_crop_resample_in_documented_order(shared_data, tmp_path):
    path = data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc")
    net = io.read(path)
    topo = net.topology()
    inner = np.flatnonzero(topo.branch_parent >= 0)
    removed = int(inner[20])
    expected = edit.remove_branch(net, removed).network
    out = invoke_json("edit", str(path), str(tmp_path / "e.swc"), "--remove-branch", str(removed))
    assert out["info"]["points"] == expected.n_points
    assert out["info"]["branches"] == expected.topology().n_branches
    assert io.read(tmp_path / "e.swc").n_points == expected.n_points

    # crop two outlet branches, remove nothing on their paths, then resample at 1 mm
    ends = np.flatnonzero(topo.out_degree[topo.branch_end] == 0)
    crop_ids = [int(ends[0]), int(ends[-1])]
    out = invoke_json("edit", str(path), str(tmp_path / "c.swc"),
                      "--crop", ",".join(map(str, crop_ids)), "--resample", "1.0")
    assert [e["edit"] for e in out["edits"]] == ["crop", "resample"]
    expected = edit.resample(edit.crop(net, crop_ids).network, 1.0).network
    assert out["info"]["points"] == expected.n_points
    assert out["info"]["outlets"] == 2 and out["info"]["furcations"] == {"2": 1}
    assert out["info"]["length_mm"] == pytest.approx(expected.length_mm, rel=1e-12)


def test_edit_errors(tmp_path):
    source = write_y_swc(tmp_path / "y.swc")
    result = runner.invoke(app, ["edit", str(source), str(tmp_path / "o.swc"), "--remove-branch", "9"])
    assert isinstance(result.exception, EditError) and "branch 9 does not exist" in str(result.exception)
    result = runner.invoke(app, ["edit", str(source), str(tmp_path / "o.swc"), "--remove-branch", "1",
                                 "--crop", "1"])
    assert isinstance(result.exception, EditError) and "removed by --remove-branch" in str(result.exception)
    for bad in ("1", "1:x", "a:10", "1:10:0,0"):
        result = runner.invoke(app, ["edit", str(source), str(tmp_path / "o.swc"), "--rotate-branch", bad])
        assert result.exit_code == 2, bad  # a usage error, with typer's message
    assert not (tmp_path / "o.swc").exists()


@pytest.mark.parametrize("command", ["info", "convert", "edit"])
def test_every_command_has_help_and_json(command):
    result = runner.invoke(app, [command, "--help"])
    assert result.exit_code == 0 and "--json" in result.stdout


# ------------------------------------------------- the installed console script
def test_console_script_exit_codes_and_one_line_error(tmp_path):
    script = Path(sys.executable).with_name("vascmesh")
    if not script.exists():
        script = REPO / ".venv" / "bin" / "vascmesh"
    if not script.exists():
        pytest.skip("the vascmesh console script is not installed")
    bad = tmp_path / "a_rather_long_file_name_so_that_a_wrapped_message_would_show_up.swc"
    bad.write_text("1 1 0 0 0 1 -1\n2 3 1 0 0 1 1\n# comment\n3 3 abc 0 0 1 2\n")
    run = subprocess.run([str(script), "info", str(bad)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert str(bad) in lines[0] and "line 4" in lines[0] and "'abc'" in lines[0]
    assert "Traceback" not in run.stderr
    good = write_y_swc(tmp_path / "y.swc")
    run = subprocess.run([str(script), "info", str(good), "--json"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and json.loads(run.stdout)["branches"] == 3
    run = subprocess.run([str(script), "info", str(tmp_path / "missing.swc")], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 1 and "does not exist" in run.stderr
