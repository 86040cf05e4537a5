"""Hostile and broken input files (issue 14): every reproducer, every silently-wrong case, and the
numpy VTK / PLY / OBJ parsers checked against VTK's own readers on well-formed files."""

from __future__ import annotations

import itertools
import os
import zlib
from pathlib import Path

import numpy as np
import pytest

import _fuzz
import vascmesh
from vascmesh import image, limits
from vascmesh.errors import ImageError, ReadError
from vascmesh.io.surface import read_surface

REPRODUCERS = [c for c in _fuzz.reproducers() if c.id != "ideal-200000-branches"]


def _write(folder: Path, files: dict) -> None:
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)


@pytest.mark.parametrize("case", REPRODUCERS, ids=[c.id for c in REPRODUCERS])
def test_issue_reproducer(tmp_path, case):
    """Each hostile file of the issue: a clean VascmeshError, or (where the file is fine) the right result."""
    _write(tmp_path, case.files)
    outcome, detail = _fuzz.run_case(tmp_path, case.target, case.kind, case.check)
    assert outcome == case.expect, detail
    if outcome == "error":  # one line, naming the file (or the folder's data file)
        assert "\n" not in detail and str(tmp_path) in detail


def test_deep_chain_is_read_without_a_loop_per_branch(tmp_path):
    """20 000 branches in one chain (depth 20 000): frames and positions by pointer doubling."""
    rows = [b"0 1 1 3 0 -1\n"] + [b"%d 1 0.5 3 %g %d\n" % (k, 90.0 if k == 1 else 0.0, k - 1) for k in range(1, 20_000)]
    path = tmp_path / "chain.txt"
    path.write_bytes(b"".join(rows))
    net = vascmesh.read(path)
    assert net.n_points == 3 + 2 * 19_999
    # branch 1 turns by 90 deg about +z, every later branch goes straight on: the end lies at (1, 19 999)
    np.testing.assert_allclose(net.positions[-1], [1.0, 19_999.0, 0.0], atol=1e-6)
    assert net.topology().n_branches == 1  # a chain of straight pieces is one branch


# ------------------------------------------------------------------------ numbers
def test_swc_parent_beyond_int64_names_the_line(tmp_path):
    path = tmp_path / "t.swc"
    path.write_text("1 1 0 0 0 1 -1\n2 3 1 0 0 1 1\n3 3 2 0 0 1 1e19\n")
    with pytest.raises(ReadError, match="64-bit") as info:
        vascmesh.read(path)
    assert info.value.line == 3


def test_swc_ids_near_int64_max_stay_distinct(tmp_path):
    """2^63-1 and 2^63-2 are different ids (as floats they are the same number)."""
    path = tmp_path / "t.swc"
    path.write_text("9223372036854775807 1 0 0 0 1 -1\n9223372036854775806 3 1 0 0 1 9223372036854775807\n"
                    "9223372036854775805 3 2 0 0 1 9223372036854775806\n")
    net = vascmesh.read(path)
    assert net.n_points == 3 and net.edges.tolist() == [[0, 1], [1, 2]]
    path.write_text("9223372036854775807 1 0 0 0 1 -1\n9223372036854775808 3 1 0 0 1 9223372036854775807\n")
    with pytest.raises(ReadError, match="64-bit") as info:
        vascmesh.read(path)
    assert info.value.line == 2


def test_swc_point_on_the_root_is_not_merged_into_a_cycle(tmp_path):
    path = tmp_path / "t.swc"
    path.write_text("1 1 0 0 0 1 -1\n2 3 1 0 0 1 1\n3 3 1 1 0 1 2\n4 3 0 0 0 1 3\n")
    with pytest.raises(ReadError, match="line 1 and line 4 coincide"):
        vascmesh.read(path)
    kept = vascmesh.io.swc.read(path, repair=False)  # unrepaired: four points, one inlet
    assert kept.n_points == 4 and kept.topology().inlets.tolist() == [0]


