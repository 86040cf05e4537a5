"""Hostile-file fuzzing for every reader and the CLI: seed corpus, mutations, reproducers, runner.

Shared by ``tests/test_fuzz_readers.py`` (a seeded sample that runs in about a minute)
and ``benchmarks/fuzz_corpus.py`` (the full campaign, >= 20 000 cases).

- :func:`seeds` builds small *valid* files of every format vascmesh reads
  (centerlines, surfaces, images), generated here, nothing committed;
- :func:`mutate` damages one of them (flipped, inserted, deleted, duplicated bytes,
  truncation, hostile numbers in place of numeric tokens, repeated or dropped lines,
  splices with another seed);
- :func:`reproducers` are the hostile files of issue 14, one case each, with the
  outcome they must have;
- :class:`Runner` runs cases in a worker subprocess under a memory limit
  (``RLIMIT_AS``) and a per-case time limit, so a segfault, an abort, a hang or a
  memory blow-up is caught and classified; the worker is restarted after each.

Outcomes: ``ok`` (accepted, and the result passes sanity checks: finite, bounded,
indices in range, every flow component has an inlet), ``error`` (a VascmeshError, or
a CLI exit 1/2 with a one-line ``error:`` message), ``wrong`` (accepted but insane),
``traceback``, ``memory`` (MemoryError / "not enough memory"), ``crash`` (the worker
died: a signal), ``hang`` (time limit).
"""

from __future__ import annotations

import dataclasses
import functools
import gzip
import io
import json
import os
import re
import select
import shutil
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
EXAMPLES = HERE.parent / "examples"
FAILURES = ("wrong", "traceback", "memory", "crash", "hang")


@dataclasses.dataclass
class Case:
    """One fuzz case: files to write into a fresh folder, the file to read, how to read it."""

    id: str
    files: dict  # name -> bytes
    target: str
    kind: str  # "network", "surface", "image", or "cli:<command>"
    expect: str | None = None  # for reproducers: "ok" or "error"
    check: str | None = None  # for reproducers: a named extra check of the accepted result


# ------------------------------------------------------------------------------ seeds
SWC = b"""# seed tree
1 1 0 0 0 1.2 -1
2 3 2 0 0 1.1 1
3 3 4 0 0 1.0 2
4 3 6 1 0 0.8 3
5 3 8 2 0 0.7 4
6 3 6 -1 0 0.8 3
7 3 8 -2 0 0.7 6
8 3 10 -3 0 0.6 7
"""
IDEAL = (EXAMPLES / "ideal_bifurcation.txt").read_bytes() if (EXAMPLES / "ideal_bifurcation.txt").exists() else \
    b"0 10 1.2 5 0 -1\n1 10 1.0 5 40 0\n2 10 0.8 5 -30 0 15\n"
NDS = b"0 0 0 1.2\n2 0 0 1.1\n4 0 0 1.0\n6 1 0 0.8\n8 2 0 0.7\n6 -1 0 0.8\n8 -2 0 0.7\n"
EDG = b"0 1\n1 2\n2 3\n3 4\n2 5\n5 6\n"
VERTICES = b"id;pos_x;pos_y;pos_z\n0;0;0;0\n1;2;0;0\n2;4;0;0\n3;6;1;0\n4;6;-1;0\n"
EDGES = b"id;node1id;node2id;avgRadiusAvg\n0;0;1;1.2\n1;1;2;1.1\n2;2;3;0.8\n3;2;4;0.8\n"


def _gxl() -> bytes:
    nodes = [(0, 50, 50), (2, 50, 50), (4, 51, 50), (4, 49, 50), (6, 52, 50)]
    edges = [(0, 1, 1.2), (1, 2, 0.8), (1, 3, 0.8), (2, 4, 0.6)]
    out = ['<gxl><graph id="g" edgemode=" directed">']
    for k, (x, y, z) in enumerate(nodes):
        out.append(f'<node id="n{k}"><attr name=" position"><tup><float>{x}</float><float>{y}</float>'
                   f'<float>{z}</float></tup></attr></node>')
    for k, (a, b, r) in enumerate(edges):
        out.append(f'<edge id="e{k}" from="n{a}" to="n{b}"><attr name=" radius"><float>{r}</float></attr>'
                   '<attr name=" flow"><float>1</float></attr></edge>')
    out.append("</graph></gxl>\n")
    return "\n".join(out).encode()


def _legacy_ascii_centerline() -> bytes:
    return (b"# vtk DataFile Version 3.0\nseed\nASCII\nDATASET POLYDATA\nPOINTS 7 float\n"
            b"0 0 0 2 0 0 4 0 0 6 1 0 8 2 0 6 -1 0 8 -2 0\nLINES 2 9\n5 0 1 2 3 4\n2 2 5\n"
            b"POINT_DATA 7\nSCALARS MaximumInscribedSphereRadius float 1\nLOOKUP_TABLE default\n"
            b"1.2 1.1 1.0 0.8 0.7 0.8 0.7\nFIELD FieldData 1\nEdgeArray 2 7 int\n0 0 0 0 0 0 0 0 0 0 0 0 0 0\n")


def _network_bytes(suffix: str) -> bytes:
    import vascmesh

    net = vascmesh.read(EXAMPLES / "ideal_bifurcation.txt")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"n{suffix}"
        vascmesh.write(net, path)
        return path.read_bytes()


