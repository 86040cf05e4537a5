"""A 50 % stenosis of a straight tube through OpenFOAM: the extra pressure drop over the healthy
tube, on vascmesh's meshes, against the same on a fine reference mesh of the exact shape built
independently (a numpy O-grid tube whose sections are scaled by the analytic profile)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from _openfoam import require_openfoam
from _tubes import tube_mesh
from test_pathology import ring_areas
from vascmesh import pathology, pipeline
from vascmesh.export import openfoam
from vascmesh.export.foam_report import case_report
from vascmesh.model.pathology import bump
from vascmesh.network import Network

pytestmark = [pytest.mark.openfoam, pytest.mark.slow]

R, L, X0, PERCENT, LENGTH = 1.0, 12.0, 6.0, 50.0, 4.0  # mm, mm, mm, %, radii
Q = 0.15e-6  # m^3/s: Re 30 in the tube, 42 at the throat
MU = 3.3e-6 * 1060.0


def pressure_drop(mesh, case) -> float:
    openfoam.write_case(mesh, case, flow_rate=Q, iterations=2000)
    run = require_openfoam()("simpleFoam", case, timeout=600)
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    assert "SIMPLE solution converged" in run.stdout
    report = case_report(case)
    assert report.flux_imbalance < 1e-6
    return report.pressure_pa["inlet_0"] - report.pressure_pa["outlet_0"]


def reference_tube(stenosed: bool, n_circ: int, n_rings: int, n_axial: int):
    """The exact shape: an O-grid tube along z whose every section is scaled by the profile."""
    mesh = tube_mesh(radius_mm=R, length_mm=L, n_circ=n_circ, n_rings=n_rings, n_axial=n_axial, wall_ratio=1.1)
    if not stenosed:
        return mesh
    g = 1.0 - (1.0 - np.sqrt(1.0 - PERCENT / 100.0)) * bump(mesh.points[:, 2] - X0, LENGTH * R, "cosine")
    points = mesh.points.copy()
    points[:, :2] *= g[:, None]
    return dataclasses.replace(mesh, points=points, cell_quality=None)


def lubrication_excess(percent: float) -> float:
    """Extra Poiseuille drop of the narrowing, 8 mu Q / pi int (r^-4 - R^-4) dx (Pa): only to show
    how strongly the drop depends on the degree of stenosis."""
    x = np.linspace(-0.5 * LENGTH * R, 0.5 * LENGTH * R, 2001) * 1e-3
    r = R * 1e-3 * (1.0 - (1.0 - np.sqrt(1.0 - percent / 100.0)) * bump(x * 1e3, LENGTH * R, "cosine"))
    return 8 * MU * Q / np.pi * np.trapezoid(r**-4 - (R * 1e-3) ** -4, x)


def test_stenosis_extra_pressure_drop_matches_a_fine_reference(tmp_path):
    require_openfoam()
    n = 61
    net = Network(np.column_stack([np.linspace(0, L, n), np.zeros(n), np.zeros(n)]), np.full(n, R),
                  np.column_stack([np.arange(n - 1), np.arange(1, n)]))
    healthy = pipeline.mesh(pipeline.fit(net), nodes=32, density=0.25).mesh
    result = pipeline.mesh(pipeline.fit(pathology.stenosis(net, 0, X0, PERCENT, LENGTH).network), nodes=32,
                           density=0.25)
    stenosed = result.mesh
    assert result.quality.n_nonpositive == 0
    areas = ring_areas(stenosed)
    throat = min(areas.values()) / np.median(list(areas.values()))
    assert throat == pytest.approx(0.5, rel=0.02)

    excess = pressure_drop(stenosed, tmp_path / "stenosis") - pressure_drop(healthy, tmp_path / "healthy")
    ref_excess = (pressure_drop(reference_tube(True, 32, 4, 120), tmp_path / "ref-stenosis")
                  - pressure_drop(reference_tube(False, 32, 4, 120), tmp_path / "ref-healthy"))
    print(f"50 % stenosis: throat / healthy area {throat:.4f}; extra pressure drop {excess:.4f} Pa on vascmesh's "
          f"{stenosed.n_cells} cells vs {ref_excess:.4f} Pa on the reference ({excess / ref_excess - 1:+.2%}); "
          f"lubrication theory {lubrication_excess(PERCENT):.4f} Pa")
    assert excess == pytest.approx(ref_excess, rel=0.03)
    # a 45 % stenosis would be told apart: its drop differs by far more than the tolerance
    assert abs(ref_excess * lubrication_excess(45.0) / lubrication_excess(PERCENT) / excess - 1) > 0.1
