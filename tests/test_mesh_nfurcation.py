"""n-furcation blocks (degree >= 3): the stress networks of the modeling issue
(examples/stress_*.txt) and hand-built trifurcations, planar and non-planar, with daughters
of different radii."""

from __future__ import annotations

import numpy as np
import pytest

from _openfoam import assert_case_passes_checkmesh, require_openfoam
from conftest import EXAMPLES
from test_mesh_build import cap_components, check_conforming
from test_mesh_furcation import Hermite4D, line_vessel
from vascmesh.errors import MeshError
from vascmesh.mesh import build
from vascmesh.mesh.quality import scaled_jacobian
from vascmesh.model.base import FurcationModel, NetworkModel, Section

STRESS = ["stress_trifurcation_nonplanar", "stress_close_bifurcations", "stress_trifurcation_planar"]


def trifurcation(directions, radii, r0=1.0, inlet_cut=2.0, outlet_cut=2.5):
    """Parent along +z ending at the origin, straight daughters along ``directions`` from
    the origin; tubes are cubic Hermite curves from the inlet cut to each outlet cut
    (C1 with the vessels, radius linear)."""
    dirs = [np.asarray(d, float) / np.linalg.norm(d) for d in directions]
    parent = line_vessel(0, [0, 0, -6.0], [0, 0, 1], 6.0, r0, downstream_furcation=0, t_end=1 - inlet_cut / 6.0)
    daughters = [line_vessel(1 + j, [0, 0, 0], d, 10.0, r, upstream_furcation=0, t_start=outlet_cut / 10.0)
                 for j, (d, r) in enumerate(zip(dirs, radii))]
    c0 = np.array([0, 0, -inlet_cut])
    inlet = Section(center=c0, normal=np.array([0, 0, 1.0]), radius=r0)
    outlets, tubes = [], []
    for d, r in zip(dirs, radii):
        c = outlet_cut * d
        outlets.append(Section(center=c, normal=d, radius=r))
        chord = np.linalg.norm(c - c0)
        tubes.append(Hermite4D(np.r_[c0, r0], np.r_[c, r], np.r_[chord * np.array([0, 0, 1.0]), r - r0],
                               np.r_[chord * d, r - r0]))
    furcation = FurcationModel(id=0, point=0, parent=0, daughters=[1, 2, 3], inlet=inlet, outlets=outlets,
                               tubes=tubes, apex=np.zeros((3, 3)))
    return NetworkModel(network=None, vessels=[parent] + daughters, furcations=[furcation])


def cone_directions(tilt_deg, azimuths_deg):
    t = np.radians(tilt_deg)
    return [[np.sin(t) * np.cos(np.radians(a)), np.sin(t) * np.sin(np.radians(a)), np.cos(t)] for a in azimuths_deg]


def check_trifurcation_mesh(mesh, n_outlets=3):
    sj = mesh.cell_quality
    assert int((sj <= 0).sum()) == 0
    np.testing.assert_allclose(sj, scaled_jacobian(mesh.points, mesh.hexahedra), atol=1e-9)
    check_conforming(mesh)
    counts = mesh.patch_face_counts()
    assert set(counts) == {"wall", "inlet_0"} | {f"outlet_{k}" for k in range(n_outlets)}
    for name in counts:
        if name != "wall":
            assert cap_components(mesh.patch_faces(name)) == 1


def wall_gap_over_radius(mesh, tubes, region):
    """Distance of the region's wall nodes to the union of the tubes, over the smallest tube radius."""
    wall_nodes = np.intersect1d(np.unique(mesh.hexahedra[mesh.cell_region == region]),
                                np.unique(mesh.patch_faces("wall")))
    tau = np.linspace(0, 1, 2001)
    gap = np.full(wall_nodes.size, np.inf)
    r_min = np.inf
    for tube in tubes:
        xyzr = tube.evaluate(tau)
        d = np.linalg.norm(mesh.points[wall_nodes][:, None] - xyzr[None, :, :3], axis=2) - xyzr[None, :, 3]
        gap = np.minimum(gap, np.abs(d).min(axis=1))
        r_min = min(r_min, xyzr[:, 3].min())
    return gap / r_min


@pytest.mark.parametrize("name", STRESS)
def test_stress_networks_mesh_without_inverted_cells_at_the_defaults(name):
    """The modeling issue's stress networks at nodes=48, density=0.25, counts=(4, 4), without
    allow_invalid (the anchor inverts 534, 546 and 11 cells there)."""
    import vascmesh.io as vio
    from vascmesh import model as vmodel

    model = vmodel.fit(vio.read(EXAMPLES / f"{name}.txt"))
    assert [f.degree for f in model.furcations] == [3]
    mesh = build(model, nodes=48, density=0.25, counts=(4, 4))
    check_trifurcation_mesh(mesh)
    fur = mesh.regions.index(("furcation", 0))
    assert mesh.cell_quality[mesh.cell_region == fur].min() >= 0.15  # 0.23 / 0.21 / 0.18 measured


