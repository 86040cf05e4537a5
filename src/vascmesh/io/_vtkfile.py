"""VTK polydata files parsed and written with numpy: legacy ``.vtk`` and XML ``.vtp``.

Why not VTK's own readers: fed a hostile file they crash the process instead of
reporting an error (a legacy cell claiming 10^9 points: SIGSEGV; ``NumberOfPoints=
"1e12"`` or offsets of 2^40: ``std::bad_alloc`` and SIGABRT), and the crash cannot
be caught.  Here every count and offset is checked against the file's length and
:mod:`vascmesh.limits` before anything is allocated, compressed blocks are inflated
with a bound on their output, and every failure is a :class:`ReadError` naming the
file and the line (legacy) or element (XML).  VTK's writers are replaced too: a
full disk must give a :class:`~vascmesh.errors.WriteError`, not a crash.

Supported: legacy versions 2.0 to 5.1, ASCII and binary, ``POLYDATA`` and
``UNSTRUCTURED_GRID`` (vertex, line, polygon and strip cells), ``POINT_DATA`` /
``CELL_DATA`` attributes (``SCALARS``, ``VECTORS``, ``NORMALS``, ``TEXTURE_COORDINATES``,
``TENSORS``, ``COLOR_SCALARS``, ``LOOKUP_TABLE``, ``FIELD``), dataset ``FIELD`` data and
``METADATA`` blocks; XML ``PolyData`` of any number of pieces, ASCII, inline base64
and appended (raw or base64) arrays, UInt32 / UInt64 headers, zlib and LZMA
compression, both byte orders.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import math
import re
import zlib

import numpy as np

from vascmesh import limits
from vascmesh.errors import ReadError, WriteError


@dataclasses.dataclass
class CellBlock:
    """Cells of one kind: ``offsets`` (n + 1,) from 0, ``connectivity`` point ids, and
    ``cell_ids`` (n,) the index of each cell in the dataset's cell numbering (for cell data)."""

    offsets: np.ndarray
    connectivity: np.ndarray
    cell_ids: np.ndarray

    @property
    def n(self) -> int:
        return int(self.offsets.shape[0] - 1)

    @property
    def sizes(self) -> np.ndarray:
        return np.diff(self.offsets)

    @staticmethod
    def empty() -> CellBlock:
        return CellBlock(np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))


@dataclasses.dataclass
class VtkData:
    """A polygonal dataset: points, four cell blocks and the data arrays (name -> array).

    Point and cell arrays have one row per point / cell, (n,) or (n, components);
    cells are numbered verts, then lines, polys, strips (VTK's polydata order) for a
    polydata file, in file order for an unstructured grid.
    """

    points: np.ndarray
    verts: CellBlock
    lines: CellBlock
    polys: CellBlock
    strips: CellBlock
    point_data: dict
    cell_data: dict
    field_data: dict
    n_cells: int

    def block(self, kind: str) -> CellBlock:
        return getattr(self, kind)


# VTK cell types -> (block, reorder) for unstructured grids; 3-D cells are refused.
_UG_KINDS = {1: "verts", 2: "verts", 3: "lines", 4: "lines", 5: "polys", 6: "strips", 7: "polys",
             8: "polys", 9: "polys"}
_UG_SIZE = {1: 1, 3: 2, 5: 3, 8: 4, 9: 4}


# ------------------------------------------------------------------------- shared checks
def _limit(path, name: str, value: int, element: str | None = None, line: int | None = None) -> None:
    message = limits.exceeds(name, value)
    if message is not None:
        raise ReadError(path, message, line=line, element=element)


def _check_block(path, block: CellBlock, n_points: int, what: str, line=None) -> None:
    conn = block.connectivity
    if conn.size and (int(conn.min()) < 0 or int(conn.max()) >= n_points):
        k = int(np.flatnonzero((conn < 0) | (conn >= n_points))[0])
        cell = int(np.searchsorted(block.offsets, k, side="right") - 1)
        raise ReadError(path, f"{what} cell {cell} refers to point {int(conn[k])}, but the file has {n_points} "
                              f"points (0..{n_points - 1})", line=line, element=None if line else f"{what} cell {cell}")


def _counted_cells(path, values: np.ndarray, n_cells: int, what: str, line=None) -> tuple[np.ndarray, np.ndarray]:
    """Decode VTK's ``[n, i_1 .. i_n, n, ...]`` cell list into (offsets, connectivity).

    The cell starts form the chain 0 -> 1 + n_0 -> ...; it is found by pointer doubling
    (log2(cells) vectorised steps), never by a Python loop over the file's cells.
    """
    size = values.shape[0]
    if n_cells == 0:
        if size:
            raise ReadError(path, f"{what}: 0 cells but {size} values", line=line)
        return np.zeros(1, np.int64), np.zeros(0, np.int64)
    if size == 0:
        raise ReadError(path, f"{what}: {n_cells} cells announced but no values", line=line)
    first = int(values[0])
    if first >= 0 and size == n_cells * (first + 1) and (values[::first + 1] == first).all():
        conn = values.reshape(n_cells, first + 1)[:, 1:].reshape(-1)
        return np.arange(n_cells + 1, dtype=np.int64) * first, conn.astype(np.int64, copy=False)
    step = np.minimum(np.arange(1, size + 1, dtype=np.int64) + np.maximum(values, 0), size)
    jump = np.append(step, size)
    starts = np.zeros(1, dtype=np.int64)
    for _ in range(max(1, math.ceil(math.log2(n_cells + 1)))):
        starts = np.union1d(starts, jump[starts])
        jump = jump[jump]
    starts = starts[starts < size]
    counts = values[starts]
    bad = np.flatnonzero(counts < 0)
    if bad.size:
        raise ReadError(path, f"{what}: cell {int(bad[0])} has size {int(counts[bad[0]])}", line=line)
    ends = starts + 1 + counts
    over = np.flatnonzero(ends > size)
    if over.size:
        k = int(over[0])
        raise ReadError(path, f"{what}: cell {k} claims {int(counts[k]):,} points, only {size - int(starts[k]) - 1:,} "
                              f"values follow (the header announces {n_cells} cells in {size} values)", line=line)
    if starts.shape[0] != n_cells or int(ends[-1]) != size:
        raise ReadError(path, f"{what}: the header announces {n_cells} cells in {size} values, the cell sizes give "
                              f"{starts.shape[0]} cells in {int(ends[-1])} values", line=line)
    keep = np.ones(size, dtype=bool)
    keep[starts] = False
    offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
    return offsets, values[keep].astype(np.int64, copy=False)


