"""Input conditioning (vascmesh.condition): re-orientation from a proper inlet, loop cuts,
jitter / back-track smoothing, short end branches; each reported with the file's ids."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import data_file
from vascmesh import io as vio
from vascmesh import pipeline
from vascmesh.cli import app
from vascmesh.condition import condition, cut_loops, extend_short_ends, reorient, smooth_points
from vascmesh.errors import EditError
from vascmesh.network import Network


def mid_vessel_root_swc(path):
    """A vessel traced from its middle (as BraVa "records" files are): the root (SWC id 10)
    has two children, one run toward the wide end (r 2), one toward a bifurcation."""
    rows = ["10 0 0 0 0 1.5 -1"]
    for k in range(1, 6):  # toward the wide end, along -x
        rows.append(f"{10 + k} 0 {-2.0 * k} 0 0 {1.5 + 0.1 * k} {10 + k - 1}")
    prev = 10
    for k in range(1, 8):  # toward the bifurcation, along +x
        rows.append(f"{20 + k} 0 {2.0 * k} 0 0 1.4 {prev}")
        prev = 20 + k
    for k in range(1, 8):  # two daughters
        rows.append(f"{30 + k} 0 {14 + 1.6 * k} {1.2 * k} 0 1.0 {prev if k == 1 else 30 + k - 1}")
        rows.append(f"{40 + k} 0 {14 + 1.6 * k} {-1.2 * k} 0 0.9 {prev if k == 1 else 40 + k - 1}")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_mid_vessel_root_is_reoriented_from_the_widest_terminal(tmp_path):
    network = vio.read(mid_vessel_root_swc(tmp_path / "records.swc"))
    topo = network.topology()
    assert topo.out_degree[topo.inlets].tolist() == [2]  # the root is a "furcation" with no parent
    out, made = reorient(network)
    t = out.topology()
    assert t.inlets.size == 1 and out.file_ids[t.inlets[0]] == 15  # the r = 2.0 end
    assert t.out_degree[t.inlets[0]] == 1 and t.furcation_degrees() == {"2": 1}
    root = network.index_of_id(10)
    assert t.in_degree[root] == 1 and t.out_degree[root] == 1  # now a point of the vessel
    assert len(made) == 1 and made[0].kind == "reoriented"
    assert "SWC id 10" in made[0].message and "SWC id 15" in made[0].message and "--inlet" in made[0].message
    # the user names another inlet (a file id): it is honoured, for SWC too
    out2, made2 = reorient(network, inlet=47)
    t2 = out2.topology()
    assert out2.file_ids[t2.inlets].tolist() == [47] and t2.furcation_degrees() == {"2": 1}
    with pytest.raises(EditError, match="SWC id 999"):
        reorient(network, inlet=999)


def test_a_proper_inlet_is_kept():
    pts = np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)]
    net = Network(pts, np.linspace(2, 1, 10), np.c_[np.arange(9), np.arange(1, 10)])
    out, made = reorient(net)
    assert made == [] and out is net


def test_loop_is_cut_where_the_flows_meet():
    # a ring of 20 points fed at point 0 through a stem from point 20
    theta = np.linspace(0, 2 * np.pi, 21)[:-1]
    ring = np.c_[10 * np.cos(theta), 10 * np.sin(theta), np.zeros(20)]
    stem = np.array([[20.0, 0, 0]])
    pts = np.vstack([ring, stem])
    edges = np.vstack([np.c_[np.arange(20), (np.arange(20) + 1) % 20], [[20, 0]]])
    net = Network(pts, np.full(21, 0.5), edges)
    assert net.topology().loops == 1
    out, made = cut_loops(net)
    t = out.topology()
    assert t.loops == 0 and t.inlets.size == 1 and out.file_ids[t.inlets[0]] == 20
    assert len(made) == 1 and made[0].kind == "loop_cut"
    # cut opposite the inlet (ids 9-11 of the ring), the two ends trimmed apart
    cut_ids = set(made[0].point_ids[:2])
    assert cut_ids <= {8, 9, 10, 11, 12}
    gap = np.linalg.norm(out.positions[t.outlets[0]] - out.positions[t.outlets[1]])
    assert gap > 2 * 0.5  # the two new ends do not touch


def test_jitter_is_smoothed_and_a_clean_dense_curve_is_not():
    rng = np.random.default_rng(3)
    s = np.linspace(0, 20, 401)  # 0.05 mm apart, radius 1: far below the radius
    clean = np.c_[s, 3 * np.sin(s / 5), np.zeros_like(s)]
    edges = np.c_[np.arange(400), np.arange(1, 401)]
    net = Network(clean, np.ones(401), edges)
    assert smooth_points(net)[1] == []  # a smooth VMTK-like centerline keeps every point
    noisy = clean + rng.normal(0, 0.15, clean.shape) * [0, 1, 1]
    out, made = smooth_points(Network(noisy, np.ones(401), edges))
    assert len(made) == 1 and made[0].kind == "smoothed_points"
    err_before = np.abs(noisy[:, 1] - clean[:, 1]).mean()
    err_after = np.abs(out.positions[:, 1] - clean[:, 1]).mean()
    assert err_after < 0.5 * err_before


def test_a_back_tracking_point_is_moved_between_its_neighbours():
    pts = np.array([[0, 0, 0], [1.5, 0, 0], [3, 0, 0], [2.2, 0.2, 0], [4.5, 0, 0], [6, 0, 0]], dtype=float)
    net = Network(pts, np.ones(6), np.c_[np.arange(5), np.arange(1, 6)])
    out, made = smooth_points(net)
    assert len(made) == 1 and made[0].point_ids == (3,)
    assert np.allclose(out.positions[3], 0.5 * (pts[2] + pts[4]))
    assert made[0].deviation_mm == pytest.approx(np.linalg.norm(pts[3] - 0.5 * (pts[2] + pts[4])))


def test_short_outlet_stub_is_prolonged():
    pts = np.array([[0, 0, 0], [4, 0, 0], [8, 0, 0], [12, 0, 0], [13, 0.5, 0], [16, 4, 0], [20, 8, 0]], float)
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [3, 5], [5, 6]])
    net = Network(pts, np.full(7, 1.0), edges)
    out, made = extend_short_ends(net)
    assert [c.kind for c in made] == ["end_extended"] and made[0].point_ids == (4,)
    t = out.topology()
    stub = [b for b in range(t.n_branches) if 4 in t.branch(b)][0]
    length = np.linalg.norm(np.diff(out.positions[t.branch(stub)], axis=0), axis=1).sum()
    assert length == pytest.approx(4.0, rel=1e-9)  # MIN_END_BRANCH_RADII x r
    assert (out.file_ids[out.n_points - 1]) == -1  # new points have no file id


def test_pipeline_corrections_reach_the_cli_json(tmp_path):
    src = mid_vessel_root_swc(tmp_path / "records.swc")
    out = tmp_path / "m.vtu"
    result = CliRunner().invoke(app, ["mesh", str(src), "-o", str(out), "--nodes", "16", "--density", "0.5",
                                      "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    kinds = [c["kind"] for c in record["corrections"]]
    assert kinds[0] == "reoriented" and record["corrections"][0]["point_ids"][:2] == [15, 10]
    assert record["scaled_jacobian"]["n_nonpositive"] == 0
    assert record["boundary_faces"].keys() >= {"inlet_0", "outlet_0", "outlet_1"}
    assert "inlet_1" not in record["boundary_faces"]  # one inlet, not two coincident ones
    # --inlet moves it (SWC id of a daughter's end)
    result = CliRunner().invoke(app, ["mesh", str(src), "-o", str(out), "--nodes", "16", "--density", "0.5",
                                      "--json", "--inlet", "47"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["corrections"][0]["point_ids"][0] == 47


@pytest.mark.slow
def test_brava_records_files_get_one_inlet_and_no_zero_length_trunk(shared_data):
    import glob

    files = sorted(glob.glob(str(shared_data / "centerlines" / "brava" / "*records.swc")))
    assert len(files) >= 10
    reoriented = 0
    for f in files:
        network = pipeline.load(f)
        topo = network.topology()
        assert topo.inlets.size == 1, f
        inlet = topo.inlets[0]
        assert topo.out_degree[inlet] == 1, f  # not a furcation with no parent
        first = topo.branch(int(np.flatnonzero(topo.branch_start == inlet)[0]))
        assert np.linalg.norm(np.diff(network.positions[first], axis=0), axis=1).sum() > network.radii[inlet], f
        raw = vio.read(f).topology()
        if raw.out_degree[raw.inlets].max() >= 2:  # the file's root lies mid-vessel
            assert any(c.kind == "reoriented" for c in network.corrections), f
            reoriented += 1
    assert reoriented >= len(files) // 2


def test_the_corrected_share_counts_a_block_corrected_twice_once():
    """``corrections_within``: the length of the geometric corrections over the network's;
    a furcation block the ladder corrected in two passes counts once (its longer), a
    re-orientation not at all."""
    from pathlib import Path

    from vascmesh.corrections import Correction

    network = vio.read(Path(__file__).resolve().parents[1] / "examples" / "ideal_bifurcation.txt")
    total = float(network.length_mm)
    assert total == pytest.approx(50.0, rel=1e-6)  # 20 + 15 + 15 mm
    made = [Correction("reoriented", "input", "flow re-oriented", length_mm=total),
            Correction("end_extended", "input", "prolonged", length_mm=2.0),
            Correction("radius_scaled", "mesh", "thinned", furcation=0, length_mm=6.0),
            Correction("radius_scaled", "mesh", "thinned again", furcation=0, length_mm=7.0),
            Correction("outlets_recut", "mesh", "recut", furcation=1, length_mm=3.0)]
    share = pipeline.corrections_within(made, network)
    assert share["length_mm"] == pytest.approx(2.0 + 7.0 + 3.0)
    assert share["fraction"] == pytest.approx(12.0 / total)
