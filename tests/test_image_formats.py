"""Image loading: NIfTI / MetaImage / NRRD in RAS millimetres, and the errors on bad files.

Real files pair a MetaImage with its SimpleITK NIfTI copy (an independent writer and
an independent reader, nibabel); generated files encode a known array and affine by
hand from the format specs, and nibabel's NIfTI of the same geometry is the reference.
"""

from __future__ import annotations

import bz2
import gzip
import zlib

import nibabel as nib
import numpy as np
import pytest

from conftest import data_file
from vascmesh import image as vimage
from vascmesh.errors import FormatError, ImageError

LPS = np.diag([-1.0, -1.0, 1.0])


# ----------------------------------------------------------------------------- helpers
def oblique_affine(rng, spacing=(0.7, 0.9, 1.3), origin=(-12.0, 30.0, 5.5)):
    """A random rotation (det +1) times anisotropic spacing, as a 4x4 RAS affine."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    affine = np.eye(4)
    affine[:3, :3] = q * np.asarray(spacing)
    affine[:3, 3] = origin
    return affine


def fmt(values):
    return " ".join(repr(float(v)) for v in values)


def write_mha(path, data, affine_ras, *, compress=False, big_endian=False, detached=False,
              ascii_data=False, channels_last=False, element_type=None):
    """MetaImage writer following the MetaIO spec (LPS geometry, axis 0 fastest)."""
    lps = np.eye(4)
    lps[:3, :] = LPS @ np.asarray(affine_ras)[:3, :]
    spacing = np.linalg.norm(lps[:3, :3], axis=0)
    direction = lps[:3, :3] / spacing
    dtype = data.dtype.newbyteorder(">" if big_endian else "<")
    types = {"u1": "MET_UCHAR", "i2": "MET_SHORT", "u2": "MET_USHORT", "i4": "MET_INT", "f4": "MET_FLOAT",
             "f8": "MET_DOUBLE"}
    sizes = data.shape[:3]
    ndims = 3
    header = ["ObjectType = Image", f"NDims = {ndims}", f"BinaryData = {not ascii_data}",
              f"BinaryDataByteOrderMSB = {big_endian}", f"CompressedData = {compress}",
              f"TransformMatrix = {fmt(direction.T.ravel())}",  # axis 0 direction first
              f"Offset = {fmt(lps[:3, 3])}", f"ElementSpacing = {fmt(spacing)}",
              f"DimSize = {' '.join(str(n) for n in sizes)}"]
    if channels_last:
        header.append(f"ElementNumberOfChannels = {data.shape[3]}")
        disk = np.moveaxis(data, 3, 0)  # channel fastest
    else:
        disk = data
    header.append(f"ElementType = {element_type or types[data.dtype.str[1:]]}")
    payload = np.asarray(disk, dtype=dtype).transpose(tuple(range(disk.ndim - 1, -1, -1))).tobytes()
    if ascii_data:
        payload = " ".join(str(v) for v in np.asarray(disk).transpose(
            tuple(range(disk.ndim - 1, -1, -1))).ravel()).encode()
    if compress:
        payload = zlib.compress(payload)
        header.append(f"CompressedDataSize = {len(payload)}")
    if detached:
        raw = path.with_suffix(".raw")
        raw.write_bytes(payload)
        header.append(f"ElementDataFile = {raw.name}")
        path.write_text("\n".join(header) + "\n")
    else:
        header.append("ElementDataFile = LOCAL")
        path.write_bytes(("\n".join(header) + "\n").encode() + payload)
    return path


def write_nrrd(path, data, affine_space, *, space="left-posterior-superior", encoding="raw", endian="little",
               detached=False, extra=(), list_axis=None):
    """NRRD writer following the NRRD0005 spec (axis 0 fastest; ``none`` for a list axis)."""
    types = {"u1": "uint8", "i2": "int16", "u2": "uint16", "f4": "float", "f8": "double"}
    directions = [f"({','.join(repr(float(v)) for v in affine_space[:3, a])})" for a in range(3)]
    kinds = ["domain"] * 3
    if list_axis is not None:
        directions.insert(list_axis, "none")
        kinds.insert(list_axis, "list")
    lines = ["NRRD0005", "# written by the vascmesh tests", f"type: {types[data.dtype.str[1:]]}",
             f"dimension: {data.ndim}", f"space: {space}", f"sizes: {' '.join(str(n) for n in data.shape)}",
             f"space directions: {' '.join(directions)}", f"kinds: {' '.join(kinds)}",
             f"endian: {endian}", f"encoding: {encoding}",
             f"space origin: ({','.join(repr(float(v)) for v in affine_space[:3, 3])})", *extra]
    disk = np.asarray(data, dtype=data.dtype.newbyteorder(">" if endian == "big" else "<"))
    payload = disk.transpose(tuple(range(data.ndim - 1, -1, -1))).tobytes()
    if encoding == "gzip":
        payload = gzip.compress(payload)
    elif encoding == "bzip2":
        payload = bz2.compress(payload)
    elif encoding == "text":
        payload = "\n".join(str(v) for v in data.transpose(tuple(range(data.ndim - 1, -1, -1))).ravel()).encode()
    elif encoding == "hex":
        payload = payload.hex().encode()
    if detached:
        raw = path.with_suffix(".raw" + (".gz" if encoding == "gzip" else ""))
        raw.write_bytes(payload)
        lines.append(f"data file: {raw.name}")
        path.write_text("\n".join(lines) + "\n")
    else:
        path.write_bytes(("\n".join(lines) + "\n\n").encode() + payload)
    return path


def random_points_inside(img, count, rng):
    """World points spread over the image (voxel-centre hull shrunk by 1 %)."""
    indices = rng.uniform(0.01, 0.99, size=(count, 3)) * (np.array(img.shape) - 1)
    return img.index_to_world(indices)


def assert_same_image(a, b, rng, count=1000):
    np.testing.assert_allclose(a.bounds_mm, b.bounds_mm, atol=1e-3, rtol=0)
    points = random_points_inside(a, count, rng)
    va, vb = a.sample(points), b.sample(points)
    assert np.all(np.isfinite(va)) and np.all(np.isfinite(vb))
    scale = max(np.abs(va).max(), 1e-12)
    np.testing.assert_allclose(va, vb, rtol=1e-4, atol=1e-4 * scale * 1e-3)
    return va


# ----------------------------------------------------------------------------- real data
def test_aorta_cta_mha_and_nifti_agree(shared_data):
    mha = vimage.load(data_file(shared_data, "images/vmtk/aorta.mha"))
    nii = vimage.load(data_file(shared_data, "images/vmtk/aorta_cta_from_vmtk.nii.gz"))
    assert mha.format == "metaimage" and nii.format == "nifti"
    assert mha.shape == nii.shape == (157, 393, 34)
    np.testing.assert_allclose(mha.spacing_mm, [0.878906, 0.878906, 1.50009], rtol=1e-6)
    # MetaImage direction diag(-1,-1,1) in LPS is +x, +y in RAS
    assert mha.orientation == ("R", "A", "S")
    values = assert_same_image(mha, nii, np.random.default_rng(7))
    assert values.std() > 100  # the points hit real anatomy, not a constant


def test_topcow_oblique_mha_and_nifti_agree(shared_data):
    mha = vimage.load(data_file(shared_data, "images/topcow/example_input_mra.mha"))
    nii = vimage.load(data_file(shared_data, "images/topcow/topcow_example_mra_oblique.nii.gz"))
    assert mha.shape == nii.shape
    # the direction matrix really is oblique (a few degrees off the axes)
    off_axis = np.abs(mha.direction - np.diag(np.diag(mha.direction)))
    assert off_axis.max() > 0.05
    np.testing.assert_allclose(mha.affine, nii.affine, atol=1e-4)
    values = assert_same_image(mha, nii, np.random.default_rng(11))
    assert values.std() > 10


def test_big_endian_las_and_anisotropic_lps(shared_data):
    anatomical = vimage.load(data_file(shared_data, "images/other/nibabel_anatomical.nii"))
    assert anatomical.orientation == ("L", "A", "S")
    assert anatomical.shape == (33, 41, 25)
    assert anatomical.data.dtype == np.dtype("int16") and anatomical.data.dtype.isnative
    reference = nib.load(str(data_file(shared_data, "images/other/nibabel_anatomical.nii")))
    assert reference.get_data_dtype().byteorder == ">"
    np.testing.assert_array_equal(anatomical.data, np.asarray(reference.dataobj))
    aniso = vimage.load(data_file(shared_data, "images/other/dipy_aniso_vox.nii.gz"))
    assert aniso.orientation == ("L", "P", "S")
    np.testing.assert_allclose(aniso.spacing_mm, [4, 4, 5], atol=1e-5)
    info = vimage.describe(data_file(shared_data, "images/other/dipy_aniso_vox.nii.gz"))
    assert info["orientation"] == "LPS" and info["shape"] == [58, 58, 24]
    assert set(info) >= {"shape", "spacing_mm", "orientation", "bounds_mm", "dtype", "min", "max", "format"}
    assert info["dtype"] == "int16" and info["format"] == "nifti"
    assert info["min"] == float(np.asarray(nib.load(str(data_file(
        shared_data, "images/other/dipy_aniso_vox.nii.gz"))).dataobj).min())


def test_orientation_code_matches_nibabel():
    """Flipped and permuted axes, tilted up to 30 degrees (where the nearest world axis
    is unambiguous): the codes agree with nibabel's aff2axcodes."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    for _ in range(300):
        axis = rng.normal(size=3)
        tilt = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(rng.uniform(0, 30))).as_matrix()
        affine = np.eye(4)
        axes = np.eye(3)[:, rng.permutation(3)] * rng.choice([-1.0, 1.0], 3)
        affine[:3, :3] = tilt @ axes * rng.uniform(0.2, 5.0, 3)
        assert vimage.orientation_code(affine) == nib.aff2axcodes(affine)