def _split_unstructured(path, offsets, conn, types, line=None) -> dict:
    """Unstructured-grid cells -> the four polydata blocks (keeping each cell's original index)."""
    n = types.shape[0]
    if offsets.shape[0] != n + 1:
        raise ReadError(path, f"{n} cell types for {offsets.shape[0] - 1} cells", line=line)
    sizes = np.diff(offsets)
    unknown = ~np.isin(types, list(_UG_KINDS))
    if unknown.any():
        k = int(np.flatnonzero(unknown)[0])
        kind = int(types[k])
        what = "a 3-D cell" if kind in (10, 11, 12, 13, 14, 42) else "an unsupported cell type"
        raise ReadError(path, f"cell {k} is {what} (VTK type {kind}); only vertex, line, polygon and strip cells "
                              "are read", line=line, element=None if line else f"cell {k}")
    for kind, size in _UG_SIZE.items():
        wrong = (types == kind) & (sizes != size)
        if wrong.any():
            k = int(np.flatnonzero(wrong)[0])
            raise ReadError(path, f"cell {k} of VTK type {kind} has {int(sizes[k])} points, expected {size}",
                            line=line, element=None if line else f"cell {k}")
    conn = conn.copy()
    pixel = np.flatnonzero(types == 8)  # pixel (0, 1, 3, 2) -> quad order
    if pixel.size:
        rows = offsets[pixel][:, None] + np.array([2, 3])
        conn[rows] = conn[rows[:, ::-1]]
    blocks = {}
    for name in ("verts", "lines", "polys", "strips"):
        ids = np.flatnonzero(np.isin(types, [k for k, v in _UG_KINDS.items() if v == name]))
        blocks[name] = _gather(offsets, conn, ids)
    return blocks


def _gather(offsets, conn, ids) -> CellBlock:
    sizes = (offsets[ids + 1] - offsets[ids]) if ids.size else np.zeros(0, np.int64)
    new_offsets = np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)])
    if ids.size == 0:
        return CellBlock(new_offsets, np.zeros(0, np.int64), ids.astype(np.int64))
    owner = np.repeat(np.arange(ids.size), sizes)
    within = np.arange(new_offsets[-1]) - new_offsets[:-1][owner]
    return CellBlock(new_offsets, conn[offsets[ids][owner] + within].astype(np.int64), ids.astype(np.int64))


# =============================================================================== legacy
_LEGACY_TYPES = {
    "bit": "bit", "unsigned_char": "u1", "char": "i1", "signed_char": "i1", "unsigned_short": "u2", "short": "i2",
    "unsigned_int": "u4", "int": "i4", "unsigned_long": "u8", "long": "i8", "unsigned_long_long": "u8",
    "long_long": "i8", "float": "f4", "double": "f8", "vtkidtype": "i4", "vtktypeint8": "i1",
    "vtktypeuint8": "u1", "vtktypeint16": "i2", "vtktypeuint16": "u2", "vtktypeint32": "i4",
    "vtktypeuint32": "u4", "vtktypeint64": "i8", "vtktypeuint64": "u8", "vtktypefloat32": "f4",
    "vtktypefloat64": "f8",
}
_SECTIONS = ("POINTS", "VERTICES", "LINES", "POLYGONS", "TRIANGLE_STRIPS", "CELLS", "CELL_TYPES", "POINT_DATA",
             "CELL_DATA", "FIELD", "METADATA")
_MAX_KEYWORD_LINE = 4096
_ASCII_CHUNK = 1 << 20


class _Legacy:
    """A cursor over a legacy VTK file: keyword lines, then ASCII tokens or big-endian binary."""

    def __init__(self, path, data: bytes, binary: bool, pos: int):
        self.path, self.data, self.binary, self.pos = path, data, binary, pos
        self.version = (3, 0)

    def line_number(self, pos: int | None = None) -> int:
        return self.data.count(b"\n", 0, self.pos if pos is None else pos) + 1

    def error(self, message: str, pos: int | None = None) -> ReadError:
        return ReadError(self.path, message, line=self.line_number(pos))

    def skip_space(self) -> None:
        data, n = self.data, len(self.data)
        while self.pos < n and data[self.pos] in b" \t\r\n\x00":
            self.pos += 1

    def keyword_line(self) -> tuple[list[str], int] | None:
        """The next non-blank line as words (None at the end of the file) and its start position."""
        self.skip_space()
        if self.pos >= len(self.data):
            return None
        start = self.pos
        end = self.data.find(b"\n", start, start + _MAX_KEYWORD_LINE + 1)
        if end < 0:
            end = len(self.data) if len(self.data) - start <= _MAX_KEYWORD_LINE else -1
        if end < 0:
            raise self.error("expected a keyword line, found binary data or an overlong line")
        raw = self.data[start:end]
        self.pos = end + 1
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError:
            raise self.error(f"expected a keyword line, found non-text bytes {raw[:40]!r}", start) from None
        return text.split(), start

    def raw_line(self) -> str | None:
        """The next line as it is (for METADATA blocks), None at the end of the file."""
        if self.pos >= len(self.data):
            return None
        end = self.data.find(b"\n", self.pos)
        end = len(self.data) if end < 0 else end
        raw = self.data[self.pos:end]
        self.pos = end + 1
        return raw.decode("ascii", errors="replace")

    def values(self, count: int, type_name: str, what: str) -> np.ndarray:
        """``count`` numbers of the VTK type ``type_name`` at the cursor, as a 1-D array."""
        code = _LEGACY_TYPES.get(type_name.lower())
        if code is None:
            raise self.error(f"{what}: unsupported data type {type_name!r}")
        if count < 0:
            raise self.error(f"{what}: negative count {count}")
        remaining = len(self.data) - self.pos
        if self.binary:
            if code == "bit":
                nbytes = (count + 7) // 8
            else:
                nbytes = count * np.dtype(code).itemsize
            if nbytes > remaining:
                raise self.error(f"{what}: {count:,} values of {type_name} need {nbytes:,} bytes, the file has "
                                 f"{remaining:,} left (truncated, or a wrong count)")
            raw = self.data[self.pos:self.pos + nbytes]
            self.pos += nbytes
            if code == "bit":
                return np.unpackbits(np.frombuffer(raw, np.uint8))[:count].astype(np.uint8)
            return np.frombuffer(raw, dtype=np.dtype(code).newbyteorder(">")).astype(np.dtype(code))
        # ASCII: each value takes at least 2 bytes (a digit and a separator), except the last.
        if count and 2 * count - 1 > remaining:
            raise self.error(f"{what}: {count:,} values announced, the file has only {remaining:,} bytes left "
                             "(truncated, or a wrong count)")
        out = np.empty(count, dtype=np.float64 if code[0] == "f" else np.int64)
        done = 0
        while done < count:  # chunks of _ASCII_CHUNK tokens: bounded memory for the token lists
            want = min(count - done, _ASCII_CHUNK)
            window = min(len(self.data) - self.pos, 24 * want + 4096)
            while True:
                parts = self.data[self.pos:self.pos + window].split(None, want)
                at_end = self.pos + window >= len(self.data)
                if len(parts) > want or at_end:
                    break
                window = min(len(self.data) - self.pos, 4 * window)
            if len(parts) < want:
                raise self.error(f"{what}: {count:,} values announced, found {done + len(parts):,} before the end "
                                 "of the file")
            rest = parts[want] if len(parts) > want else b""
            tokens = parts[:want]
            end = self.pos + window - len(rest)
            try:
                out[done:done + want] = np.array(tokens).astype(out.dtype)
            except (ValueError, OverflowError):
                bad = next((t for t in tokens if not _is_number(t, code[0] != "f")), tokens[0])
                at = self.data.find(bad, self.pos, end)
                raise self.error(f"{what}: {bad[:40].decode('ascii', 'replace')!r} is not a"
                                 f"{'n integer' if code[0] != 'f' else ' number'}", at if at >= 0 else None) from None
            self.pos = end
            done += want
        return out

    def integer(self, word: str, what: str) -> int:
        try:
            value = int(word)
        except ValueError:
            raise self.error(f"{what}: {word!r} is not an integer") from None
        if value < 0:
            raise self.error(f"{what}: negative count {value}")
        return value


