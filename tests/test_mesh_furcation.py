"""Furcation blocks: a hand-built Y bifurcation (cubic Hermite tubes) and the real ICA / BraVa."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from _openfoam import assert_case_passes_checkmesh, require_openfoam
from conftest import EXAMPLES, data_file
from vascmesh.errors import ModelError
from test_mesh_build import PolyVessel, cap_components, check_conforming
from vascmesh.mesh import build
from vascmesh.mesh.quality import scaled_jacobian
from vascmesh.model.base import FurcationModel, NetworkModel, Section


@dataclass(eq=False)
class Hermite4D:
    """Cubic Hermite curve in (x, y, z, r) between two end values and derivatives."""

    p0: np.ndarray
    p1: np.ndarray
    m0: np.ndarray
    m1: np.ndarray

    def evaluate(self, t, derivative: int = 0):
        t = np.atleast_1d(np.asarray(t, dtype=float))[:, None]
        if derivative == 0:
            h = [2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2]
        else:
            h = [6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1, -6 * t**2 + 6 * t, 3 * t**2 - 2 * t]
        return h[0] * self.p0 + h[1] * self.m0 + h[2] * self.p1 + h[3] * self.m1


def line_vessel(vid, start, direction, length, radius, **kw):
    start, direction = np.asarray(start, float), np.asarray(direction, float)
    direction = direction / np.linalg.norm(direction)
    f = lambda t: np.c_[start + length * t[:, None] * direction, np.full_like(t, radius)]
    df = lambda t: np.c_[np.tile(length * direction, (t.size, 1)), np.zeros_like(t)]
    return PolyVessel(id=vid, branch=vid, start_point=0, end_point=0, length_mm=length, func=f, dfunc=df, **kw)


def y_bifurcation(angle_deg=35.0, r0=1.0, r1=0.8, r2=0.7, out_of_plane_deg=0.0, inlet_cut=2.0, outlet_cut=2.0):
    """Parent along +z ending at the origin; two straight daughters at +-angle in the xz plane
    (the second tilted out of plane by ``out_of_plane_deg``); tubes are cubic Hermite curves
    from the inlet cut to each outlet cut, C1 with the vessels."""
    a = np.radians(angle_deg)
    b = np.radians(out_of_plane_deg)
    dirs = [np.array([np.sin(a), 0, np.cos(a)]),
            np.array([-np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), np.cos(a)])]
    parent = line_vessel(0, [0, 0, -6.0], [0, 0, 1], 6.0, r0, downstream_furcation=0, t_end=1 - inlet_cut / 6.0)
    daughters = [line_vessel(1 + j, [0, 0, 0], d, 8.0, r, upstream_furcation=0, t_start=outlet_cut / 8.0)
                 for j, (d, r) in enumerate(zip(dirs, (r1, r2)))]
    c0 = np.array([0, 0, -inlet_cut])
    inlet = Section(center=c0, normal=np.array([0, 0, 1.0]), radius=r0)
    outlets, tubes = [], []
    for d, r in zip(dirs, (r1, r2)):
        c = outlet_cut * d
        outlets.append(Section(center=c, normal=d, radius=r))
        chord = np.linalg.norm(c - c0)
        tubes.append(Hermite4D(np.r_[c0, r0], np.r_[c, r], np.r_[chord * np.array([0, 0, 1.0]), 0.0],
                               np.r_[chord * d, 0.0]))
    apex = np.array([[0, 0, 0.0]])
    furcation = FurcationModel(id=0, point=0, parent=0, daughters=[1, 2], inlet=inlet, outlets=outlets,
                               tubes=tubes, apex=apex)
    return NetworkModel(network=None, vessels=[parent] + daughters, furcations=[furcation])


@pytest.mark.parametrize("out_of_plane", [0.0, 25.0])
def test_y_bifurcation_is_valid_conforming_and_watertight(out_of_plane):
    model = y_bifurcation(out_of_plane_deg=out_of_plane)
    mesh = build(model, nodes=24, density=0.35, counts=(2, 2))
    sj = mesh.cell_quality
    assert (sj > 0).all()
    np.testing.assert_allclose(sj, scaled_jacobian(mesh.points, mesh.hexahedra))
    check_conforming(mesh)
    counts = mesh.patch_face_counts()
    assert set(counts) == {"wall", "inlet_0", "outlet_0", "outlet_1"}
    for name in ("inlet_0", "outlet_0", "outlet_1"):
        assert cap_components(mesh.patch_faces(name)) == 1
    assert {r for r in mesh.regions} == {("vessel", 0), ("vessel", 1), ("vessel", 2), ("furcation", 0)}
    # furcation wall nodes lie on one of the two tubes (union of spheres) within 2 % of r
    fur = mesh.regions.index(("furcation", 0))
    wall = mesh.patch_faces("wall")
    cell_wall = np.unique(wall)
    pts = mesh.points[np.unique(mesh.hexahedra[mesh.cell_region == fur])]
    on_wall = np.intersect1d(np.unique(mesh.hexahedra[mesh.cell_region == fur]), cell_wall)
    tau = np.linspace(0, 1, 4001)
    gap = np.full(on_wall.size, np.inf)
    for tube in model.furcations[0].tubes:
        xyzr = tube.evaluate(tau)
        d = np.linalg.norm(mesh.points[on_wall][:, None] - xyzr[None, :, :3], axis=2) - xyzr[None, :, 3]
        gap = np.minimum(gap, np.abs(d.min(axis=1)) / xyzr[:, 3].min())
    assert np.median(gap) < 0.02
    assert pts.shape[0] > 0


def _ica_mesh(shared_data):
    import vascmesh.io as vio
    from vascmesh import model as vmodel
    net = vio.read(data_file(shared_data, "centerlines/vascularmd/example_centerline_ICA.swc"))
    model = vmodel.fit(net)
    return model, build(model)


@pytest.fixture(scope="module")
def ica(shared_data):
    return _ica_mesh(shared_data)


def test_ica_defaults_valid_conforming_wall_on_model(ica):
    model, mesh = ica
    sj = mesh.cell_quality
    assert int((sj <= 0).sum()) == 0
    check_conforming(mesh)
    counts = mesh.patch_face_counts()
    assert sorted(counts) == ["inlet_0", "outlet_0", "outlet_1", "outlet_2", "wall"]
    assert len(model.furcations) == 2
    # vessel wall nodes within 1 % of the local radius from the model surface
    wall_nodes = np.unique(mesh.patch_faces("wall"))
    for i, (kind, vid) in enumerate(mesh.regions):
        if kind != "vessel":
            continue
        nodes = np.intersect1d(np.unique(mesh.hexahedra[mesh.cell_region == i]), wall_nodes)
        v = model.vessels[vid]
        t = np.linspace(v.t_start, v.t_end, 4000)
        xyzr = v.evaluate(t)
        from scipy.spatial import cKDTree
        _, k = cKDTree(xyzr[:, :3]).query(mesh.points[nodes])
        # distance to the section plane's centre: project on the local normal plane
        tan = v.tangent(t[k])
        rel = mesh.points[nodes] - xyzr[k, :3]
        radial = rel - np.einsum("ij,ij->i", rel, tan)[:, None] * tan
        err = np.abs(np.linalg.norm(radial, axis=1) - xyzr[k, 3]) / xyzr[k, 3]
        assert np.quantile(err, 0.99) < 0.01, (vid, err.max())


def test_ica_min_scaled_jacobian_target(ica):
    model, mesh = ica
    assert mesh.cell_quality.min() >= 0.45
    # the furcation blocks, not only the vessels, reach it
    for i, (kind, _) in enumerate(mesh.regions):
        if kind == "furcation":
            assert mesh.cell_quality[mesh.cell_region == i].min() >= 0.45
    assert mesh.repaired == []


def test_block_optimisation_raises_the_minimum_and_keeps_the_shared_sections():
    from vascmesh.mesh import blocks as blk, bifurcation as bif, furcation as fur
    from vascmesh.mesh.section import ogrid_template

    model = y_bifurcation(angle_deg=55.0)
    f = model.furcations[0]
    template = ogrid_template(24, (0.2, 0.4, 0.4), (2, 2))
    raw = fur.furcation_block(f.inlet, f.outlets, f.tubes, f.daughters, template, 0.35, optimise=False)
    store, hexes, fixed, wall = blk.block_cells(raw, template)
    before = store.points()
    opt = fur.furcation_block(f.inlet, f.outlets, f.tubes, f.daughters, template, 0.35)
    store2, hexes2, _, _ = blk.block_cells(opt, template)
    after = store2.points()
    np.testing.assert_array_equal(hexes, hexes2)
    sj_before, sj_after = scaled_jacobian(before, hexes), scaled_jacobian(after, hexes)
    assert sj_before.min() < 0.5 < sj_after.min()  # 0.48 -> 0.55 here
    # inlet and outlet sections are shared with the vessels: untouched
    np.testing.assert_array_equal(after[fixed], before[fixed])
    # wall nodes moved only along the tubes: as close to the union of the tubes as before
    tau = np.linspace(0, 1, 2001)

    def wall_gap(points):
        gap = np.full(int(wall.sum()), np.inf)
        for tube in f.tubes:
            xyzr = tube.evaluate(tau)
            d = np.linalg.norm(points[wall][:, None] - xyzr[None, :, :3], axis=2) - xyzr[None, :, 3]
            gap = np.minimum(gap, np.abs(d).min(axis=1))
        return gap

    assert np.max(wall_gap(after) - wall_gap(before)) <= 0.01 * 0.7


@pytest.mark.openfoam
def test_ica_defaults_pass_checkmesh(ica, tmp_path):
    """OpenFOAM's checkMesh -allGeometry -allTopology on ICA at the defaults (48 nodes):
    no ``***`` line (skewness was 5.4 before the block optimisation) and ``Mesh OK.``."""
    require_openfoam()
    _, mesh = ica
    assert_case_passes_checkmesh(mesh, tmp_path / "ica")


@pytest.mark.slow
def test_brava_all_bifurcations_meshed(brava_p1):
    """P1 at 48 nodes, density 0.25 through the pipeline: every one of its 78 bifurcations
    has its block, no inverted cell, nothing under 0.25, and the blocks the plain build
    inverts (furcations 13, 23, 30 and 40) are corrected, each correction located."""
    network, model, result = brava_p1
    mesh = result.mesh
    assert network.topology().furcation_degrees().get("2") == 78
    assert sum(1 for k, _ in mesh.regions if k == "furcation") == len(model.furcations) == 78
    assert int((mesh.cell_quality <= 0).sum()) == 0
    assert mesh.cell_quality.min() >= 0.25
    corrected = {c.furcation for c in result.corrections if c.stage == "mesh"}
    assert {13, 23, 30, 40} <= corrected
    assert all(c.location is not None and c.point_ids for c in result.corrections)
    report = result.report()
    assert report["largest_correction_radii"] < 3.0
    assert report["corrected_length_mm"] < 0.02 * report["network_length_mm"]


@pytest.mark.parametrize("out_of_plane", [0.0, 25.0])
def test_narrow_y_reaches_half(out_of_plane):
    """A 25 degree Y (planar and 25 degrees out of plane): the block optimisation used to
    stall at 0.27 here; the furcation block now reaches a minimum scaled Jacobian of 0.45."""
    model = y_bifurcation(angle_deg=25.0, out_of_plane_deg=out_of_plane)
    mesh = build(model, nodes=24, density=0.35, counts=(2, 2))
    fur = mesh.regions.index(("furcation", 0))
    assert mesh.cell_quality[mesh.cell_region == fur].min() >= 0.45
    assert mesh.repaired == []


def test_tube_coordinates_round_trip_past_the_tube_ends():
    """Tube coordinates (tau, X, Y, Z) give every point back exactly, also points ahead
    of every normal plane of a bent tube and behind its start (which the first-normal-
    plane coordinates sent to tau = 1 or flattened onto the start plane)."""
    from vascmesh.mesh.tube import TubeFrame as _Tube

    # a quarter circle of radius 3 in the xz plane, tube radius 0.5
    bend = Hermite4D(np.r_[0, 0, 0, 0.5], np.r_[3.0, 0, 3.0, 0.5], np.r_[0, 0, 4.7, 0], np.r_[4.7, 0, 0, 0])
    tube = _Tube(bend, np.array([0, 1.0, 0]))
    rng = np.random.default_rng(1)
    points = np.r_[rng.uniform([-1, -1, -1], [4, 1, 4], (200, 3)), [[0.2, 0, 5.0], [0.1, 0.2, -0.8]]]
    coords = tube.coordinates(points)
    c, r, u, w = tube.frame(coords[:, 0])
    t = np.cross(u, w)
    back = c + r[:, None] * (coords[:, 1:2] * u + coords[:, 2:3] * w + coords[:, 3:4] * t)
    np.testing.assert_allclose(back, points, atol=1e-9)
    # the nearest centreline point: tau of the last point (behind the start) is 0, Z < 0
    assert coords[-1, 0] == 0.0 and coords[-1, 3] < 0
    # away from the ends the offset is normal to the tube (Z ~ 0 up to the sampling)
    inner = (coords[:, 0] > 0.02) & (coords[:, 0] < 0.98)
    assert np.abs(coords[inner, 3]).max() < 0.05


def test_split_at_equal_arc_length_for_unequal_daughters():
    """The split section is placed at equal arc length along both tubes: with one daughter
    cut 3 times farther than the other, its tube parameter there is about 3 times smaller,
    and the split centres on both tubes are the same distance from the inlet."""
    from vascmesh.mesh.bifurcation import arc_parameters as _arc_parameters, split_parameters as _split_parameters

    model = y_bifurcation(angle_deg=35.0, outlet_cut=2.0)
    f = model.furcations[0]
    long_model = y_bifurcation(angle_deg=35.0, outlet_cut=6.0)
    tubes = [f.tubes[0], long_model.furcations[0].tubes[1]]
    tau, _, _, arc = _split_parameters(tubes, 1.2)
    lengths = []
    for tube, t in zip(tubes, tau):
        ts, s = _arc_parameters(tube, 4001)
        lengths.append(np.interp(t, ts, s))
    np.testing.assert_allclose(lengths, arc, rtol=2e-3)
    assert tau[1] < 0.6 * tau[0]
    # the two centres at the split are fraction x mean radius apart
    a, b = tubes[0].evaluate(tau[:1])[0], tubes[1].evaluate(tau[1:])[0]
    assert np.linalg.norm(a[:3] - b[:3]) / (0.5 * (a[3] + b[3])) == pytest.approx(1.2, abs=0.05)


def test_separation_surface_stays_behind_short_outlets():
    """Daughters cut close to the apex (a 20 degree Y cut 2.5 radii after the apex): the
    crease runs past the outlet sections; the separation surface is stopped short of both
    outlet planes, which lifts the block's minimum scaled Jacobian (-0.59 -> -0.03 here;
    such a short narrow Y still inverts a few cells: build then repairs or refuses it)."""
    from vascmesh.mesh import blocks as blk, bifurcation as bif, furcation as fur
    from vascmesh.mesh.section import ogrid_template

    f = y_bifurcation(angle_deg=20.0, outlet_cut=2.0, inlet_cut=1.0).furcations[0]
    template = ogrid_template(24, (0.2, 0.4, 0.4), (2, 2))

    def past_outlets(block):
        return max(((block.separation_upper - o.center) @ np.asarray(o.normal)).max() for o in f.outlets)

    limited = bif.bifurcation_block(f.inlet, f.outlets, f.tubes, f.daughters, template, 0.35,
                                    separation_reach=0.6)
    unlimited = bif.bifurcation_block(f.inlet, f.outlets, f.tubes, f.daughters, template, 0.35,
                                      separation_reach=np.inf)
    assert past_outlets(unlimited) > 0.1 > 0 > past_outlets(limited)

    def quality(**options):
        block = fur.furcation_block(f.inlet, f.outlets, f.tubes, f.daughters, template, 0.35, **options)
        store, hexes, _, _ = blk.block_cells(block, template)
        return scaled_jacobian(store.points(), hexes).min()

    assert quality() > quality(separation_reach=np.inf, split_fraction=1.2) + 0.3


def _close_bifurcation_block():
    """The first block of the close-bifurcation example at 16 nodes, density 0.5, its
    options and the scaled Jacobian of its cells (corners)."""
    import vascmesh
    from vascmesh.mesh.blocks import block_cells
    from vascmesh.mesh.parts import MeshOptions, build_furcation
    from vascmesh.mesh.smoothing import corner_scaled_jacobian
    from vascmesh.model import fit

    model = fit(vascmesh.read(EXAMPLES / "stress_close_bifurcations.txt"))
    options = MeshOptions(nodes=16, density=0.5)
    part = build_furcation(0, model.furcations[0], options.template, options.density)
    store, hexes, _, _ = block_cells(part.block, options.template)
    return part, options, corner_scaled_jacobian(store.points(), hexes).min(axis=1)


def _push_a_wall_node(part, options, quality, until: float) -> None:
    """Push a free wall node of the block's best cell toward the cell's centre until the
    block's worst scaled Jacobian is ``until`` (bisection), in place."""
    from vascmesh.mesh.blocks import block_cells
    from vascmesh.mesh.smoothing import corner_scaled_jacobian

    store, hexes, fixed, wall = block_cells(part.block, options.template)
    points = store.points()
    cell = next(c for c in np.argsort(-quality) if any(wall[n] and not fixed[n] for n in hexes[c]))
    node = next(n for n in hexes[cell] if wall[n] and not fixed[n])
    toward = points[hexes[cell]].mean(axis=0) - points[node]
    lo, hi = 0.0, 3.0
    for _ in range(40):
        pushed = points.copy()
        pushed[node] += 0.5 * (lo + hi) * toward
        low = corner_scaled_jacobian(pushed, hexes).min() <= until
        lo, hi = (lo, 0.5 * (lo + hi)) if low else (0.5 * (lo + hi), hi)
    pushed = points.copy()
    pushed[node] += hi * toward
    store.write_back(pushed)


