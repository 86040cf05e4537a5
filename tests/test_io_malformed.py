"""Malformed files for every reader: each raises ReadError naming the file and the line (or element).

Every case is written here; none may escape as a bare Python exception.
"""

from __future__ import annotations

import numpy as np
import pytest

import vascmesh.io as vio
from vascmesh.errors import ReadError, VascmeshError

GOOD_SWC = "# ok\n1 1 0 0 0 1.0 -1\n2 3 1 0 0 0.9 1\n3 3 2 0 0 0.8 2\n4 3 3 1 0 0.7 3\n"
GOOD_IDEAL = "0 10 1.2 5 0 -1\n1 10 1.0 5 40 0\n2 10 0.8 5 -30 0 15\n"
VTK_HEAD = "# vtk DataFile Version 3.0\ncase\nASCII\nDATASET POLYDATA\n"
GOOD_VTK = (VTK_HEAD + "POINTS 3 float\n0 0 0 1 0 0 2 0 0\nLINES 1 4\n3 0 1 2\n"
            "POINT_DATA 3\nSCALARS Radius float 1\nLOOKUP_TABLE default\n1 0.9 0.8\n")
GXL_NODE = '<node id="{}"><attr name=" position"><tup><float>{}</float><float>0</float><float>0</float></tup></attr></node>\n'
GXL_EDGE = '<edge id="{}" from="{}" to="{}"><attr name=" radius"><float>{}</float></attr></edge>\n'


def gxl(nodes=("a", "b"), edges=(("e", "a", "b", "1.0"),)):
    body = "".join(GXL_NODE.format(n, k) for k, n in enumerate(nodes)) + "".join(GXL_EDGE.format(*e) for e in edges)
    return f"<gxl><graph id=\"g\">\n{body}</graph></gxl>\n"