def _vtk_writer_bytes(polydata, suffix: str, **settings) -> bytes:
    """Bytes of ``polydata`` written by VTK's own writers (the files other tools produce)."""
    import vtk

    with tempfile.TemporaryDirectory() as folder:
        path = str(Path(folder) / f"s{suffix}")
        if suffix == ".vtp":
            writer = vtk.vtkXMLPolyDataWriter()
            getattr(writer, f"SetDataModeTo{settings.get('mode', 'Binary')}")()
            if settings.get("compress") is False:
                writer.SetCompressorTypeToNone()
        elif suffix == ".vtk":
            writer = vtk.vtkPolyDataWriter()
            writer.SetFileVersion(settings.get("version", 42))
            writer.SetFileTypeToBinary() if settings.get("binary") else writer.SetFileTypeToASCII()
        elif suffix == ".ply":
            writer = vtk.vtkPLYWriter()
            writer.SetFileTypeToBinary() if settings.get("binary") else writer.SetFileTypeToASCII()
        else:
            writer = vtk.vtkOBJWriter()
        writer.SetInputData(polydata)
        writer.SetFileName(path)
        writer.Write()
        return Path(path).read_bytes()


def _tube_polydata(lines: bool = False):
    """A small closed-ish tube surface (triangles and quads) or its centerline polyline."""
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    n_around, n_along = 8, 5
    t = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0, 10, n_along)
    pts = np.stack([np.tile(np.cos(t), n_along), np.tile(np.sin(t), n_along), np.repeat(z, n_around)], axis=1)
    poly = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    if lines:
        pts = np.stack([np.zeros(6), np.zeros(6), np.linspace(0, 10, 6)], axis=1)
    points.SetData(numpy_to_vtk(pts, deep=True))
    poly.SetPoints(points)
    cells = vtk.vtkCellArray()
    if lines:
        cells.InsertNextCell(6, list(range(6)))
        poly.SetLines(cells)
        radius = numpy_to_vtk(np.linspace(1.2, 0.8, 6), deep=True)
        radius.SetName("MaximumInscribedSphereRadius")
        poly.GetPointData().AddArray(radius)
        return poly
    for j in range(n_along - 1):
        for i in range(n_around):
            a, b = j * n_around + i, j * n_around + (i + 1) % n_around
            c, d = b + n_around, a + n_around
            if i % 2:
                cells.InsertNextCell(4, [a, b, c, d])
            else:
                cells.InsertNextCell(3, [a, b, c])
                cells.InsertNextCell(3, [a, c, d])
    poly.SetPolys(cells)
    return poly


def _stl_ascii() -> bytes:
    out = ["solid seed"]
    tri = [((0, 0, 0), (1, 0, 0), (0, 1, 0)), ((1, 0, 0), (1, 1, 0), (0, 1, 0)), ((0, 0, 0), (0, 1, 0), (0, 0, 1))]
    for t in tri:
        out.append(" facet normal 0 0 1\n  outer loop")
        out.extend(f"   vertex {x} {y} {z}" for x, y, z in t)
        out.append("  endloop\n endfacet")
    out.append("endsolid seed\n")
    return "\n".join(out).encode()


def _stl_binary() -> bytes:
    record = np.zeros(3, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    record["v"] = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]],
                            [[0, 0, 0], [0, 1, 0], [0, 0, 1]]])
    return b"seed".ljust(80, b" ") + np.uint32(3).tobytes() + record.tobytes()


def _mha(compressed: bool = False, detached: bool = False) -> dict:
    data = (np.arange(4 * 5 * 6, dtype=np.int16) % 17).tobytes()
    head = ("ObjectType = Image\nNDims = 3\nDimSize = 4 5 6\nElementType = MET_SHORT\nElementSpacing = 0.5 0.5 1\n"
            "Offset = -1 -2 3\nTransformMatrix = 1 0 0 0 1 0 0 0 1\nBinaryData = True\nBinaryDataByteOrderMSB = False\n")
    if compressed:
        body = zlib.compress(data)
        head += f"CompressedData = True\nCompressedDataSize = {len(body)}\n"
        data = body
    if detached:
        return {"img.mhd": (head + "ElementDataFile = img.raw\n").encode(), "img.raw": data}
    return {"img.mha": (head + "ElementDataFile = LOCAL\n").encode() + data}


def _nrrd(encoding: str = "raw", detached: bool = False) -> dict:
    import bz2

    values = (np.arange(4 * 5 * 6, dtype=np.uint8) % 13)
    data = values.tobytes()
    if encoding == "gzip":
        data = gzip.compress(data)
    elif encoding == "bzip2":
        data = bz2.compress(data)
    elif encoding == "text":
        data = " ".join(str(v) for v in values).encode()
    elif encoding == "hex":
        data = data.hex().encode()
    head = (f"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 5 6\nencoding: {encoding}\nendian: little\n"
            "space: left-posterior-superior\nspace directions: (0.5,0,0) (0,0.5,0) (0,0,1)\n"
            "space origin: (1,2,3)\nkinds: domain domain domain\n")
    if detached:
        return {"img.nhdr": (head + "data file: img.raw\n\n").encode(), "img.raw": data}
    return {"img.nrrd": head.encode() + b"\n" + data}