def test_untangle_frees_the_wall_for_a_slightly_folded_cell():
    from vascmesh.mesh.blocks import block_cells, untangle_block
    from vascmesh.mesh.smoothing import corner_scaled_jacobian

    part, options, quality = _close_bifurcation_block()
    assert quality.min() > 0
    _push_a_wall_node(part, options, quality, until=-0.02)  # the cell folds to -0.02

    def worst():
        s, h, _, _ = block_cells(part.block, options.template)
        return corner_scaled_jacobian(s.points(), h).min(axis=1)

    assert (worst() <= 0).sum() == 1
    assert untangle_block(part.block, options.template, max_move_mm=1e-6) is None  # too far: unchanged
    assert worst().min() == pytest.approx(-0.02, abs=1e-6)
    freed = untangle_block(part.block, options.template, max_move_mm=0.5)
    assert (freed.inverted_before, freed.inverted_after) == (1, 0) and 0 < freed.move_mm <= 0.5
    assert worst().min() > 0.1


@pytest.mark.parametrize("name", ["ideal_bifurcation.txt", "stress_trifurcation_planar.txt"])
def test_coarse_blocks_pass_the_face_tet_check(name):
    """At --nodes 16 --density 1 the trunk of a bifurcation block keeps 6 rows
    (TRUNK_MIN_ROWS): in one row its change from the inlet circle to the split section
    warped the faces of the inner rings past checkMesh's face-tet test (24 errors on the
    ideal bifurcation, 26 on the planar trifurcation, 47 on the ICA)."""
    from vascmesh import pipeline
    from vascmesh.mesh.bifurcation import TRUNK_MIN_ROWS
    from vascmesh.mesh.solver_quality import solver_quality

    result = pipeline.mesh(pipeline.fit(pipeline.load(EXAMPLES / name)), nodes=16, density=1.0, workers=1)
    checks = solver_quality(result.mesh.points, result.mesh.hexahedra)
    assert checks.tet_errors == 0 and checks.max_skewness < 4.0
    assert result.mesh.cell_quality.min() > 0.3
    trunk = result.mesh.parts.furcations[0].sweeps[0]
    assert trunk.shape[0] - 1 >= TRUNK_MIN_ROWS


def test_freeing_the_wall_lifts_a_valid_block_under_the_target():
    """A wall node pushed in until its cell's scaled Jacobian is 0.05 (valid, under the
    0.3 target): freed, the wall lets the optimisation lift it; a block already over the
    target is left as it is."""
    from vascmesh.mesh.blocks import untangle_block

    part, options, quality = _close_bifurcation_block()
    assert untangle_block(part.block, options.template, 0.5, target=float(quality.min()) - 1e-9) is None
    _push_a_wall_node(part, options, quality, until=0.05)
    freed = untangle_block(part.block, options.template, max_move_mm=0.5, target=0.3)
    assert freed.inverted_before == freed.inverted_after == 0
    assert freed.min_before == pytest.approx(0.05, abs=1e-3) and freed.min_after > freed.min_before + 0.05
    assert 0 < freed.move_mm <= 0.5