def _is_number(token: bytes, integer: bool) -> bool:
    try:
        int(token) if integer else float(token)
        return True
    except ValueError:
        return False


def read_legacy(path, data: bytes) -> VtkData:
    """Parse a legacy VTK file (see the module docstring); ReadError on anything malformed."""
    lines = data.split(b"\n", 4)
    if not data.startswith(b"# vtk DataFile"):
        raise ReadError(path, "not a legacy VTK file (expected '# vtk DataFile Version' on line 1)", line=1)
    if len(lines) < 5:
        raise ReadError(path, "truncated header (needs 4 lines)", line=len(lines))
    version = re.search(rb"Version\s+(\d+)\.(\d+)", lines[0])
    mode = lines[2].strip().upper()
    if mode not in (b"ASCII", b"BINARY"):
        raise ReadError(path, f"line 3 must be ASCII or BINARY, found {lines[2][:40].decode('ascii', 'replace')!r}",
                        line=3)
    dataset = lines[3].split()
    if len(dataset) != 2 or dataset[0].upper() != b"DATASET":
        raise ReadError(path, f"expected 'DATASET POLYDATA', found {lines[3][:60].decode('ascii', 'replace')!r}",
                        line=4)
    kind = dataset[1].upper().decode("ascii", "replace")
    if kind not in ("POLYDATA", "UNSTRUCTURED_GRID"):
        raise ReadError(path, f"DATASET {kind}: must be POLYDATA (or an UNSTRUCTURED_GRID of lines or polygons)",
                        line=4)
    cur = _Legacy(path, data, mode == b"BINARY", len(data) - len(lines[4]))
    if version:
        cur.version = (int(version.group(1)), int(version.group(2)))

    points = None
    blocks: dict[str, CellBlock] = {}
    ug_cells = None  # (offsets, connectivity, line)
    ug_types = None
    point_data: dict = {}
    cell_data: dict = {}
    field_data: dict = {}
    attributes = None  # (dict, count) of the current POINT_DATA / CELL_DATA section
    while True:
        entry = cur.keyword_line()
        if entry is None:
            break
        words, start = entry
        key = words[0].upper()
        line = cur.line_number(start)
        if key == "POINTS":
            if len(words) < 3:
                raise cur.error("POINTS needs a count and a type", start)
            n = cur.integer(words[1], "POINTS")
            _limit(path, "max_points", n, line=line)
            values = cur.values(3 * n, words[2], "POINTS")
            points = values.astype(np.float64, copy=False).reshape(n, 3)
        elif key in ("VERTICES", "LINES", "POLYGONS", "TRIANGLE_STRIPS", "CELLS"):
            if len(words) < 3:
                raise cur.error(f"{key} needs two counts", start)
            n, size = cur.integer(words[1], key), cur.integer(words[2], key)
            if cur.version >= (5, 0):
                # version 5: OFFSETS (n = cells + 1 values) then CONNECTIVITY (size values)
                offsets = _legacy_array(cur, "OFFSETS", n, key)
                conn = _legacy_array(cur, "CONNECTIVITY", size, key)
                n_cells = max(n - 1, 0)
                _limit(path, "max_cells", n_cells, line=line)
                if n == 0 and size == 0:
                    offsets = np.zeros(1, np.int64)
                if offsets.size == 0 or int(offsets[0]) != 0 or (np.diff(offsets) < 0).any() \
                        or int(offsets[-1]) != conn.size:
                    raise ReadError(path, f"{key}: offsets must rise from 0 to the {conn.size} connectivity "
                                          "entries", line=line)
            else:
                _limit(path, "max_cells", n, line=line)
                values = cur.values(size, "int", key)
                offsets, conn = _counted_cells(path, values, n, key, line)
            if key == "CELLS":
                ug_cells = (offsets, conn, line)
            else:
                name = {"VERTICES": "verts", "LINES": "lines", "POLYGONS": "polys", "TRIANGLE_STRIPS": "strips"}[key]
                blocks[name] = CellBlock(offsets, conn, np.zeros(0, np.int64))
        elif key == "CELL_TYPES":
            n = cur.integer(words[1] if len(words) > 1 else "", "CELL_TYPES")
            _limit(path, "max_cells", n, line=line)
            ug_types = cur.values(n, "int", "CELL_TYPES")
        elif key in ("POINT_DATA", "CELL_DATA"):
            n = cur.integer(words[1] if len(words) > 1 else "", key)
            attributes = (point_data if key == "POINT_DATA" else cell_data, n, key)
        elif key == "FIELD":
            n_arrays = cur.integer(words[2] if len(words) > 2 else "", "FIELD")
            target = attributes[0] if attributes is not None else field_data
            _legacy_field(cur, n_arrays, target)
        elif key == "METADATA":
            while True:  # a METADATA block ends at a blank line
                text = cur.raw_line()
                if text is None or not text.strip():
                    break
        elif key in ("SCALARS", "VECTORS", "NORMALS", "TEXTURE_COORDINATES", "TENSORS", "TENSORS6",
                     "COLOR_SCALARS", "LOOKUP_TABLE", "GLOBAL_IDS", "PEDIGREE_IDS", "EDGE_FLAGS"):
            if attributes is None:
                raise cur.error(f"{key} outside POINT_DATA / CELL_DATA", start)
            _legacy_attribute(cur, words, attributes)
        else:
            raise cur.error(f"unknown keyword {words[0][:40]!r}", start)

    if points is None:
        raise ReadError(path, "no POINTS section")
    if kind == "UNSTRUCTURED_GRID":
        if ug_cells is None:
            blocks = {}
            n_cells = 0
        else:
            if ug_types is None:
                raise ReadError(path, "CELLS without CELL_TYPES", line=ug_cells[2])
            blocks = _split_unstructured(path, ug_cells[0], ug_cells[1], ug_types, ug_cells[2])
            n_cells = ug_types.shape[0]
    else:
        first = 0
        for name in ("verts", "lines", "polys", "strips"):
            block = blocks.get(name)
            if block is None:
                continue
            block.cell_ids = first + np.arange(block.n, dtype=np.int64)
            first += block.n
        n_cells = first
    out = _dataset(path, points, blocks, point_data, cell_data, field_data, n_cells)
    for attrs, count, what in ((point_data, points.shape[0], "POINT_DATA"), (cell_data, n_cells, "CELL_DATA")):
        for name, array in attrs.items():
            if array.shape[0] != count:
                raise ReadError(path, f"{what} array {name!r} has {array.shape[0]} values for {count} "
                                      f"{'points' if what == 'POINT_DATA' else 'cells'}",
                                element=f"{what.lower()} {name!r}")
    return out