def _nifti(gz: bool) -> dict:
    import nibabel as nib

    data = (np.arange(4 * 5 * 6, dtype=np.int16) % 11).reshape(4, 5, 6)
    affine = np.diag([0.5, 0.5, 1.0, 1.0])
    raw = nib.Nifti1Image(data, affine).to_bytes()
    return {"img.nii.gz": gzip.compress(raw)} if gz else {"img.nii": raw}


def seeds() -> list[Case]:
    """Small valid files of every format: the starting points of the mutations."""
    return [dataclasses.replace(c, files=dict(c.files)) for c in _seeds()]


@functools.lru_cache(maxsize=1)
def _seeds() -> tuple[Case, ...]:
    out = [
        Case("swc", {"t.swc": SWC}, "t.swc", "network"),
        Case("ideal", {"i.txt": IDEAL}, "i.txt", "network"),
        Case("pair", {"p_nds.txt": NDS, "p_edg.txt": EDG}, "p_nds.txt", "network"),
        Case("csv", {"vertices.csv": VERTICES, "edges.csv": EDGES}, "vertices.csv", "network"),
        Case("gxl", {"t.gxl": _gxl()}, "t.gxl", "network"),
        Case("vtk-ascii", {"c.vtk": _legacy_ascii_centerline()}, "c.vtk", "network"),
        Case("vtk-binary", {"c.vtk": _network_bytes(".vtk")}, "c.vtk", "network"),
        Case("vtp-appended", {"c.vtp": _network_bytes(".vtp")}, "c.vtp", "network"),
        Case("vtp-zlib", {"c.vtp": _vtk_writer_bytes(_tube_polydata(lines=True), ".vtp")}, "c.vtp", "network"),
        Case("vtk-51", {"c.vtk": _vtk_writer_bytes(_tube_polydata(lines=True), ".vtk", version=51, binary=True)},
             "c.vtk", "network"),
        Case("stl-ascii", {"s.stl": _stl_ascii()}, "s.stl", "surface"),
        Case("stl-binary", {"s.stl": _stl_binary()}, "s.stl", "surface"),
        Case("ply-ascii", {"s.ply": _vtk_writer_bytes(_tube_polydata(), ".ply")}, "s.ply", "surface"),
        Case("ply-binary", {"s.ply": _vtk_writer_bytes(_tube_polydata(), ".ply", binary=True)}, "s.ply", "surface"),
        Case("obj", {"s.obj": _vtk_writer_bytes(_tube_polydata(), ".obj")}, "s.obj", "surface"),
        Case("vtp-surface", {"s.vtp": _vtk_writer_bytes(_tube_polydata(), ".vtp", mode="Appended", compress=False)},
             "s.vtp", "surface"),
        Case("vtk-surface", {"s.vtk": _vtk_writer_bytes(_tube_polydata(), ".vtk", binary=True)}, "s.vtk", "surface"),
        Case("mha", _mha(), "img.mha", "image"),
        Case("mha-zlib", _mha(compressed=True), "img.mha", "image"),
        Case("mhd", _mha(detached=True), "img.mhd", "image"),
        Case("nrrd", _nrrd(), "img.nrrd", "image"),
        Case("nrrd-gzip", _nrrd("gzip"), "img.nrrd", "image"),
        Case("nrrd-bzip2", _nrrd("bzip2"), "img.nrrd", "image"),
        Case("nrrd-text", _nrrd("text"), "img.nrrd", "image"),
        Case("nrrd-hex", _nrrd("hex"), "img.nrrd", "image"),
        Case("nhdr", _nrrd(detached=True), "img.nhdr", "image"),
        Case("nii", _nifti(False), "img.nii", "image"),
        Case("nii-gz", _nifti(True), "img.nii.gz", "image"),
    ]
    return tuple(out)


# -------------------------------------------------------------------------- mutation
HOSTILE_NUMBERS = [b"0", b"-1", b"-3", b"1e9", b"1000000000", b"1e12", b"1e19", b"1e300", b"1e308", b"-1e308",
                   b"nan", b"inf", b"-inf", b"9223372036854775807", b"9223372036854775808", b"18446744073709551616",
                   b"4294967296", b"2147483648", b"65536", b"1.5", b"0.0000001", b"", b"abc", b"[/x]", b"%s%n",
                   b"1099511627776", b"-9223372036854775809", b"3", b"2"]
HOSTILE_LINES = [b"ElementDataFile = /dev/zero", b"ElementDataFile = ../x.raw", b"ElementDataFile = /etc/passwd",
                 b"ElementDataFile = LIST", b"ElementDataFile = x%09d.raw 1 1000000000 1", b"data file: /dev/zero",
                 b"data file: ../x.raw", b"line skip: 1000000000000", b"byte skip: 99999999", b"kinds: domain",
                 b"DimSize = 4294967296 4294967296 4294967296", b"sizes: 4294967296 4294967296 4294967296",
                 b"CompressedData = True", b"encoding: bzip2", b"LINES 1 4", b"POINTS 1000000000 float",
                 b"element vertex 1000000000", b"<!DOCTYPE x [<!ENTITY a \"aaaaaaaaaa\">]>", b"f 1/99/99 2 3",
                 b"CELLS 1 1000000000", b"FIELD FieldData 1000000000", b"METADATA", b"NDims = 100000000"]
