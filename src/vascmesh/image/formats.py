"""Reading medical images into :class:`~vascmesh.image.image.Image` (RAS, mm).

- NIfTI-1/2 (``.nii``, ``.nii.gz``) through nibabel; its ``affine`` (sform, else
  qform) is already RAS.  Spatial units other than mm (``xyzt_units``) are converted.
- MetaImage (``.mha``, ``.mhd`` + raw) parsed here.  MetaImage geometry is ITK's
  physical space, which is **LPS**: ``world_lps = Offset + D @ diag(ElementSpacing) @
  index``, where ``TransformMatrix`` lists the direction of voxel axis 0, then of
  axis 1, then of axis 2 (the direction matrix D column by column, as ITK's
  MetaImageIO writes it).  RAS = (-x, -y, z) of LPS.  ``AnatomicalOrientation`` is
  informative only (ITK ignores it when reading) and is ignored here too.
- NRRD (``.nrrd``, ``.nhdr`` + data file) parsed here, following the NRRD0005 spec:
  ``space`` decides the conversion to RAS (LPS and LAS flip axes; RAS, scanner-xyz and
  3D-right-handed are taken as they are), ``space directions`` give the column of the
  affine of every spatial axis (``none`` marks a non-spatial axis: a list, vector or
  time axis, chosen with ``volume``).

Every failure (missing, truncated, corrupt or inconsistent files, 2-D images,
4-D images without a ``volume`` index) raises :class:`vascmesh.errors.ImageError`
whose message starts with the file name.
"""

from __future__ import annotations

import bz2
import math
import re
import zlib
from pathlib import Path

import numpy as np

from vascmesh import limits
from vascmesh.errors import FormatError, ImageError
from vascmesh.image.image import Image
from vascmesh.io._files import check_regular, read_bytes, resolve_inside

# suffix -> reader name; ``.nii.gz`` is matched on the full name.
IMAGE_SUFFIXES = (".nii", ".nii.gz", ".mha", ".mhd", ".nrrd", ".nhdr")

# ITK physical space (LPS) and NRRD spaces -> RAS.
_LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])

# Headers are small; a "header" line longer than this means a binary file.
_MAX_HEADER_BYTES = 1 << 20


def image_suffix(path) -> str | None:
    """The image suffix of ``path`` (``".nii.gz"``, ``".mha"``, ...) or None."""
    name = Path(path).name.lower()
    for suffix in sorted(IMAGE_SUFFIXES, key=len, reverse=True):
        if name.endswith(suffix):
            return suffix
    return None


def load(path, volume: int | None = None) -> Image:
    """Read a 3-D medical image in world coordinates (RAS, millimetres).

    Parameters
    ----------
    path : ``.nii``, ``.nii.gz`` (NIfTI), ``.mha``, ``.mhd`` (MetaImage), ``.nrrd`` or
        ``.nhdr`` (NRRD) file.
    volume : for a 4-D image (time series, vector or multi-channel), the 0-based index
        of the 3-D volume to take along the non-spatial axis.  Ignored for 3-D images.

    Returns
    -------
    Image with ``data[i, j, k]`` (native byte order, read-only) and ``affine``
    voxel index -> RAS mm.

    Raises
    ------
    FormatError : the suffix is not an image format.
    ImageError : the file is missing, truncated or corrupt, is 2-D, or is 4-D and
        ``volume`` is None or out of range.
    """
    path = Path(path)
    suffix = image_suffix(path)
    if suffix is None:
        raise FormatError(f"{path}: unknown image suffix (known: {', '.join(IMAGE_SUFFIXES)})")
    if not path.exists():
        raise ImageError(f"{path}: file not found")
    check_regular(path, _error)
    if suffix in (".nii", ".nii.gz"):
        return read_nifti(path, volume)
    if suffix in (".mha", ".mhd"):
        return read_metaimage(path, volume)
    return read_nrrd(path, volume)


def describe(path, volume: int | None = None) -> dict:
    """JSON-ready summary of an image file (used by ``vascmesh info``).

    Parameters
    ----------
    path : image file (see :func:`load`).
    volume : volume index of a 4-D image.

    Returns
    -------
    dict with ``shape`` [I, J, K], ``spacing_mm`` [3], ``orientation`` (code such as
    ``"LAS"``), ``bounds_mm`` [[xmin, ymin, zmin], [xmax, ymax, zmax]] (RAS, voxel
    centres), ``dtype``, ``min``, ``max`` (finite voxel values), ``format``, and
    ``affine`` (4x4, voxel index -> RAS mm).

    Raises
    ------
    FormatError, ImageError : as :func:`load`.
    """
    image = load(path, volume=volume)
    low, high = image.intensity_range()
    return {
        "path": str(path),
        "format": image.format,
        "shape": list(image.shape),
        "spacing_mm": [float(v) for v in image.spacing_mm],
        "orientation": "".join(image.orientation),
        "bounds_mm": image.bounds_mm.tolist(),
        "dtype": str(image.data.dtype),
        "min": low if np.isfinite(low) else None,
        "max": high if np.isfinite(high) else None,
        "affine": image.affine.tolist(),
    }


# ----------------------------------------------------------------------------- shared
def _select_volume(data: np.ndarray, axis: int, volume, path: Path, what: str) -> np.ndarray:
    """Take volume ``volume`` along the non-spatial ``axis`` of a 4-D array."""
    count = data.shape[axis]
    if count == 1:
        return np.take(data, 0, axis=axis)
    if volume is None:
        raise ImageError(f"{path}: 4-D image ({count} {what}); choose one with volume= (CLI --volume) "
                         f"0..{count - 1}")
    if not -count <= int(volume) < count:
        raise ImageError(f"{path}: volume {volume} out of range, the image has {count} {what} "
                         f"(0..{count - 1})")
    return np.take(data, int(volume), axis=axis)