def test_brava_twins_still_merge(tmp_path):
    """Coincident siblings (BraVa records files) merge without a loop: the repair the cycle check must keep."""
    path = tmp_path / "t.swc"
    path.write_text("1 1 0 0 0 1 -1\n2 3 1 0 0 1 1\n3 3 1 0 0 1 1\n4 3 2 1 0 1 2\n5 3 2 -1 0 1 3\n")
    net = vascmesh.read(path)
    assert net.n_points == 4 and len(net.topology().furcations) == 1
    assert any("merged 1 coincident" in w for w in net.warnings)


@pytest.mark.parametrize("absent", ["7", "9223372036854775808", "-1", "9007199254740993"])
def test_csv_edge_to_an_absent_vertex_is_an_error(tmp_path, absent):
    """Including 2^53 + 1 next to a vertex 2^53: equal as floats, different ids."""
    (tmp_path / "vertices.csv").write_text("id;pos_x;pos_y;pos_z\n0;0;0;0\n1;1;0;0\n9007199254740992;2;0;0\n")
    (tmp_path / "edges.csv").write_text(f"id;node1id;node2id;radius\n0;0;1;1\n1;1;{absent};1\n")
    with pytest.raises(ReadError, match="does not exist|64-bit") as info:
        vascmesh.read(tmp_path / "vertices.csv")
    assert info.value.line == 3 and info.value.path.name == "edges.csv"


@pytest.mark.parametrize("size", [-1.0, 0.0, float("nan"), float("inf")])
def test_csv_and_gxl_voxel_size_must_be_positive(tmp_path, size):
    (tmp_path / "vertices.csv").write_bytes(_fuzz.VERTICES)
    (tmp_path / "edges.csv").write_bytes(_fuzz.EDGES)
    (tmp_path / "t.gxl").write_bytes(_fuzz._gxl())
    for name, option in (("vertices.csv", "voxel_size_mm"), ("t.gxl", "voxel_width")):
        with pytest.raises(ReadError, match=f"{option} must be a finite number > 0"):
            vascmesh.read(tmp_path / name, voxel_size=size)
    with pytest.raises(ReadError, match="applies to VesselGraph CSV and VascuSynth GXL only"):
        (tmp_path / "t.swc").write_text("1 1 0 0 0 1 -1\n2 3 4 0 0 1 1\n")
        vascmesh.read(tmp_path / "t.swc", voxel_size=0.5)
    scaled = vascmesh.read(tmp_path / "vertices.csv", voxel_size_mm=0.5)
    assert scaled.positions[:, 0].max() == pytest.approx(3.0)


def test_gxl_self_loop_dropped_parallel_edges_merged_zero_radius_repaired(tmp_path):
    text = _fuzz._gxl().replace(b"<float>0.6</float>", b"<float>0</float>").replace(
        b"</graph>", b'<edge id="s" from="n2" to="n2"><attr name=" radius"><float>1</float></attr></edge>'
                     b'<edge id="p" from="n1" to="n2"><attr name=" radius"><float>0.4</float></attr></edge></graph>')
    (tmp_path / "t.gxl").write_bytes(text)
    net = vascmesh.read(tmp_path / "t.gxl")
    text = " | ".join(net.warnings)
    assert "dropped 1 self-loop" in text and "merged 1 parallel edge" in text and "radius 0" in text
    assert net.n_edges == 4 and net.topology().loops == 0
    # n2 ends e1 (0.8) and the parallel p (0.4): their mean; n4's 0 became its neighbour's (n2) radius
    assert net.radii[2] == pytest.approx(0.6) and net.radii[4] == pytest.approx(0.6)


def test_gxl_directed_cycle_without_root_is_an_error(tmp_path):
    (tmp_path / "t.gxl").write_bytes(_fuzz._gxl().replace(b'from="n0" to="n1"', b'from="n4" to="n1"'))
    with pytest.raises(ReadError, match="directed cycle"):
        vascmesh.read(tmp_path / "t.gxl")


def test_gxl_entity_declarations_are_refused(tmp_path):
    bomb = b'<?xml version="1.0"?>\n<!DOCTYPE g [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;">]>\n' + \
        _fuzz._gxl().replace(b'id="g"', b'id="&b;"')
    (tmp_path / "t.gxl").write_bytes(bomb)
    with pytest.raises(ReadError, match="ENTITY") as info:
        vascmesh.read(tmp_path / "t.gxl")
    assert info.value.line == 2


