"""Flow extensions: straight, C1 continuation of the end vessels, exact lengths, same curve inside."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import make_interp_spline

from conftest import data_file
from vascmesh.errors import ModelError
from vascmesh.model.base import NetworkModel, VesselModel
from vascmesh.model.extensions import add_flow_extensions, extend_vessel


def arc_vessel(vid=0, radius_start=1.5, radius_end=1.0, upstream=-1, downstream=-1, t_start=0.0, t_end=1.0,
               bend_mm=10.0, offset=(0.0, 0.0, 0.0)):
    """A cubic B-spline through a quarter circle (radius ``bend_mm``) with a linearly
    tapering radius, chord-length parametrised over [0, 1]."""
    phi = np.linspace(0.0, np.pi / 2, 15)
    xyz = np.stack([bend_mm * np.sin(phi), bend_mm * (1 - np.cos(phi)), 0.3 * bend_mm * phi], axis=1)
    xyz = xyz + np.asarray(offset)
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    t = chord / chord[-1]
    r = radius_start + (radius_end - radius_start) * t
    spline = make_interp_spline(t, np.column_stack([xyz, r]), k=3)
    return VesselModel(id=vid, branch=vid, start_point=0, end_point=1, upstream_furcation=upstream,
                       downstream_furcation=downstream, t_start=t_start, t_end=t_end,
                       length_mm=float(chord[-1]), knots=spline.t, control_points=spline.c, degree=3)


def _arc_length(vessel, t0, t1, n=20001):
    pts = vessel.points(np.linspace(t0, t1, n))
    return np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()


def test_extension_is_straight_c1_and_keeps_the_vessel():
    v = arc_vessel()
    r0, r1 = v.radius([0.0, 1.0])
    e = extend_vessel(v, 5 * r0, 5 * r1)
    speed0 = np.linalg.norm(v.evaluate([0.0], 1)[0, :3])
    speed1 = np.linalg.norm(v.evaluate([1.0], 1)[0, :3])
    a, b = 5 * r0 / speed0, 5 * r1 / speed1
    total = 1 + a + b
    ta, tb = a / total, (1 + a) / total
    # Inside: the same curve at the remapped parameter.
    u = np.linspace(0, 1, 101)
    assert np.allclose(e.evaluate((u + a) / total), v.evaluate(u), atol=1e-10)
    # Upstream extension: on the tangent line, length 5 r0 exactly, constant radius r0.
    tt = np.linspace(0, ta, 50)
    pts = e.points(tt)
    tangent0 = v.tangent([0.0])[0]
    rel = pts - v.points([0.0])[0]
    assert np.allclose(rel - np.outer(rel @ tangent0, tangent0), 0.0, atol=1e-10)
    assert -(rel @ tangent0).min() == pytest.approx(5 * r0, rel=1e-12)
    assert np.allclose(e.radius(tt), r0, atol=1e-12)
    assert _arc_length(e, 0, ta) == pytest.approx(5 * r0, rel=1e-9)
    # Downstream extension likewise.
    tt = np.linspace(tb, 1, 50)
    rel = e.points(tt) - v.points([1.0])[0]
    tangent1 = v.tangent([1.0])[0]
    assert np.allclose(rel - np.outer(rel @ tangent1, tangent1), 0.0, atol=1e-10)
    assert (rel @ tangent1).max() == pytest.approx(5 * r1, rel=1e-12)
    assert np.allclose(e.radius(tt), r1, atol=1e-12)
    # C1 in position at both junctions: one-sided derivatives agree.
    for tj in (ta, tb):
        left = e.evaluate([tj - 1e-9], 1)[0, :3]
        right = e.evaluate([tj + 1e-9], 1)[0, :3]
        assert np.linalg.norm(left - right) < 1e-5 * np.linalg.norm(left)
    assert e.length_mm == pytest.approx(v.length_mm + 5 * r0 + 5 * r1)
    assert _arc_length(e, 0, 1) == pytest.approx(_arc_length(v, 0, 1) + 5 * r0 + 5 * r1, rel=1e-6)
    # The copy did not touch the original.
    assert v.knots.size == make_interp_spline(np.linspace(0, 1, 15), np.zeros((15, 4)), k=3).t.size


def test_add_flow_extensions_on_a_bifurcation_model():
    parent = arc_vessel(0, 2.0, 1.8, upstream=-1, downstream=0, t_end=0.85)
    d1 = arc_vessel(1, 1.2, 1.0, upstream=0, downstream=-1, t_start=0.2, offset=(10, 10, 4.7))
    d2 = arc_vessel(2, 1.1, 0.7, upstream=0, downstream=-1, t_start=0.25, offset=(10, 10, 4.7))
    model = NetworkModel(network=None, vessels=[parent, d1, d2], furcations=[])
    ext = add_flow_extensions(model, length_in_radii=5)
    assert ext is not model and model.vessels[0] is parent
    assert ext.options["flow_extensions_radii"] == 5.0
    p, e1, e2 = ext.vessels
    # The parent is extended upstream only: its furcation cut is the same point.
    assert p.t_start == 0.0
    assert np.allclose(p.points([p.t_end]), parent.points([0.85]), atol=1e-10)
    assert np.allclose(p.points([1.0]), parent.points([1.0]), atol=1e-10)
    assert p.length_mm == pytest.approx(parent.length_mm + 5 * 2.0)
    # Daughters are extended downstream only, by 5 outlet radii.
    for new, old, r_out in ((e1, d1, 1.0), (e2, d2, 0.7)):
        assert np.allclose(new.points([0.0]), old.points([0.0]), atol=1e-10)
        assert np.allclose(new.points([new.t_start]), old.points([old.t_start]), atol=1e-10)
        assert new.t_end == 1.0
        end_gap = np.linalg.norm(new.points([1.0])[0] - old.points([1.0])[0])
        assert end_gap == pytest.approx(5 * r_out, rel=1e-12)
        assert new.radius([1.0])[0] == pytest.approx(r_out)
    assert add_flow_extensions(model, 0) is model
    with pytest.raises(ModelError, match=">= 0"):
        add_flow_extensions(model, -1)
    bare = VesselModel(id=0, branch=0, start_point=0, end_point=1)
    with pytest.raises(ModelError, match="no B-spline"):
        add_flow_extensions(NetworkModel(network=None, vessels=[bare], furcations=[]))


def test_extensions_on_the_fitted_ideal_model(shared_data):
    path = data_file(shared_data, "centerlines/vascularmd/ideal_model.txt")
    from vascmesh.io import read
    from vascmesh.model import fit

    model = fit(read(path))
    ext = add_flow_extensions(model, length_in_radii=5)
    topo = model.network.topology()
    ends = [v for v in model.vessels if v.upstream_furcation == -1 or v.downstream_furcation == -1]
    assert len(ends) == len(topo.inlets) + len(topo.outlets)  # one vessel per inlet / outlet here
    for old in ends:
        new = ext.vessels[old.id]
        if old.downstream_furcation == -1:
            gap = np.linalg.norm(new.points([1.0])[0] - old.points([1.0])[0])
            assert gap == pytest.approx(5 * old.radius([1.0])[0], rel=1e-9)
            assert np.allclose(new.tangent([1.0]), old.tangent([1.0]), atol=1e-9)
        if old.upstream_furcation == -1:
            gap = np.linalg.norm(new.points([0.0])[0] - old.points([0.0])[0])
            assert gap == pytest.approx(5 * old.radius([0.0])[0], rel=1e-9)