def _check_spatial_shape(shape, path: Path) -> None:
    if len(shape) < 3:
        raise ImageError(f"{path}: {len(shape)}-D image of shape {tuple(shape)}; a 3-D volume is needed")
    if len(shape) > 4:
        raise ImageError(f"{path}: {len(shape)}-D image of shape {tuple(shape)}; only 3-D images and "
                         "4-D series (with volume=) are supported")
    if any(int(n) < 1 for n in shape):
        raise ImageError(f"{path}: empty image, shape {tuple(shape)}")
    if 1 in tuple(shape)[:3]:
        raise ImageError(f"{path}: single-slice image of shape {tuple(shape)} is 2-D; a 3-D volume is needed")


def _error(path, message: str) -> ImageError:
    return ImageError(f"{path}: {message}")


def _read_file(path: Path) -> bytes:
    """The bytes of a regular file (FIFOs and devices refused, size bounded: :mod:`vascmesh.io._files`)."""
    return read_bytes(path, _error)


def _voxel_count(shape, path: Path, where: str) -> int:
    """The exact number of voxels of ``shape`` (Python integers: no overflow to 0), within ``max_voxels``."""
    count = math.prod(int(n) for n in shape)
    message = limits.exceeds("max_voxels", count)
    if message is not None:
        raise ImageError(f"{where}: image of {' x '.join(str(int(n)) for n in shape)} voxels: {message}")
    return count


def _decompress(raw, path: Path, what: str, expected: int | None = None, codec: str = "zlib") -> bytes:
    """Inflate a zlib / gzip (wbits 47 accepts both headers, as MetaIO does) or bzip2 stream.

    With ``expected`` (the bytes the header declares), the inflation is streamed and
    stops there: a stream holding more is an error, and a declared size that the
    compressed bytes cannot hold (ratio above ``max_compression_ratio``) is refused
    before anything is inflated, so a 1 kB bomb never becomes 1 GiB in memory.
    """
    lim = limits.current()
    size = len(raw)
    if expected is not None:
        message = limits.exceeds("max_inflated_bytes", expected)
        if message is not None:
            raise ImageError(f"{path}: {what} would inflate to {expected:,} bytes: {message}")
        if expected > (1 << 20) and expected > max(size, 1) * lim.max_compression_ratio:
            raise ImageError(f"{path}: {size:,} compressed bytes cannot hold the {expected:,} bytes the header "
                             f"declares (ratio above max_compression_ratio = {lim.max_compression_ratio:g}; "
                             f"{limits.how_to_raise('max_compression_ratio')}): a wrong header or a "
                             "decompression bomb")
    cap = (expected + 1) if expected is not None else lim.max_inflated_bytes + 1
    try:
        if codec == "bz2":
            inflater = bz2.BZ2Decompressor()
            out = inflater.decompress(raw, max_length=cap)
            more = not inflater.needs_input and not inflater.eof
        else:
            inflater = zlib.decompressobj(wbits=47)
            out = inflater.decompress(raw, cap)
            more = bool(inflater.unconsumed_tail)
    except (zlib.error, OSError, ValueError, EOFError) as exc:
        raise ImageError(f"{path}: corrupt compressed {what} ({exc})") from None
    except MemoryError:
        raise ImageError(f"{path}: not enough memory to inflate the {what}") from None
    if len(out) >= cap or more:
        shown = f"the {expected:,} bytes the header declares" if expected is not None else \
            f"the limit max_inflated_bytes = {lim.max_inflated_bytes:,} ({limits.how_to_raise('max_inflated_bytes')})"
        raise ImageError(f"{path}: compressed {what} inflates to more than {shown}")
    if not inflater.eof:
        raise ImageError(f"{path}: compressed {what} is truncated (the stream ends before its end marker)")
    return out


def _check_affine(affine: np.ndarray, path: Path) -> None:
    """A usable voxel -> world matrix: finite, invertible, voxel sizes and origin within bounds."""
    lim = limits.current()
    if not np.all(np.isfinite(affine)):
        raise ImageError(f"{path}: the voxel-to-world matrix is not finite")
    sizes = np.linalg.norm(affine[:3, :3], axis=0)
    if np.any(sizes <= 0) or abs(float(np.linalg.det(affine[:3, :3]))) <= 1e-12 * float(np.prod(sizes)):
        raise ImageError(f"{path}: the voxel axes are degenerate (zero voxel size or parallel axes)")
    if np.any(sizes > lim.max_coordinate_mm) or np.any(np.abs(affine[:3, 3]) > lim.max_coordinate_mm):
        raise ImageError(f"{path}: voxel size or origin beyond the limit max_coordinate_mm = "
                         f"{lim.max_coordinate_mm:g} mm ({limits.how_to_raise('max_coordinate_mm')})")


def _line_skip(chunk, lines: int, source: Path):
    """``chunk`` after its first ``lines`` lines (one vectorised search, whatever the count)."""
    if lines <= 0:
        return chunk
    newlines = np.flatnonzero(np.frombuffer(chunk, dtype=np.uint8) == 10)
    if lines > newlines.size:
        raise ImageError(f"{source}: line skip {lines:,} exceeds the {newlines.size:,} lines of the data")
    return chunk[int(newlines[lines - 1]) + 1:]