def test_stl_facets_of_4_and_2_vertices_are_an_error(tmp_path):
    path = tmp_path / "s.stl"
    path.write_bytes(next(c for c in _fuzz.reproducers() if c.id == "stl-facets-4-and-2").files["s.stl"])
    with pytest.raises(ReadError, match="facet 0 has 4 vertices") as info:
        read_surface(path)
    assert info.value.line == 2


def test_stl_cut_mid_file_is_an_error_and_missing_endsolid_a_warning(tmp_path):
    text = _fuzz._stl_ascii()
    path = tmp_path / "s.stl"
    path.write_bytes(text[:text.index(b"vertex 1 1 0") + 5])
    with pytest.raises(ReadError, match="truncated"):
        read_surface(path)
    path.write_bytes(text[:text.index(b"endsolid")])
    surface = read_surface(path)
    assert surface.n_faces == 3 and any("endsolid" in w for w in surface.warnings)


@pytest.mark.parametrize("fmt", ["legacy", "xml"])
def test_fewer_radius_values_than_points_is_an_error(tmp_path, fmt):
    if fmt == "legacy":
        path = tmp_path / "c.vtk"
        path.write_text("# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 2 0 0\n"
                        "LINES 1 4\n3 0 1 2\nPOINT_DATA 3\nSCALARS Radius float 1\nLOOKUP_TABLE default\n1 1\n")
    else:
        path = tmp_path / "c.vtp"
        path.write_bytes(next(c for c in _fuzz.reproducers() if c.id == "vtp-points-2-given-3").files["c.vtp"]
                         .replace(b'NumberOfPoints="2" NumberOfLines="0"', b'NumberOfPoints="3" NumberOfLines="0"')
                         .replace(b">1 1 1<", b">1 1<"))
    with pytest.raises(ReadError, match="values"):
        vascmesh.read(path)


@pytest.mark.parametrize("names", [("P_NDS.TXT", "P_EDG.TXT"), ("q_Nds.txt", "q_Edg.txt"),
                                   ("Vertices.csv", "Edges.csv")])
def test_partner_files_keep_the_letter_case(tmp_path, names):
    data = (_fuzz.NDS, _fuzz.EDG) if names[0].lower().endswith(".txt") else (_fuzz.VERTICES, _fuzz.EDGES)
    for name, text in zip(names, data):
        (tmp_path / name).write_bytes(text)
    for name in names:
        assert vascmesh.read(tmp_path / name).n_points in (5, 7)


def test_merge_of_many_exact_duplicates_is_bounded(tmp_path):
    """100 000 copies of one point: exact duplicates collapse by np.unique (no 5e9 pair list)."""
    rows = ["1 1 0 0 0 1 -1"] + [f"{k} 3 0 0 0 1 {k - 1}" for k in range(2, 100_001)] + ["100001 3 1 0 0 1 100000"]
    path = tmp_path / "t.swc"
    path.write_text("\n".join(rows) + "\n")
    net = vascmesh.read(path)
    assert net.n_points == 2 and net.edges.tolist() == [[0, 1]]


def test_merge_refuses_a_dense_cloud_of_near_coincident_points():
    from vascmesh.io.repair import merge_coincident
    from vascmesh.network import Network

    rng = np.random.default_rng(0)
    positions = rng.random((3000, 3)) * 1e-7  # all within 1e-6 x radius of each other, none equal
    net = Network(positions, np.ones(3000), np.stack([np.arange(2999), np.arange(1, 3000)], axis=1))
    with pytest.raises(ReadError, match="too many near-coincident points"):
        merge_coincident(net, on_loop="warn")


