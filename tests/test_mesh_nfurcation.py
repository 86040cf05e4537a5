"""n-furcation blocks (degree >= 3): hand-built trifurcations and the stress networks of the
modeling issue (examples/stress_*.txt)."""

from __future__ import annotations

import numpy as np
import pytest

from test_mesh_build import check_conforming
from test_mesh_furcation import Hermite4D, y_bifurcation
from vascmesh.errors import MeshError
from vascmesh.mesh import build
from vascmesh.model.base import Section


def test_trifurcation_never_silently_invalid():
    """A degree-3 furcation is decomposed into successive bifurcation blocks; when cells
    stay inverted, build names the furcation instead of returning them."""
    model = y_bifurcation()
    f = model.furcations[0]
    f.daughters.append(2)
    f.outlets.append(f.outlets[1])
    f.tubes.append(f.tubes[1])
    try:
        mesh = build(model, nodes=16, density=0.35, counts=(2, 2))
    except MeshError as exc:
        assert ("furcation", 0) in exc.regions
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


STRESS = ["stress_trifurcation_nonplanar", "stress_close_bifurcations", "stress_trifurcation_planar"]


@pytest.mark.xfail(strict=True, reason="n-furcation blocks (successive bifurcations) still invert cells "
                   "on the stress networks: the group's outlets are too close to its split")
@pytest.mark.parametrize("name", STRESS)
def test_stress_networks_mesh_without_inverted_cells(name):
    import vascmesh.io as vio
    from conftest import EXAMPLES
    from vascmesh import model as vmodel

    model = vmodel.fit(vio.read(EXAMPLES / f"{name}.txt"))
    mesh = build(model, nodes=16, density=0.35, counts=(2, 2))
    assert int((mesh.cell_quality <= 0).sum()) == 0
    check_conforming(mesh)