def _legacy_array(cur: _Legacy, keyword: str, count: int, owner: str) -> np.ndarray:
    entry = cur.keyword_line()
    if entry is None or entry[0][0].upper() != keyword or len(entry[0]) < 2:
        raise cur.error(f"{owner}: expected '{keyword} <type>' (file version 5 cell arrays)")
    return cur.values(count, entry[0][1], f"{owner} {keyword}").astype(np.int64, copy=False)


def _legacy_field(cur: _Legacy, n_arrays: int, target: dict) -> None:
    _limit(cur.path, "max_cells", n_arrays, line=cur.line_number())
    for _ in range(n_arrays):  # bounded: each array needs a line of the file
        entry = cur.keyword_line()
        if entry is None:
            raise cur.error("FIELD: fewer arrays than announced")
        words, start = entry
        if words[0].upper() == "NULL_ARRAY":
            continue
        if len(words) < 4:
            raise cur.error(f"FIELD array needs 'name components tuples type', found {' '.join(words)[:60]!r}", start)
        name = words[0]
        components, tuples = cur.integer(words[1], f"FIELD {name}"), cur.integer(words[2], f"FIELD {name}")
        total = components * tuples
        _limit(cur.path, "max_cells", total, line=cur.line_number(start))
        if words[3].lower() in ("string", "utf8_string"):
            _skip_strings(cur, total, name)  # string arrays carry nothing vascmesh uses
            _skip_metadata(cur)
            continue
        if words[3].lower() == "variant":
            raise cur.error(f"FIELD array {name!r}: variant arrays are not supported", start)
        values = cur.values(total, words[3], f"FIELD array {name!r}")
        target[name] = values.reshape(tuples, components) if components > 1 else values
        _skip_metadata(cur)


def _skip_strings(cur: _Legacy, count: int, name: str) -> None:
    """Skip ``count`` strings of a legacy string array: one %-encoded line each (ASCII), or
    each prefixed by a 1, 2, 4 or 8-byte length whose two top bits give its size (binary)."""
    if count > len(cur.data) - cur.pos:
        raise cur.error(f"FIELD array {name!r}: {count:,} strings announced, the file has fewer bytes left")
    if not cur.binary:
        for _ in range(count):  # bounded by the check above: each string takes a line
            if cur.raw_line() is None:
                raise cur.error(f"FIELD array {name!r}: truncated string array")
        return
    data = cur.data
    for _ in range(count):  # bounded: each string takes at least one byte
        if cur.pos >= len(data):
            raise cur.error(f"FIELD array {name!r}: truncated string array")
        head = data[cur.pos]
        width = {3: 1, 2: 2, 1: 4, 0: 8}[head >> 6]
        if cur.pos + width > len(data):
            raise cur.error(f"FIELD array {name!r}: truncated string array")
        length = int.from_bytes(data[cur.pos:cur.pos + width], "big") & ((1 << (8 * width - 2)) - 1)
        cur.pos += width + length
        if cur.pos > len(data):
            raise cur.error(f"FIELD array {name!r}: a string runs past the end of the file")


def _skip_metadata(cur: _Legacy) -> None:
    saved = cur.pos
    try:
        entry = cur.keyword_line()
    except ReadError:
        entry = None
    if entry is not None and entry[0][0].upper() == "METADATA":
        while True:
            text = cur.raw_line()
            if text is None or not text.strip():
                return
    cur.pos = saved


def _legacy_attribute(cur: _Legacy, words: list[str], attributes) -> None:
    target, n, owner = attributes
    key = words[0].upper()
    _limit(cur.path, "max_cells" if owner == "CELL_DATA" else "max_points", n, line=cur.line_number())

    def name_type(min_words):
        if len(words) < min_words:
            raise cur.error(f"{key}: expected {min_words - 1} words after it, found {' '.join(words[1:])[:60]!r}")
        return words[1], words[2] if len(words) > 2 else "float"

    if key == "SCALARS":
        name, type_name = name_type(3)
        components = cur.integer(words[3], "SCALARS components") if len(words) > 3 else 1
        if not 1 <= components <= 4:
            raise cur.error(f"SCALARS {name}: {components} components (1 to 4 allowed)")
        saved = cur.pos
        try:
            entry = cur.keyword_line()
        except ReadError:
            entry = None
        if entry is None or entry[0][0].upper() != "LOOKUP_TABLE":
            cur.pos = saved  # LOOKUP_TABLE is optional in files written by some tools
        values = cur.values(n * components, type_name, f"SCALARS {name}")
    elif key in ("VECTORS", "NORMALS"):
        name, type_name = name_type(3)
        components = 3
        values = cur.values(n * 3, type_name, f"{key} {name}")
    elif key == "TEXTURE_COORDINATES":
        if len(words) < 4:
            raise cur.error("TEXTURE_COORDINATES needs a name, a dimension and a type")
        name, components, type_name = words[1], cur.integer(words[2], "TEXTURE_COORDINATES"), words[3]
        if not 1 <= components <= 3:
            raise cur.error(f"TEXTURE_COORDINATES {name}: dimension {components} (1 to 3 allowed)")
        values = cur.values(n * components, type_name, f"TEXTURE_COORDINATES {name}")
    elif key in ("TENSORS", "TENSORS6"):
        name, type_name = name_type(3)
        components = 9 if key == "TENSORS" else 6
        values = cur.values(n * components, type_name, f"{key} {name}")
    elif key == "COLOR_SCALARS":
        if len(words) < 3:
            raise cur.error("COLOR_SCALARS needs a name and a component count")
        name, components = words[1], cur.integer(words[2], "COLOR_SCALARS")
        if not 1 <= components <= 4:
            raise cur.error(f"COLOR_SCALARS {name}: {components} components (1 to 4 allowed)")
        values = cur.values(n * components, "unsigned_char" if cur.binary else "float", f"COLOR_SCALARS {name}")
    elif key == "LOOKUP_TABLE":
        if len(words) < 3:
            raise cur.error("LOOKUP_TABLE needs a name and a size")
        size = cur.integer(words[2], "LOOKUP_TABLE size")
        _limit(cur.path, "max_cells", size, line=cur.line_number())
        cur.values(4 * size, "unsigned_char" if cur.binary else "float", "LOOKUP_TABLE")
        return
    else:  # GLOBAL_IDS, PEDIGREE_IDS, EDGE_FLAGS: name type, one value per element
        name, type_name = name_type(3)
        components = 1
        values = cur.values(n, type_name, f"{key} {name}")
    target[name] = values.reshape(n, components) if components > 1 else values
    _skip_metadata(cur)