def test_one_huge_radius_does_not_widen_the_merge_of_the_others():
    from vascmesh.io.repair import merge_coincident
    from vascmesh.network import Network

    positions = np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [1.0 + 1e-8, 0, 0]])
    radii = np.array([1e5, 1.0, 1.0, 1.0])  # point 0 tolerates 0.1 mm; 1e-6 for the others
    net = Network(positions, radii, np.array([[0, 1], [1, 2], [2, 3]]))
    merged = merge_coincident(net, on_loop="warn")
    assert merged.n_points == 3  # only the pair 1e-8 apart merged


# ---------------------------------------------------------------- images: security
def _mhd(folder: Path, data_file: str, name: str = "a.mhd") -> Path:
    path = folder / name
    path.write_text(f"NDims = 3\nDimSize = 4 4 4\nElementType = MET_UCHAR\nBinaryData = True\n"
                    f"ElementDataFile = {data_file}\n")
    return path


def _nhdr(folder: Path, data_file: str, name: str = "a.nhdr") -> Path:
    path = folder / name
    path.write_text(f"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\ndata file: {data_file}\n\n")
    return path


@pytest.mark.parametrize("header", [_mhd, _nhdr], ids=["mhd", "nhdr"])
@pytest.mark.parametrize("target, match", [("/etc/passwd", "absolute path"), ("../x.raw", r"'\.\.'"),
                                           ("out.raw", "outside the header's folder"), ("/dev/zero", "absolute"),
                                           ("dev.raw", "outside"), ("fifo.raw", "FIFO")])
def test_header_data_files_stay_inside_the_folder(tmp_path, header, target, match):
    (tmp_path / "x.raw").write_bytes(bytes(64))
    folder = tmp_path / "images"
    folder.mkdir()
    os.symlink("/etc/passwd", folder / "out.raw")
    os.symlink("/dev/zero", folder / "dev.raw")
    os.mkfifo(folder / "fifo.raw")  # inside the folder, but it would block
    with pytest.raises(ImageError, match=match):
        image.load(header(folder, target))


@pytest.mark.parametrize("header", [_mhd, _nhdr], ids=["mhd", "nhdr"])
def test_a_symlink_inside_the_folder_is_fine(tmp_path, header):
    (tmp_path / "x.raw").write_bytes(bytes(range(64)))
    os.symlink("x.raw", tmp_path / "link.raw")
    loaded = image.load(header(tmp_path, "link.raw"))
    assert loaded.shape == (4, 4, 4) and int(loaded.data.max()) == 63


def test_pattern_and_list_are_bounded_before_listing(tmp_path):
    with pytest.raises(ImageError, match="names 1,000,000,000 files"):
        image.load(_mhd(tmp_path, "x%09d.raw 1 1000000000 1"))
    with pytest.raises(ImageError, match="one integer directive"):
        image.load(_mhd(tmp_path, "x%s%s.raw 1 3 1"))
    for k in range(1, 5):
        (tmp_path / f"s{k}.raw").write_bytes(bytes([k]) * 16)
    stacked = image.load(_mhd(tmp_path, "s%d.raw 1 4 1"))
    assert stacked.data[0, 0, :].tolist() == [1, 2, 3, 4]


def test_compressed_data_is_inflated_with_a_bound(tmp_path):
    head = "NDims = 3\nDimSize = {} \nElementType = MET_UCHAR\nBinaryData = True\nCompressedData = True\n" \
           "ElementDataFile = LOCAL\n"
    path = tmp_path / "a.mha"
    path.write_bytes(head.format("4 4 4").encode() + zlib.compress(bytes(64 << 20)))  # 64 MiB for 64 bytes
    with pytest.raises(ImageError, match="inflates to more than the 64 bytes"):
        image.load(path)
    path.write_bytes(head.format("1024 1024 512").encode() + zlib.compress(bytes(1 << 16)))
    with pytest.raises(ImageError, match="cannot hold the 536,870,912 bytes"):
        image.load(path)
    path.write_bytes(head.format("4 4 4").encode() + zlib.compress(bytes(range(64))))
    assert int(image.load(path).data.max()) == 63
    with limits.override(max_voxels=10):
        with pytest.raises(ImageError, match="max_voxels"):
            image.load(path)


