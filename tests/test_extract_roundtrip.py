"""Round trip: network -> model -> hexahedral mesh -> wall surface -> ROSA -> centerline.

The extracted centerline is compared with the model's own centerline
(``model.sample``), the exact axis of the tube the mesh was swept along, with
the bounds of the synthetic surfaces (issue 6): both ways mean <= 0.05 r,
p95 <= 0.15 r, max <= 0.5 r, coverage >= 0.98 away from the last radius at
each end, and the same topology.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _extract_helpers import compare
from vascmesh.extract import rosa
from vascmesh.io import read

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ideal_bifurcation.txt"


@pytest.fixture(scope="module")
def meshed(tmp_path_factory):
    from vascmesh import mesh, model
    from vascmesh.export import write_mesh

    fitted = model.fit(read(EXAMPLE))
    hexes = mesh.build(fitted, nodes=24)
    folder = tmp_path_factory.mktemp("roundtrip")
    write_mesh(hexes, folder / "wall.stl")
    write_mesh(hexes, folder / "closed.stl", caps=True)
    return fitted, hexes, folder


@pytest.mark.parametrize("surface", ["wall.stl", "closed.stl"])
def test_round_trip_through_the_mesh_wall(meshed, surface):
    fitted, _, folder = meshed
    report = {}
    net = rosa(folder / surface, report=report)
    truth = fitted.sample(0.1)
    m = compare(net, truth.positions, truth.radii, truth.edges)
    for way in ("ext", "truth"):
        assert m[f"{way}_mean"] <= 0.05, (surface, way, m[f"{way}_mean"])
        assert m[f"{way}_p95"] <= 0.15, (surface, way, m[f"{way}_p95"])
        assert m[f"{way}_max"] <= 0.5, (surface, way, m[f"{way}_max"])
    assert m["coverage"] >= 0.98, (surface, m["coverage"])
    assert m["radius_mean_abs"] <= 0.05 and abs(m["radius_bias"]) <= 0.03, (surface, m["radius_bias"])
    got, want = net.topology(), truth.topology()
    assert got.n_trees == 1
    assert (len(got.inlets), len(got.outlets)) == (len(want.inlets), len(want.outlets)) == (1, 2)
    assert got.furcation_degrees() == want.furcation_degrees() == {"2": 1}
    f = want.furcations[0]
    assert np.linalg.norm(net.positions[got.furcations[0]] - truth.positions[f]) <= truth.radii[f]
    # the inlet is the model's inlet (the largest open end / widest end)
    i = want.inlets[0]
    assert np.linalg.norm(net.positions[got.inlets[0]] - truth.positions[i]) <= truth.radii[i]


def test_round_trip_wall_faces_in_memory(meshed):
    """The HexMesh wall quads themselves (no file): quads are split, shared nodes merged."""
    from vascmesh.io.surface import Surface

    fitted, hexes, _ = meshed
    quads = hexes.patch_faces("wall")
    surface = Surface(hexes.points, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]))
    report = {}
    net = rosa(surface, report=report)
    # unused volume nodes are dropped: only the wall's vertices remain
    assert report["vertices_after_preprocessing"] == np.unique(quads).size
    assert report["open_ends"] == 3
    truth = fitted.sample(0.1)
    m = compare(net, truth.positions, truth.radii, truth.edges)
    assert m["truth_p95"] <= 0.15 and m["ext_p95"] <= 0.15 and m["coverage"] >= 0.98, m["truth_p95"]


def test_short_daughter_ending_at_an_open_end_is_kept(tmp_path):
    """A 3 mm daughter (r 1.2 mm) on an r 2 mm trunk: shorter than 2 hub radii, yet a real branch.

    Its open end is ground truth that a vessel ends there: the spur rule must not prune it
    (with open ends unprotected this surface gives 2 ends and no furcation).
    """
    from vascmesh import mesh, model
    from vascmesh.export import write_mesh

    (tmp_path / "y.txt").write_text("0 20 2.0 21 0 -1\n1 15 1.5 16 35 0\n2 3 1.2 4 -50 0\n")
    fitted = model.fit(read(tmp_path / "y.txt"))
    write_mesh(mesh.build(fitted, nodes=24), tmp_path / "wall.stl")
    net = rosa(tmp_path / "wall.stl")
    truth = fitted.sample(0.1)
    got, want = net.topology(), truth.topology()
    assert (len(got.inlets), len(got.outlets), len(got.furcations)) == (1, 2, 1)
    ours = net.positions[np.concatenate([got.inlets, got.outlets])]
    theirs = np.concatenate([want.inlets, want.outlets])
    gap = np.linalg.norm(ours[:, None] - truth.positions[theirs][None], axis=2)
    assert (gap.min(axis=0) <= 0.25 * truth.radii[theirs]).all(), gap.min(axis=0)
    m = compare(net, truth.positions, truth.radii, truth.edges)
    assert m["ext_p95"] <= 0.15 and m["truth_p95"] <= 0.15 and m["coverage"] >= 0.98, (m["ext_p95"], m["truth_p95"])
