"""Surface reader: STL ascii and binary, VTK-family formats, polygons, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from _extract_helpers import swept_tube, write_stl_ascii, write_stl_binary
from vascmesh.errors import ReadError
from vascmesh.io.surface import read_surface


def _tube():
    pts, faces, _, _ = swept_tube(lambda s: np.array([0, 0, 10 * s]), lambda s: 1.0, 20, 12)
    return pts, faces


def test_stl_ascii_and_binary_agree(tmp_path):
    pts, faces = _tube()
    write_stl_ascii(tmp_path / "a.stl", pts, faces)
    write_stl_binary(tmp_path / "b.stl", pts, faces)
    a, b = read_surface(tmp_path / "a.stl"), read_surface(tmp_path / "b.stl")
    assert a.n_faces == b.n_faces == faces.shape[0]
    assert a.n_points == 3 * faces.shape[0]  # STL: three vertices per facet, unmerged
    np.testing.assert_allclose(a.points, b.points, atol=1e-5)
    np.testing.assert_allclose(a.points[a.faces], pts[faces], atol=1e-5)


def test_units_metres(tmp_path):
    pts, faces = _tube()
    write_stl_binary(tmp_path / "m.stl", pts / 1000, faces)
    s = read_surface(tmp_path / "m.stl", units="m")
    np.testing.assert_allclose(s.points[s.faces], pts[faces], atol=1e-3)


@pytest.mark.parametrize("suffix", [".vtp", ".vtk", ".ply", ".obj"])
def test_vtk_family_with_quads(tmp_path, suffix):
    import pyvista as pv

    # a quad strip: 2 quads -> 4 triangles, fan from each quad's first vertex
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0.]])
    mesh = pv.PolyData(pts, np.array([4, 0, 1, 4, 3, 4, 1, 2, 5, 4]))
    path = tmp_path / f"q{suffix}"
    mesh.save(path)
    s = read_surface(path)
    assert s.n_faces == 4
    assert s.face_polygon.tolist() == [0, 0, 1, 1]
    area = 0.5 * np.linalg.norm(np.cross(s.points[s.faces[:, 1]] - s.points[s.faces[:, 0]],
                                         s.points[s.faces[:, 2]] - s.points[s.faces[:, 0]]), axis=1).sum()
    assert area == pytest.approx(2.0)


def test_bad_files(tmp_path):
    (tmp_path / "e.stl").write_bytes(b"")
    with pytest.raises(ReadError, match="empty"):
        read_surface(tmp_path / "e.stl")
    (tmp_path / "j.stl").write_bytes(b"\x01\x02 not an stl at all" * 7)
    with pytest.raises(ReadError, match="STL"):
        read_surface(tmp_path / "j.stl")
    (tmp_path / "bad.stl").write_text("solid x\n facet normal 0 0 1\n outer loop\n vertex 0 0 x\n")
    with pytest.raises(ReadError, match="line 4"):
        read_surface(tmp_path / "bad.stl")
    (tmp_path / "j.vtp").write_text("<VTKFile> junk")
    with pytest.raises(ReadError):
        read_surface(tmp_path / "j.vtp")
    with pytest.raises(ReadError, match="does not exist"):
        read_surface(tmp_path / "none.ply")


def test_vtk_global_state_untouched(tmp_path):
    """Reading a bad surface neither turns VTK's warning display off nor hides the next reader's errors."""
    from vtkmodules.vtkCommonCore import vtkObject

    from vascmesh.io import read

    before = vtkObject.GetGlobalWarningDisplay()
    (tmp_path / "bad.vtp").write_text("<VTKFile type='PolyData'> junk")
    with pytest.raises(ReadError, match="not a readable VTP"):
        read_surface(tmp_path / "bad.vtp")
    assert vtkObject.GetGlobalWarningDisplay() == before == 1
    # the centerline reader still sees VTK's complaint about its own bad file
    (tmp_path / "line.vtp").write_text("<VTKFile type='PolyData'> more junk")
    with pytest.raises(ReadError, match="line.vtp"):
        read(tmp_path / "line.vtp")