# ----------------------------------------------------------------------------- generated MetaImage
@pytest.fixture()
def known(tmp_path):
    rng = np.random.default_rng(5)
    data = rng.integers(-2000, 3000, size=(7, 5, 4)).astype(np.int16)
    affine = oblique_affine(rng)
    return data, affine


@pytest.mark.parametrize("options", [
    {}, {"compress": True}, {"big_endian": True}, {"detached": True}, {"ascii_data": True},
    {"detached": True, "compress": True, "big_endian": True},
])
def test_metaimage_variants_match_known_geometry(tmp_path, known, options):
    data, affine = known
    path = write_mha(tmp_path / ("img.mhd" if options.get("detached") else "img.mha"), data, affine, **options)
    img = vimage.load(path)
    np.testing.assert_array_equal(img.data, data)
    np.testing.assert_allclose(img.affine, affine, atol=1e-12)
    # nibabel's NIfTI of the same array and affine is sampled identically
    nib.save(nib.Nifti1Image(data, affine), tmp_path / "ref.nii")
    ref = vimage.load(tmp_path / "ref.nii")
    assert_same_image(img, ref, np.random.default_rng(1), count=200)


def test_metaimage_4d_channels_need_volume(tmp_path, known):
    data, affine = known
    stack = np.stack([data, data * 2, -data], axis=-1)
    path = write_mha(tmp_path / "vec.mha", stack, affine, channels_last=True)
    with pytest.raises(ImageError, match=r"vec\.mha: 4-D image \(3 channels\).*volume"):
        vimage.load(path)
    np.testing.assert_array_equal(vimage.load(path, volume=1).data, data * 2)
    np.testing.assert_array_equal(vimage.load(path, volume=2).data, -data)
    with pytest.raises(ImageError, match="volume 5 out of range"):
        vimage.load(path, volume=5)