# ================================================================================ XML
_XML_TYPES = {"Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4", "UInt32": "u4",
              "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8", "vtkIdType": "i8"}
_XML_CELLS = (("Verts", "verts"), ("Lines", "lines"), ("Polys", "polys"), ("Strips", "strips"))


def _xml_tree(path, data: bytes):
    import xml.etree.ElementTree as ET

    head = data[:4096]
    if b"<!DOCTYPE" in data[:65536] or b"<!ENTITY" in data[:65536]:
        raise ReadError(path, "XML with a DOCTYPE or ENTITY declaration is refused (VTK files have none)",
                        element="<VTKFile>")
    if not head.lstrip().startswith(b"<"):
        raise ReadError(path, "not a VTK XML file (expected '<?xml' or '<VTKFile')", line=1)
    at = data.find(b"<AppendedData")
    text = data if at < 0 else data[:at] + b"</VTKFile>"
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line, column = exc.position
        reason = str(exc).split(": line ", 1)[0]
        raise ReadError(path, f"malformed XML, column {column}: {reason}", line=line) from None
    appended = None
    if at >= 0:
        close = data.find(b">", at)
        if close < 0:
            raise ReadError(path, "AppendedData tag is not closed", element="<AppendedData>")
        tag = data[at:close + 1].decode("ascii", errors="replace")
        encoding = re.search(r'encoding\s*=\s*"([^"]*)"', tag)
        underscore = data.find(b"_", close)
        if underscore < 0:
            raise ReadError(path, "AppendedData has no '_' marker", element="<AppendedData>")
        end = data.rfind(b"</AppendedData>")
        appended = (encoding.group(1) if encoding else "raw", underscore + 1, end if end > underscore else len(data))
    return root, appended