def test_image_header_numbers(tmp_path):
    path = tmp_path / "a.mha"
    base = "NDims = 3\nDimSize = {}\nElementType = MET_UCHAR\nBinaryData = True\n{}ElementDataFile = LOCAL\n"
    path.write_bytes(base.format("4294967296 4294967296 4294967296", "").encode())
    with pytest.raises(ImageError, match="exceeds the limit max_voxels"):
        image.load(path)
    path.write_bytes(base.format("4 4 4", "ElementSpacing = 1 -1 1\n").encode() + bytes(64))
    with pytest.raises(ImageError, match="voxel sizes must be positive"):
        image.load(path)
    nrrd = tmp_path / "a.nrrd"
    nrrd.write_bytes(b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\nkinds: domain domain\n\n"
                     + bytes(64))
    with pytest.raises(ImageError, match="kinds lists 2 entries for 3 axes"):
        image.load(nrrd)
    nrrd.write_bytes(b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n"
                     b"line skip: 1000000000000\n\n" + bytes(64))
    with pytest.raises(ImageError, match="line skip 1,000,000,000,000 exceeds"):
        image.load(nrrd)
    nrrd.write_bytes(b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\nspacings: 1 0 1\n\n"
                     + bytes(64))
    with pytest.raises(ImageError, match="voxel sizes must be positive"):
        image.load(nrrd)


def test_nifti_header_sizes_checked_before_reading(tmp_path):
    import nibabel as nib

    raw = nib.Nifti1Image(np.zeros((4, 5, 6), np.int16), np.eye(4)).to_bytes()
    path = tmp_path / "a.nii"
    path.write_bytes(raw[:-50])
    with pytest.raises(ImageError, match="truncated"):
        image.load(path)
    header = nib.Nifti1Header()
    header.set_data_shape((4096, 4096, 4096))
    header.set_data_dtype(np.int16)
    big = tmp_path / "b.nii"
    big.write_bytes(header.binaryblock + b"\x00" * 4 + bytes(1000))
    with pytest.raises(ImageError, match="max_voxels"):
        image.load(big)


def test_fifo_and_device_inputs_are_refused_at_once(tmp_path):
    os.mkfifo(tmp_path / "p.swc")
    os.mkfifo(tmp_path / "p.mha")
    os.mkfifo(tmp_path / "p.stl")
    with pytest.raises(ReadError, match="FIFO"):
        vascmesh.read(tmp_path / "p.swc")
    with pytest.raises(ImageError, match="FIFO"):
        image.load(tmp_path / "p.mha")
    with pytest.raises(ReadError, match="FIFO"):
        read_surface(tmp_path / "p.stl")
    os.symlink("/dev/zero", tmp_path / "z.swc")
    with pytest.raises(ReadError, match="character device"):
        vascmesh.read(tmp_path / "z.swc")


def test_limits_override_and_environment(monkeypatch, tmp_path):
    path = tmp_path / "i.txt"
    path.write_text("0 10 1 50 0 -1\n")
    with limits.override(max_generated_points=10):
        with pytest.raises(ReadError, match="max_generated_points = 10"):
            vascmesh.read(path)
    assert vascmesh.read(path).n_points == 50
    monkeypatch.setenv("VASCMESH_MAX_POINTS", "123")
    monkeypatch.setenv("VASCMESH_MAX_RADIUS_MM", "nonsense")
    loaded = limits._from_environment()
    assert loaded.max_points == 123 and loaded.max_radius_mm == limits.Limits().max_radius_mm