def test_metaimage_time_series_ndims4(tmp_path, known):
    data, affine = known
    series = np.stack([data, data + 1], axis=-1)
    lps = LPS @ affine[:3, :]
    spacing = np.linalg.norm(lps[:3, :3], axis=0)
    direction4 = np.eye(4)
    direction4[:3, :3] = lps[:3, :3] / spacing
    header = ("ObjectType = Image\nNDims = 4\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
              f"TransformMatrix = {fmt(direction4.T.ravel())}\nOffset = {fmt(list(lps[:3, 3]) + [0])}\n"
              f"ElementSpacing = {fmt(list(spacing) + [1])}\nDimSize = 7 5 4 2\nElementType = MET_SHORT\n"
              "ElementDataFile = LOCAL\n")
    path = tmp_path / "series.mha"
    path.write_bytes(header.encode() + series.astype("<i2").transpose(3, 2, 1, 0).tobytes())
    with pytest.raises(ImageError, match="4-D image"):
        vimage.load(path)
    img = vimage.load(path, volume=1)
    np.testing.assert_array_equal(img.data, data + 1)
    np.testing.assert_allclose(img.affine, affine, atol=1e-12)


# ----------------------------------------------------------------------------- generated NRRD
@pytest.mark.parametrize("space,to_ras", [
    ("left-posterior-superior", np.diag([-1.0, -1.0, 1.0])),
    ("RAS", np.eye(3)),
    ("left-anterior-superior", np.diag([-1.0, 1.0, 1.0])),
])
@pytest.mark.parametrize("encoding,endian,detached", [
    ("raw", "little", False), ("raw", "big", True), ("gzip", "little", False), ("gzip", "big", True),
    ("bzip2", "little", False), ("text", "little", False), ("hex", "big", False),
])
def test_nrrd_variants_match_known_geometry(tmp_path, known, space, to_ras, encoding, endian, detached):
    data, affine_ras = known
    affine_space = np.eye(4)
    affine_space[:3, :] = to_ras @ affine_ras[:3, :]  # to_ras is its own inverse
    name = "img.nhdr" if detached else "img.nrrd"
    path = write_nrrd(tmp_path / name, data, affine_space, space=space, encoding=encoding, endian=endian,
                      detached=detached)
    img = vimage.load(path)
    assert img.format == "nrrd"
    np.testing.assert_array_equal(img.data, data)
    np.testing.assert_allclose(img.affine, affine_ras, atol=1e-12)
    assert img.orientation == nib.aff2axcodes(affine_ras)