class _XmlArrays:
    """Decodes the DataArray elements of one VTK XML file."""

    def __init__(self, path, data: bytes, root, appended):
        self.path, self.data, self.appended = path, data, appended
        order = root.get("byte_order", "LittleEndian")
        if order not in ("LittleEndian", "BigEndian"):
            raise ReadError(path, f"byte_order {order!r}", element="<VTKFile>")
        self.endian = "<" if order == "LittleEndian" else ">"
        header = root.get("header_type", "UInt32")
        if header not in ("UInt32", "UInt64"):
            raise ReadError(path, f"header_type {header!r} (UInt32 or UInt64 expected)", element="<VTKFile>")
        self.header = np.dtype(self.endian + ("u4" if header == "UInt32" else "u8"))
        compressor = root.get("compressor")
        self.compressor = None
        if compressor:
            if "ZLib" in compressor:
                self.compressor = "zlib"
            elif "LZMA" in compressor:
                self.compressor = "lzma"
            else:
                raise ReadError(path, f"compressor {compressor!r} is not supported (zlib and LZMA are)",
                                element="<VTKFile>")
        self._decoded_appended = None

    def array(self, element, count: int, components: int | None, what: str) -> np.ndarray:
        """The values of a DataArray, checked to hold ``count`` tuples; (count,) or (count, k)."""
        type_name = element.get("type")
        code = _XML_TYPES.get(type_name)
        if code is None:
            raise ReadError(self.path, f"data type {type_name!r} is not supported", element=what)
        k = element.get("NumberOfComponents", "1")
        try:
            k = int(k)
        except ValueError:
            raise ReadError(self.path, f"NumberOfComponents {k!r} is not an integer", element=what) from None
        if k < 1 or k > 64:
            raise ReadError(self.path, f"NumberOfComponents {k} (1 to 64 allowed)", element=what)
        if components is not None and k != components:
            raise ReadError(self.path, f"{k} components, expected {components}", element=what)
        total = count * k
        _limit(self.path, "max_cells", total, element=what)
        dtype = np.dtype(self.endian + code)
        fmt = element.get("format", "ascii")
        if fmt == "ascii":
            text = (element.text or "").encode("ascii", errors="replace")
            parts = text.split()
            if len(parts) != total:
                raise ReadError(self.path, f"{len(parts)} ASCII values for {count} tuples x {k} components",
                                element=what)
            try:
                values = np.array(parts).astype(np.float64 if code[0] == "f" else np.int64) if total else \
                    np.zeros(0, np.dtype(code))
            except (ValueError, OverflowError):
                raise ReadError(self.path, "an ASCII value is not a number", element=what) from None
        elif fmt == "binary":
            text = "".join((element.text or "").split()).encode("ascii", errors="replace")
            raw = self._inline(text, total * dtype.itemsize, what)
            values = np.frombuffer(raw, dtype=dtype, count=total)
        elif fmt == "appended":
            if self.appended is None:
                raise ReadError(self.path, "format 'appended' but the file has no AppendedData", element=what)
            try:
                offset = int(element.get("offset", ""))
            except ValueError:
                raise ReadError(self.path, f"offset {element.get('offset')!r} is not an integer", element=what) \
                    from None
            raw = self._appended(offset, total * dtype.itemsize, what)
            values = np.frombuffer(raw, dtype=dtype, count=total)
        else:
            raise ReadError(self.path, f"format {fmt!r} (ascii, binary or appended expected)", element=what)
        values = values.astype(np.dtype(code), copy=False)
        return values.reshape(count, k) if k > 1 else values

    # -- binary blocks: [nbytes] data, or [nblocks, blocksize, lastsize, csize_1 .. csize_n] blocks
    def _block_sizes(self, header_values, expected: int, what: str):
        nblocks, block_size, last_size = (int(v) for v in header_values[:3])
        if nblocks == 0:
            total = 0
        else:
            last = last_size if last_size else block_size
            total = (nblocks - 1) * block_size + last
        if total != expected:
            raise ReadError(self.path, f"compressed data inflate to {total:,} bytes, the array needs {expected:,}",
                            element=what)
        return nblocks, block_size, last_size

    def _inflate(self, blocks: list[bytes], block_size: int, last_size: int, expected: int, what: str) -> bytes:
        out = bytearray()
        lim = limits.current()
        if expected > lim.max_inflated_bytes:
            raise ReadError(self.path, f"{expected:,} inflated bytes: {limits.exceeds('max_inflated_bytes', expected)}",
                            element=what)
        compressed = sum(len(b) for b in blocks)
        if expected > max(compressed, 1) * lim.max_compression_ratio and expected > (1 << 20):
            raise ReadError(self.path, f"{compressed:,} compressed bytes cannot inflate to {expected:,} (ratio above "
                                       f"max_compression_ratio = {lim.max_compression_ratio:g}; "
                                       f"{limits.how_to_raise('max_compression_ratio')})", element=what)
        import lzma

        for i, block in enumerate(blocks):
            size = block_size if (i < len(blocks) - 1 or not last_size) else last_size
            try:
                if self.compressor == "zlib":
                    inflater = zlib.decompressobj()
                    piece = inflater.decompress(block, size)
                else:
                    inflater = lzma.LZMADecompressor()
                    piece = inflater.decompress(block, size)
            except (zlib.error, lzma.LZMAError) as exc:
                raise ReadError(self.path, f"corrupt compressed block {i} ({exc})", element=what) from None
            if len(piece) != size:
                raise ReadError(self.path, f"compressed block {i} inflates to {len(piece):,} bytes, expected {size:,}",
                                element=what)
            out += piece
        return bytes(out)

    def _inline(self, text: bytes, expected: int, what: str) -> bytes:
        hs = self.header.itemsize
        try:
            if self.compressor is None:
                first = 4 * math.ceil(hs / 3)
                if text[:first].endswith(b"="):  # header encoded on its own, then the data
                    nbytes = int(np.frombuffer(base64.b64decode(text[:first]), self.header, count=1)[0])
                    raw = base64.b64decode(text[first:])
                else:
                    whole = base64.b64decode(text)
                    nbytes = int(np.frombuffer(whole[:hs], self.header, count=1)[0]) if len(whole) >= hs else -1
                    raw = whole[hs:]
                if nbytes != expected or len(raw) < expected:
                    raise ReadError(self.path, f"binary data of {max(nbytes, 0):,} bytes ({len(raw):,} present), the "
                                               f"array needs {expected:,}", element=what)
                return raw[:expected]
            first = 4 * math.ceil(3 * hs / 3)
            head3 = np.frombuffer(base64.b64decode(text[:first])[:3 * hs], self.header)
            if head3.shape[0] < 3:
                raise ReadError(self.path, "truncated compression header", element=what)
            nblocks = int(head3[0])
            _limit(self.path, "max_cells", nblocks, element=what)
            if 4 * math.ceil((3 + nblocks) * hs / 3) > len(text):
                raise ReadError(self.path, f"{nblocks:,} compressed blocks announced, the data is shorter", element=what)
            head_chars = 4 * math.ceil((3 + nblocks) * hs / 3)
            header = np.frombuffer(base64.b64decode(text[:head_chars])[:(3 + nblocks) * hs], self.header)
            nblocks, block_size, last_size = self._block_sizes(header, expected, what)
            sizes = header[3:3 + nblocks].astype(np.int64)
            body = base64.b64decode(text[head_chars:])
        except (binascii.Error, ValueError):
            raise ReadError(self.path, "invalid base64 data", element=what) from None
        if int(sizes.sum()) > len(body):
            raise ReadError(self.path, f"compressed blocks of {int(sizes.sum()):,} bytes, {len(body):,} present",
                            element=what)
        bounds = np.concatenate([[0], np.cumsum(sizes)])
        blocks = [body[bounds[i]:bounds[i + 1]] for i in range(nblocks)]
        return self._inflate(blocks, block_size, last_size, expected, what)

    def _appended(self, offset: int, expected: int, what: str) -> bytes:
        encoding, start, end = self.appended
        if encoding == "base64":
            if self._decoded_appended is None:
                # base64 appended data: each array is its own base64 run, offsets count characters
                self._decoded_appended = b"".join(self.data[start:end].split())
            text = self._decoded_appended
            if not 0 <= offset < len(text) or offset > len(text):
                raise ReadError(self.path, f"offset {offset:,} outside the {len(text):,} appended characters",
                                element=what)
            return self._inline(text[offset:], expected, what)
        if encoding != "raw":
            raise ReadError(self.path, f"AppendedData encoding {encoding!r}", element="<AppendedData>")
        data, hs = self.data, self.header.itemsize
        base = start + offset
        if offset < 0 or base + hs > len(data):
            raise ReadError(self.path, f"offset {offset:,} is past the end of the appended data "
                                       f"({len(data) - start:,} bytes)", element=what)
        if self.compressor is None:
            nbytes = int(np.frombuffer(data, self.header, count=1, offset=base)[0])
            if nbytes != expected:
                raise ReadError(self.path, f"appended block of {nbytes:,} bytes, the array needs {expected:,}",
                                element=what)
            if base + hs + nbytes > len(data):
                raise ReadError(self.path, f"appended block of {nbytes:,} bytes runs past the end of the file "
                                           "(truncated)", element=what)
            return data[base + hs:base + hs + nbytes]
        if base + 3 * hs > len(data):
            raise ReadError(self.path, "truncated compression header", element=what)
        nblocks = int(np.frombuffer(data, self.header, count=1, offset=base)[0])
        if base + (3 + nblocks) * hs > len(data):
            raise ReadError(self.path, f"{nblocks:,} compressed blocks announced, past the end of the file",
                            element=what)
        header = np.frombuffer(data, self.header, count=3 + nblocks, offset=base)
        nblocks, block_size, last_size = self._block_sizes(header, expected, what)
        sizes = header[3:].astype(np.int64)
        first = base + (3 + nblocks) * hs
        if first + int(sizes.sum()) > len(data):
            raise ReadError(self.path, f"compressed blocks of {int(sizes.sum()):,} bytes run past the end of the "
                                       "file (truncated)", element=what)
        bounds = first + np.concatenate([[0], np.cumsum(sizes)])
        blocks = [data[bounds[i]:bounds[i + 1]] for i in range(nblocks)]
        return self._inflate(blocks, block_size, last_size, expected, what)


def _int_attribute(path, element, name: str, what: str) -> int:
    text = element.get(name, "0")
    try:
        value = int(text)
    except ValueError:
        raise ReadError(path, f"{name}={text!r} is not an integer", element=what) from None
    if value < 0:
        raise ReadError(path, f"{name}={value} is negative", element=what)
    return value