# ----------------------------------------------------- the parsers agree with VTK's readers
def _polydata(rng, n=40, big=False):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    n = 3000 if big else n
    pd = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(rng.random((n, 3)), deep=True))
    pd.SetPoints(points)
    verts, lines, polys = vtk.vtkCellArray(), vtk.vtkCellArray(), vtk.vtkCellArray()
    verts.InsertNextCell(1, [3])
    lines.InsertNextCell(5, [0, 1, 2, 3, 4])
    lines.InsertNextCell(2, [5, 6])
    for k in range(n // 4):
        polys.InsertNextCell(3, [k, k + 1, k + 2]) if k % 2 else polys.InsertNextCell(4, [k, k + 1, k + 2, k + 3])
    pd.SetVerts(verts)
    pd.SetLines(lines)
    pd.SetPolys(polys)
    radius = numpy_to_vtk(rng.random(n), deep=True)
    radius.SetName("Radius")
    pd.GetPointData().AddArray(radius)
    vec = numpy_to_vtk(rng.random((n, 3)).astype(np.float32), deep=True)
    vec.SetName("vec")
    pd.GetPointData().AddArray(vec)
    cells = pd.GetNumberOfCells()
    cid = numpy_to_vtk(np.arange(cells, dtype=np.int32), deep=True)
    cid.SetName("cid")
    pd.GetCellData().AddArray(cid)
    ids = numpy_to_vtkIdTypeArray(np.arange(cells, dtype=np.int64), deep=True)
    ids.SetName("ids")
    pd.GetCellData().AddArray(ids)
    flag = vtk.vtkIntArray()
    flag.SetName("flag")
    flag.InsertNextValue(1)
    pd.GetFieldData().AddArray(flag)
    names = vtk.vtkStringArray()
    names.SetName("names")
    names.InsertNextValue("a b")
    names.InsertNextValue("c")
    pd.GetFieldData().AddArray(names)
    return pd


def _assert_same(path: Path):
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    from vascmesh.io import _vtkfile

    if path.suffix == ".vtp":
        reader = vtk.vtkXMLPolyDataReader()
    else:
        reader = vtk.vtkGenericDataObjectReader()
        reader.ReadAllScalarsOn()
        reader.ReadAllFieldsOn()
    reader.SetFileName(str(path))
    reader.Update()
    ref = reader.GetOutputDataObject(0)
    mine = _vtkfile.read(path, path.read_bytes(), path.suffix)
    np.testing.assert_allclose(mine.points, vtk_to_numpy(ref.GetPoints().GetData()))
    if ref.IsA("vtkPolyData"):
        for name, cells in (("verts", ref.GetVerts()), ("lines", ref.GetLines()), ("polys", ref.GetPolys())):
            np.testing.assert_array_equal(mine.block(name).offsets, vtk_to_numpy(cells.GetOffsetsArray()))
            np.testing.assert_array_equal(mine.block(name).connectivity, vtk_to_numpy(cells.GetConnectivityArray()))
    for data, arrays in ((ref.GetPointData(), mine.point_data), (ref.GetCellData(), mine.cell_data),
                         (ref.GetFieldData(), mine.field_data)):
        for k in range(data.GetNumberOfArrays()):
            array = data.GetArray(k)
            if array is None:
                continue
            np.testing.assert_allclose(arrays[array.GetName()].reshape(-1), vtk_to_numpy(array).reshape(-1))


XML_MODES = [(m, c, h, e) for m, c, h, e in itertools.product(("Ascii", "Binary", "Appended"), ("None", "ZLib", "LZMA"),
                                                               (32, 64), (0, 1))
             if not (m == "Ascii" and (c != "None" or e)) and not (m != "Appended" and e)]


@pytest.mark.parametrize("mode", XML_MODES, ids=["-".join(map(str, m)) for m in XML_MODES])
def test_vtp_parser_matches_vtk(tmp_path, mode):
    import vtk

    data_mode, compressor, header, encode = mode
    for big in (False, True):
        writer = vtk.vtkXMLPolyDataWriter()
        writer.SetInputData(_polydata(np.random.default_rng(1), big=big))
        getattr(writer, f"SetDataModeTo{data_mode}")()
        getattr(writer, f"SetCompressorTypeTo{compressor}")()
        writer.SetBlockSize(1024)  # several compressed blocks per array
        writer.SetHeaderTypeToUInt32() if header == 32 else writer.SetHeaderTypeToUInt64()
        writer.SetEncodeAppendedData(encode)
        path = tmp_path / f"p{int(big)}.vtp"
        writer.SetFileName(str(path))
        writer.Write()
        _assert_same(path)


@pytest.mark.parametrize("version, binary", [(42, 0), (42, 1), (51, 0), (51, 1)])
def test_legacy_parser_matches_vtk(tmp_path, version, binary):
    import vtk

    pd = _polydata(np.random.default_rng(2))
    writer = vtk.vtkPolyDataWriter()
    writer.SetInputData(pd)
    writer.SetFileVersion(version)
    writer.SetFileTypeToBinary() if binary else writer.SetFileTypeToASCII()
    writer.SetFileName(str(tmp_path / "p.vtk"))
    writer.Write()
    _assert_same(tmp_path / "p.vtk")
    grid = vtk.vtkUnstructuredGrid()
    grid.SetPoints(pd.GetPoints())
    grid.InsertNextCell(vtk.VTK_POLY_LINE, 4, [0, 1, 2, 3])
    grid.InsertNextCell(vtk.VTK_TRIANGLE, 3, [4, 5, 6])
    grid.InsertNextCell(vtk.VTK_LINE, 2, [7, 8])
    writer = vtk.vtkUnstructuredGridWriter()
    writer.SetInputData(grid)
    writer.SetFileVersion(version)
    writer.SetFileTypeToBinary() if binary else writer.SetFileTypeToASCII()
    writer.SetFileName(str(tmp_path / "u.vtk"))
    writer.Write()
    from vascmesh.io import _vtkfile

    ug = _vtkfile.read(tmp_path / "u.vtk", (tmp_path / "u.vtk").read_bytes(), ".vtk")
    assert ug.lines.connectivity.tolist() == [0, 1, 2, 3, 7, 8] and ug.lines.cell_ids.tolist() == [0, 2]
    assert ug.polys.connectivity.tolist() == [4, 5, 6] and ug.polys.cell_ids.tolist() == [1]


def test_multi_piece_vtp_matches_vtk(tmp_path):
    import vtk

    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetInputData(_polydata(np.random.default_rng(3)))
    writer.SetNumberOfPieces(3)
    writer.SetFileName(str(tmp_path / "m.vtp"))
    writer.Write()
    _assert_same(tmp_path / "m.vtp")


def test_numpy_writers_are_read_by_vtk(tmp_path):
    """vmtk.write (.vtp, .vtk) and the model writer: VTK reads the arrays vascmesh wrote."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    from vascmesh import model

    net = vascmesh.read(Path(__file__).resolve().parents[1] / "examples" / "ideal_bifurcation.txt")
    for suffix, reader in ((".vtp", vtk.vtkXMLPolyDataReader()), (".vtk", vtk.vtkPolyDataReader())):
        vascmesh.write(net, tmp_path / f"c{suffix}")
        reader.SetFileName(str(tmp_path / f"c{suffix}"))
        reader.Update()
        out = reader.GetOutput()
        np.testing.assert_allclose(vtk_to_numpy(out.GetPoints().GetData()), net.positions)
        np.testing.assert_allclose(vtk_to_numpy(out.GetPointData().GetArray("MaximumInscribedSphereRadius")),
                                   net.radii)
        assert out.GetNumberOfLines() == net.topology().n_branches
        back = vascmesh.read(tmp_path / f"c{suffix}")
        np.testing.assert_array_equal(back.edges, net.edges)
    vascmesh.write(model.fit(net), tmp_path / "m.vtp")
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(tmp_path / "m.vtp"))
    reader.Update()
    out = reader.GetOutput()
    names = out.GetFieldData().GetAbstractArray("kind_names")
    assert [names.GetValue(k) for k in range(names.GetNumberOfValues())] == list(vascmesh.io.model_vtp.KINDS)
    kinds = vtk_to_numpy(out.GetCellData().GetArray("kind"))
    assert kinds.shape[0] == out.GetNumberOfCells() and (kinds[:out.GetNumberOfVerts()] == 3).all()


@pytest.mark.parametrize("suffix, binary", [(".ply", True), (".ply", False), (".obj", False), (".vtk", True),
                                            (".vtp", True)])
def test_surface_parsers_match_vtk_readers(tmp_path, suffix, binary):
    import pyvista as pv

    mesh = pv.read(_fuzz_surface(tmp_path))
    path = tmp_path / f"s{suffix}"
    mesh.save(path, binary=binary) if suffix != ".obj" else mesh.save(path)
    from vascmesh.io._vtkfile import _counted_cells
    from vascmesh.io.surface import _fan_triangulate

    surface = read_surface(path)
    reference = pv.read(path)  # VTK's reader for the format
    np.testing.assert_allclose(surface.points, np.asarray(reference.points), atol=1e-6)
    offsets, connectivity = _counted_cells(path, np.asarray(reference.faces), reference.n_cells, "faces")
    triangles, polygon = _fan_triangulate(path, offsets, connectivity)
    np.testing.assert_array_equal(surface.faces, triangles)
    np.testing.assert_array_equal(surface.face_polygon, polygon)


def _fuzz_surface(tmp_path: Path) -> Path:
    path = tmp_path / "seed.vtp"
    path.write_bytes(_fuzz._vtk_writer_bytes(_fuzz._tube_polydata(), ".vtp"))
    return path


def test_obj_negative_indices_and_bad_indices(tmp_path):
    path = tmp_path / "s.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf 2/1 4/1 3/1\n")
    surface = read_surface(path)
    assert surface.faces.tolist() == [[0, 1, 2], [1, 3, 2]]
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n")
    with pytest.raises(ReadError, match="vertex 4") as info:
        read_surface(path)
    assert info.value.line == 4


def test_undirected_merge_that_closes_a_loop_is_reported_and_oriented(tmp_path):
    """A node/edge pair whose last point lies on its first: merged, the loop reported, one inlet kept."""
    (tmp_path / "p_nds.txt").write_text("0 0 0 1.2\n2 0 0 1.1\n2 2 0 1.0\n0 2 0 0.9\n0 0 0 0.8\n")
    (tmp_path / "p_edg.txt").write_text("0 1\n1 2\n2 3\n3 4\n")
    net = vascmesh.read(tmp_path / "p_nds.txt")
    assert net.n_points == 4 and net.topology().loops == 1
    assert any("closes 1 loop" in w for w in net.warnings)
    assert net.topology().inlets.tolist() == [0]  # oriented from the largest radius: not a cycle without inlet


# ------------------------------------------------------- cases the fuzz campaign found
def test_merge_that_shrinks_a_loop_to_one_edge_is_caught(tmp_path):
    """Point 3 on point 1 (its grandparent): the merge leaves 1 -> 2 and 2 -> 1, a cycle without inlet."""
    path = tmp_path / "t.swc"
    path.write_text("1 1 0 0 0 1 -1\n2 3 1 0 0 1 1\n3 3 0 0 0 1 2\n")
    with pytest.raises(ReadError, match="line 1 and line 3 coincide"):
        vascmesh.read(path)


def test_flow_directed_file_whose_polylines_run_in_a_circle_is_reoriented(tmp_path):
    from vascmesh.io import _vtkfile

    path = tmp_path / "c.vtp"
    with open(path, "wb") as handle:  # a vascmesh-marked file whose two polylines run 0 -> 1 -> 2 -> 0
        _vtkfile.write_vtp(handle, np.array([[0, 0, 0], [2, 0, 0], [1, 2, 0.]]),
                           lines=(np.array([0, 3, 5]), np.array([0, 1, 2, 2, 0])), point_data={
                               "MaximumInscribedSphereRadius": np.array([1.0, 0.9, 0.8])},
                           field_data={"vascmesh_flow_directed": np.ones(1, np.int32)})
    net = vascmesh.read(path)
    assert net.topology().inlets.tolist() == [0] and net.topology().loops == 1
    assert any("run in a circle" in w for w in net.warnings)


def test_cells_announced_without_values(tmp_path):
    path = tmp_path / "s.vtk"
    path.write_text("# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\n"
                    "POLYGONS 48 0\n")
    with pytest.raises(ReadError, match="48 cells announced but no values") as info:
        read_surface(path)
    assert info.value.line == 7


def test_ascii_ply_index_beyond_int64(tmp_path):
    path = tmp_path / "s.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
                    "3 0 1 99999999999999999999999\n")
    with pytest.raises(ReadError, match="face record is malformed"):
        read_surface(path)
