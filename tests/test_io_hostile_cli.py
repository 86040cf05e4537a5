"""The CLI on hostile input (issue 14): rich markup in names and contents, numeric options bounded
before anything is allocated, FIFO inputs, outputs that would overwrite an input, slices."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vascmesh
from vascmesh.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ideal_bifurcation.txt"


def run(args, capsys) -> tuple[int, str, str]:
    """The console script's ``main()`` in this process: (exit status, stdout, stderr)."""
    old = sys.argv
    sys.argv = ["vascmesh", *map(str, args)]
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = old
    out, err = capsys.readouterr()
    return code, out, err


def _nifti(path: Path) -> Path:
    import nibabel as nib

    nib.save(nib.Nifti1Image(np.arange(8 * 8 * 8, dtype=np.int16).reshape(8, 8, 8), np.eye(4)), str(path))
    return path


# ------------------------------------------------------------------------ markup
@pytest.mark.parametrize("name", ["[bold]x.txt", "a[/b.txt", "[red]c[/red].txt"])
def test_file_names_are_printed_as_they_are(tmp_path, capsys, name):
    missing = tmp_path / name.replace(".txt", ".swc")
    code, _, err = run(["info", missing], capsys)
    assert code == 1 and err.startswith("error: ") and str(missing) in err and "Traceback" not in err
    path = tmp_path / "in" / name
    path.parent.mkdir(parents=True)
    path.write_bytes(EXAMPLE.read_bytes())
    code, out, err = run(["info", path], capsys)
    assert code == 0 and name.rsplit("/", 1)[-1] in out, (out, err)
    target = tmp_path / "out" / f"{name}.swc"
    target.parent.mkdir(parents=True)
    code, out, err = run(["convert", path, target], capsys)
    assert code == 0 and str(target) in out and target.exists()


def test_file_contents_are_printed_as_they_are(tmp_path, capsys):
    """An array name '[/x][bold]' reaches the warning printed by info, convert and model verbatim."""
    path = tmp_path / "c.vtk"
    path.write_text("# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 2 0 0\n"
                    "LINES 1 4\n3 0 1 2\nPOINT_DATA 3\nSCALARS [/x][bold] float 1\nLOOKUP_TABLE default\n1 1 1\n")
    for args in (["info", path], ["convert", path, tmp_path / "o.swc"]):
        code, out, err = run(args, capsys)
        assert code == 0 and "'[/x][bold]'" in out, (out, err)


# --------------------------------------------------------------- numeric options
@pytest.mark.parametrize("option, match", [
    (["--nodes", "100000"], "nodes = 100000 is larger than 1024"),
    (["--nodes", "12"], "multiple of 8"),
    (["--counts", "1000000,4"], "counts = 1000000 is larger than 1000"),
    (["--counts", "1.5,2"], "expected comma-separated integers"),
    (["--extensions", "1e9"], "extensions must be 0 .. 1000 radii"),
    (["--extensions", "nan"], "finite"),
    (["--density", "nan"], "density must be a finite number"),
    (["--density", "inf"], "density must be a finite number"),
    (["--density", "-1"], "density must be > 0"),
    (["--grading", "nan"], "grading must be a finite number"),
    (["--grading", "0"], "grading must be > 0"),
    (["--layers", "0.5,0.5,nan"], "finite"),
    (["--density", "1e-9"], "more than the limit max_mesh_cells"),
])
def test_mesh_options_are_bounded_before_allocating(tmp_path, capsys, option, match):
    code, out, err = run(["mesh", EXAMPLE, "-o", tmp_path / "o.vtu", *option], capsys)
    assert code in (1, 2) and match in " ".join(err.split()), err
    assert "Traceback" not in err and list(tmp_path.iterdir()) == []


def test_api_build_checks_its_parameters():
    from vascmesh import model
    from vascmesh.errors import MeshError
    from vascmesh.mesh import build

    fitted = model.fit(vascmesh.read(EXAMPLE))
    for kwargs, match in (({"nodes": 100000}, "larger than 1024"), ({"density": float("nan")}, "finite"),
                          ({"density": 1e-9}, "max_mesh_cells"), ({"counts": (1.5, 2)}, "integer"),
                          ({"grading": float("nan")}, "finite")):
        with pytest.raises(MeshError, match=match):
            build(fitted, **kwargs)