def test_nrrd_list_axis_units_and_skips(tmp_path, known):
    data, affine_ras = known
    affine_lps = np.eye(4)
    affine_lps[:3, :] = LPS @ affine_ras[:3, :]
    stack = np.stack([data, 3 * data], axis=0)  # DWI-style: list axis first (fastest)
    path = write_nrrd(tmp_path / "dwi.nrrd", stack, affine_lps, list_axis=0)
    with pytest.raises(ImageError, match="4-D image"):
        vimage.load(path)
    np.testing.assert_array_equal(vimage.load(path, volume=1).data, 3 * data)
    # geometry in metres is converted to mm; byte skip -1 takes the last bytes of a file
    metres = affine_lps.copy()
    metres[:3, :] /= 1000.0
    path = write_nrrd(tmp_path / "m.nhdr", data, metres, detached=True,
                      extra=['space units: "m" "m" "m"', "byte skip: -1"])
    raw = tmp_path / "m.raw"
    raw.write_bytes(b"JUNK HEADER BYTES" + raw.read_bytes())
    img = vimage.load(path)
    np.testing.assert_allclose(img.affine, affine_ras, atol=1e-9)
    np.testing.assert_array_equal(img.data, data)
    # one detached file per k-slice: 'data file: LIST 2' with the names after the header
    header = path.read_text().replace("data file: m.raw", "data file: LIST 2").replace("byte skip: -1\n", "")
    names = []
    for k in range(data.shape[2]):
        names.append(f"slab{k}.raw")
        (tmp_path / names[-1]).write_bytes(np.ascontiguousarray(data[:, :, k].T).astype("<i2").tobytes())
    listed = tmp_path / "list.nhdr"
    listed.write_text(header + "\n".join(names) + "\n")
    np.testing.assert_array_equal(vimage.load(listed).data, data)


