"""Model fitting: P-spline accuracy with known truths, real data figures, continuity, local edits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import vascmesh.io as vio
from conftest import data_file
from vascmesh.errors import EditError, ModelError
from vascmesh.model import check_furcation, fit, move_control_point, refit_vessel, summary
from vascmesh.model.geometry import integrated_squared_curvature
from vascmesh.network import Network


def chain(positions, radii) -> Network:
    n = len(positions)
    return Network(positions, radii, np.column_stack([np.arange(n - 1), np.arange(1, n)]))


def helix(n_turns=2.0, helix_radius=5.0, pitch=10.0, spacing=0.5):
    c = pitch / (2 * np.pi)
    theta_total = 2 * np.pi * n_turns
    length = theta_total * np.hypot(helix_radius, c)
    theta = np.linspace(0, theta_total, int(round(length / spacing)) + 1)
    return np.column_stack([helix_radius * np.cos(theta), helix_radius * np.sin(theta), c * theta])


def dense_truth():
    return cKDTree(helix(spacing=0.002))


def model_samples(model, n=4000):
    v = model.vessels[0]
    return v.evaluate(np.linspace(0, 1, n))


def junction_gaps(model):
    """(position gap mm, tangent angle deg, radius gap mm) at every junction of the lumen model
    (vessel -> furcation tube at the inlet cut, tube -> vessel at each outlet cut), plus the
    position gap of every daughter's centerline start on its parent's end (inside the
    furcation block, where only the centerline's connectivity matters)."""
    gaps = []
    for f in model.furcations:
        pv = model.vessels[f.parent]
        for k, d in enumerate(f.daughters):
            tube, dv = f.tubes[k], model.vessels[d]
            for curve_a, ta, curve_b, tb in ((pv, pv.t_end, tube, 0.0), (tube, 1.0, dv, dv.t_start)):
                a, b = curve_a.evaluate(ta)[0], curve_b.evaluate(tb)[0]
                cos = np.clip(curve_a.tangent(ta)[0] @ curve_b.tangent(tb)[0], -1, 1)
                gaps.append((np.linalg.norm(a[:3] - b[:3]), np.degrees(np.arccos(cos)), abs(a[3] - b[3])))
            # the sections of the contract are the vessels' own
            assert np.allclose(f.outlets[k].center, dv.evaluate(dv.t_start)[0, :3])
        assert np.allclose(f.inlet.center, pv.evaluate(pv.t_end)[0, :3])
    for v in model.vessels:
        if v.fixed_start:
            parent = next(w for w in model.vessels if w.end_point == v.start_point)
            a, b = parent.evaluate(1.0)[0], v.evaluate(0.0)[0]
            gaps.append((np.linalg.norm(a[:3] - b[:3]), 0.0, 0.0))
    return np.array(gaps)


def assert_continuous(model):
    gaps = junction_gaps(model)
    assert len(gaps) > 0
    assert gaps[:, 0].max() < 1e-6
    assert gaps[:, 1].max() < 0.5
    assert gaps[:, 2].max() < 1e-6


# ------------------------------------------------------------------ known truths
def test_helix_noise_robustness():
    truth = helix()
    rng = np.random.default_rng(7)
    noisy = truth + rng.normal(0, 0.1, truth.shape)
    radii = 1.0 + rng.normal(0, 0.05, truth.shape[0])
    model = fit(chain(noisy, radii))
    tree = dense_truth()
    data_rms = np.sqrt(np.mean(tree.query(noisy)[0] ** 2))
    e = model_samples(model)
    model_rms = np.sqrt(np.mean(tree.query(e[:, :3])[0] ** 2))
    assert model_rms <= 0.6 * data_rms, (model_rms, data_rms)
    r_data_rms = np.sqrt(np.mean((radii - 1.0) ** 2))
    r_model_rms = np.sqrt(np.mean((e[:, 3] - 1.0) ** 2))
    assert r_model_rms <= 0.6 * r_data_rms, (r_model_rms, r_data_rms)
    # the model reaches both ends of the curve
    assert np.linalg.norm(e[0, :3] - truth[0]) < 0.3 and np.linalg.norm(e[-1, :3] - truth[-1]) < 0.3


def test_helix_noiseless_within_one_percent_of_radius():
    truth = helix()
    model = fit(chain(truth, np.ones(len(truth))))
    e = model_samples(model)
    assert dense_truth().query(e[:, :3])[0].max() < 0.01
    assert np.abs(e[:, 3] - 1.0).max() < 0.01


def test_straight_tube_is_exact_and_larger_lambda_is_smoother():
    x = np.linspace(0, 20, 41)
    pts = np.column_stack([x, 0.3 * np.sin(x), np.zeros_like(x)])
    net = chain(pts, np.full(41, 1.25))
    aic = fit(net)
    smooth = fit(net, lambda_s=1e3)
    assert integrated_squared_curvature(smooth.vessels[0]) < 0.1 * integrated_squared_curvature(aic.vessels[0])
    assert smooth.vessels[0].lambda_s == 1e3


# ------------------------------------------------------------------ real data
@pytest.fixture(scope="module")
def ica(shared_data):
    return vio.read(data_file(shared_data, "centerlines/vascularmd/example_centerline_ICA.swc"))


@pytest.fixture(scope="module")
def brava(shared_data):
    return vio.read(data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc"))


def test_ica_accuracy_and_continuity(ica):
    model = fit(ica)
    s = summary(model)
    assert s["vessels"] == 5 and s["furcations"] == {"2": 2}
    assert s["distance_over_radius"]["median"] <= 0.05
    assert s["distance_over_radius"]["p95"] <= 0.15
    assert s["radius_rel_error"]["median"] <= 0.05
    assert_continuous(model)
    assert all(not check_furcation(f) for f in model.furcations)
    for v in model.vessels:
        assert 0.0 <= v.t_start < v.t_end <= 1.0


def test_brava_all_bifurcations_accuracy_and_continuity(brava):
    model = fit(brava)
    s = summary(model)
    assert s["furcations"] == {"2": 78}
    assert len(model.furcations) == 78 and all(f.apex.shape == (1, 3) for f in model.furcations)
    assert s["distance_over_radius"]["median"] <= 0.3
    assert s["distance_over_radius"]["p95"] <= 0.8
    assert_continuous(model)
    # vessel radii stay positive along the swept parts
    for v in model.vessels:
        assert v.evaluate(np.linspace(v.t_start, v.t_end, 50))[:, 3].min() > 0


def test_derivatives_match_finite_differences(ica):
    v = fit(ica).vessels[0]
    t = np.linspace(0.1, 0.9, 9)
    h = 1e-6
    d1 = (v.evaluate(t + h) - v.evaluate(t - h)) / (2 * h)
    d2 = (v.evaluate(t + h, 1) - v.evaluate(t - h, 1)) / (2 * h)
    assert np.allclose(v.evaluate(t, 1), d1, rtol=1e-4, atol=1e-5)
    assert np.allclose(v.evaluate(t, 2), d2, rtol=1e-4, atol=1e-3)


# ------------------------------------------------------------------ editing
def test_refit_larger_lambda_smoother_and_others_untouched(ica):
    model = fit(ica)
    original = {v.id: v.evaluate(np.linspace(0, 1, 101)) for v in model.vessels}
    current = model
    for vid in (0, model.vessels[-1].id):  # the trunk (has daughters) and an outlet vessel
        target = current.vessels[vid]
        k_before = integrated_squared_curvature(target)
        snapshot = target.evaluate(np.linspace(0, 1, 101))
        edit = refit_vessel(current, vid, lambda_s=target.lambda_s * 1e4)
        assert vid in edit.vessels
        new = edit.model
        assert integrated_squared_curvature(new.vessels[vid]) < k_before
        # the edited model is untouched, the other vessels' splines are unchanged
        assert np.array_equal(current.vessels[vid].evaluate(np.linspace(0, 1, 101)), snapshot)
        for v in new.vessels:
            if v.id != vid:
                assert np.array_equal(v.control_points, current.vessels[v.id].control_points)
        # only the furcations at the vessel's ends were rebuilt
        ends = {f.id for f in current.furcations if vid in (f.parent, *f.daughters)}
        assert set(edit.furcations) <= ends
        assert_continuous(new)
        current = new
    # back to AIC (with the trunk's end now pinned, so close to, not equal to, the first fit)
    aic_lambda = fit(ica).vessels[0].lambda_s
    back = refit_vessel(current, 0).model
    assert 0.1 * aic_lambda < back.vessels[0].lambda_s < 10 * aic_lambda
    for v in model.vessels:  # the first model is still exactly as fitted
        assert np.array_equal(v.evaluate(np.linspace(0, 1, 101)), original[v.id])


def test_refit_follows_a_moved_network_point(ica):
    """refit_vessel(network=...) fits the vessel to the current data: a moved point pulls
    the model toward it, locally."""
    from vascmesh import edit as vedit

    model = fit(ica)
    topo = ica.topology()
    vessel = model.vessels[-1]  # an outlet vessel
    pts = topo.branch(vessel.branch)
    p = int(pts[len(pts) // 2])
    r = float(ica.radii[p])
    moved = vedit.move_point(ica, p, ica.positions[p] + [0.0, 0.0, 1.5 * r]).network
    edit = refit_vessel(model, vessel.id, network=moved)
    from vascmesh.model.geometry import sample_polyline

    before = sample_polyline(model.vessels[vessel.id], 2000)[0].nearest(moved.positions[p])[0][0]
    after = sample_polyline(edit.model.vessels[vessel.id], 2000)[0].nearest(moved.positions[p])[0][0]
    assert after < 0.5 * before, (before, after)
    assert edit.model.network is moved and vessel.id in edit.vessels
    assert_continuous(edit.model)


def test_move_control_point_local_and_continuous(ica):
    model = fit(ica)
    trunk = model.vessels[0]
    K = trunk.control_points.shape[0]
    snapshot = {v.id: v.control_points.copy() for v in model.vessels}
    edit = move_control_point(model, 0, K // 2, xyz=trunk.control_points[K // 2, :3] + [0.5, 0, 0], r=2.0)
    assert edit.model.vessels[0].control_points[K // 2, 3] == 2.0
    assert np.array_equal(model.vessels[0].control_points, snapshot[0])  # input untouched
    for v in edit.model.vessels[1:]:
        assert np.array_equal(v.control_points, snapshot[v.id])
        assert v is model.vessels[v.id] or v.id in edit.vessels
    # moving the end drags the daughters' pinned first control points along
    new = edit.model
    edit2 = move_control_point(new, 0, K - 1, xyz=new.vessels[0].control_points[-1, :3] + [0, 0.3, 0])
    m2 = edit2.model
    daughters = [v for v in m2.vessels if v.start_point == m2.vessels[0].end_point]
    assert daughters and all(np.allclose(d.evaluate(0.0)[:, :3], m2.vessels[0].evaluate(1.0)[:, :3]) for d in daughters)
    assert {d.id for d in daughters} <= set(edit2.vessels)
    assert_continuous(m2)


def test_edit_errors(ica):
    model = fit(ica)
    daughter = next(v for v in model.vessels if v.fixed_start)
    with pytest.raises(EditError, match="pinned"):
        move_control_point(model, daughter.id, 0, xyz=[0, 0, 0])
    with pytest.raises(EditError, match="does not exist"):
        refit_vessel(model, 99)
    with pytest.raises(EditError, match="no index"):
        move_control_point(model, 0, 1000, r=1.0)
    with pytest.raises(EditError, match="radius"):
        move_control_point(model, 0, 3, r=-1.0)
    with pytest.raises(ModelError, match="unknown model option"):
        fit(model.network, smoothness=3)


def test_sample_returns_connected_network(ica):
    model = fit(ica)
    net = model.sample(0.25)
    topo = net.topology()
    assert topo.n_trees == 1 and topo.furcation_degrees() == {"2": 2}
    assert net.edge_lengths_mm.max() <= 0.25 + 1e-9
    total = sum(v.length_mm for v in model.vessels)
    assert net.length_mm == pytest.approx(total, rel=1e-3)
    # sampled radii are the model's
    v = model.vessels[0]
    assert np.isclose(net.radii[0], v.evaluate(0.0)[0, 3])


def test_recut_outlets_longer_cuts_local_and_continuous(ica):
    """recut_outlets: the chosen furcation's outlets move about (alpha - 1) daughter radii
    downstream along each daughter, the model stays C1, the other furcations are the same
    objects, and the caller's model is untouched."""
    from vascmesh.model.fit import recut_outlets
    from vascmesh.model.geometry import arc_at_t

    model = fit(ica)
    assert len(model.furcations) >= 2
    before = {v.id: (v.t_start, v.t_end) for v in model.vessels}
    fid = 0
    f0 = model.furcations[fid]
    edit = recut_outlets(model, fid, 2.5)
    new = edit.model
    assert {v.id: (v.t_start, v.t_end) for v in model.vessels} == before  # caller's model untouched
    assert model.furcations[fid] is f0
    assert_continuous(new)
    for k, d in enumerate(f0.daughters):
        old_v, new_v = model.vessels[d], new.vessels[d]
        moved_mm = float(arc_at_t(new_v, new_v.t_start) - arc_at_t(old_v, old_v.t_start))
        r = f0.outlets[k].radius
        # 1.5 more radii past the apex (cuts pushed further for clearance / bending move both alike)
        assert 1.0 * r < moved_mm < 3.0 * r, (d, moved_mm / r)
        assert np.allclose(new.furcations[fid].outlets[k].center, new_v.evaluate(new_v.t_start)[0, :3])
    changed = [k for k, f in enumerate(new.furcations) if f is not model.furcations[k]]
    assert fid in changed and set(changed) == set(edit.furcations)
    for k in set(range(len(model.furcations))) - set(changed):
        assert new.furcations[k] is model.furcations[k]
    with pytest.raises(EditError, match="does not exist"):
        recut_outlets(model, 99, 2.0)
    with pytest.raises(EditError, match="> 0"):
        recut_outlets(model, 0, 0.0)


def _polylines(spacing: float):
    """Point and edge lists, and ``line(a, b, start=None)`` appending a straight run of points
    ``spacing`` mm apart from ``a`` (joined to point ``start``) to ``b``; returns its last id."""
    pos, edges = [], []

    def line(a, b, start=None):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(int(np.ceil(np.linalg.norm(b - a) / spacing)), 2)
        first = len(pos)
        pos.extend(a + u * (b - a) for u in np.linspace(0, 1, n + 1)[0 if start is None else 1:])
        idx = ([start] if start is not None else []) + list(range(first, len(pos)))
        edges.extend(zip(idx[:-1], idx[1:]))
        return idx[-1]

    return pos, edges, line


def cluster_network(step: float, radius: float = 1.0, spacing: float = 0.4) -> Network:
    """A parent along +x feeding three furcations ``step`` mm apart along its axis, one
    daughter leaving sideways at each (+y, -y, +z) and the last going on: one
    4-furcation when merged."""
    pos, edges, line = _polylines(spacing)
    j0 = line((-20, 0, 0), (0, 0, 0))
    line((0, 0, 0), (0, 15, 0), start=j0)
    j1 = line((0, 0, 0), (step, 0, 0), start=j0)
    line((step, 0, 0), (step, -15, 0), start=j1)
    j2 = line((step, 0, 0), (2 * step, 0, 0), start=j1)
    line((2 * step, 0, 0), (2 * step, 0, 15), start=j2)
    line((2 * step, 0, 0), (2 * step + 15, 0, 0), start=j2)
    return Network(np.array(pos), np.full(len(pos), radius), np.array(edges))


def two_clusters_network(step_a: float, step_b: float, spacing: float = 0.4) -> Network:
    """Two clusters like :func:`cluster_network` 40 mm apart on one axis: three furcations
    ``step_a`` mm apart, then three ``step_b`` mm apart, one daughter leaving sideways at
    each."""
    pos, edges, line = _polylines(spacing)
    j = line((-20, 0, 0), (0, 0, 0))
    x = 0.0
    for step, far in ((step_a, 40.0), (step_b, 15.0)):
        for k, side in enumerate(((0, 15, 0), (0, -15, 0), (0, 0, 15))):
            line((x, 0, 0), (x + side[0], side[1], side[2]), start=j)
            nxt = x + (step if k < 2 else far)
            j = line((x, 0, 0), (nxt, 0, 0), start=j)
            x = nxt
    return Network(np.array(pos), np.ones(len(pos)), np.array(edges))


def test_clusters_are_thinned_together_as_each_alone_in_one_build_per_factor(monkeypatch):
    """Two merged 4-furcations far apart are thinned in one pass, one build of the whole
    model per factor (each alone took a build per factor and cluster: 23 s a build on the
    VesselGraph sample of 1 466 furcations), with the factor, the radii and the correction each one
    gets when thinned alone."""
    import importlib

    fit_module = importlib.import_module("vascmesh.model.fit")
    merged = fit(two_clusters_network(2.0, 1.7))
    points = fit_module.clusters(merged)
    assert len(points) == 2
    builds = []
    rebuild = fit_module._rebuild_groups
    monkeypatch.setattr(fit_module, "_rebuild_groups", lambda *a: builds.append(1) or rebuild(*a))
    together, made = fit_module.thin_clusters(merged, points)
    assert 1 <= len(builds) <= len(fit_module.CLUSTER_FACTORS) + 1
    assert len(made) == 2 and sorted(len(f.daughters) for f in together.furcations) == [2, 2, 3, 3]
    assert [round(1.0 - c.deviation_radii, 2) for c, _ in made] == [0.7, 0.6]  # the closer one thinner
    members = {}
    for point in points:
        group = next(g for g in merged.groups if g.point == point)
        members[point] = {group.parent, *group.internal, *(d for d, _ in group.daughters)}
    shared = members[points[0]] & members[points[1]]  # the vessel from one cluster to the other
    assert len(shared) == 1
    for (correction, cluster), point in zip(made, points):
        alone, ((own, own_cluster),) = fit_module.thin_clusters(merged, [point])
        assert own_cluster == cluster and own.point_ids == correction.point_ids
        assert own.deviation_radii == correction.deviation_radii and own.deviation_mm == correction.deviation_mm
        for v in members[point] - shared:
            assert np.array_equal(alone.vessels[v].control_points, together.vessels[v].control_points)
        for v in shared:  # thinned at both ends, each end as its cluster alone
            assert np.all(together.vessels[v].control_points[:, 3] <= alone.vessels[v].control_points[:, 3] + 1e-12)


def test_a_merged_4_furcation_is_thinned_apart_and_reported():
    """Three furcations 2 radii apart merge into one 4-furcation (most merged 4-furcations
    of the BraVa corpus mesh inverted).  ``thin_clusters`` thins the cluster's lumen,
    mildest factor first, until its furcations separate into at most trifurcations; the
    radius is the factor x the data inside the cluster and the data's far from it, the
    correction names the points it changed, and the model it was given is untouched."""
    from vascmesh.model.fit import clusters, holding, thin_clusters

    network = cluster_network(2.0)
    merged = fit(network)
    assert [len(f.daughters) for f in merged.furcations] == [4] and clusters(merged) == [int(merged.groups[0].point)]
    radii_before = [v.control_points[:, 3].copy() for v in merged.vessels]
    model, made = thin_clusters(merged, clusters(merged))
    assert sorted(len(f.daughters) for f in model.furcations) == [2, 3]
    (correction, cluster), = made
    assert cluster == {int(p) for p in network.topology().furcations} and holding(model, cluster) == [0, 1]
    factor = 1.0 - correction.deviation_radii
    assert correction.kind == "cluster_thinned" and factor == pytest.approx(0.7)
    assert correction.deviation_mm == pytest.approx(0.3, abs=0.02)
    ids = set(correction.point_ids)  # the points whose radius the thinning changed
    assert cluster <= ids and 0 not in ids
    thinned = np.isin(np.arange(network.n_points), sorted(ids))
    span = np.linalg.norm(network.positions[thinned] - network.positions[thinned].mean(axis=0), axis=1).max()
    assert 4.0 < span < 12.0  # the cluster (4 mm long), its cuts and 3 radii of taper
    assert "one 4-furcation" in correction.message and "mesh as 3-furcation + bifurcation" in correction.message
    assert correction.message in model.warnings
    parent = model.vessels[0]
    assert parent.evaluate(1.0)[0, 3] == pytest.approx(factor, abs=0.02)  # at the cluster
    assert parent.evaluate(0.0)[0, 3] == pytest.approx(1.0, abs=0.02)  # 20 radii upstream
    for v in model.vessels:
        assert v.evaluate(np.linspace(0, 1, 50))[:, 3].min() > 0.69 * 0.99
    # the fitted model is untouched
    assert [len(f.daughters) for f in merged.furcations] == [4]
    assert all(np.array_equal(v.control_points[:, 3], r) for v, r in zip(merged.vessels, radii_before))
    assert all(v.t_start == 0.0 or v.upstream_furcation == 0 for v in merged.vessels)
    # closer, no factor separates them: left merged, nothing reported
    close = fit(cluster_network(1.0))
    same, made = thin_clusters(close, clusters(close))
    assert [len(f.daughters) for f in same.furcations] == [4] and made == []


def test_scale_furcation_radius_reports_its_largest_drop():
    """The ladder's ``radius_scaled`` rung thins with the same taper as the clusters
    (:func:`vascmesh.model.fit.thin_group`) and reports the largest drop in mm: 0.3 mm on
    a 1 mm lumen at 0.7."""
    from vascmesh.model.adjust import scale_furcation_radius

    model = fit(cluster_network(2.0))
    edit, worst = scale_furcation_radius(model, 0, 0.7)
    assert isinstance(worst, float) and worst == pytest.approx(0.3, abs=0.02)
    parent = edit.model.vessels[model.groups[0].parent]
    assert parent.evaluate(1.0)[0, 3] == pytest.approx(0.7, abs=0.02)


def pair_network(step: float, radius: float = 1.0, spacing: float = 0.4) -> Network:
    """A parent along +x, a bifurcation at the origin (a daughter to +y, the trunk going
    on) and a second one ``step`` mm further (a daughter to -y, the trunk going on)."""
    pos, edges, line = _polylines(spacing)
    j0 = line((-20, 0, 0), (0, 0, 0))
    line((0, 0, 0), (0, 15, 0), start=j0)
    j1 = line((0, 0, 0), (step, 0, 0), start=j0)
    line((step, 0, 0), (step, -15, 0), start=j1)
    line((step, 0, 0), (step + 15, 0, 0), start=j1)
    return Network(np.array(pos), np.full(len(pos), radius), np.array(edges))


def test_a_thinned_furcation_tapers_within_the_vessel_to_a_protected_neighbour():
    """Two bifurcations 7 radii apart, the second thinned to 0.7: the vessel between them is
    swept over 2 mm only.  With the first furcation protected (the correction ladder
    protects the blocks it corrected before) the taper back to the data's radius (3 radii)
    stays within that sweep and the first block's outlet keeps its lumen (1.0 -> 0.99);
    unprotected, the taper takes its full length, into the first block (-> 0.90: a block
    corrected before could invert, centerlinesCEREBRAL furcation 0).  With 10 radii
    between them the first block is untouched either way."""
    from vascmesh.model.adjust import scale_furcation_radius
    from vascmesh.model.geometry import arc_at_t

    for step, protect, low, high in ((7.0, {0}, 0.98, 1.0), (7.0, (), 0.85, 0.95), (10.0, (), 1.0 - 1e-6, 1.0)):
        model = fit(pair_network(step))
        assert [f.parent for f in model.furcations] == [0, 2]
        link = model.vessels[2]
        swept = arc_at_t(link, link.t_end) - arc_at_t(link, link.t_start)
        assert swept < 3.0 or step == 10.0
        edit, _ = scale_furcation_radius(model, 1, 0.7, protect=protect)
        j = list(model.furcations[0].daughters).index(2)
        assert edit.model.furcations[1].inlet.radius == pytest.approx(0.7, abs=0.01)
        assert model.furcations[0].outlets[j].radius == pytest.approx(1.0, abs=1e-3)
        assert low < edit.model.furcations[0].outlets[j].radius <= high + 1e-9
        r = edit.model.vessels[2].evaluate(np.linspace(0.0, 1.0, 41))[:, 3]
        assert np.all(np.diff(r) <= 1e-9)  # down from the first block's outlet to the second's inlet


def test_the_mesher_thins_a_cluster_apart_only_where_its_blocks_mesh_better(shared_data):
    """``correct`` keeps a merged 4-furcation whose block is valid and better than its
    furcations apart (the synthetic cluster: 0.27 merged, 13 inverted cells apart at 16
    nodes), and thins apart one that meshes worse merged: vascpy's one_loop, an
    8-furcation (4 933 inverted cells merged at the defaults, its worst block apart
    1 692; at 16 nodes as well).  ``--strict`` refuses the correction, a bound of 0.35
    radii lets it by."""
    from vascmesh.corrections import CorrectionRefused, enforce
    from vascmesh.mesh.correct import _thin_apart
    from vascmesh.mesh.parts import MeshOptions, build_furcation
    from vascmesh.model.fit import clusters, holding

    options = MeshOptions(16, 0.5)
    merged = fit(cluster_network(2.0))
    kept, made, built = _thin_apart(merged, options.template, options.density)
    assert kept is merged and made == []
    assert list(built) == [0] and built[0][0] is merged.furcations[0]  # the merged block, for correct to reuse
    loop = fit(vio.read(data_file(shared_data, "centerlines/graphs/one_loop.vtk")))
    (point,) = clusters(loop)
    thinned, made, built = _thin_apart(loop, options.template, options.density)
    assert [c.kind for c in made] == ["cluster_thinned"] and clusters(thinned) == []
    assert max(len(f.daughters) for f in thinned.furcations) == 3 and max(len(f.daughters) for f in loop.furcations) == 8
    cluster = {point, *(int(loop.vessels[v].end_point) for v in loop.groups[holding(loop, {point})[0]].internal)}
    # the blocks returned are those of the thinned model's cluster, as a build gives them
    assert sorted(built) == holding(thinned, cluster)
    assert all(furcation is thinned.furcations[k] for k, (furcation, _) in built.items())
    k = holding(thinned, cluster)[0]
    assert built[k][1].n_bad == build_furcation(k, thinned.furcations[k], options.template, options.density).n_bad
    merged_worst = max(build_furcation(j, loop.furcations[j], options.template, options.density).n_bad
                       for j in holding(loop, cluster))
    assert max(part.n_bad for _, part in built.values()) < merged_worst
    with pytest.raises(CorrectionRefused) as refused:
        enforce(made, strict=True)
    assert refused.value.corrections == made
    enforce(made, max_correction=0.35)


def test_rebuilding_an_unchanged_furcation_leaves_it_as_it_was(shared_data):
    """centerlinesCEREBRAL furcation 0 (a daughter in a U-turn): its fresh build pulls the
    inlet cut upstream as far as it may (8 radii).  A warm rebuild (as every edit and every
    ladder trial of a neighbour does) bounded that pull from the last cut, so it moved the
    inlet 12 mm further each time and the block inverted; bounded from the fresh start it
    rebuilds the same furcation."""
    from vascmesh import pipeline
    from vascmesh.model.fit import rebuild_furcation_ids

    model = pipeline.fit(pipeline.load(data_file(shared_data, "centerlines/gmsh/centerlinesCEREBRAL.vtk")))
    before = model.furcations[0]
    again = model.copy()
    rebuild_furcation_ids(again, [0])
    after = again.furcations[0]
    np.testing.assert_allclose(after.inlet.center, before.inlet.center, atol=1e-9)
    for a, b in zip(after.outlets, before.outlets):
        np.testing.assert_allclose(a.center, b.center, atol=1e-9)
