"""``vascmesh slice``: PNG + JSON output, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import nibabel as nib
import numpy as np
import pytest
from typer.testing import CliRunner

from vascmesh import image as vimage
from vascmesh.cli import app


@pytest.fixture()
def series(tmp_path):
    """A 4-D NIfTI whose volume v holds the linear field x + 10 v (x in RAS mm)."""
    affine = np.diag([0.5, 0.5, 1.0, 1.0])
    x = np.indices((30, 30, 20))[0] * 0.5
    data = np.stack([x + 10.0 * v for v in range(3)], axis=-1).astype(np.float32)
    path = tmp_path / "series.nii.gz"
    nib.save(nib.Nifti1Image(data, affine), path)
    return path


def test_slice_command_writes_png_and_json(tmp_path, series):
    from PIL import Image as PILImage

    out = tmp_path / "s.png"
    result = CliRunner().invoke(app, ["slice", str(series), "--origin", "7,7,10", "--normal", "0,0,1",
                                      "--size", "4", "--spacing", "0.25", "--volume", "2", "-o", str(out),
                                      "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)
    assert payload["shape"] == [16, 16] and payload["spacing_mm"] == 0.25
    np.testing.assert_allclose(payload["corners_mm"], [[5, 5, 10], [9, 5, 10], [9, 9, 10], [5, 9, 10]])
    # volume 2: x + 20 over pixel centres x = 5.125 .. 8.875
    assert payload["min"] == pytest.approx(25.125) and payload["max"] == pytest.approx(28.875)
    picture = np.asarray(PILImage.open(out))
    assert picture.shape == (16, 16)
    assert (np.diff(picture.astype(int), axis=1) >= 0).all() and picture[:, -1].max() > picture[:, 0].max()
    # the same slice through the API
    section = vimage.slice(vimage.load(series, volume=2), [7, 7, 10], [0, 0, 1], size_mm=4, spacing_mm=0.25)
    np.testing.assert_allclose(section.corners_mm, payload["corners_mm"])


def test_slice_command_errors_are_one_line(tmp_path, series):
    run = [sys.executable, "-c", "from vascmesh.cli import main; main()", "slice", str(series),
           "--origin", "7,7,10", "--normal", "0,0,1", "-o", str(tmp_path / "x.png")]
    done = subprocess.run(run, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert "series.nii.gz: 4-D image (3 volumes)" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "x.png").exists()
    result = CliRunner().invoke(app, ["slice", str(series), "--origin", "7,7", "--normal", "0,0,1"])
    assert result.exit_code != 0 and "--origin" in result.output