@pytest.mark.parametrize("option", [["--lambda-s", "-1"], ["--lambda-r", "nan"], ["--lambda-s", "inf"]])
def test_model_smoothing_weights_are_checked(tmp_path, capsys, option):
    code, _, err = run(["model", EXAMPLE, *option], capsys)
    assert code == 1 and ("must be >= 0" in err or "finite" in err), err


# ----------------------------------------------------------------- odd paths
def test_fifo_input_is_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "pipe.swc")
    proc = subprocess.run([sys.executable, "-c", "from vascmesh.cli import main; main()", "info",
                           str(tmp_path / "pipe.swc")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "is a FIFO (named pipe), not a regular file" in proc.stderr


def test_outputs_never_overwrite_an_input(tmp_path, capsys):
    swc = tmp_path / "c.swc"
    vascmesh.write(vascmesh.read(EXAMPLE), swc)
    vtp = tmp_path / "c.vtp"
    vascmesh.write(vascmesh.read(EXAMPLE), vtp)
    nii = _nifti(tmp_path / "a.nii")
    surface = tmp_path / "s.stl"
    surface.write_bytes(b"solid s\nendsolid s\n")
    before = {p: p.read_bytes() for p in (swc, vtp, nii, surface)}
    for args in (["model", vtp, "-o", vtp], ["convert", swc, swc], ["edit", vtp, vtp, "--resample", "1"],
                 ["extract", surface, "-o", surface], ["slice", nii, "--origin", "0,0,0", "--normal", "0,0,1", "-o",
                                                        nii],
                 ["mesh", swc, "-o", tmp_path / "o.vtu", "--openfoam", tmp_path],
                 ["convert", tmp_path / "c_nds.txt", tmp_path / "c_edg.txt"]):
        if args[1] == tmp_path / "c_nds.txt":
            vascmesh.write(vascmesh.read(EXAMPLE), tmp_path / "c_nds.txt")
            before[tmp_path / "c_edg.txt"] = (tmp_path / "c_edg.txt").read_bytes()
        code, _, err = run(args, capsys)
        assert code == 1 and "refusing to" in err, (args, err)
    for path, data in before.items():
        assert path.read_bytes() == data


def test_slice_refuses_other_formats_and_empty_slices(tmp_path, capsys):
    nii = _nifti(tmp_path / "a.nii")
    code, _, err = run(["slice", nii, "--origin", "3,3,3", "--normal", "0,0,1", "-o", tmp_path / "s.jpg"], capsys)
    assert code == 2 and "name the file .png" in " ".join(err.split())
    code, _, err = run(["slice", nii, "--origin", "500,500,500", "--normal", "0,0,1", "--size", "4", "-o",
                        tmp_path / "s.png"], capsys)
    assert code == 1 and "wholly outside the image" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.nii"]
    code, _, err = run(["slice", nii, "--origin", "3,3,3", "--normal", "0,0,1", "-o", tmp_path / "s.png"], capsys)
    assert code == 0 and (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_console_script_prints_no_traceback_for_a_hostile_file(tmp_path):
    """The real console script on the 1e9-point legacy cell (a SIGSEGV inside VTK before)."""
    path = tmp_path / "c.vtk"
    path.write_text("# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 2 0 0\n"
                    "LINES 1 4\n1000000000 0 1 2\n")
    exe = Path(sys.executable).with_name("vascmesh")
    command = [str(exe)] if exe.exists() else [sys.executable, "-c", "from vascmesh.cli import main; main()"]
    proc = subprocess.run(command + ["mesh", str(path), "-o", str(tmp_path / "o.vtu")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1 and proc.stderr.strip().startswith("error:") and "line 7: LINES: cell 0 claims " \
        "1,000,000,000 points" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_a_refusal_for_size_names_the_density_that_fits():
    import re

    from vascmesh import limits, model
    from vascmesh.errors import MeshError

    fitted = model.fit(vascmesh.read(EXAMPLE))
    with limits.override(max_mesh_cells=200_000):
        with pytest.raises(MeshError, match="would fit it") as info:
            limits.check_mesh_parameters(48, 0.01, model=fitted)
        suggested = float(re.search(r"--density (\S+) would fit it", str(info.value)).group(1))
        limits.check_mesh_parameters(48, suggested, model=fitted)  # the hint is right...
        with pytest.raises(MeshError):
            limits.check_mesh_parameters(48, 0.8 * suggested, model=fitted)  # ...and not loose