_PATTERN = re.compile(r"^[^%]*%[-+ #0]?\d{0,3}[dioux][^%]*$")


def _pattern_names(path: Path, pattern: str, numbers: list[str], line: int) -> list[str]:
    """File names of a ``printf`` pattern ``pattern first last step``, counted before any is built."""
    where = f"{path}, line {line}"
    if not _PATTERN.match(pattern):
        raise ImageError(f"{where}: data file pattern {pattern!r} must hold one integer directive such as %03d")
    try:
        first, last, step = (int(v) for v in numbers)
    except ValueError:
        raise ImageError(f"{where}: cannot expand the file pattern {pattern!r} {' '.join(numbers)!r}") from None
    if step == 0:
        raise ImageError(f"{where}: file pattern step is 0")
    count = max(0, (last - first) // step + 1)
    message = limits.exceeds("max_data_files", count)
    if message is not None:
        raise ImageError(f"{where}: the file pattern names {count:,} files: {message}")
    if count == 0:
        raise ImageError(f"{where}: the file pattern {pattern!r} {' '.join(numbers)} names no file")
    return [pattern % (first + k * step) for k in range(count)]


def _list_names(path: Path, rest, line: int, per_line: bool) -> list[str]:
    """File names following a ``LIST`` data file field (printable text, bounded count)."""
    text = bytes(rest[:1 << 20]).decode("utf-8", errors="replace")
    names = [n.strip() for n in text.splitlines()] if per_line else text.split()
    names = [n for n in names if n]
    message = limits.exceeds("max_data_files", len(names))
    if message is not None:
        raise ImageError(f"{path}, line {line}: LIST names {len(names):,} files: {message}")
    for name in names:
        if any(ord(c) < 32 or c == "\ufffd" for c in name):
            raise ImageError(f"{path}, line {line}: the LIST of data files holds binary data, not file names")
    return names


def _data_path(path: Path, name: str, line: int) -> Path:
    return resolve_inside(path.parent, name, ImageError, f"{path}, line {line}")


def _read_data_file(header: Path, name: Path, line: int) -> bytes:
    """The bytes of a data file named by ``header`` on ``line`` (a regular file, bounded size)."""
    return read_bytes(name, lambda p, m: ImageError(f"{header}, line {line}: cannot read data file {p} ({m})"))


def _unpack(raw: bytes, dtype: np.dtype, count: int, path: Path, what: str) -> np.ndarray:
    needed = count * dtype.itemsize
    if len(raw) < needed:
        raise ImageError(f"{path}: truncated {what}: expected {needed} bytes for {count} voxels of "
                         f"{dtype.name}, found {len(raw)}")
    return np.frombuffer(raw, dtype=dtype, count=count)


def _parse_ascii_values(text: str, dtype: np.dtype, count: int, path: Path, what: str) -> np.ndarray:
    try:
        values = np.array(text.split()[:count], dtype=np.float64)
    except ValueError as exc:
        raise ImageError(f"{path}: {what} holds a non-numeric value ({exc})") from None
    if values.size < count:
        raise ImageError(f"{path}: truncated {what}: expected {count} values, found {values.size}")
    return values.astype(dtype)


def _voxels_from_fastest_first(flat: np.ndarray, sizes) -> np.ndarray:
    """On-disk order has the first axis fastest: C-order reshape on reversed sizes, then
    reverse the axes back (a view, no copy)."""
    return flat.reshape(tuple(reversed(sizes))).transpose(tuple(range(len(sizes) - 1, -1, -1)))


# ----------------------------------------------------------------------------- NIfTI
def read_nifti(path, volume: int | None = None) -> Image:
    """Read a NIfTI-1/2 image with nibabel (see :func:`load`)."""
    import nibabel as nib

    path = Path(path)
    try:
        nifti = nib.load(str(path))
    except Exception as exc:  # nibabel raises ImageFileError, EOFError, OSError, ValueError...
        raise ImageError(f"{path}: not a readable NIfTI file ({type(exc).__name__}: {exc})") from None
    shape = tuple(int(n) for n in nifti.shape)
    # NIfTI stores vector/time data in dims 4..7; trailing singleton dims carry nothing.
    while len(shape) > 3 and shape[-1] == 1:
        shape = shape[:-1]
    _check_spatial_shape(shape, path)
    # Bound the read before nibabel allocates: the header's sizes against the limits and the file.
    try:
        itemsize = np.dtype(nifti.get_data_dtype()).itemsize
        data_offset = int(nifti.header.get_data_offset())
    except Exception as exc:  # noqa: BLE001 - nibabel header accessors raise several types
        raise ImageError(f"{path}: not a readable NIfTI header ({type(exc).__name__}: {exc})") from None
    count = _voxel_count(shape, path, str(path))
    needed = count * itemsize
    file_size = path.stat().st_size
    if str(path).lower().endswith(".gz"):
        ratio = limits.current().max_compression_ratio
        if needed > (1 << 20) and needed > file_size * ratio:
            raise ImageError(f"{path}: {file_size:,} compressed bytes cannot hold the {needed:,} bytes of voxels "
                             f"the header declares (ratio above max_compression_ratio = {ratio:g}; "
                             f"{limits.how_to_raise('max_compression_ratio')})")
        message = limits.exceeds("max_inflated_bytes", needed)
        if message is not None:
            raise ImageError(f"{path}: {needed:,} bytes of voxels: {message}")
    elif data_offset + needed > file_size:
        raise ImageError(f"{path}: truncated: the header declares {needed:,} bytes of voxels from byte "
                         f"{data_offset}, the file has {file_size:,} bytes")
    try:
        if len(shape) == 4:
            # read only the chosen volume (nibabel's array proxy slices the file)
            _select_volume(np.empty((1, 1, 1, shape[3]), dtype=np.uint8), 3, volume, path, "volumes")
            index = int(volume) % shape[3]
            data = np.asanyarray(nifti.dataobj[(slice(None),) * 3 + (index,)])
        else:
            data = np.asanyarray(nifti.dataobj)
        data = data.reshape(shape[:3])
    except ImageError:
        raise
    except Exception as exc:  # truncated .nii (short read) or .nii.gz (EOFError, zlib.error)
        raise ImageError(f"{path}: cannot read the voxel data, file truncated or corrupt "
                         f"({type(exc).__name__}: {exc})") from None
    affine = np.array(nifti.affine, dtype=np.float64)
    if not np.all(np.isfinite(affine)):
        raise ImageError(f"{path}: the NIfTI header has a non-finite voxel-to-world matrix")
    try:
        space_unit = nifti.header.get_xyzt_units()[0]
    except Exception:
        space_unit = "unknown"
    scale = {"meter": 1000.0, "micron": 1e-3}.get(space_unit, 1.0)  # 'mm' and 'unknown' -> mm
    affine[:3, :] *= scale
    _check_affine(affine, path)
    return Image(data, affine, path=path, format="nifti")


# ----------------------------------------------------------------------------- MetaImage
_MET_TYPES = {
    "MET_CHAR": "i1", "MET_UCHAR": "u1", "MET_SHORT": "i2", "MET_USHORT": "u2",
    "MET_INT": "i4", "MET_UINT": "u4",
    # MetaIO sizes MET_LONG / MET_ULONG as 4 bytes (metaTypes.h), unlike C's long on LP64.
    "MET_LONG": "i4", "MET_ULONG": "u4", "MET_LONG_LONG": "i8", "MET_ULONG_LONG": "u8",
    "MET_FLOAT": "f4", "MET_DOUBLE": "f8",
}


def _read_header_lines(path: Path, stop, what: str):
    """Read text header lines of a binary file.

    ``stop(key_line)`` says whether a line ends the header.  Returns (list of
    (line_number, text), offset of the first byte after the header, whole file bytes).
    """
    content = _read_file(path)
    lines = []
    position = 0
    number = 0
    while True:
        if position >= len(content):
            return lines, position, content, False
        end = content.find(b"\n", position)
        if end < 0:
            end = len(content)
        if end - position > _MAX_HEADER_BYTES or position > _MAX_HEADER_BYTES:
            raise ImageError(f"{path}: no {what} header found (binary data or an unterminated header)")
        raw_line = content[position:end]
        position = end + 1
        number += 1
        try:
            text = raw_line.decode("utf-8").rstrip("\r")
        except UnicodeDecodeError:
            raise ImageError(f"{path}, line {number}: not a {what} header line (binary bytes)") from None
        lines.append((number, text))
        if stop(text):
            return lines, min(position, len(content)), content, True


def _floats(text: str, count: int, path: Path, line: int, key: str) -> np.ndarray:
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError:
        raise ImageError(f"{path}, line {line}: {key} = {text!r} is not a list of numbers") from None
    if values.size != count or not np.all(np.isfinite(values)):
        raise ImageError(f"{path}, line {line}: {key} needs {count} finite numbers, got {text!r}")
    return values


def read_metaimage(path, volume: int | None = None) -> Image:
    """Read a MetaImage ``.mha`` (data inline) or ``.mhd`` (detached data) file.

    See :func:`load`.  Supports ``ElementDataFile = LOCAL``, a single file, ``LIST``
    (one file per slice) and a ``printf`` pattern; raw, zlib/gzip-compressed and
    ASCII data; both byte orders; ``ElementNumberOfChannels`` > 1 and ``NDims = 4``
    as 4-D data (``volume`` picks the channel or time point).
    """
    path = Path(path)

    def is_data_file_line(text: str) -> bool:
        return text.split("=", 1)[0].strip().lower() == "elementdatafile"

    lines, offset, content, found = _read_header_lines(path, is_data_file_line, "MetaImage")
    if not found:
        raise ImageError(f"{path}: MetaImage header has no ElementDataFile field (not a MetaImage file, "
                         "or the header is truncated)")
    fields: dict[str, tuple[int, str, str]] = {}
    for number, text in lines:
        if not text.strip():
            continue
        if "=" not in text:
            raise ImageError(f"{path}, line {number}: expected 'Key = Value' in the MetaImage header, "
                             f"got {text[:60]!r}")
        key, value = (part.strip() for part in text.split("=", 1))
        fields[key.lower()] = (number, key, value)

    def get(*names, default=None):
        for name in names:
            if name.lower() in fields:
                return fields[name.lower()]
        return default

    def need(name):
        entry = get(name)
        if entry is None:
            raise ImageError(f"{path}: MetaImage header lacks the required field {name}")
        return entry

    number, _, text = need("NDims")
    try:
        ndims = int(text)
    except ValueError:
        raise ImageError(f"{path}, line {number}: NDims = {text!r} is not an integer") from None
    if ndims < 1:
        raise ImageError(f"{path}, line {number}: NDims = {ndims} is not positive")
    number, _, text = need("DimSize")
    sizes = _floats(text, ndims, path, number, "DimSize")
    if np.any(sizes < 1) or np.any(sizes != np.round(sizes)):
        raise ImageError(f"{path}, line {number}: DimSize = {text!r} must be positive integers")
    sizes = [int(n) for n in sizes]
    number, _, text = need("ElementType")
    type_name = text.strip().upper().removesuffix("_ARRAY")
    if type_name not in _MET_TYPES:
        raise ImageError(f"{path}, line {number}: unsupported ElementType {text!r} "
                         f"(known: {', '.join(sorted(_MET_TYPES))})")
    channels_entry = get("ElementNumberOfChannels")
    channels = 1
    if channels_entry is not None:
        try:
            channels = int(channels_entry[2])
        except ValueError:
            raise ImageError(f"{path}, line {channels_entry[0]}: ElementNumberOfChannels = "
                             f"{channels_entry[2]!r} is not an integer") from None
        if channels < 1:
            raise ImageError(f"{path}, line {channels_entry[0]}: ElementNumberOfChannels must be >= 1")

    shape = sizes + ([channels] if channels > 1 else [])
    if ndims < 3:
        raise ImageError(f"{path}: {ndims}-D MetaImage of size {sizes}; a 3-D volume is needed")
    _check_spatial_shape(shape, path)
    if len(shape) == 4 and ndims == 4 and channels > 1:
        raise ImageError(f"{path}: 4-D MetaImage with {channels} channels per voxel is not supported")

    def truthy(entry, default: bool) -> bool:
        if entry is None:
            return default
        value = entry[2].strip().lower()
        if value in ("true", "1", "yes"):
            return True
        if value in ("false", "0", "no"):
            return False
        raise ImageError(f"{path}, line {entry[0]}: {entry[1]} = {entry[2]!r} is not True/False")

    big_endian = truthy(get("BinaryDataByteOrderMSB", "ElementByteOrderMSB"), False)
    binary = truthy(get("BinaryData"), False)  # MetaIO's default is ASCII
    compressed = truthy(get("CompressedData"), False)
    dtype = np.dtype(_MET_TYPES[type_name]).newbyteorder(">" if big_endian else "<")

    # Geometry (spatial part = first three axes)
    spacing_entry = get("ElementSpacing", "ElementSize")
    spacing = (_floats(spacing_entry[2], ndims, path, spacing_entry[0], spacing_entry[1])
               if spacing_entry else np.ones(ndims))
    if np.any(spacing[:3] <= 0):
        raise ImageError(f"{path}, line {spacing_entry[0]}: {spacing_entry[1]} = {spacing_entry[2]!r}: voxel sizes "
                         "must be positive")
    offset_entry = get("Offset", "Origin", "Position")
    origin = (_floats(offset_entry[2], ndims, path, offset_entry[0], offset_entry[1])
              if offset_entry else np.zeros(ndims))
    matrix_entry = get("TransformMatrix", "Rotation", "Orientation")
    if matrix_entry:
        values = _floats(matrix_entry[2], ndims * ndims, path, matrix_entry[0], matrix_entry[1])
        # value block a (ndims numbers) is the direction of voxel axis a -> column a.
        direction = values.reshape(ndims, ndims).T
    else:
        direction = np.eye(ndims)
    affine_lps = np.eye(4)
    affine_lps[:3, :3] = direction[:3, :3] * spacing[:3]
    affine_lps[:3, 3] = origin[:3]
    affine = np.eye(4)
    affine[:3, :] = _LPS_TO_RAS @ affine_lps[:3, :]
    _check_affine(affine, path)

    # Voxel data
    count = _voxel_count(shape, path, f"{path}, line {number}")
    data_line, _, data_spec = need("ElementDataFile")
    header_size_entry = get("HeaderSize")
    header_size = 0
    if header_size_entry is not None:
        try:
            header_size = int(header_size_entry[2])
        except ValueError:
            raise ImageError(f"{path}, line {header_size_entry[0]}: HeaderSize is not an integer") from None
    what = "voxel data"
    body = memoryview(content)[offset:]
    if data_spec.upper() == "LOCAL":
        chunks = [body]
        sources = [path]
    else:
        names = _metaimage_data_files(path, data_spec, body, data_line)
        sources = names
        chunks = [_read_data_file(path, name, data_line) for name in names]
    if binary:
        if compressed:
            size_entry = get("CompressedDataSize")
            if size_entry is not None and len(chunks) == 1:
                try:
                    compressed_size = int(float(size_entry[2]))
                except ValueError:
                    raise ImageError(f"{path}, line {size_entry[0]}: CompressedDataSize is not a number") \
                        from None
                if len(chunks[0]) < compressed_size:
                    raise ImageError(f"{sources[0]}: truncated compressed voxel data: CompressedDataSize = "
                                     f"{compressed_size} bytes, found {len(chunks[0])}")
                chunks[0] = chunks[0][:max(compressed_size, 0)]
            needed = count * dtype.itemsize
            if len(chunks) == 1:
                raw = _decompress(chunks[0], sources[0], what, needed)
            else:  # one stream per file: each holds its share of the volume
                share = needed // len(chunks) if needed % len(chunks) == 0 else None
                raw = b"".join(_decompress(chunk, source, what, share) for chunk, source in zip(chunks, sources))
        else:
            raw = chunks[0] if len(chunks) == 1 else b"".join(chunks)
            needed = count * dtype.itemsize
            if header_size == -1:  # data are the last bytes of the file
                raw = raw[max(0, len(raw) - needed):]
            elif header_size > 0:
                raw = raw[header_size:]
        flat = _unpack(raw, dtype, count, sources[0] if len(sources) == 1 else path, what)
    else:
        if sum(len(c) for c in chunks) < 2 * count - 1:
            raise ImageError(f"{path}: truncated ASCII voxel data: {count:,} values need at least "
                             f"{2 * count - 1:,} bytes, found {sum(len(c) for c in chunks):,}")
        text = b" ".join(bytes(c) for c in chunks).decode("ascii", errors="replace")
        flat = _parse_ascii_values(text, dtype.newbyteorder("="), count, path, "ASCII voxel data")
    # disk order: channel fastest, then axis 0, 1, 2(, 3)
    disk_sizes = ([channels] if channels > 1 else []) + sizes
    voxels = _voxels_from_fastest_first(flat, disk_sizes)
    if channels > 1:
        voxels = np.moveaxis(voxels, 0, -1)
    if voxels.ndim == 4:
        voxels = _select_volume(voxels, 3, volume, path, "channels" if channels > 1 else "volumes")
    return Image(voxels, affine, path=path, format="metaimage")


def _metaimage_data_files(path: Path, spec: str, rest, line: int) -> list[Path]:
    """Data files named by ``ElementDataFile``: a name, ``LIST`` or ``pattern min max step``,
    each inside the header's folder (:func:`vascmesh.io._files.resolve_inside`)."""
    parts = spec.split()
    if parts and parts[0].upper() == "LIST":
        names = _list_names(path, rest, line, per_line=False)
        if not names:
            raise ImageError(f"{path}, line {line}: ElementDataFile = LIST but no file names follow")
    elif len(parts) >= 4 and "%" in parts[0]:
        names = _pattern_names(path, parts[0], parts[1:4], line)
    else:
        names = [spec]
    return [_data_path(path, name, line) for name in names]


# ----------------------------------------------------------------------------- NRRD
_NRRD_TYPES = {}
for _names, _code in [
    (("signed char", "int8", "int8_t"), "i1"),
    (("uchar", "unsigned char", "uint8", "uint8_t"), "u1"),
    (("short", "short int", "signed short", "signed short int", "int16", "int16_t"), "i2"),
    (("ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t"), "u2"),
    (("int", "signed int", "int32", "int32_t"), "i4"),
    (("uint", "unsigned int", "uint32", "uint32_t"), "u4"),
    (("longlong", "long long", "long long int", "signed long long", "signed long long int", "int64",
      "int64_t"), "i8"),
    (("ulonglong", "unsigned long long", "unsigned long long int", "uint64", "uint64_t"), "u8"),
    (("float",), "f4"),
    (("double",), "f8"),
]:
    for _name in _names:
        _NRRD_TYPES[_name] = _code

# NRRD 'space' -> matrix taking that space's coordinates to RAS.
_NRRD_SPACES = {
    "right-anterior-superior": np.eye(3), "ras": np.eye(3),
    "left-anterior-superior": np.diag([-1.0, 1.0, 1.0]), "las": np.diag([-1.0, 1.0, 1.0]),
    "left-posterior-superior": _LPS_TO_RAS, "lps": _LPS_TO_RAS,
    # Device or unnamed right-handed spaces: taken as RAS (what 3D Slicer does for display).
    "scanner-xyz": np.eye(3), "3d-right-handed": np.eye(3),
}

_UNIT_TO_MM = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "m": 1000.0, "meter": 1000.0,
               "metre": 1000.0, "cm": 10.0, "um": 1e-3, "µm": 1e-3, "micron": 1e-3, "": 1.0}

