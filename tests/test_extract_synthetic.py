"""ROSA extraction on the synthetic surfaces with exact axes, a swept tube round trip, bad surfaces."""

from __future__ import annotations

import numpy as np
import pytest

from _extract_helpers import compare, swept_tube, write_stl_binary
from conftest import data_file
from vascmesh.errors import ExtractionError, ReadError
from vascmesh.extract import rosa
from vascmesh.io import read
from vascmesh.io.surface import Surface


@pytest.fixture(scope="module", params=["cylinder", "curved_tube", "y_bifurcation"])
def synthetic(request, shared_data):
    name = request.param
    surface = data_file(shared_data, f"surfaces/synthetic/{name}.vtp")
    truth = read(data_file(shared_data, f"surfaces/synthetic/{name}.swc"))
    return name, rosa(surface), truth


def test_synthetic_accuracy_both_ways(synthetic):
    name, net, truth = synthetic
    m = compare(net, truth.positions, truth.radii, truth.edges)
    for way in ("ext", "truth"):
        assert m[f"{way}_mean"] <= 0.05, (name, way, m[f"{way}_mean"])
        assert m[f"{way}_p95"] <= 0.15, (name, way, m[f"{way}_p95"])
        assert m[f"{way}_max"] <= 0.5, (name, way, m[f"{way}_max"])
    assert m["coverage"] >= 0.98, (name, m["coverage"])


def test_synthetic_radius(synthetic):
    name, net, truth = synthetic
    m = compare(net, truth.positions, truth.radii, truth.edges)
    assert m["radius_mean_abs"] <= 0.05, (name, m["radius_mean_abs"])
    assert abs(m["radius_bias"]) <= 0.03, (name, m["radius_bias"])


def test_synthetic_topology(synthetic):
    name, net, truth = synthetic
    got, want = net.topology(), truth.topology()
    assert net.topology().n_trees == 1
    assert len(got.inlets) == len(want.inlets) == 1
    assert len(got.outlets) == len(want.outlets)
    assert got.furcation_degrees() == want.furcation_degrees()
    # end points where the true ones are (within 1 r)
    ours = np.concatenate([got.inlets, got.outlets])
    theirs = np.concatenate([want.inlets, want.outlets])
    d = np.linalg.norm(net.positions[ours][:, None] - truth.positions[theirs][None], axis=2)
    assert (d.min(axis=0) <= truth.radii[theirs]).all(), (name, d)
    # flow from the largest end, when the ends differ (a plain cylinder has no preferred direction)
    if truth.radii[want.inlets[0]] > 1.1 * truth.radii[want.outlets].max():
        assert np.linalg.norm(net.positions[got.inlets[0]] - truth.positions[want.inlets[0]]) <= truth.radii[want.inlets[0]]
    for f in want.furcations:
        d = np.linalg.norm(net.positions[got.furcations] - truth.positions[f], axis=1)
        assert d.min() <= truth.radii[f], (name, d)


def test_points_spaced_about_half_radius(synthetic):
    name, net, _ = synthetic
    ratio = net.edge_lengths_mm / net.radii[net.edges[:, 0]]
    assert 0.3 <= np.median(ratio) <= 0.7, (name, np.median(ratio))


def test_deterministic_per_seed(shared_data):
    # a closed surface: the seed picks the start vertex that finds an end
    path = data_file(shared_data, "surfaces/synthetic/curved_tube.vtp")
    assert rosa(path, seed=3).identical(rosa(path, seed=3))


def _bent_tube():
    # a quarter torus (bend radius 12 mm) followed by a straight piece, r 1.6 -> 1.1 mm
    def axis(s):
        a = min(s, 0.6) / 0.6 * np.pi / 2
        p = np.array([12 * (1 - np.cos(a)), 0.0, 12 * np.sin(a)])
        if s > 0.6:
            p = p + np.array([(s - 0.6) / 0.4 * 10.0, 0.0, 0.0])
        return p
    return swept_tube(axis, lambda s: 1.6 - 0.5 * s)


def test_round_trip_swept_tube(tmp_path):
    points, faces, axis, radius = _bent_tube()
    path = tmp_path / "tube.stl"
    write_stl_binary(path, points, faces)
    net = rosa(path)
    edges = np.stack([np.arange(len(axis) - 1), np.arange(1, len(axis))], 1)
    m = compare(net, axis, radius, edges)
    assert m["ext_mean"] <= 0.05 and m["ext_p95"] <= 0.15 and m["ext_max"] <= 0.5, m["ext_p95"]
    assert m["truth_mean"] <= 0.05 and m["truth_p95"] <= 0.15 and m["truth_max"] <= 0.5
    assert m["coverage"] >= 0.98
    assert m["radius_mean_abs"] <= 0.05 and abs(m["radius_bias"]) <= 0.03
    topo = net.topology()
    # open ends: the inlet is the largest open end (r = 1.6 at s = 0)
    assert np.linalg.norm(net.positions[topo.inlets[0]] - axis[0]) < 0.2 * radius[0]
    assert len(topo.outlets) == 1 and len(topo.furcations) == 0


def test_inlet_option_flips_the_flow(tmp_path):
    points, faces, axis, _ = _bent_tube()
    path = tmp_path / "tube.stl"
    write_stl_binary(path, points, faces)
    net = rosa(path, inlet=axis[-1])
    assert np.linalg.norm(net.positions[net.topology().inlets[0]] - axis[-1]) < 0.5


def test_empty_file(tmp_path):
    path = tmp_path / "empty.stl"
    path.write_bytes(b"")
    with pytest.raises(ReadError, match="empty"):
        rosa(path)


def test_junk_file(tmp_path):
    path = tmp_path / "junk.vtp"
    path.write_bytes(b"\x00\x01garbage" * 50)
    with pytest.raises(ReadError):
        rosa(path)


def test_single_triangle():
    with pytest.raises(ExtractionError, match="triangle"):
        rosa(Surface(np.eye(3), np.array([[0, 1, 2]])))


def test_non_manifold_junk():
    rng = np.random.default_rng(0)
    points = rng.random((30, 3))
    faces = rng.integers(0, 30, size=(400, 3))
    with pytest.raises(ExtractionError, match="non-manifold"):
        rosa(Surface(points, faces))


def test_hole_in_the_wall():
    points, faces, _, _ = _bent_tube()
    centre = points[120 * 48 + 10]
    hole = (np.linalg.norm(points[faces] - centre, axis=2) < 1.0).any(axis=1)
    with pytest.raises(ExtractionError, match="hole"):
        rosa(Surface(points, faces[~hole]))