_NUMBER = re.compile(rb"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def mutate(rng: np.random.Generator, data: bytes, others: list[bytes]) -> bytes:
    """One random damage of ``data`` (see the module docstring)."""
    n = len(data)
    kind = int(rng.integers(14))
    if n == 0:
        return bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
    if kind == 0:  # flip bytes
        out = bytearray(data)
        for _ in range(int(rng.integers(1, 8))):
            out[int(rng.integers(n))] = int(rng.integers(256))
        return bytes(out)
    if kind == 1:  # truncate
        return data[:int(rng.integers(n))]
    if kind == 2:  # insert random bytes
        at = int(rng.integers(n + 1))
        return data[:at] + bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8)) + data[at:]
    if kind == 3:  # delete a span
        at = int(rng.integers(n))
        return data[:at] + data[at + int(rng.integers(1, max(2, n // 4))):]
    if kind == 4:  # duplicate a span
        at = int(rng.integers(n))
        span = data[at:at + int(rng.integers(1, max(2, n // 3)))]
        return data[:at] + span * int(rng.integers(2, 6)) + data[at:]
    if kind in (5, 6, 7):  # hostile numbers in place of numeric tokens (in the text part)
        head = data[:4096]
        matches = list(_NUMBER.finditer(head))
        if not matches:
            return data[:int(rng.integers(n))]
        out = data
        for _ in range(int(rng.integers(1, 3))):
            m = matches[int(rng.integers(len(matches)))]
            value = HOSTILE_NUMBERS[int(rng.integers(len(HOSTILE_NUMBERS)))]
            out = out[:m.start()] + value + out[m.end():]
            break
        return out
    if kind in (12, 13):  # plausible numbers: scaled, negated or rounded (often still a valid file)
        matches = list(_NUMBER.finditer(data[:65536]))
        if not matches:
            return data
        out = bytearray()
        last = 0
        chosen = set(int(k) for k in rng.choice(len(matches), size=min(len(matches), int(rng.integers(1, 6))),
                                                replace=False))
        for k, m in enumerate(matches):
            if k not in chosen:
                continue
            try:
                value = float(m.group())
            except ValueError:
                continue
            if kind == 12:
                value *= float(10.0 ** rng.uniform(-2, 2)) * (-1 if rng.random() < 0.2 else 1)
                text = f"{value:.6g}".encode()
            else:
                text = str(int(round(value)) + int(rng.integers(-2, 3))).encode()
            out += data[last:m.start()] + text
            last = m.end()
        return bytes(out + data[last:])
    lines = data.split(b"\n")
    if kind == 8:  # hostile header line inserted
        at = int(rng.integers(min(len(lines), 12) + 1))
        lines.insert(at, HOSTILE_LINES[int(rng.integers(len(HOSTILE_LINES)))])
        return b"\n".join(lines)
    if kind == 9:  # drop or repeat a line
        at = int(rng.integers(len(lines)))
        if rng.random() < 0.5:
            del lines[at]
        else:
            lines[at:at] = [lines[at]] * int(rng.integers(1, 200))
        return b"\n".join(lines)
    if kind == 10:  # swap two lines
        a, b = (int(v) for v in rng.integers(len(lines), size=2))
        lines[a], lines[b] = lines[b], lines[a]
        return b"\n".join(lines)
    other = others[int(rng.integers(len(others)))] if others else data  # splice with another seed
    at = int(rng.integers(n))
    return data[:at] + other[int(rng.integers(max(len(other), 1))):]


def mutated_cases(count: int, seed: int = 0, base: list[Case] | None = None) -> list[Case]:
    """``count`` mutated cases, round robin over the seeds, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    base = base or seeds()
    pool = [b for c in base for b in c.files.values()]
    out = []
    for k in range(count):
        case = base[k % len(base)]
        files = dict(case.files)
        name = list(files)[int(rng.integers(len(files)))]  # damage one file of a pair / header + data
        data = files[name]
        for _ in range(int(rng.integers(1, 4))):
            data = mutate(rng, data, pool)
        files[name] = data
        out.append(Case(f"{case.id}#{k}", files, case.target, case.kind))
    return out


# ----------------------------------------------------------------------- reproducers
def reproducers() -> list[Case]:
    """The hostile files named in issue 14, each as its own small case with its required outcome."""
    return [dataclasses.replace(c, files=dict(c.files)) for c in _reproducers()]


@functools.lru_cache(maxsize=1)
def _reproducers() -> tuple[Case, ...]:
    H = b"# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\n"
    R = b"POINT_DATA 3\nSCALARS radius float 1\nLOOKUP_TABLE default\n1 1 1\n"
    P3 = b"POINTS 3 float\n0 0 0 1 0 0 2 0 0\n"

    def vtk(body: bytes, name="c.vtk") -> dict:
        return {name: H + body}

    def vtp(piece: str, lines: str = "") -> dict:
        return {"c.vtp": (f'<VTKFile type="PolyData" version="1.0"><PolyData><Piece {piece}>'
                          f'<Points><DataArray type="Float32" NumberOfComponents="3" format="ascii">0 0 0 1 0 0 2 0 0'
                          f'</DataArray></Points>{lines}<PointData><DataArray type="Float32" Name="radius" '
                          'format="ascii">1 1 1</DataArray></PointData></Piece></PolyData></VTKFile>').encode()}

    ply_head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    ply_body = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes() + bytes([3]) + \
        np.array([0, 1, 2], "<i4").tobytes()
    mha = ("ObjectType = Image\nNDims = 3\nDimSize = {dims}\nElementType = MET_UCHAR\nBinaryData = True\n"
           "{extra}ElementDataFile = {data}\n")

    def image(text: str, payload: bytes = b"", name="a.mha", **kw) -> dict:
        fields = {"dims": "4 4 4", "extra": "", "data": "LOCAL"}
        fields.update(kw)
        return {name: text.format(**fields).encode() + payload, "x.raw": bytes(64)}

    nrrd = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: {sizes}\nencoding: {enc}\n{extra}\n"

    def nrrd_case(data: bytes = bytes(64), name="a.nrrd", **kw) -> dict:
        fields = {"sizes": "4 4 4", "enc": "raw", "extra": ""}
        fields.update(kw)
        if fields["extra"]:
            fields["extra"] += "\n"
        return {name: nrrd.format(**fields).encode() + data, "x.raw": bytes(64)}

    import bz2

    cases = [
        # --- process crashes inside VTK
        Case("legacy-cell-1e9-points", vtk(P3 + b"LINES 1 4\n1000000000 0 1 2\n" + R), "c.vtk", "network", "error"),
        Case("vtp-points-1e12", vtp('NumberOfPoints="1e12" NumberOfLines="0"'), "c.vtp", "network", "error"),
        Case("vtp-points-10^12", vtp('NumberOfPoints="1000000000000" NumberOfLines="0"'), "c.vtp", "network",
             "error"),
        Case("vtp-offsets-2^40", vtp('NumberOfPoints="3" NumberOfLines="1"',
                                     '<Lines><DataArray type="Int64" Name="connectivity" format="ascii">0 1 2'
                                     '</DataArray><DataArray type="Int64" Name="offsets" format="ascii">'
                                     '1099511627776</DataArray></Lines>'), "c.vtp", "network", "error"),
        Case("ply-ascii-1e9-vertices", {"s.ply": b"ply\nformat ascii 1.0\nelement vertex 1000000000\nproperty float x\n"
                                                 b"property float y\nproperty float z\nelement face 1\nproperty list "
                                                 b"uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"},
             "s.ply", "surface", "error"),
        Case("ply-binary-vertex-too-many", {"s.ply": ply_head + ply_body}, "s.ply", "surface", "error"),
        Case("ply-binary-truncated-7", {"s.ply": (ply_head.replace(b"vertex 4", b"vertex 3") + ply_body)[:-7]},
             "s.ply", "surface", "error"),
        Case("obj-missing-texture-normal", {"s.obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
                                                     b"f 1/5/9 2/6/9 3/7/9\n"}, "s.obj", "surface", "ok", "one-triangle"),
        # --- tracebacks
        Case("coordinate-1e308", vtk(b"POINTS 3 float\n0 0 0 1e308 0 0 2 0 0\nLINES 1 4\n3 0 1 2\n" + R), "c.vtk",
             "network", "error"),
        Case("swc-coordinate-1e308", {"t.swc": b"1 1 0 0 0 1 -1\n2 3 1e308 0 0 1 1\n"}, "t.swc", "network", "error"),
        Case("polyline-point-3-of-3", vtk(P3 + b"LINES 1 4\n3 0 1 3\n" + R), "c.vtk", "network", "error"),
        Case("cell-size-minus-3", vtk(P3 + b"LINES 2 4\n-3 0 1 2\n" + R), "c.vtk", "network", "error"),
        Case("points-2-given-3", vtk(b"POINTS 2 float\n0 0 0 1 0 0 2 0 0\nLINES 1 4\n3 0 1 2\n" + R), "c.vtk",
             "network", "error"),
        Case("vtp-points-2-given-3", vtp('NumberOfPoints="2" NumberOfLines="0"'), "c.vtp", "network", "error"),
        Case("mha-dimsize-overflow", image(mha, dims="4294967296 4294967296 4294967296"), "a.mha", "image", "error"),
        Case("nrrd-sizes-overflow", nrrd_case(sizes="4294967296 4294967296 4294967296"), "a.nrrd", "image",
             "error"),
        Case("mha-list-binary", image(mha, bytes(range(256)) * 2, data="LIST",
                                      name="a.mhd"), "a.mhd", "image", "error"),
        Case("nrrd-kinds-short", nrrd_case(extra="kinds: domain domain"), "a.nrrd", "image", "error"),
        Case("swc-radius-1e308", {"t.swc": b"1 1 0 0 0 1e308 -1\n2 3 1 0 0 1 1\n"}, "t.swc", "network", "error"),
        Case("ideal-1e12-mm-vessel", {"i.txt": b"0 1e12 1 5 0 -1\n"}, "i.txt", "network", "error"),
        # --- memory bombs and hangs
        Case("ideal-23-bytes-1e9-points", {"i.txt": b"0 10 1.0 1000000000 0 -1\n"}, "i.txt", "network", "error"),
        Case("swc-radius-1e300", {"t.swc": b"1 1 0 0 0 1e300 -1\n2 3 1 0 0 1 1\n3 3 2 0 0 1 2\n"}, "t.swc",
             "network", "error"),
        Case("mha-zlib-bomb-small-header", image(mha, zlib.compress(bytes(64 << 20)), extra="CompressedData = True\n"),
             "a.mha", "image", "error"),
        Case("mha-zlib-claims-1GiB", image(mha, zlib.compress(bytes(1 << 20)), dims="1024 1024 1024",
                                           extra="CompressedData = True\n"), "a.mha", "image", "error"),
        Case("nrrd-bzip2-785-bytes-1GiB", nrrd_case(bz2.compress(bytes(1 << 26)), sizes="1024 1024 1024",
                                                    enc="bzip2"), "a.nrrd", "image", "error"),
        Case("mhd-dev-zero", image(mha, data="/dev/zero", name="a.mhd"), "a.mhd", "image", "error"),
        Case("mhd-pattern-1e9-names", image(mha, data="x%09d.raw 1 1000000000 1", name="a.mhd"), "a.mhd", "image",
             "error"),
        Case("nrrd-line-skip-1e12", nrrd_case(extra="line skip: 1000000000000"), "a.nrrd", "image", "error"),
        Case("ideal-200000-branches", {"i.txt": b"0 1 1 2 0 -1\n" + b"".join(
            b"%d 1 1 2 0 %d\n" % (k, k - 1) for k in range(1, 200_000))}, "i.txt", "network", "ok", "long-chain"),
        # --- security
        Case("mhd-etc-passwd", image(mha, data="/etc/passwd", name="a.mhd"), "a.mhd", "image", "error"),
        Case("mhd-dotdot", {"sub/a.mhd": mha.format(dims="4 4 4", extra="", data="../x.raw").encode(),
                            "x.raw": bytes(64)}, "sub/a.mhd", "image", "error"),
        Case("nhdr-etc-passwd", nrrd_case(b"", name="a.nhdr", extra="data file: /etc/passwd"), "a.nhdr", "image",
             "error"),
        Case("nhdr-dotdot", {"sub/a.nhdr": nrrd.format(sizes="4 4 4", enc="raw", extra="data file: ../x.raw\n").encode(),
                             "x.raw": bytes(64)}, "sub/a.nhdr", "image", "error"),
        # --- silently wrong acceptance
        Case("swc-parent-1e19", {"t.swc": b"1 1 0 0 0 1 -1\n2 3 1 0 0 1 1\n3 3 2 0 0 1 1e19\n"}, "t.swc",
             "network", "error"),
        Case("swc-ids-2^63", {"t.swc": b"9223372036854775807 1 0 0 0 1 -1\n9223372036854775808 3 1 0 0 1 "
                                       b"9223372036854775807\n"}, "t.swc", "network", "error"),
        Case("swc-ids-near-2^63", {"t.swc": b"9223372036854775807 1 0 0 0 1 -1\n9223372036854775806 3 1 0 0 1 "
                                            b"9223372036854775807\n"}, "t.swc", "network", "ok", "two-points"),
        Case("swc-point-on-root", {"t.swc": b"1 1 0 0 0 1 -1\n2 3 1 0 0 1 1\n3 3 1 1 0 1 2\n4 3 0 0 0 1 3\n"},
             "t.swc", "network", "error"),
        Case("csv-absent-vertex", {"vertices.csv": b"id;pos_x;pos_y;pos_z\n0;0;0;0\n1;1;0;0\n2;2;0;0\n",
                                   "edges.csv": b"id;node1id;node2id;radius\n0;0;1;1\n1;1;9223372036854775808;1\n"},
             "vertices.csv", "network", "error"),
        Case("csv-voxel-size-negative", {"vertices.csv": VERTICES, "edges.csv": EDGES}, "vertices.csv",
             "network:voxel_size_mm=-1", "error"),
        Case("csv-voxel-size-nan", {"vertices.csv": VERTICES, "edges.csv": EDGES}, "vertices.csv",
             "network:voxel_size_mm=nan", "error"),
        Case("gxl-directed-cycle", {"t.gxl": _gxl().replace(b'from="n0" to="n1"', b'from="n4" to="n1"')}, "t.gxl",
             "network", "error"),
        Case("gxl-radius-0-self-loop-parallel", {"t.gxl": _gxl().replace(b"<float>0.6</float>", b"<float>0</float>")
                                                 .replace(b"</graph>", b'<edge id="s" from="n2" to="n2"><attr name='
                                                          b'" radius"><float>1</float></attr></edge><edge id="p" '
                                                          b'from="n1" to="n2"><attr name=" radius"><float>0.8</float>'
                                                          b'</attr></edge></graph>')}, "t.gxl", "network", "ok",
             "gxl-repaired"),
        Case("stl-facets-4-and-2", {"s.stl": b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
                                             b"vertex 0 1 0\nvertex 1 1 0\nendloop\nendfacet\nfacet normal 0 0 1\n"
                                             b"outer loop\nvertex 0 0 1\nvertex 1 0 1\nendloop\nendfacet\n"
                                             b"endsolid x\n"}, "s.stl", "surface", "error"),
        Case("stl-cut-mid-file", {"s.stl": _stl_ascii()[:len(_stl_ascii()) // 2]}, "s.stl", "surface", "error"),
        Case("vtk-fewer-radii", vtk(P3 + b"LINES 1 4\n3 0 1 2\nPOINT_DATA 3\nSCALARS radius float 1\n"
                                         b"LOOKUP_TABLE default\n1 1\n"), "c.vtk", "network", "error"),
        Case("pair-upper-case-suffix", {"P_NDS.TXT": NDS, "P_EDG.TXT": EDG}, "P_NDS.TXT", "network", "ok",
             "seven-points"),
    ]
    return tuple(cases)


# ----------------------------------------------------------------------------- worker
def _sanity_network(net) -> str | None:
    from scipy import sparse
    from scipy.sparse import csgraph

    if not np.isfinite(net.positions).all() or np.abs(net.positions).max(initial=0) > 1e6:
        return "positions not finite or beyond 1e6 mm"
    if not np.isfinite(net.radii).all() or (net.radii < 0).any() or net.radii.max(initial=0) > 1e6:
        return "radii not finite, negative or beyond 1e6 mm"
    n, e = net.n_points, net.edges
    if n == 0:
        return "no point"
    if e.size and (e.min() < 0 or e.max() >= n):
        return "edge index out of range"
    graph = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    count, label = csgraph.connected_components(graph, directed=False)
    indegree = np.bincount(e[:, 1], minlength=n) if e.size else np.zeros(n, int)
    with_inlet = np.zeros(count, bool)
    with_inlet[label[indegree == 0]] = True
    if not with_inlet.all():
        return f"{int((~with_inlet).sum())} flow component(s) without an inlet (a directed cycle)"
    net.topology()
    return None


def _sanity_surface(surface) -> str | None:
    if surface.n_faces == 0 or not np.isfinite(surface.points).all():
        return "no face, or non-finite points"
    if surface.faces.min() < 0 or surface.faces.max() >= surface.n_points:
        return "face index out of range"
    return None


def _sanity_image(img) -> str | None:
    if img.data.ndim != 3 or not np.isfinite(img.affine).all():
        return "not 3-D, or non-finite affine"
    np.linalg.inv(img.affine)
    return None


def _check(name: str | None, result) -> str | None:
    if name == "one-triangle":
        return None if result.faces.tolist() == [[0, 1, 2]] else f"faces {result.faces.tolist()}"
    if name == "long-chain":
        # a straight chain of 200 000 unit branches: last point at x = 200 000
        return None if abs(result.positions[:, 0].max() - 200_000) < 1e-6 else "wrong chain geometry"
    if name == "two-points":
        return None if result.n_points == 2 and result.n_edges == 1 else "ids not kept apart"
    if name == "gxl-repaired":
        text = " ".join(result.warnings)
        ok = "self-loop" in text and "parallel" in text and "radius 0" in text and (result.radii > 0).all()
        return None if ok else f"GXL repairs missing: {result.warnings}"
    if name == "seven-points":
        return None if result.n_points == 7 else f"{result.n_points} points"
    return None


def _classify_cli(code, out: str, err: str) -> tuple[str, str]:
    text = out + err
    if "Traceback" in text:
        return "traceback", text[-600:]
    if "not enough memory" in text:
        return "memory", text[-300:]
    if code in (0, None):
        return "ok", ""
    if code in (1, 2) and ("error" in err.lower() or "Error" in text or "Usage" in text):
        return "error", err.strip().splitlines()[-1][:300] if err.strip() else ""
    return "traceback", f"exit {code}: {text[-600:]}"


def run_case(case_dir: Path, target: str, kind: str, check: str | None) -> tuple[str, str]:
    """Run one case in this process; returns (outcome, detail)."""
    import traceback

    import vascmesh
    from vascmesh.errors import VascmeshError

    path = case_dir / target
    try:
        if kind.startswith("cli:"):
            import contextlib

            from vascmesh.cli import main

            argv = [a.replace("{file}", str(path)).replace("{dir}", str(case_dir)) for a in json.loads(kind[4:])]
            out, err = io.StringIO(), io.StringIO()
            old = sys.argv
            sys.argv = ["vascmesh"] + argv
            code = 0
            try:
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    main()
            except SystemExit as exc:
                code = exc.code
            except BaseException:
                return "traceback", traceback.format_exc()[-800:]
            finally:
                sys.argv = old
            return _classify_cli(code, out.getvalue(), err.getvalue())
        options = {}
        if ":" in kind:
            kind, spec = kind.split(":", 1)
            key, value = spec.split("=", 1)
            options[key] = float(value)
        if kind == "network":
            result = vascmesh.read(path, **options)
            problem = _sanity_network(result)
        elif kind == "surface":
            from vascmesh.io.surface import read_surface

            result = read_surface(path)
            problem = _sanity_surface(result)
        else:
            from vascmesh import image

            result = image.load(path)
            problem = _sanity_image(result)
        problem = problem or _check(check, result)
        return ("wrong", problem) if problem else ("ok", "")
    except MemoryError:
        return "memory", "MemoryError"
    except VascmeshError as exc:
        text = str(exc)
        if "not enough memory" in text:
            return "memory", text[:300]
        return "error", text.splitlines()[0][:300] if text else type(exc).__name__
    except Exception:  # noqa: BLE001 - what the fuzz looks for
        return "traceback", traceback.format_exc()[-800:]


def worker() -> None:
    """Read one JSON job per stdin line, write ``DONE <json>`` per job on stdout."""
    import importlib

    # everything the jobs use is imported now, not inside a job's time, and all from one
    # snapshot of the sources (a long campaign must not mix module versions)
    for name in ("vascmesh", "vascmesh.cli", "vascmesh.pipeline", "vascmesh.io.surface", "vascmesh.image",
                 "vascmesh.extract.rosa", "vascmesh.mesh.build", "vascmesh.model", "vascmesh.export.openfoam",
                 "vascmesh.export.vtk", "vascmesh.mesh.correct", "vascmesh.mesh.quality"):
        try:
            importlib.import_module(name)
        except ImportError:
            pass

    out = sys.stdout
    for line in sys.stdin:
        job = json.loads(line)
        start = time.perf_counter()
        outcome, detail = run_case(Path(job["dir"]), job["target"], job["kind"], job.get("check"))
        out.write("DONE " + json.dumps({"id": job["id"], "outcome": outcome, "detail": detail,
                                        "seconds": time.perf_counter() - start}) + "\n")
        out.flush()


# ----------------------------------------------------------------------------- runner
def _limit_memory(limit_bytes: int):
    def apply():
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    return apply


class Runner:
    """Runs cases in a worker subprocess under a memory and a time limit (see the module docstring)."""

    def __init__(self, memory_bytes: int = 3 << 30, timeout: float = 20.0, root: Path | None = None):
        self.memory_bytes, self.timeout = memory_bytes, timeout
        self.root = Path(root or tempfile.mkdtemp(prefix="vascmesh-fuzz-"))
        self.proc = None
        self.buffer = b""
        self.restarts = 0

    def _start(self) -> None:
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   PYTHONFAULTHANDLER="0", COLUMNS="100")
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     preexec_fn=_limit_memory(self.memory_bytes), env=env, cwd=self.root)
        self.buffer = b""
        self.restarts += 1

    def _stop(self) -> None:
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            for stream in (self.proc.stdin, self.proc.stdout):
                try:
                    stream.close()
                except OSError:
                    pass
        self.proc = None

    def close(self) -> None:
        self._stop()
        shutil.rmtree(self.root, ignore_errors=True)

    def _line(self, deadline: float) -> bytes | None:
        fd = self.proc.stdout.fileno()
        while b"\n" not in self.buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], remaining)
            if not ready:
                return None
            chunk = os.read(fd, 65536)
            if not chunk:
                return b""
            self.buffer += chunk
        line, self.buffer = self.buffer.split(b"\n", 1)
        return line

    def run(self, case: Case, timeout: float | None = None) -> dict:
        """Run ``case``; returns ``{"id", "outcome", "detail", "seconds"}``."""
        folder = Path(tempfile.mkdtemp(dir=self.root))
        for name, data in case.files.items():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            (folder / name).write_bytes(data)
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        job = {"id": case.id, "dir": str(folder), "target": case.target, "kind": case.kind, "check": case.check}
        start = time.monotonic()
        try:
            self.proc.stdin.write((json.dumps(job) + "\n").encode())
            self.proc.stdin.flush()
            line = self._line(start + (timeout or self.timeout))
        except (BrokenPipeError, OSError):
            line = b""
        if line is None:
            self._stop()
            result = {"id": case.id, "outcome": "hang", "detail": f"no answer in {timeout or self.timeout:g} s",
                      "seconds": time.monotonic() - start}
        elif not line.startswith(b"DONE "):
            code = self.proc.wait()
            self._stop()
            result = {"id": case.id, "outcome": "crash",
                      "detail": f"worker exit {code}" + (f" (signal {-code})" if code < 0 else ""),
                      "seconds": time.monotonic() - start}
        else:
            result = json.loads(line[5:])
        shutil.rmtree(folder, ignore_errors=True)
        return result


def summarise(results: list[dict], cases: list[Case]) -> dict:
    """Per-reader (seed / reproducer family) counts of every outcome."""
    table: dict[str, dict[str, int]] = {}
    for case, result in zip(cases, results):
        family = case.id.split("#", 1)[0] if "#" in case.id else ("reproducer" if case.expect else case.id)
        if case.kind.startswith("cli:"):
            family = "cli " + json.loads(case.kind[4:])[0] + " " + family
        row = table.setdefault(family, {})
        row[result["outcome"]] = row.get(result["outcome"], 0) + 1
    return table


def cli_cases(base: list[Case], count: int, seed: int, commands=None) -> list[Case]:
    """Mutated files run through CLI commands (``info``, ``convert``, ``model``, ``mesh``, ``slice``, ``extract``)."""
    commands = commands or {
        "network": [["info", "{file}"], ["convert", "{file}", "{dir}/out.swc"], ["model", "{file}", "-o", "{dir}/m.vtp"],
                    ["mesh", "{file}", "-o", "{dir}/o.vtu", "--nodes", "8", "--density", "1"]],
        "surface": [["extract", "{file}", "-o", "{dir}/c.swc"]],
        "image": [["info", "{file}"], ["slice", "{file}", "--origin", "0,0,0", "--normal", "0,0,1", "-o",
                                       "{dir}/s.png"]],
    }
    rng = np.random.default_rng(seed + 1)
    centres = {}
    for case in base:  # slice through the middle of each seed image
        if case.kind == "image":
            with tempfile.TemporaryDirectory() as folder:
                for name, data in case.files.items():
                    (Path(folder) / name).write_bytes(data)
                from vascmesh import image

                bounds = image.load(Path(folder) / case.target).bounds_mm
                centres[case.id] = ",".join(f"{v:.6g}" for v in bounds.mean(axis=0))
    out = []
    for k, case in enumerate(mutated_cases(count, seed, base)):
        options = commands[case.kind.split(":")[0]]
        argv = options[int(rng.integers(len(options)))]
        family = case.id.split("#", 1)[0]
        argv = [centres.get(family, a) if a == "0,0,0" else a for a in argv]
        out.append(Case(case.id, case.files, case.target, "cli:" + json.dumps(argv)))
    return out


if __name__ == "__main__" and "--worker" in sys.argv:
    sys.path.insert(0, str(HERE))
    worker()