# ----------------------------------------------------------------------------- errors
def test_truncated_and_corrupt_real_files(tmp_path, shared_data):
    source = data_file(shared_data, "images/vmtk/aorta.mha").read_bytes()
    half = tmp_path / "half.mha"
    half.write_bytes(source[: len(source) // 2])
    with pytest.raises(ImageError, match=r"half\.mha: truncated compressed voxel data"):
        vimage.load(half)
    corrupt = tmp_path / "corrupt.mha"
    split = source.index(b"ElementDataFile = LOCAL\n") + len("ElementDataFile = LOCAL\n")
    corrupt.write_bytes(source[:split] + b"\x00" * 64 + source[split + 64:])
    with pytest.raises(ImageError, match=r"corrupt\.mha: corrupt compressed voxel data"):
        vimage.load(corrupt)

    nii = data_file(shared_data, "images/vmtk/aorta_cta_from_vmtk.nii.gz").read_bytes()
    cut = tmp_path / "cut.nii.gz"
    cut.write_bytes(nii[: len(nii) // 3])
    with pytest.raises(ImageError, match=r"cut\.nii\.gz: cannot read the voxel data"):
        vimage.load(cut)
    plain = data_file(shared_data, "images/other/nibabel_anatomical.nii").read_bytes()
    short = tmp_path / "short.nii"
    short.write_bytes(plain[: len(plain) - 5000])
    with pytest.raises(ImageError, match=r"short\.nii"):
        vimage.load(short)
    garbage = tmp_path / "garbage.nii"
    garbage.write_bytes(b"this is not a nifti file" * 20)
    with pytest.raises(ImageError, match=r"garbage\.nii: not a readable NIfTI"):
        vimage.load(garbage)


def test_generated_bad_files(tmp_path, known):
    data, affine = known
    path = write_mha(tmp_path / "raw.mha", data, affine)
    content = path.read_bytes()
    path.write_bytes(content[:-10])
    with pytest.raises(ImageError, match=r"raw\.mha: truncated voxel data: expected 280 bytes"):
        vimage.load(path)
    flat = tmp_path / "flat.mha"
    flat.write_text("ObjectType = Image\nNDims = 2\nDimSize = 4 4\nElementType = MET_UCHAR\n"
                    "BinaryData = True\nElementDataFile = LOCAL\n" + "x" * 16)
    with pytest.raises(ImageError, match=r"flat\.mha: 2-D MetaImage"):
        vimage.load(flat)
    nodata = tmp_path / "nodata.mha"
    nodata.write_text("ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\n")
    with pytest.raises(ImageError, match="no ElementDataFile"):
        vimage.load(nodata)
    badtype = tmp_path / "badtype.mha"
    badtype.write_text("NDims = 3\nDimSize = 2 2 2\nElementType = MET_WEIRD\nElementDataFile = LOCAL\n")
    with pytest.raises(ImageError, match=r"badtype\.mha, line 3: unsupported ElementType"):
        vimage.load(badtype)
    missing = tmp_path / "missing.mhd"
    missing.write_text("NDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\nBinaryData = True\n"
                       "ElementDataFile = gone.raw\n")
    with pytest.raises(ImageError, match=r"cannot read data file .*gone\.raw"):
        vimage.load(missing)

    nrrd = write_nrrd(tmp_path / "t.nrrd", data, affine, encoding="gzip")
    nrrd.write_bytes(nrrd.read_bytes()[:-20])
    with pytest.raises(ImageError, match=r"t\.nrrd: compressed gzip voxel data is truncated"):
        vimage.load(nrrd)
    magic = tmp_path / "magic.nrrd"
    magic.write_text("NRRD_NOT\ntype: float\n\n")
    with pytest.raises(ImageError, match=r"magic\.nrrd, line 1: not a NRRD file"):
        vimage.load(magic)
    two_d = tmp_path / "two.nrrd"
    two_d.write_bytes(b"NRRD0004\ntype: uint8\ndimension: 2\nsizes: 2 2\nencoding: raw\n\n\x00\x01\x02\x03")
    with pytest.raises(ImageError, match=r"two\.nrrd: 2-D NRRD"):
        vimage.load(two_d)
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 1), np.float32), np.eye(4)), tmp_path / "single.nii")
    with pytest.raises(ImageError, match="single-slice image"):
        vimage.load(tmp_path / "single.nii")
    nib.save(nib.Nifti1Image(np.zeros((4, 5, 6, 3), np.float32), np.eye(4)), tmp_path / "four.nii")
    with pytest.raises(ImageError, match=r"four\.nii: 4-D image \(3 volumes\)"):
        vimage.load(tmp_path / "four.nii")
    assert vimage.load(tmp_path / "four.nii", volume=2).shape == (4, 5, 6)
    with pytest.raises(ImageError, match="file not found"):
        vimage.load(tmp_path / "nothing.nii.gz")
    with pytest.raises(FormatError, match="unknown image suffix"):
        vimage.load(tmp_path / "image.png")
