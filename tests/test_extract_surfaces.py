"""ROSA on generated lumens with exact axes: stenoses, a dilation, a siphon, an aneurysm, coarse trees.

Each surface comes from ``tests/_surfaces.py`` (implicit tubes triangulated by marching cubes,
axes known exactly).  Each case must give, against its exact axes: mean <= 0.05 r and
p95 <= 0.15 r both ways, coverage 1.0 (every interior axis point within 0.5 r of the
centerline), the exact topology, every furcation within 0.5 r of the junction of the axes,
and every point of the centerline, and of its edges, inside the lumen.
"""

from __future__ import annotations

import numpy as np
import pytest

import _surfaces
from _extract_helpers import compare, densify
from vascmesh.extract import rosa
from vascmesh.io.surface import Surface


def _extract(case):
    report = {}
    net = rosa(Surface(case.points, case.faces), report=report)
    return net, report


def _check_all(case, net):
    m = compare(net, case.axis_points, case.axis_radii, case.axis_edges)
    for way in ("ext", "truth"):
        assert m[f"{way}_mean"] <= 0.05, (way, m[f"{way}_mean"])
        assert m[f"{way}_p95"] <= 0.15, (way, m[f"{way}_p95"])
    assert m["coverage"] == 1.0, m["coverage"]
    topo = net.topology()
    n_outlets = len(case.ends) - 1
    assert topo.n_trees == 1 and len(topo.inlets) == 1 and len(topo.outlets) == n_outlets
    assert topo.furcation_degrees() == ({"2": len(case.furcations)} if len(case.furcations) else {})
    # the inlet is the inlet, each outlet an outlet (within a radius)
    ends = np.concatenate([topo.inlets, topo.outlets])
    d = np.linalg.norm(net.positions[ends][:, None] - case.axis_points[case.ends][None], axis=2)
    assert (d.min(axis=0) <= case.axis_radii[case.ends]).all(), d.min(axis=0)
    for f, r in zip(case.furcations, case.furcation_radii):
        gap = np.linalg.norm(net.positions[topo.furcations] - f, axis=1).min() / r
        assert gap <= 0.5, gap
    # inside the lumen: the points and their edges (a chord across a bend would leave it)
    assert (case.inside(net.positions) < 0).all(), case.inside(net.positions).max()
    dense, _ = densify(net.positions, net.radii, net.edges, step=0.05 * float(net.radii.min()))
    assert (case.inside(dense) < 0).all(), case.inside(dense).max()
    return m


def _along_axis(case, net):
    """Arc length along the (single-branch) axis of each centerline point, and its true radius there."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(case.axis_points, axis=0), axis=1))])
    nearest = np.argmin(np.linalg.norm(net.positions[:, None] - case.axis_points[None], axis=2), axis=1)
    return s[nearest], case.axis_radii[nearest]


@pytest.mark.parametrize("reduction", [0.5, 0.7])
def test_stenosis(reduction):
    """A short stenosis on a bend (radius change up to 45 % between samples): followed, not bridged."""
    case = _surfaces.stenosis(reduction)
    net, _ = _extract(case)
    _check_all(case, net)
    # sections through the throat, with its radius (a chord across it would carry the end radii)
    s, true_r = _along_axis(case, net)
    order = np.argsort(s)
    assert np.diff(s[order]).max() <= 1.0 * case.axis_radii.max(), np.diff(s[order]).max()
    throat = np.argmin(true_r)
    r_min = float(case.axis_radii.min())
    assert true_r[throat] <= 1.1 * r_min
    assert abs(net.radii[throat] / true_r[throat] - 1) <= 0.1, (net.radii[throat], true_r[throat])
    assert abs(net.radii.min() / r_min - 1) <= 0.1, (net.radii.min(), r_min)


def test_dilation():
    """A short fusiform dilation to 1.7 r on a bend: its bulge sections (ROSA cannot orient them) are bridged
    by planes interpolated between their neighbours."""
    case = _surfaces.dilation()
    net, _ = _extract(case)
    _check_all(case, net)
    assert net.radii.max() >= 0.9 * case.axis_radii.max()


def test_siphon_with_a_narrowing():
    """A closed siphon whose 180-degree apex narrows from 1.6 to 0.82 mm (the ICA of issue 13: 34 mm
    of siphon were drawn as a 13 mm chord outside the lumen)."""
    case = _surfaces.siphon()
    net, _ = _extract(case)
    _check_all(case, net)
    s, _ = _along_axis(case, net)
    assert np.diff(np.sort(s)).max() <= 1.6, np.diff(np.sort(s)).max()  # no gap over a radius
    assert net.radii.min() <= 0.9


@pytest.mark.parametrize("angle", [90.0, 60.0])
def test_aneurysm_at_a_junction(angle):
    """A saccular aneurysm (2 r of the trunk) on the apex of a T (90 degrees) or a Y (60): the trunk's last
    sections are lost to its neck (T) or end where it begins (Y), the furcation comes from the converging
    axes, at the junction (on the T it sat 1.3 r below it); the daughters do not walk into the sac (a
    radius jump of more than 1.6 x in a step)."""
    case = _surfaces.aneurysm_junction(angle_deg=angle)
    net, report = _extract(case)
    _check_all(case, net)
    placed = report["furcations_placed_by"]
    assert placed["converging axes"] + placed["ridge split and axes"] == 1, placed


def test_coarse_y_tree():
    """A two-level Y tree whose edges are as long as its small branches' radius."""
    case = _surfaces.coarse_y_tree()
    edge = np.linalg.norm(case.points[case.faces[:, [1, 2, 0]]] - case.points[case.faces], axis=2)
    assert np.median(edge) >= 0.8 * 1.5  # coarse indeed: edges about the small radius (1.5 mm)
    net, report = _extract(case)
    _check_all(case, net)
    assert report["subdivisions_for_the_skeleton"] >= 1


def test_coarse_arch_rims_in_one_band():
    """Three short branches close together on a coarse arch (edges 4 mm, branch radii 2.7-3.5 mm): with levels
    every two edges two rims share a band and a false tri- or 4-furcation joins the branches; with the
    surface subdivided for the skeleton each branch has its own bifurcation."""
    case = _surfaces.coarse_arch(edge=4.0, branch_length=4.0, spacing_deg=14.0)
    net, report = _extract(case)
    assert report["subdivisions_for_the_skeleton"] >= 1
    topo = net.topology()
    assert topo.furcation_degrees() == {"2": 3} and len(topo.outlets) == 4
    assert (case.inside(net.positions) < 0).all()


def test_generated_surfaces_are_what_they_say():
    """The generator itself: the lumen radius at the stenosis throat and the open rims (a wrong generator
    would make every test above meaningless)."""
    case = _surfaces.stenosis(0.7)
    axis_r = case.axis_radii
    assert axis_r.min() == pytest.approx(2.0 * np.sqrt(0.3), rel=3e-3)  # axis sampled every 0.1 r
    # every vertex lies at the radius of its nearest axis point (marching cubes: within 5 % of the throat's)
    from scipy.spatial import cKDTree

    d, nearest = cKDTree(case.axis_points).query(case.points)
    error = np.abs(d - axis_r[nearest]) / axis_r.min()
    assert error.max() < 0.05 and np.median(error) < 0.005, (error.max(), np.median(error))
    from vascmesh.extract.preprocess import boundary_loops

    assert len(boundary_loops(case.faces, case.points.shape[0])) == 2  # two open rims
