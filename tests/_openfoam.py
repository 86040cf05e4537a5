"""checkMesh for the tests: one definition of what a clean OpenFOAM mesh check is."""

from __future__ import annotations

from pathlib import Path

import pytest

from vascmesh.export import openfoam


def require_openfoam():
    """``run_openfoam``, or skip the test when OpenFOAM is not installed."""
    if openfoam.openfoam_environment() is None:
        pytest.skip("OpenFOAM is not installed (make openfoam)")
    return openfoam.run_openfoam


def check_mesh(case: Path, *options: str) -> str:
    """Run checkMesh on ``case``; assert exit 0, no ``***`` line and ``Mesh OK.``; return the log."""
    run = require_openfoam()("checkMesh", case, *options, timeout=300)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-3000:]
    bad = [line for line in log.splitlines() if "***" in line]
    assert not bad, "\n".join(bad)
    assert "Mesh OK." in log, log[-3000:]
    return log


def assert_case_passes_checkmesh(mesh, case: Path) -> str:
    """Write ``mesh`` as a case and check it with ``-allGeometry -allTopology``; the hex count must agree."""
    require_openfoam()
    openfoam.write_case(mesh, case)
    log = check_mesh(case, "-allGeometry", "-allTopology")
    assert f"hexahedra:     {mesh.n_cells}" in log
    return log
