"""polyMesh writer: face order, orientation, patches, text/binary formats; checkMesh on a tube.

The straight O-grid tube comes from ``_tubes.tube_mesh`` (numpy alone: a known
geometry, exact volume, exact Poiseuille solution).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from _tubes import tube_mesh
from vascmesh.errors import MeshError, WriteError
from vascmesh.export import openfoam


# ---------------------------------------------------------------------------
# Reading back what was written (a small independent parser of the ASCII files)
# ---------------------------------------------------------------------------

def _body(path):
    text = path.read_text()
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return text[text.index("}", text.index("FoamFile")) + 1:]


def read_ascii_polymesh(case):
    folder = case / "constant" / "polyMesh"

    def numbers(name, dtype):
        body = _body(folder / name)
        count = int(re.search(r"^\s*(\d+)\s*\(", body, flags=re.M).group(1))
        inner = body[body.index("(") + 1:body.rindex(")")]
        return count, np.array(re.sub(r"[()]", " ", inner).split(), dtype=dtype)

    n, pts = numbers("points", float)
    points = pts.reshape(n, 3)
    n, raw = numbers("faces", np.int64)
    faces = raw.reshape(n, 5)
    assert np.all(faces[:, 0] == 4)
    _, owner = numbers("owner", np.int64)
    _, neighbour = numbers("neighbour", np.int64)
    body = _body(folder / "boundary")
    patches = {m.group(1): dict(type=m.group(2), nFaces=int(m.group(3)), startFace=int(m.group(4)))
               for m in re.finditer(r"(\w+)\s*\{\s*type\s+(\w+);[^}]*?nFaces\s+(\d+);\s*startFace\s+(\d+);",
                                    body)}
    order = re.findall(r"^\s{4}(\w+)\s*$", body, flags=re.M)
    return points, faces[:, 1:], owner, neighbour, patches, order


def _cell_centres(points, hexes):
    return points[hexes].mean(axis=1)


# ---------------------------------------------------------------------------
# Tests without OpenFOAM
# ---------------------------------------------------------------------------

def test_tube_counts_and_exact_volume():
    mesh = tube_mesh(n_circ=16, n_rings=3, n_axial=10)
    per_section = 16 * 3 + 16
    assert mesh.n_cells == per_section * 10
    assert mesh.patch_face_counts() == {"wall": 160, "inlet_0": per_section, "outlet_0": per_section}
    # Volume by the divergence theorem over the outward boundary quads equals the
    # inscribed 16-gon prism: (n/2) R^2 sin(2 pi / n) L.
    poly = openfoam.to_polymesh(mesh)
    s = poly.face_area_vectors(poly.faces[poly.n_internal_faces:])
    c = poly.points[poly.faces[poly.n_internal_faces:]].mean(axis=1)
    volume = (s * c).sum() / 3.0
    assert volume == pytest.approx(8 * 1.25**2 * np.sin(2 * np.pi / 16) * 20.0, rel=1e-12)


def test_polymesh_order_orientation_and_patches(tmp_path):
    mesh = tube_mesh(n_circ=16, n_rings=2, n_axial=6, axis=(1.0, 2.0, -0.5))
    poly = openfoam.write_polymesh(mesh, tmp_path, scale=1e-3)
    points, faces, owner, neighbour, patches, order = read_ascii_polymesh(tmp_path)
    # Points in metres, round trip at full precision.
    # (better than %.10g: 12 significant digits on the largest coordinate)
    assert np.abs(points - mesh.points * 1e-3).max() < 1e-11 * np.abs(points).max()
    n_int = neighbour.size
    # Every hex has 6 faces; internal faces count twice: 6 H = 2 I + B.
    assert 6 * mesh.n_cells == 2 * n_int + sum(p["nFaces"] for p in patches.values())
    # Upper-triangular: owner < neighbour, sorted by owner then neighbour.
    assert np.all(owner[:n_int] < neighbour)
    key = owner[:n_int] * mesh.n_cells + neighbour
    assert np.all(np.diff(key) > 0)
    # Orientation: the face normal points from owner centre to neighbour centre,
    # and outward (away from the owner centre) on the boundary.
    centres = _cell_centres(mesh.points, mesh.hexahedra) * 1e-3
    s = openfoam.quad_area_vectors(points, faces)
    fc = points[faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", s[:n_int], centres[neighbour] - centres[owner[:n_int]]) > 0)
    assert np.all(np.einsum("ij,ij->i", s[n_int:], fc[n_int:] - centres[owner[n_int:]]) > 0)
    # Every cell is closed: the sum of its outward area vectors vanishes.
    closure = np.zeros((mesh.n_cells, 3))
    np.add.at(closure, owner, s)
    np.add.at(closure, neighbour, -s[:n_int])
    assert np.abs(closure).max() < 1e-12 * np.abs(s).max()
    # Boundary grouped by patch, in boundary order, chaining exactly.
    assert order == ["wall", "inlet_0", "outlet_0"]
    start = n_int
    for name in order:
        assert patches[name]["startFace"] == start
        assert patches[name]["nFaces"] == mesh.patch_face_counts()[name]
        start += patches[name]["nFaces"]
    assert start == faces.shape[0]
    assert patches["wall"]["type"] == "wall"
    assert patches["inlet_0"]["type"] == patches["outlet_0"]["type"] == "patch"
    # The faces of each patch are the mesh's quads of that patch (as sets of vertices).
    for name in order:
        written = faces[patches[name]["startFace"]:patches[name]["startFace"] + patches[name]["nFaces"]]
        assert sorted(map(tuple, np.sort(written, 1))) == sorted(map(tuple, np.sort(mesh.patch_faces(name), 1)))
    assert poly.n_internal_faces == n_int


def test_binary_polymesh_round_trip(tmp_path):
    mesh = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    ascii_poly = openfoam.write_polymesh(mesh, tmp_path / "a")
    openfoam.write_polymesh(mesh, tmp_path / "b", binary=True)
    folder = tmp_path / "b" / "constant" / "polyMesh"
    raw = (folder / "points").read_bytes()
    assert b"format      binary;" in raw and b'arch        "LSB;label=32;scalar=64";' in raw
    start = raw.index(b"(", raw.index(b"}") + 1) + 1
    points = np.frombuffer(raw[start:start + 8 * 3 * mesh.n_points], "<f8").reshape(-1, 3)
    assert np.array_equal(points, mesh.points * 1e-3)
    raw = (folder / "faces").read_bytes()
    body = raw[raw.index(b"}") + 1:]
    n_offsets = int(body.split(b"(")[0])
    assert n_offsets == ascii_poly.n_faces + 1
    off_start = body.index(b"(") + 1
    offsets = np.frombuffer(body[off_start:off_start + 4 * n_offsets], "<i4")
    assert np.array_equal(offsets, 4 * np.arange(n_offsets))
    rest = body[off_start + 4 * n_offsets + 1:]
    labels_start = rest.index(b"(") + 1
    labels = np.frombuffer(rest[labels_start:labels_start + 16 * ascii_poly.n_faces], "<i4")
    assert np.array_equal(labels.reshape(-1, 4), ascii_poly.faces)


def test_ascii_rendering_matches_python_formatting():
    rng = np.random.default_rng(3)
    labels = rng.integers(0, 10**7, size=(500, 4))
    labels[0] = [0, 9, 10, 99]
    labels[1] = [10**4 - 1, 10**4, 10**6, 10**7 - 1]  # across the 4-digit table groups
    text = bytes(openfoam._label_rows(labels, "4(", ")\n")).decode()
    # Right-aligned in the widest label's width (OpenFOAM reads any whitespace).
    assert text == "".join(f"4({a:7d} {b:7d} {c:7d} {d:7d})\n" for a, b, c, d in labels)
    big = np.array([[0], [123456789], [2**31 - 1]])
    assert bytes(openfoam._label_rows(big)).decode() == "".join(f"{v:10d}\n" for v in big.ravel())
    values = rng.normal(scale=0.05, size=(500, 3))
    values[0] = [0.0, -0.0, 1e-3]
    values[1] = [-0.1, 0.25, 0.123456789012]
    values[2] = [-1.5, -12.25, 3e-13]  # whole digits and a sign before a shorter number
    decimals = openfoam._decimals_for(values, 12)
    assert decimals == 10  # 12 significant digits on |-12.25|
    text = bytes(openfoam._vector_rows(values, decimals)).decode()
    back = np.array(re.sub(r"[()]", " ", text).split(), float).reshape(-1, 3)
    assert np.abs(back - values).max() <= 0.5 * 10.0**-decimals * (1 + 1e-9)
    lines = text.splitlines()
    # Each field: a sign slot, 2 whole digits (for 12.25), '.', 10 decimals.
    assert lines[0] == "(  0.0000000000   0.0000000000   0.0010000000)"
    assert lines[1] == "( -0.1000000000   0.2500000000   0.1234567890)"
    assert lines[2] == "( -1.5000000000 -12.2500000000   0.0000000000)"
    assert len({len(line) for line in lines}) == 1  # fixed width rows
    # Python's own fixed-point formatting agrees digit for digit (away from ties).
    assert lines[3] == "(" + " ".join(f"{v:{4 + decimals}.{decimals}f}" for v in values[3]) + ")"


def test_bad_meshes_raise_clear_errors(tmp_path):
    mesh = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    mirrored = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    mirrored.points = mirrored.points * np.array([1.0, 1.0, -1.0])
    with pytest.raises(MeshError, match="inverted"):
        openfoam.to_polymesh(mirrored)
    missing = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    missing.boundary_faces = missing.boundary_faces[1:]
    missing.boundary_patch = missing.boundary_patch[1:]
    with pytest.raises(MeshError, match="1 cell faces on the boundary are in no patch"):
        openfoam.to_polymesh(missing)
    flipped = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    flipped.boundary_faces = flipped.boundary_faces.copy()
    flipped.boundary_faces[:5] = flipped.boundary_faces[:5, ::-1]
    with pytest.raises(MeshError, match="5 boundary quads are not oriented outward"):
        openfoam.to_polymesh(flipped)
    tripled = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    tripled.hexahedra = np.concatenate([tripled.hexahedra, tripled.hexahedra[:1]])
    with pytest.raises(MeshError, match="more than two cells"):
        openfoam.to_polymesh(tripled)
    no_outlet = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    no_outlet.patch_names = ["wall", "inlet_0", "cap"]
    with pytest.raises(WriteError, match="inlet and outlet patches"):
        openfoam.write_case(no_outlet, tmp_path / "case")
    (tmp_path / "notacase").mkdir()
    (tmp_path / "notacase" / "precious.txt").write_text("keep me")
    with pytest.raises(WriteError, match="not an OpenFOAM case"):
        openfoam.write_case(mesh, tmp_path / "notacase")
    assert (tmp_path / "notacase" / "precious.txt").read_text() == "keep me"
    with pytest.raises(WriteError, match="2 values for 1 inlets"):
        openfoam.write_case(mesh, tmp_path / "case", inlet_velocity=[0.1, 0.2])
    assert not (tmp_path / "case").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize("key_bits", [3, 14])
def test_hashed_face_keys_give_the_same_polymesh(monkeypatch, key_bits):
    """Large meshes (lo * P + hi does not fit beside the face index) pack a hash of the
    face; colliding hashes must be resolved exactly. A tiny hash forces collisions
    everywhere (3 bits: every run is long) or in places (14 bits)."""
    mesh = tube_mesh(n_circ=16, n_rings=2, n_axial=5, axis=(0.2, 1.0, 0.3), label_dtype=np.int32)
    exact = openfoam.to_polymesh(mesh)
    original = openfoam._FaceSource.__init__

    def hashed(self, *args):
        original(self, *args)
        assert self.exact  # small meshes pack the exact key
        self.exact, self.key_bits = False, key_bits

    monkeypatch.setattr(openfoam._FaceSource, "__init__", hashed)
    poly = openfoam.to_polymesh(mesh)
    for name in ("owner", "face_local", "neighbour", "patch_start", "patch_size"):
        assert np.array_equal(getattr(poly, name), getattr(exact, name)), name
    # and the checks still fire through the exact path
    flipped = tube_mesh(n_circ=16, n_rings=2, n_axial=5)
    flipped.boundary_faces = flipped.boundary_faces.copy()
    flipped.boundary_faces[:3] = flipped.boundary_faces[:3, ::-1]
    with pytest.raises(MeshError, match="3 boundary quads are not oriented outward"):
        openfoam.to_polymesh(flipped)
    tripled = tube_mesh(n_circ=8, n_rings=1, n_axial=3)
    tripled.hexahedra = np.concatenate([tripled.hexahedra, tripled.hexahedra[:1]])
    with pytest.raises(MeshError, match="more than two cells"):
        openfoam.to_polymesh(tripled)


@pytest.mark.parametrize("binary, chunk", [(False, 7), (True, 7), (False, 1)])
def test_chunked_conversion_and_writing_give_the_same_files(monkeypatch, tmp_path, binary, chunk):
    """Large meshes are matched, ordered and written in chunks: with tiny chunks (runs of
    equal keys cut at slice ends, many word blocks, many text blocks) the files are
    byte for byte those written in one piece."""
    mesh = tube_mesh(n_circ=16, n_rings=2, n_axial=7, axis=(1.0, 0.2, 0.4), label_dtype=np.int32)
    openfoam.write_polymesh(mesh, tmp_path / "whole", binary=binary)
    monkeypatch.setattr(openfoam, "_CHUNK", chunk)  # 1: every run of two crosses a slice end
    poly = openfoam.write_polymesh(mesh, tmp_path / "chunked", binary=binary)
    assert poly.n_faces > 50 * 7
    for name in ("points", "faces", "owner", "neighbour", "boundary"):
        a = (tmp_path / "whole/constant/polyMesh" / name).read_bytes()
        b = (tmp_path / "chunked/constant/polyMesh" / name).read_bytes()
        assert a == b, name


def test_int32_and_int64_connectivity_write_the_same_files(tmp_path):
    for dtype in (np.int32, np.int64):
        mesh = tube_mesh(n_circ=8, n_rings=1, n_axial=3, label_dtype=dtype)
        assert mesh.hexahedra.dtype == dtype
        for binary in (False, True):
            openfoam.write_polymesh(mesh, tmp_path / f"{dtype.__name__}_{binary}", binary=binary)
    for binary in (False, True):
        for name in ("points", "faces", "owner", "neighbour", "boundary"):
            a = (tmp_path / f"int32_{binary}/constant/polyMesh" / name).read_bytes()
            b = (tmp_path / f"int64_{binary}/constant/polyMesh" / name).read_bytes()
            assert a == b, name


def test_unused_points_are_dropped():
    mesh = tube_mesh(n_circ=8, n_rings=1, n_axial=2)
    extra = np.array([[50.0, 50.0, 50.0]])
    mesh.points = np.concatenate([extra, mesh.points])
    mesh.hexahedra = mesh.hexahedra + 1
    mesh.boundary_faces = mesh.boundary_faces + 1
    poly = openfoam.to_polymesh(mesh)
    assert poly.points.shape[0] == mesh.n_points - 1
    assert poly.faces.max() == poly.points.shape[0] - 1


def test_case_files_and_inlet_flux(tmp_path):
    mesh = tube_mesh(n_circ=16, n_rings=3, n_axial=4)
    q = 2.0e-7  # m3/s
    poly = openfoam.write_case(mesh, tmp_path / "case", flow_rate=q, profile="parabolic")
    case = tmp_path / "case"
    for rel in ("0/U", "0/p", "constant/transportProperties", "constant/turbulenceProperties",
                "system/controlDict", "system/fvSchemes", "system/fvSolution", "README.md",
                "constant/polyMesh/boundary"):
        assert (case / rel).is_file(), rel
    assert "simulationType  laminar;" in (case / "constant/turbulenceProperties").read_text()
    assert "3.3e-06" in (case / "constant/transportProperties").read_text()
    fv = (case / "system/fvSolution").read_text()
    assert "GAMG" in fv and "DICGaussSeidel" in fv and "faceAreaPair" in fv and "residualControl" in fv
    readme = (case / "README.md").read_text()
    assert "metres" in readme and "p/rho" in readme
    # The inlet list carries exactly Q into the domain, and is parabolic: the centre
    # face is about twice the mean speed.
    u = (case / "0/U").read_text()
    block = u[u.index("List<vector>", u.index("inlet_0")) + len("List<vector>"):]
    numbers = re.findall(r"[-+0-9.eE]+", block[:block.index(";")])
    n = int(numbers[0])
    values = np.array(numbers[1:], float).reshape(n, 3)
    faces = poly.faces[poly.patch_slice("inlet_0")]
    s = poly.face_area_vectors(faces) * 1e-6
    assert -(values * s).sum() == pytest.approx(q, rel=1e-9)
    mean_speed = q / np.linalg.norm(s, axis=1).sum()
    assert values[:, 2].max() / mean_speed == pytest.approx(2.0, rel=0.1)
    assert np.allclose(values[:, :2], 0.0, atol=1e-12)
    p = (case / "0/p").read_text()
    assert re.search(r"outlet_0\s*\{\s*type\s+fixedValue;\s*value\s+uniform 0;", p)
    assert re.search(r"wall\s*\{\s*type\s+noSlip;", u)
    # Rewriting over the old case replaces it.
    openfoam.write_case(mesh, case, inlet_velocity=0.1, profile="plug")
    assert "plug" in (case / "README.md").read_text()