# (case id, files {name: text}, file read, match, the file the error must name, line, element)
CASES = [
    # --- SWC
    ("swc-truncated", {"t.swc": GOOD_SWC + "5 3 4 1\n"}, "t.swc", "expected 7 columns", "t.swc", 6, None),
    ("swc-text", {"t.swc": GOOD_SWC.replace("0.8 2", "abc 2")}, "t.swc", "not a number: 'abc'", "t.swc", 4, None),
    ("swc-missing-parent", {"t.swc": GOOD_SWC + "5 3 4 1 0 0.6 9\n"}, "t.swc", "parent 9 .* does not exist",
     "t.swc", 6, None),
    ("swc-nan", {"t.swc": GOOD_SWC.replace("3 1 0 0.7", "3 nan 0 0.7")}, "t.swc", "NaN", "t.swc", 5, None),
    ("swc-inf", {"t.swc": GOOD_SWC.replace("0.9 1", "inf 1")}, "t.swc", "NaN or inf", "t.swc", 3, None),
    ("swc-cycle", {"t.swc": GOOD_SWC + "5 3 0 1 0 1 6\n6 3 0 2 0 1 5\n"}, "t.swc", "cycle", "t.swc", 6, None),
    ("swc-empty", {"t.swc": ""}, "t.swc", "empty", "t.swc", None, None),
    ("swc-only-comments", {"t.swc": "# nothing\n\n#\n"}, "t.swc", "empty", "t.swc", None, None),
    ("swc-duplicate-id", {"t.swc": GOOD_SWC + "3 3 5 0 0 0.5 2\n"}, "t.swc", "duplicate id 3", "t.swc", 6, None),
    ("swc-negative-radius", {"t.swc": GOOD_SWC.replace("0.7 3", "-0.7 3")}, "t.swc", "negative radius",
     "t.swc", 5, None),
    ("swc-own-parent", {"t.swc": GOOD_SWC + "5 3 0 0 1 1 5\n"}, "t.swc", "own parent", "t.swc", 6, None),
    ("swc-float-id", {"t.swc": GOOD_SWC + "5.5 3 0 0 1 1 4\n"}, "t.swc", "integer", "t.swc", 6, None),
    # --- ideal network
    ("ideal-truncated", {"i.txt": GOOD_IDEAL + "3 10 0.8 5 20\n"}, "i.txt", "expected 6 or 7 columns",
     "i.txt", 4, None),
    ("ideal-too-long", {"i.txt": GOOD_IDEAL + "3 10 0.8 5 20 1 0 9\n"}, "i.txt", "found 8", "i.txt", 4, None),
    ("ideal-text", {"i.txt": GOOD_IDEAL.replace("40", "forty")}, "i.txt", "column 5 \\(angle_deg\\): 'forty'",
     "i.txt", 2, None),
    ("ideal-nan", {"i.txt": "# c\n" + GOOD_IDEAL.replace("1.0 5", "nan 5")}, "i.txt", "NaN", "i.txt", 3, None),
    ("ideal-missing-parent", {"i.txt": GOOD_IDEAL + "3 4 0.5 3 10 7\n"}, "i.txt", "parent branch 7", "i.txt", 4,
     None),
    ("ideal-negative-length", {"i.txt": GOOD_IDEAL.replace("1 10 1.0", "1 -10 1.0")}, "i.txt",
     "length must be positive", "i.txt", 2, None),
    ("ideal-negative-radius", {"i.txt": GOOD_IDEAL.replace("0.8 5", "-0.8 5")}, "i.txt",
     "radius must be positive", "i.txt", 3, None),
    ("ideal-one-point", {"i.txt": GOOD_IDEAL.replace("1.0 5", "1.0 1")}, "i.txt", "n_points must be at least 2",
     "i.txt", 2, None),
    ("ideal-fractional-points", {"i.txt": GOOD_IDEAL.replace("1.0 5", "1.0 5.5")}, "i.txt", "integer", "i.txt",
     2, None),
    ("ideal-duplicate-id", {"i.txt": GOOD_IDEAL + "1 3 0.5 3 10 0\n"}, "i.txt", "duplicate branch id 1",
     "i.txt", 4, None),
    ("ideal-two-roots", {"i.txt": GOOD_IDEAL + "5 3 0.5 3 0 -1\n"}, "i.txt", "second root", "i.txt", 4, None),
    ("ideal-no-root", {"i.txt": "1 3 0.5 3 10 2\n2 3 0.5 3 10 1\n"}, "i.txt", "no root", "i.txt", 1, None),
    ("ideal-cycle", {"i.txt": GOOD_IDEAL + "3 3 0.5 3 10 4\n4 3 0.5 3 10 3\n"}, "i.txt", "cycle", "i.txt", 4,
     None),
    ("ideal-empty", {"i.txt": "\n# only a comment\n"}, "i.txt", "empty", "i.txt", 1, None),
    # --- vascularmd node/edge pair
    ("pair-missing-partner", {"a_nds.txt": "0 0 0 1\n1 0 0 1\n"}, "a_nds.txt", "does not exist", "a_edg.txt",
     None, None),
    ("pair-truncated-node", {"a_nds.txt": "0 0 0 1\n1 0 0\n", "a_edg.txt": "0 1\n"}, "a_edg.txt",
     "expected 4 columns", "a_nds.txt", 2, None),
    ("pair-text", {"a_nds.txt": "0 0 0 1\n1 0 zero 1\n", "a_edg.txt": "0 1\n"}, "a_nds.txt", "'zero'",
     "a_nds.txt", 2, None),
    ("pair-nan", {"a_nds.txt": "0 0 0 1\n1 0 0 NaN\n", "a_edg.txt": "0 1\n"}, "a_nds.txt", "NaN", "a_nds.txt",
     2, None),
    ("pair-negative-radius", {"a_nds.txt": "0 0 0 1\n1 0 0 -1\n", "a_edg.txt": "0 1\n"}, "a_nds.txt",
     "negative radius", "a_nds.txt", 2, None),
    ("pair-missing-node", {"a_nds.txt": "0 0 0 1\n1 0 0 1\n", "a_edg.txt": "0 1\n1 2\n"}, "a_nds.txt",
     "out of range", "a_edg.txt", 2, None),
    ("pair-self-edge", {"a_nds.txt": "0 0 0 1\n1 0 0 1\n", "a_edg.txt": "0 1\n\n1 1\n"}, "a_nds.txt", "itself",
     "a_edg.txt", 3, None),
    ("pair-empty-edges", {"a_nds.txt": "0 0 0 1\n", "a_edg.txt": ""}, "a_nds.txt", "empty", "a_edg.txt", 1, None),
    # --- VesselGraph CSV
    ("csv-no-radius", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n1;1;0;0\n",
                       "edges.csv": "id;node1id;node2id\n0;0;1\n"}, "vertices.csv", "no radius column", "edges.csv",
     1, None),
    ("csv-truncated", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n1;1;0\n",
                       "edges.csv": "id;node1id;node2id;radius\n0;0;1;1\n"}, "edges.csv", "expected 4 fields",
     "vertices.csv", 3, None),
    ("csv-text", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n1;one;0;0\n",
                  "edges.csv": "id;node1id;node2id;radius\n0;0;1;1\n"}, "vertices.csv", "'one'", "vertices.csv", 3,
     None),
    ("csv-nan", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n1;1;0;0\n",
                 "edges.csv": "id;node1id;node2id;radius\n0;0;1;nan\n"}, "vertices.csv", "NaN", "edges.csv", 2, None),
    ("csv-missing-vertex", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n1;1;0;0\n",
                            "edges.csv": "id;node1id;node2id;radius\n0;0;1;1\n1;1;7;1\n"}, "edges.csv",
     "vertex 7 does not exist", "edges.csv", 3, None),
    ("csv-duplicate-id", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n0;1;0;0\n",
                          "edges.csv": "id;node1id;node2id;radius\n0;0;1;1\n"}, "edges.csv", "duplicate vertex id 0",
     "vertices.csv", 3, None),
    ("csv-negative-radius", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n1;1;0;0\n",
                             "edges.csv": "id;node1id;node2id;radius\n0;0;1;-2\n"}, "vertices.csv",
     "negative radius", "edges.csv", 2, None),
    ("csv-empty", {"vertices.csv": "", "edges.csv": "id;node1id;node2id;radius\n0;0;1;1\n"}, "edges.csv",
     "empty", "vertices.csv", 1, None),
    ("csv-missing-partner", {"vertices.csv": "id;pos_x;pos_y;pos_z\n0;0;0;0\n"}, "vertices.csv", "does not exist",
     "edges.csv", None, None),
    # --- VascuSynth GXL
    ("gxl-malformed-xml", {"t.gxl": gxl().replace("</graph>", "</grap>")}, "t.gxl", "malformed XML.*mismatched tag", "t.gxl", 5,
     None),
    ("gxl-truncated", {"t.gxl": gxl()[:-40]}, "t.gxl", "malformed XML", "t.gxl", 4, None),
    ("gxl-unknown-node", {"t.gxl": gxl(edges=(("e9", "a", "zz", "1"),))}, "t.gxl", "node zz does not exist",
     "t.gxl", None, "edge e9"),
    ("gxl-text-radius", {"t.gxl": gxl(edges=(("e1", "a", "b", "wide"),))}, "t.gxl", "numeric radius", "t.gxl",
     None, "edge e1"),
    ("gxl-negative-radius", {"t.gxl": gxl(edges=(("e1", "a", "b", "-1"),))}, "t.gxl", "negative", "t.gxl", None,
     "edge e1"),
    ("gxl-nan-position", {"t.gxl": gxl().replace("<float>1</float>", "<float>nan</float>", 1)}, "t.gxl",
     "not finite", "t.gxl", None, "node b"),
    ("gxl-duplicate-node", {"t.gxl": gxl(nodes=("a", "a"))}, "t.gxl", "duplicate", "t.gxl", None, "node a"),
    ("gxl-empty", {"t.gxl.xml": ""}, "t.gxl.xml", "empty", "t.gxl.xml", 1, None),
    # --- VTK legacy and XML
    ("vtk-empty", {"c.vtk": ""}, "c.vtk", "empty", "c.vtk", 1, None),
    ("vtk-not-vtk", {"c.vtk": "hello\nworld\n"}, "c.vtk", "not a legacy VTK file", "c.vtk", 1, None),
    ("vtk-not-polydata", {"c.vtk": VTK_HEAD.replace("POLYDATA", "STRUCTURED_POINTS")}, "c.vtk",
     "must be POLYDATA", "c.vtk", 4, None),
    ("vtk-truncated-points", {"c.vtk": VTK_HEAD + "POINTS 3 float\n0 0 0 1 0\n"}, "c.vtk", "POINTS: 9 values",
     "c.vtk", 6, None),
    ("vtk-nan-point", {"c.vtk": GOOD_VTK.replace("1 0 0 2", "nan 0 0 2")}, "c.vtk", "not finite", "c.vtk", None,
     "point 1"),
    ("vtk-negative-radius", {"c.vtk": GOOD_VTK.replace("1 0.9 0.8", "1 -0.9 0.8")}, "c.vtk", "negative radius",
     "c.vtk", None, "point 1 (Radius)"),
    ("vtk-no-lines", {"c.vtk": VTK_HEAD + "POINTS 2 float\n0 0 0 1 0 0\n"}, "c.vtk", "no line", "c.vtk", None,
     "LINES"),
    ("vtk-no-radius", {"c.vtk": GOOD_VTK.split("POINT_DATA")[0]}, "c.vtk", "no a radius array|no radius",
     "c.vtk", None, "point data"),
    ("vtp-garbage", {"c.vtp": "<VTKFile type='PolyData'><PolyData><Piece NumberOfPoints='2'>"}, "c.vtp",
     "malformed XML", "c.vtp", 1, None),
    ("vtp-not-xml", {"c.vtp": "binary junk"}, "c.vtp", "not a VTK XML file", "c.vtp", 1, None),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_malformed_file_raises_read_error(tmp_path, case):
    _, files, target, match, culprit, line, element = case
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(ReadError, match=match) as info:
        vio.read(tmp_path / target)
    error = info.value
    assert error.path is not None and error.path.name == culprit
    assert str(error).startswith(str(tmp_path / culprit))
    assert error.line == line
    if line is not None:
        assert f"line {line}" in str(error)
    if element is not None:
        assert error.element == element and element in str(error)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(ReadError, match="does not exist"):
        vio.read(tmp_path / "nope.vtp")
    with pytest.raises(ReadError, match="folder"):
        vio.read(tmp_path)


GOOD_FILES = {
    "t.swc": GOOD_SWC,
    "i.txt": GOOD_IDEAL,
    "c.vtk": GOOD_VTK,
    "t.gxl": gxl(nodes=("a", "b", "c"), edges=(("e1", "a", "b", "1"), ("e2", "b", "c", "0.5"))),
}


@pytest.mark.parametrize("name", sorted(GOOD_FILES))
def test_truncated_anywhere_never_crashes(tmp_path, name):
    """Cut a valid file at many byte offsets: the result is a Network or a VascmeshError, never a bare exception."""
    text = GOOD_FILES[name]
    vio.read(_write(tmp_path, name, text))  # the whole file is valid
    rng = np.random.default_rng(len(text))
    for cut in sorted(set(rng.integers(0, len(text), size=25).tolist()) | {0, 1, len(text) - 2}):
        try:
            vio.read(_write(tmp_path, name, text[:cut]))
        except VascmeshError:
            pass


def _write(folder, name, text):
    path = folder / name
    path.write_text(text)
    return path
