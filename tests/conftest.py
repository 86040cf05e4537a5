"""Shared fixtures: the team's data folder (../shared/data), skipped cleanly when absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("VASCMESH_SHARED_DATA", REPO.parent / "shared" / "data"))
EXAMPLES = REPO / "examples"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ../shared/data; the test is skipped when the folder is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


def data_file(shared: Path, relative: str) -> Path:
    path = shared / relative
    if not path.exists():
        pytest.skip(f"{relative} not in the shared data")
    return path


@pytest.fixture(scope="session")
def examples() -> Path:
    return EXAMPLES


@pytest.fixture(scope="session")
def brava_p1(shared_data):
    """BraVa P1 (the whole brain) through the pipeline at the defaults, once per session:
    (conditioned network, fitted model, MeshResult)."""
    from vascmesh import pipeline

    network = pipeline.load(data_file(shared_data, "centerlines/vascularmd/P1_whole_brain_BraVa.swc"))
    model = pipeline.fit(network)
    return network, model, pipeline.mesh(model, nodes=48, density=0.25, counts=(4, 4), allow_invalid=True,
                                         keep_parts=False)