def read_xml(path, data: bytes) -> VtkData:
    """Parse a VTK XML PolyData file (see the module docstring); ReadError on anything malformed."""
    root, appended = _xml_tree(path, data)
    if root.tag != "VTKFile":
        raise ReadError(path, f"root element <{root.tag[:40]}>, expected <VTKFile>", element=f"<{root.tag[:40]}>")
    if root.get("type") != "PolyData":
        raise ReadError(path, f"VTKFile type {root.get('type')!r}: only PolyData (.vtp) is read", element="<VTKFile>")
    grid = root.find("PolyData")
    if grid is None:
        raise ReadError(path, "no <PolyData> element", element="<VTKFile>")
    arrays = _XmlArrays(path, data, root, appended)
    pieces = grid.findall("Piece")
    if not pieces:
        raise ReadError(path, "no <Piece> element", element="<PolyData>")
    all_points, point_data, cell_data, piece_counts = [], [], [], []
    blocks = {name: [] for _, name in _XML_CELLS}
    point_base = cell_base = 0
    for p, piece in enumerate(pieces):
        where = f"piece {p}" if len(pieces) > 1 else "<Piece>"
        n_points = _int_attribute(path, piece, "NumberOfPoints", where)
        _limit(path, "max_points", n_points, element=where)
        counts = {}
        for tag, name in _XML_CELLS:
            counts[name] = _int_attribute(path, piece, f"NumberOf{tag}", where)
            _limit(path, "max_cells", counts[name], element=where)
        points_element = piece.find("Points/DataArray")
        if points_element is None:
            if n_points:
                raise ReadError(path, "no <Points> DataArray", element=where)
            points = np.zeros((0, 3))
        else:
            points = arrays.array(points_element, n_points, 3, f"{where} Points").astype(np.float64, copy=False)
        all_points.append(points.reshape(n_points, 3))
        first_id = cell_base
        piece_counts.append(counts)
        for tag, name in _XML_CELLS:
            n = counts[name]
            section = piece.find(tag)
            if n:
                if section is None:
                    raise ReadError(path, f"{n} {tag.lower()} announced but no <{tag}> element", element=where)
                by_name = {e.get("Name"): e for e in section.findall("DataArray")}
                if "offsets" not in by_name or "connectivity" not in by_name:
                    raise ReadError(path, f"<{tag}> needs 'connectivity' and 'offsets' arrays",
                                    element=f"{where} {tag}")
                ends = arrays.array(by_name["offsets"], n, 1, f"{where} {tag} offsets").astype(np.int64, copy=False)
                if (np.diff(ends) < 0).any() or int(ends[0]) < 0:
                    raise ReadError(path, "offsets must not decrease", element=f"{where} {tag} offsets")
                size = int(ends[-1])
                _limit(path, "max_cells", size, element=f"{where} {tag} connectivity")
                conn = arrays.array(by_name["connectivity"], size, 1, f"{where} {tag} connectivity")
                block = CellBlock(np.concatenate([[0], ends]), conn.astype(np.int64, copy=False),
                                  first_id + np.arange(n, dtype=np.int64))
                _check_block(path, block, n_points, f"{where} {tag}")
                block.connectivity = block.connectivity + point_base
                blocks[name].append(block)
            first_id += n
        n_piece_cells = sum(counts.values())
        point_data.append(_xml_data(arrays, piece.find("PointData"), n_points, f"{where} PointData"))
        cell_data.append(_xml_data(arrays, piece.find("CellData"), n_piece_cells, f"{where} CellData"))
        point_base += n_points
        cell_base += n_piece_cells
    field = {}
    field_element = grid.find("FieldData")
    if field_element is not None:
        for element in field_element.findall("DataArray"):
            name = element.get("Name") or "unnamed"
            if element.get("type") == "String":
                continue
            tuples = _int_attribute(path, element, "NumberOfTuples", f"FieldData {name!r}")
            field[name] = arrays.array(element, tuples, None, f"FieldData {name!r}")
    points = np.concatenate(all_points) if len(all_points) > 1 else all_points[0]
    # VTK numbers a polydata's cells verts, lines, polys, strips over all pieces (type first,
    # then piece): the pieces' cell data rows are reordered to that numbering.
    merged, order, first = {}, [], 0
    for _, name in _XML_CELLS:
        parts = blocks[name]
        for block in parts:
            order.append(block.cell_ids)
        if not parts:
            merged[name] = CellBlock.empty()
            continue
        offsets, total = [np.zeros(1, np.int64)], 0
        for block in parts:
            offsets.append(block.offsets[1:] + total)
            total += int(block.offsets[-1])
        n = sum(b.n for b in parts)
        merged[name] = CellBlock(np.concatenate(offsets), np.concatenate([b.connectivity for b in parts]),
                                 first + np.arange(n, dtype=np.int64))
        first += n
    cells = _merge_data(path, cell_data, "CellData")
    if len(pieces) > 1 and order:
        permutation = np.concatenate(order)
        cells = {name: array[permutation] for name, array in cells.items()}
    return _dataset(path, points, merged, _merge_data(path, point_data, "PointData"), cells, field, cell_base)


def _xml_data(arrays: _XmlArrays, element, count: int, what: str) -> dict:
    out = {}
    if element is None:
        return out
    for k, data_array in enumerate(element.findall("DataArray")):
        name = data_array.get("Name") or f"array {k}"
        if data_array.get("type") == "String":
            continue
        out[name] = arrays.array(data_array, count, None, f"{what} {name!r}")
    return out


def _merge_data(path, per_piece: list[dict], what: str) -> dict:
    if len(per_piece) == 1:
        return per_piece[0]
    names = set(per_piece[0])
    for d in per_piece[1:]:
        names &= set(d)
    out = {}
    for name in names:
        parts = [d[name] for d in per_piece]
        if len({p.shape[1:] for p in parts}) != 1:
            raise ReadError(path, f"{what} array {name!r} has different component counts in different pieces",
                            element=f"{what} {name!r}")
        out[name] = np.concatenate(parts)
    return out


def _dataset(path, points, blocks, point_data, cell_data, field_data, n_cells) -> VtkData:
    full = {}
    for name in ("verts", "lines", "polys", "strips"):
        block = blocks.get(name) or CellBlock.empty()
        if block.cell_ids.shape[0] != block.n:
            block.cell_ids = np.arange(block.n, dtype=np.int64)
        _check_block(path, block, points.shape[0], name)
        full[name] = block
    return VtkData(points, full["verts"], full["lines"], full["polys"], full["strips"], point_data, cell_data,
                   field_data, n_cells)


