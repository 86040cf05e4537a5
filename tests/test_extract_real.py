"""ROSA extraction on real surfaces against VMTK's own centerlines of them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from _extract_helpers import densify
from conftest import data_file
from vascmesh.extract import rosa
from vascmesh.io import read


def _vmtk_reference(path, scale=1.0):
    """VMTK's centerline as a polyline (read with VTK directly, not with vascmesh).

    Returns points (P, 3) mm, MaximumInscribedSphereRadius (P,) mm, the segments
    (S, 2) of its polylines and the indices of the polylines' end points.
    """
    import pyvista as pv

    mesh = pv.read(path)
    radius = mesh.point_data.get("MaximumInscribedSphereRadius")
    if radius is None:
        radius = mesh.field_data["MaximumInscribedSphereRadius"]
    lines = [np.asarray(mesh.get_cell(c).point_ids) for c in range(mesh.n_cells)]
    segments = np.concatenate([np.stack([ids[:-1], ids[1:]], 1) for ids in lines])
    ends = np.unique(np.concatenate([[ids[0], ids[-1]] for ids in lines]))
    return np.asarray(mesh.points, float) * scale, np.asarray(radius, float).ravel() * scale, segments, ends


def _distances_to_reference(net, reference):
    """Distance of each extracted point to VMTK's polyline / its local radius, and which points compare.

    The distance is to the polyline (segments), not to its vertices: VMTK's points are
    0.3 r apart on the carotid, which alone puts a point on its curve up to 0.15 r
    from the nearest vertex.  VMTK stops short of the ends (inside the caps, at its
    seeds): points within its radius of one of its ends, or beyond them (their
    nearest point on VMTK's curve is an end), are not compared.
    """
    ref_p, ref_r, segments, ends = reference
    dense_p, dense_r = densify(ref_p, ref_r, segments, step=0.02 * float(ref_r.min()))
    d, i = cKDTree(dense_p).query(net.positions)
    end_p = ref_p[ends]
    near_end = np.linalg.norm(net.positions[:, None] - end_p[None], axis=2).min(axis=1) < dense_r[i]
    beyond = np.linalg.norm(dense_p[i][:, None] - end_p[None], axis=2).min(axis=1) < 1e-9
    return d / dense_r[i], ~(near_end | beyond)


CASES = {
    "aorta closed": ("surfaces/vmtk/aorta-surface.vtp", "centerlines/vmtk/aorta-centerline.vtp", "mm", 1.0, 2, 0.15),
    "aorta open": ("surfaces/vmtk/aorta-surface-open-ends.stl", "centerlines/vmtk/aorta-centerline.vtp", "mm", 1.0, 2, 0.15),
    "carotid": ("surfaces/gmsh/carotid.stl", "centerlines/gmsh/centerlinesCAROTID.vtk", "m", 1000.0, 2, 0.25),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request, shared_data):
    surf, ref, units, scale, outlets, bound = CASES[request.param]
    net = rosa(data_file(shared_data, surf), units=units)
    return request.param, net, _vmtk_reference(data_file(shared_data, ref), scale), outlets, bound


def test_topology_against_vmtk(case):
    name, net, reference, outlets, _ = case
    topo = net.topology()
    assert topo.n_trees == 1 and len(topo.inlets) == 1
    assert len(topo.outlets) == outlets, name
    assert topo.furcation_degrees() == {"2": outlets - 1}, name
    # the inlet is the widest end (VMTK's seeds were placed by hand: on the carotid its source is a branch)
    ref_p, ref_r, segments, ends = reference
    widest = ends[np.argmax(ref_r[ends])]
    assert np.linalg.norm(net.positions[topo.inlets[0]] - ref_p[widest]) < 2.5 * ref_r[widest], name


def test_distance_to_vmtk(case):
    name, net, reference, _, bound = case
    error, compared = _distances_to_reference(net, reference)
    assert compared.mean() > 0.6, (name, compared.mean())  # most points are compared
    p95 = float(np.percentile(error[compared], 95))
    assert p95 <= bound, (name, p95)
    # the furcation lies near VMTK's curve too, where its polylines part (measured 0.18 / 0.27 / 0.07 r)
    fur = net.topology().furcations
    assert (error[fur] <= 0.5).all(), (name, error[fur])


def test_vmtk_covered(case):
    """The other way: VMTK's curve lies along ours (no branch of it missed or cut short)."""
    name, net, (ref_p, ref_r, segments, ends), _, bound = case
    ours, _ = densify(net.positions, net.radii, net.edges, step=0.1)
    d, _ = cKDTree(ours).query(ref_p)
    away = np.linalg.norm(ref_p[:, None] - ref_p[ends][None], axis=2).min(axis=1) > 2.0 * ref_r
    assert np.percentile(d[away] / ref_r[away], 95) <= 2 * bound, (name, np.percentile(d[away] / ref_r[away], 95))


def _open_loops(path, scale=1.0):
    """Centre (mean vertex, mm) and mean radius of each open boundary loop, found by VTK, not vascmesh."""
    import pyvista as pv

    mesh = pv.read(path).clean()
    rims = mesh.extract_feature_edges(boundary_edges=True, feature_edges=False, manifold_edges=False,
                                      non_manifold_edges=False).connectivity()
    region = np.asarray(rims.point_data["RegionId"])
    points = np.asarray(rims.points, float) * scale
    centres = np.array([points[region == k].mean(axis=0) for k in np.unique(region)])
    radii = np.array([np.linalg.norm(points[region == k] - c, axis=1).mean() for k, c in zip(np.unique(region), centres)])
    return centres, radii


def _assert_one_end_per_open_loop(net, centres, radii, name):
    topo = net.topology()
    ends = np.concatenate([topo.inlets, topo.outlets])
    assert ends.size == centres.shape[0], (name, ends.size, centres.shape[0])
    d = np.linalg.norm(net.positions[ends][:, None] - centres[None], axis=2) / radii[None]
    # each end sits at the centre of one rim, each rim has one end (a bijection)
    assert (d.min(axis=1) < 0.25).all(), (name, d.min(axis=1))
    assert np.array_equal(np.sort(d.argmin(axis=1)), np.arange(centres.shape[0])), (name, d.argmin(axis=1))


@pytest.fixture(scope="module")
def cerebral(shared_data):
    surface = data_file(shared_data, "surfaces/gmsh/cerebral.stl")
    return (rosa(surface), _vmtk_reference(data_file(shared_data, "centerlines/gmsh/centerlinesCEREBRAL.vtk")),
            _open_loops(surface))


@pytest.mark.slow
def test_cerebral(cerebral, shared_data):
    """9 open ends, 7 bifurcations (VMTK's: 1 inlet, 8 outlets); short end branches are kept."""
    net, reference, _ = cerebral
    topo = net.topology()
    assert topo.n_trees == 1
    assert len(topo.inlets) == 1 and len(topo.outlets) == 8
    assert topo.furcation_degrees() == {"2": 7}
    ref_p, ref_r, segments, ends = reference
    widest = ends[np.argmax(ref_r[ends])]
    assert np.linalg.norm(net.positions[topo.inlets[0]] - ref_p[widest]) < ref_r[widest]
    error, compared = _distances_to_reference(net, reference)
    assert compared.mean() > 0.6
    assert np.percentile(error[compared], 95) <= 0.25, np.percentile(error[compared], 95)
    # VMTK's curve is followed by ours too, the short end branches (3.7 to 6 mm, r ~0.5 mm) included
    ours, _ = densify(net.positions, net.radii, net.edges, step=0.1)
    d, _ = cKDTree(ours).query(ref_p)
    away = np.linalg.norm(ref_p[:, None] - ref_p[ends][None], axis=2).min(axis=1) > 2.0 * ref_r
    assert np.percentile(d[away] / ref_r[away], 95) <= 0.5, np.percentile(d[away] / ref_r[away], 95)
    # each furcation near one of VMTK's (where its polylines part; measured 0.4 to 1.5 r:
    # VMTK splits where the inscribed sphere touches the crotch, a little upstream)
    net_ref = read(data_file(shared_data, "centerlines/gmsh/centerlinesCEREBRAL.vtk"))
    theirs = net_ref.topology().furcations
    gap = np.linalg.norm(net.positions[topo.furcations][:, None] - net_ref.positions[theirs][None], axis=2)
    assert (gap.min(axis=1) <= 2.0 * net_ref.radii[theirs][gap.argmin(axis=1)]).all(), gap.min(axis=1)


@pytest.mark.slow
def test_cerebral_one_end_per_open_loop(cerebral):
    net, _, (centres, radii) = cerebral
    _assert_one_end_per_open_loop(net, centres, radii, "cerebral")


@pytest.mark.parametrize("name", ["carotid", "aorta open"])
def test_one_end_per_open_loop(name, shared_data):
    surf, _, units, scale, _, _ = CASES[name]
    path = data_file(shared_data, surf)
    centres, radii = _open_loops(path, scale)
    _assert_one_end_per_open_loop(rosa(path, units=units), centres, radii, name)