def test_nonplanar_trifurcation_is_a_sector_block_planar_one_is_decomposed():
    from vascmesh.mesh.nfurcation import NFurcationBlock, SectorBlock, nfurcation_block
    from vascmesh.mesh.section import ogrid_template

    template = ogrid_template(24, (0.2, 0.4, 0.4), (2, 2))
    for directions, kind in ((cone_directions(40, (0, 120, 240)), SectorBlock),
                             ([[-0.7, 0, 0.7], [0, 0, 1], [0.7, 0, 0.7]], NFurcationBlock)):
        f = trifurcation(directions, (0.8, 0.8, 0.8), outlet_cut=4.0).furcations[0]
        block = nfurcation_block(f.inlet, f.outlets, f.tubes, f.daughters, template, 0.35)
        assert isinstance(block, kind)
        assert [d.vessel for d in block.top_daughters] == [1, 2, 3]


def test_coarse_sector_block_keeps_the_trunk_rows():
    """At --nodes 16 --density 1 the sector block's trunk keeps TRUNK_MIN_ROWS rows, as a
    bifurcation block's does: with the density's 2 rows the wall-ring cells next to the
    split section were long and warped, and checkMesh counted 38 face-tet errors on the
    non-planar trifurcation example (8 with 6 rows)."""
    from vascmesh import pipeline
    from vascmesh.mesh.bifurcation import TRUNK_MIN_ROWS
    from vascmesh.mesh.nfurcation import SectorBlock
    from vascmesh.mesh.solver_quality import solver_quality

    result = pipeline.mesh(pipeline.fit(pipeline.load(EXAMPLES / "nonplanar_trifurcation.txt")), nodes=16,
                           density=1.0, workers=1)
    part = result.mesh.parts.furcations[0]
    assert isinstance(part.block, SectorBlock)
    assert part.sweeps[0].shape[0] - 1 >= TRUNK_MIN_ROWS
    assert solver_quality(result.mesh.points, result.mesh.hexahedra).tet_errors <= 12
    assert result.mesh.cell_quality.min() > 0.3


@pytest.mark.parametrize("tilt, azimuths, radii", [
    (40.0, (0, 120, 240), (0.8, 0.8, 0.8)),
    (35.0, (10, 115, 235), (0.8, 0.7, 0.6)),  # irregular azimuths, different radii
    (50.0, (0, 100, 200), (0.75, 0.6, 0.7)),
])
def test_hand_built_nonplanar_trifurcation(tilt, azimuths, radii):
    model = trifurcation(cone_directions(tilt, azimuths), radii)
    mesh = build(model, nodes=24, density=0.35, counts=(2, 2))
    check_trifurcation_mesh(mesh)
    fur = mesh.regions.index(("furcation", 0))
    # the furcation block's wall lies on the furcation surface (the union of the tubes)
    gap = wall_gap_over_radius(mesh, model.furcations[0].tubes, fur)
    assert np.median(gap) < 0.02 and np.quantile(gap, 0.95) < 0.1


def test_hand_built_planar_trifurcation_with_different_radii():
    a = np.radians(45.0)
    directions = [[-np.sin(a), 0, np.cos(a)], [0, 0, 1], [np.sin(a), 0, np.cos(a)]]
    model = trifurcation(directions, (0.7, 0.8, 0.6), r0=1.2, outlet_cut=4.5)
    mesh = build(model, nodes=24, density=0.35, counts=(2, 2))
    check_trifurcation_mesh(mesh)


def test_trifurcation_never_silently_invalid():
    """Three daughters on top of each other cannot be separated: build names the furcation
    instead of returning inverted cells."""
    model = trifurcation(cone_directions(30, (0, 0, 180)), (0.8, 0.8, 0.8))
    try:
        mesh = build(model, nodes=16, density=0.35, counts=(2, 2))
    except MeshError as exc:
        assert ("furcation", 0) in exc.regions or "furcation" in str(exc)
    else:
        assert (mesh.cell_quality > 0).all()


def test_daughter_groups_split_at_the_widest_gap():
    from vascmesh.mesh.nfurcation import daughter_groups

    inlet = Section(center=np.zeros(3), normal=np.array([0, 0, 1.0]), radius=1.0)
    # four daughters: two close to +x, two close to -x (in the xz plane) -> {0, 1} / {2, 3}
    dirs = [np.radians(a) for a in (30, 40, -35, -25)]
    tubes = [Hermite4D(np.r_[0, 0, 0, 1.0], np.r_[3 * np.sin(a), 0, 3 * np.cos(a), 0.8],
                       np.r_[0, 0, 3.0, 0.0], np.r_[3 * np.sin(a), 0, 3 * np.cos(a), 0.0]) for a in dirs]
    assert daughter_groups(inlet, tubes) == ([0, 1], [2, 3])
    # a trifurcation whose third daughter stands apart
    assert daughter_groups(inlet, tubes[:3]) == ([0, 1], [2])


@pytest.mark.openfoam
@pytest.mark.parametrize("name", ["stress_trifurcation_nonplanar", "stress_trifurcation_planar"])
def test_stress_trifurcation_passes_checkmesh(name, tmp_path):
    """OpenFOAM's checkMesh -allGeometry -allTopology on the stress trifurcations at the
    defaults: no ``***`` line and ``Mesh OK.`` (max skewness 3.9 / 3.2 measured)."""
    import vascmesh.io as vio
    from vascmesh import model as vmodel
    require_openfoam()
    mesh = build(vmodel.fit(vio.read(EXAMPLES / f"{name}.txt")))
    assert_case_passes_checkmesh(mesh, tmp_path / "tri")