def read(path, data: bytes, suffix: str) -> VtkData:
    """Parse ``data`` (the bytes of ``path``) as legacy VTK (``.vtk``) or VTK XML PolyData (``.vtp``)."""
    if not data.strip():
        raise ReadError(path, "empty file", line=1)
    try:
        if suffix == ".vtp":
            return read_xml(path, data)
        return read_legacy(path, data)
    except MemoryError:
        raise ReadError(path, "not enough memory for the sizes the file announces") from None


# ============================================================================== writing
def _xml_type(array: np.ndarray) -> str:
    names = {v: k for k, v in _XML_TYPES.items() if k != "vtkIdType"}
    return names[array.dtype.str.lstrip("<>=|")]


def write_vtp(handle, points, lines=None, verts=None, point_data=None, cell_data=None, field_data=None,
              string_fields=None) -> None:
    """Write VTK XML PolyData (appended raw, UInt64 headers, little endian) to a binary ``handle``.

    Parameters
    ----------
    handle : a file opened for binary writing.
    points : (N, 3) float.
    lines, verts : optional ``(offsets, connectivity)`` with offsets (n + 1,) from 0.
    point_data, cell_data, field_data : name -> array ((n,) or (n, k)); cell arrays run
        over verts then lines, as VTK numbers polydata cells.
    string_fields : name -> list of str, written as ASCII string arrays in the field data.
    """
    blocks: list[np.ndarray] = []
    position = [0]

    def tag(name: str | None, array: np.ndarray, extra: str = "") -> str:
        array = np.ascontiguousarray(array)
        if array.dtype.byteorder == ">":
            array = array.astype(array.dtype.newbyteorder("<"))
        k = array.shape[1] if array.ndim == 2 else 1
        offset = position[0]
        blocks.append(array)
        position[0] += 8 + array.nbytes
        label = f' Name="{_xml_escape(name)}"' if name is not None else ""
        return (f'<DataArray type="{_xml_type(array)}"{label} NumberOfComponents="{k}" format="appended" '
                f'offset="{offset}"{extra}/>')

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    counts = {}
    cells_xml = []
    for tag_name, cells in (("Verts", verts), ("Lines", lines)):
        if cells is None:
            counts[tag_name] = 0
            continue
        offsets, conn = (np.asarray(c, dtype=np.int64) for c in cells)
        counts[tag_name] = offsets.shape[0] - 1
        cells_xml.append(f"<{tag_name}>{tag('connectivity', conn)}{tag('offsets', offsets[1:])}</{tag_name}>")
    field_xml = []
    for name, array in (field_data or {}).items():
        array = np.asarray(array)
        field_xml.append(tag(name, array, f' NumberOfTuples="{array.shape[0]}"'))
    for name, values in (string_fields or {}).items():
        codes = " ".join(" ".join(str(b) for b in (s.encode("utf-8") + b"\x00")) for s in values)
        field_xml.append(f'<DataArray type="String" Name="{_xml_escape(name)}" NumberOfTuples="{len(values)}" '
                         f'format="ascii">{codes}</DataArray>')
    pd = "".join(tag(n, np.asarray(a)) for n, a in (point_data or {}).items())
    cd = "".join(tag(n, np.asarray(a)) for n, a in (cell_data or {}).items())
    header = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
        f"<PolyData>\n<FieldData>{''.join(field_xml)}</FieldData>\n"
        f'<Piece NumberOfPoints="{points.shape[0]}" NumberOfVerts="{counts["Verts"]}" '
        f'NumberOfLines="{counts["Lines"]}" NumberOfStrips="0" NumberOfPolys="0">\n'
        f"<PointData>{pd}</PointData>\n<CellData>{cd}</CellData>\n"
        f"<Points>{tag(None, points)}</Points>\n{''.join(cells_xml)}\n"
        "</Piece>\n</PolyData>\n<AppendedData encoding=\"raw\">\n_"
    )
    # the blocks follow the order of the tag() calls, which is the order of their offsets
    handle.write(header.encode("utf-8"))
    for array in blocks:
        handle.write(np.uint64(array.nbytes).tobytes())
        handle.write(memoryview(array.reshape(-1)).cast("B"))
    handle.write(b"\n</AppendedData>\n</VTKFile>\n")


def _xml_escape(text: str) -> str:
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;"))


def write_legacy(handle, points, lines=None, point_data=None, cell_data=None, field_data=None) -> None:
    """Write legacy VTK 4.2 binary polydata (big endian) to a binary ``handle``.

    Parameters are those of :func:`write_vtp` (no vertex cells, no string arrays);
    one-component point / cell arrays are written as SCALARS, field data as FIELD.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    handle.write(b"# vtk DataFile Version 4.2\nvascmesh\nBINARY\nDATASET POLYDATA\n")
    if field_data:
        handle.write(f"FIELD FieldData {len(field_data)}\n".encode())
        for name, array in field_data.items():
            array = np.asarray(array)
            kind = "double" if array.dtype.kind == "f" else "int"
            handle.write(f"{name} 1 {array.shape[0]} {kind}\n".encode())
            handle.write(array.astype(">f8" if kind == "double" else ">i4").tobytes())
            handle.write(b"\n")
    handle.write(f"POINTS {points.shape[0]} double\n".encode())
    handle.write(points.astype(">f8").tobytes())
    handle.write(b"\n")
    n_cells = 0
    if lines is not None:
        offsets, conn = (np.asarray(c, dtype=np.int64) for c in lines)
        n_cells = offsets.shape[0] - 1
        if conn.size and int(conn.max()) >= 2**31:
            raise WriteError("legacy VTK stores point ids as int32: too many points")
        values = np.empty(n_cells + conn.shape[0], dtype=">i4")
        sizes = np.diff(offsets)
        starts = offsets[:-1] + np.arange(n_cells)
        values[starts] = sizes
        mask = np.ones(values.shape[0], dtype=bool)
        mask[starts] = False
        values[mask] = conn
        handle.write(f"LINES {n_cells} {values.shape[0]}\n".encode())
        handle.write(values.tobytes())
        handle.write(b"\n")

    def scalars(name, array):
        array = np.asarray(array)
        kind = "double" if array.dtype.kind == "f" else "int"
        data = array.astype(">f8" if kind == "double" else ">i4")
        handle.write(f"SCALARS {name} {kind} 1\nLOOKUP_TABLE default\n".encode())
        handle.write(data.tobytes())
        handle.write(b"\n")

    if cell_data and n_cells:
        handle.write(f"CELL_DATA {n_cells}\n".encode())
        for name, array in cell_data.items():
            scalars(name, array)
    if point_data:
        handle.write(f"POINT_DATA {points.shape[0]}\n".encode())
        for name, array in point_data.items():
            scalars(name, array)