_VECTOR = re.compile(r"\(([^()]*)\)|none", re.IGNORECASE)


def _nrrd_vectors(text: str, path: Path, line: int, field: str):
    """Parse ``(a,b,c) none (d,e,f)`` into a list of arrays or None."""
    out = []
    for match in _VECTOR.finditer(text):
        if match.group(1) is None:
            out.append(None)
            continue
        try:
            out.append(np.array([float(v) for v in match.group(1).split(",")]))
        except ValueError:
            raise ImageError(f"{path}, line {line}: '{field}' has a malformed vector {match.group(0)!r}") \
                from None
    return out


def read_nrrd(path, volume: int | None = None) -> Image:
    """Read a NRRD ``.nrrd`` (attached data) or ``.nhdr`` (detached data) file.

    See :func:`load`.  Encodings raw, gzip, bzip2, text and hex; both endians;
    ``line skip`` / ``byte skip``; ``data file`` as a name, ``LIST`` or a pattern;
    one non-spatial axis (``space directions: none ...``) as a 4-D series.
    """
    path = Path(path)
    # the header ends at a blank line, or at 'data file: LIST' (file names follow it)
    list_field = re.compile(r"\s*data ?file:\s*LIST\b", re.IGNORECASE)
    lines, offset, content, found = _read_header_lines(
        path, lambda text: text.strip() == "" or bool(list_field.match(text)), "NRRD")
    if not lines or not re.fullmatch(r"NRRD000\d", lines[0][1].strip()):
        raise ImageError(f"{path}, line 1: not a NRRD file (the first line must be NRRD000X)")
    fields: dict[str, tuple[int, str]] = {}
    for number, text in lines[1:]:
        if not text.strip() or text.startswith("#"):
            continue
        if ":=" in text:  # key/value pair, not a field
            continue
        if ": " not in text:
            raise ImageError(f"{path}, line {number}: expected 'field: value' in the NRRD header, "
                             f"got {text[:60]!r}")
        key, value = text.split(": ", 1)
        fields[key.strip().lower()] = (number, value.strip())

    def need(name):
        if name not in fields:
            raise ImageError(f"{path}: NRRD header lacks the required field '{name}'")
        return fields[name]

    number, text = need("dimension")
    try:
        dimension = int(text)
    except ValueError:
        raise ImageError(f"{path}, line {number}: dimension {text!r} is not an integer") from None
    number, text = need("sizes")
    sizes = _floats(text, dimension, path, number, "sizes")
    if np.any(sizes < 1) or np.any(sizes != np.round(sizes)):
        raise ImageError(f"{path}, line {number}: sizes {text!r} must be positive integers")
    sizes = [int(n) for n in sizes]
    number, text = need("type")
    type_code = _NRRD_TYPES.get(" ".join(text.lower().split()))
    if type_code is None:
        raise ImageError(f"{path}, line {number}: unsupported NRRD type {text!r}")
    number, encoding = need("encoding")
    encoding = encoding.lower()
    if encoding not in ("raw", "gz", "gzip", "bz2", "bzip2", "txt", "text", "ascii", "hex"):
        raise ImageError(f"{path}, line {number}: unsupported NRRD encoding {encoding!r}")
    endian = fields.get("endian", (None, "little"))[1].lower()
    if endian not in ("little", "big"):
        raise ImageError(f"{path}, line {fields['endian'][0]}: endian must be little or big, got {endian!r}")
    dtype = np.dtype(type_code).newbyteorder(">" if endian == "big" else "<")

    # ---- which axes are spatial, and the affine
    if dimension < 3:
        raise ImageError(f"{path}: {dimension}-D NRRD of sizes {sizes}; a 3-D volume is needed")
    if dimension > 4:
        raise ImageError(f"{path}: {dimension}-D NRRD; only 3-D volumes and 4-D series are supported")
    space_matrix = np.eye(3)
    if "space" in fields:
        line, name = fields["space"]
        key = name.strip().lower()
        if key not in _NRRD_SPACES:
            raise ImageError(f"{path}, line {line}: unsupported NRRD space {name!r} (supported: "
                             "right-anterior-superior, left-anterior-superior, left-posterior-superior, "
                             "scanner-xyz, 3D-right-handed)")
        space_matrix = _NRRD_SPACES[key]
    elif "space dimension" in fields:
        line, text = fields["space dimension"]
        if text.strip() != "3":
            raise ImageError(f"{path}, line {line}: space dimension {text} (only 3 is supported)")
    kinds = None
    if "kinds" in fields:
        kinds = fields["kinds"][1].lower().split()
        if len(kinds) != dimension:
            raise ImageError(f"{path}, line {fields['kinds'][0]}: kinds lists {len(kinds)} entries for {dimension} "
                             "axes")
    if "space directions" in fields:
        line, text = fields["space directions"]
        vectors = _nrrd_vectors(text, path, line, "space directions")
        if len(vectors) != dimension:
            raise ImageError(f"{path}, line {line}: space directions has {len(vectors)} entries for "
                             f"{dimension} axes")
        spatial_axes = [a for a, v in enumerate(vectors) if v is not None]
        if len(spatial_axes) != 3 or any(vectors[a].size != 3 for a in spatial_axes):
            raise ImageError(f"{path}, line {line}: need exactly three 3-D space direction vectors")
        if not all(np.all(np.isfinite(vectors[a])) for a in spatial_axes):
            raise ImageError(f"{path}, line {line}: space directions must be finite")
        columns = np.stack([vectors[a] for a in spatial_axes], axis=1)
        origin = np.zeros(3)
        if "space origin" in fields:
            line_o, text_o = fields["space origin"]
            found_vectors = _nrrd_vectors(text_o, path, line_o, "space origin")
            if len(found_vectors) != 1 or found_vectors[0] is None or found_vectors[0].size != 3:
                raise ImageError(f"{path}, line {line_o}: space origin must be one 3-D vector")
            origin = found_vectors[0]
    else:
        spacings = np.ones(dimension)
        if "spacings" in fields:
            line_s, text_s = fields["spacings"]
            try:
                spacings = np.array([float(v) for v in text_s.split()])
            except ValueError:
                raise ImageError(f"{path}, line {line_s}: spacings {text_s!r} are not numbers") from None
            if spacings.size != dimension:
                raise ImageError(f"{path}, line {line_s}: spacings need {dimension} numbers")
            if np.any(np.isinf(spacings)) or np.any(spacings[np.isfinite(spacings)] <= 0):
                raise ImageError(f"{path}, line {line_s}: spacings {text_s!r}: voxel sizes must be positive "
                                 "(nan marks a non-spatial axis)")
        spatial_axes = [a for a in range(dimension) if np.isfinite(spacings[a])]
        if len(spatial_axes) != 3 and kinds is not None:
            spatial_axes = [a for a in range(dimension) if kinds[a] in ("domain", "space")]
        if len(spatial_axes) != 3:
            raise ImageError(f"{path}: cannot tell the three spatial axes of this {dimension}-D NRRD "
                             "(give space directions, spacings with nan, or kinds)")
        columns = np.diag(np.where(np.isfinite(spacings[spatial_axes]), spacings[spatial_axes], 1.0))
        origin = np.zeros(3)
        if "axis mins" in fields:
            try:
                mins = np.array([float(v) for v in fields["axis mins"][1].split()])
            except ValueError:
                raise ImageError(f"{path}, line {fields['axis mins'][0]}: axis mins are not numbers") from None
            if mins.size == dimension:
                origin = np.where(np.isfinite(mins[spatial_axes]), mins[spatial_axes], 0.0)
    scale = 1.0
    if "space units" in fields:
        line_u, text_u = fields["space units"]
        units = re.findall(r'"([^"]*)"', text_u)
        factors = {_UNIT_TO_MM.get(u.strip().lower()) for u in units}
        if not units or None in factors or len(factors) != 1:
            raise ImageError(f"{path}, line {line_u}: unsupported space units {text_u!r}")
        scale = factors.pop()
    affine = np.eye(4)
    affine[:3, :3] = space_matrix @ columns * scale
    affine[:3, 3] = space_matrix @ origin * scale
    _check_affine(affine, path)

    # ---- voxel data
    count = _voxel_count(sizes, path, f"{path}, line {fields['sizes'][0]}")
    def integer_field(*names) -> int:
        for name in names:
            if name in fields:
                line_i, text_i = fields[name]
                try:
                    return int(text_i)
                except ValueError:
                    raise ImageError(f"{path}, line {line_i}: {name} {text_i!r} is not an integer") from None
        return 0

    line_skip = integer_field("line skip", "lineskip")
    byte_skip = integer_field("byte skip", "byteskip")
    data_entry = fields.get("data file", fields.get("datafile"))
    if data_entry is None:
        if not found:
            raise ImageError(f"{path}: NRRD header has no blank line before the data and no 'data file' "
                             "(header truncated?)")
        chunks = [(path, memoryview(content)[offset:])]
    else:
        line_d, spec = data_entry
        rest = memoryview(content)[offset:]
        chunks = [(name, _read_data_file(path, name, line_d)) for name in _nrrd_data_files(path, spec, rest, line_d)]
    if byte_skip < -1 or line_skip < 0:
        raise ImageError(f"{path}: line skip / byte skip must be >= 0 (byte skip may be -1)")
    pieces = []
    per_file = count // len(chunks) if count % len(chunks) == 0 else count
    for source, chunk in chunks:
        chunk = _line_skip(chunk, line_skip, source)
        if encoding in ("gz", "gzip", "bz2", "bzip2"):
            inflated = per_file * dtype.itemsize + max(byte_skip, 0)
            chunk = _decompress(chunk, source, f"{encoding} voxel data", None if len(chunks) > 1 and
                                count % len(chunks) else inflated, "bz2" if encoding.startswith("bz") else "zlib")
        if encoding in ("raw", "gz", "gzip", "bz2", "bzip2"):
            if byte_skip == -1:
                if encoding != "raw":
                    raise ImageError(f"{path}: 'byte skip: -1' is only allowed with raw encoding")
                chunk = chunk[max(0, len(chunk) - per_file * dtype.itemsize):]
            elif byte_skip > 0:
                if byte_skip > len(chunk):
                    raise ImageError(f"{source}: byte skip {byte_skip:,} exceeds the {len(chunk):,} bytes of the data")
                chunk = chunk[byte_skip:]
        pieces.append(chunk)
    what = "voxel data"
    if encoding in ("txt", "text", "ascii"):
        if sum(len(p) for p in pieces) < 2 * count - 1:
            raise ImageError(f"{path}: truncated text voxel data: {count:,} values need at least {2 * count - 1:,} "
                             f"bytes, found {sum(len(p) for p in pieces):,}")
        text = b" ".join(bytes(p) for p in pieces).decode("ascii", errors="replace").replace(",", " ")
        flat = _parse_ascii_values(text, dtype.newbyteorder("="), count, path, "text voxel data")
    else:
        raw = pieces[0] if len(pieces) == 1 else b"".join(pieces)
        if encoding == "hex":
            if len(raw) < 2 * count * dtype.itemsize:
                raise ImageError(f"{path}: truncated hex voxel data: {count * dtype.itemsize:,} bytes need "
                                 f"{2 * count * dtype.itemsize:,} hex digits, found at most {len(raw):,}")
            try:
                raw = bytes.fromhex("".join(bytes(raw).decode("ascii").split()))
            except (ValueError, UnicodeDecodeError):
                raise ImageError(f"{path}: hex voxel data holds a non-hex character") from None
        flat = _unpack(raw, dtype, count, chunks[0][0] if len(chunks) == 1 else path, what)
    voxels = _voxels_from_fastest_first(flat, sizes)
    if dimension == 4:
        other = [a for a in range(4) if a not in spatial_axes][0]
        voxels = _select_volume(voxels, other, volume, path, "volumes")
    _check_spatial_shape(voxels.shape, path)
    return Image(voxels, affine, path=path, format="nrrd")


def _nrrd_data_files(path: Path, spec: str, rest, line: int) -> list[Path]:
    """Files named by ``data file``: a name, ``LIST [subdim]`` or ``format min max step [subdim]``,
    each inside the header's folder (:func:`vascmesh.io._files.resolve_inside`)."""
    parts = spec.split()
    if parts and parts[0].upper() == "LIST":
        names = _list_names(path, rest, line, per_line=True)
        if not names:
            raise ImageError(f"{path}, line {line}: data file: LIST but no file names follow")
    elif len(parts) >= 4 and "%" in parts[0]:
        names = _pattern_names(path, parts[0], parts[1:4], line)
    else:
        names = [spec]
    return [_data_path(path, name, line) for name in names]
