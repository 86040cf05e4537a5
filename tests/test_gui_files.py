"""The GUI's files in Debian's Chromium: export each format and read it back, import a NIfTI
image and see its slice, upload through the file picker, and find the session again after
the server crashed.

One GUI server per module (a subprocess, restarted once for the crash test).  Every test
asserts the server's state and files on disk; the image test also the screenshot pixels
in the slice's region.
"""

from __future__ import annotations

import shutil
import time

from pathlib import Path

import numpy as np
import pytest

import _gui as G

pytestmark = pytest.mark.skipif(G.skip_reason() is not None, reason=G.skip_reason() or "")


def _write_nifti(path: Path, network, spacing: float = 0.5) -> None:
    """A synthetic angiogram of ``network``: 1000 inside the lumen (distance to the centerline
    under the radius), 100 elsewhere, on a grid covering the network with 5 mm of margin."""
    import nibabel
    from scipy.spatial import cKDTree

    lo = network.positions.min(axis=0) - 5.0
    hi = network.positions.max(axis=0) + 5.0
    shape = np.ceil((hi - lo) / spacing).astype(int) + 1
    axes = [lo[k] + spacing * np.arange(shape[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # dense samples of the centerline with their radii
    a, b = network.positions[network.edges[:, 0]], network.positions[network.edges[:, 1]]
    t = np.linspace(0, 1, 9)[None, :, None]
    samples = (a[:, None] + t * (b - a)[:, None]).reshape(-1, 3)
    radii = np.repeat(0.5 * (network.radii[network.edges[:, 0]] + network.radii[network.edges[:, 1]]), 9)
    distance, nearest = cKDTree(samples).query(grid)
    data = np.where(distance <= radii[nearest], 1000.0, 100.0).reshape(*shape).astype(np.float32)
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = lo
    nibabel.save(nibabel.Nifti1Image(data, affine), str(path))


@pytest.fixture(scope="module")
def gui():
    import vascmesh

    work = G.workdir("gui-files")
    source = G.write_tree(work)
    _write_nifti(work / "angio.nii.gz", vascmesh.read(source))
    server = G.GuiServer(work, source, extra=["--new"])
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = G.launch(playwright)
        page = G.open_page(browser, server.url)
        handle = {"server": server, "page": page, "source": source, "work": work, "browser": browser}
        try:
            yield handle
        finally:
            browser.close()
            handle["server"].stop()
            shutil.rmtree(work.parent, ignore_errors=True)


def _choose(page, select_id: str, text: str) -> None:
    """Pick ``text`` in a Vuetify select."""
    page.click(f"#{select_id}", force=True)
    page.locator(".v-overlay-container .v-list-item").filter(has_text=text).first.click()
    page.wait_for_timeout(150)


def _trame(page, key):
    return page.evaluate(f"window.trame.state.get({key!r})")


def test_export_each_format_and_read_it_back(gui):
    import meshio
    import vtk

    import vascmesh
    from vascmesh.io.surface import read_surface

    server, page, work = gui["server"], gui["page"], gui["work"]
    page.click("#mode-mesh")
    page.fill("#mesh-nodes", "16")
    page.click("#btn-mesh")
    state = server.wait(lambda s: s["mesh_hexahedra"] > 0, timeout=120, what="the mesh")
    hexahedra, faces = state["mesh_hexahedra"], state["mesh_faces"]
    page.click("#drawer .v-expansion-panel-title >> nth=0")  # open the import / export panel
    exports = {
        "Centerline (SWC)": "out/centerline.swc",
        "Centerline (VTP polylines)": "out/centerline.vtp",
        "Model (VTP)": "out/model.vtp",
        "Wall surface (STL)": "out/wall.stl",
        "Wall surface (VTP)": "out/wall.vtp",
        "Volume mesh (VTU)": "out/mesh.vtu",
        "Volume mesh (Gmsh MSH)": "out/mesh.msh",
        "OpenFOAM case (folder)": "out/case",
    }
    for title, name in exports.items():
        _choose(page, "export-kind", title)
        page.fill("#export-name", name)
        page.click("#btn-export")
        page.wait_for_function(f"(window.trame.state.get('last_export') || '').startsWith({name!r})",
                               timeout=60_000)
        assert (work / name).exists(), title
    original = vascmesh.read(gui["source"])
    for name in ("out/centerline.swc", "out/centerline.vtp"):
        back = vascmesh.read(work / name)
        assert back.n_points == original.n_points and back.topology().n_branches == 5
        assert np.allclose(np.sort(back.positions, axis=0), np.sort(np.array(state["positions"]), axis=0), atol=1e-4)
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(work / "out/model.vtp"))
    reader.Update()
    kinds = reader.GetOutput().GetCellData().GetArray("kind")
    assert kinds is not None and reader.GetOutput().GetNumberOfCells() > 5
    stl = read_surface(work / "out/wall.stl")
    vtp = read_surface(work / "out/wall.vtp")  # quads, split in two triangles on reading
    assert len(stl.faces) == len(vtp.faces) and 0 < len(stl.faces) < 2 * faces  # the wall: no caps
    volume = meshio.read(work / "out/mesh.vtu")
    assert sum(len(c.data) for c in volume.cells if c.type == "hexahedron") == hexahedra
    gmsh = meshio.read(work / "out/mesh.msh")
    assert sum(len(c.data) for c in gmsh.cells if c.type == "hexahedron") == hexahedra
    owner = (work / "out/case/constant/polyMesh/owner").read_text(errors="replace")
    assert f"nCells:{hexahedra}" in owner.replace(" ", "")
    assert (work / "out/case/system/controlDict").exists()


def test_import_nifti_and_show_a_slice(gui):
    server, page = gui["server"], gui["page"]
    page.click("#mode-off")
    page.click("#cb-show_mesh")
    page.click("#cb-show_data")
    server.wait(lambda s: not s["panes"]["show_mesh"] and not s["panes"]["show_data"], what="panes off")
    _choose(page, "image-select", "angio.nii.gz")
    page.click("#btn-load-image")
    state = server.wait(lambda s: s.get("slice") is not None, timeout=60, what="the slice")
    assert state["image"] == "angio.nii.gz"
    assert np.allclose(state["slice"]["normal"], state["view_direction"], atol=1e-9)  # normal = view direction
    labels = state["slice"]["labels"]
    assert sorted([labels["left"][0], labels["right"][0]]) in (["L", "R"], ["A", "P"], ["I", "S"])
    G.settle(page)
    pixels = G.view_pixels(page)
    projected = server.project(world=[",".join(map(str, c)) for c in state["slice"]["corners"]])
    corners = np.array([G.to_page(page, xy, projected["window_size"]) for xy in projected["world"]])
    box = G.view_box(page)
    cx, cy = corners.mean(axis=0) - [box["x"], box["y"]]
    half = 0.25 * np.abs(corners - corners.mean(axis=0)).max(axis=0)
    region = pixels[int(cy - half[1]):int(cy + half[1]), int(cx - half[0]):int(cx + half[0])]
    dark = np.mean(np.all(region < 60, axis=2))  # tissue (100) under the window: black, not the white background
    bright = np.mean(np.all(region > 200, axis=2))  # the lumen (1000)
    assert region.size and dark > 0.3 and 0.01 < bright < 0.7 and dark + bright > 0.8
    assert page.locator("#slice-image").is_visible()
    assert page.locator("#label-top").inner_text() == labels["top"]
    # window / level: a narrow window at the tissue level whitens everything above it
    page.evaluate("window.trame.state.set('image_preset', 'manual')")
    page.evaluate("window.trame.state.set('image_level', 90); window.trame.state.set('image_width', 10)")
    server.wait(lambda s: s["slice"]["window"] == [85.0, 95.0], what="the new window")


def test_upload_through_the_file_picker(gui, tmp_path):
    import vascmesh

    server, page = gui["server"], gui["page"]
    upload = tmp_path / "uploaded_tube.txt"
    upload.write_text("# id length radius n_points angle_deg parent_id\n0 12 1.0 13 0 -1\n")
    page.set_input_files("#upload", str(upload))
    state = server.wait(lambda s: s["source"] == "uploaded_tube.txt", timeout=60, what="the upload opened")
    assert state["n_points"] == vascmesh.read(upload).n_points == 13
    assert (gui["work"] / "uploaded_tube.txt").read_bytes() == upload.read_bytes()


def test_session_survives_a_crash(gui):
    server, page = gui["server"], gui["page"]
    page.click("#mode-topology")
    server.wait(lambda s: s["mode"] == "topology")
    # the upload made a one-branch session: reopen the tree, edit, crash, restart
    page.evaluate("window.trame.state.set('import_name', 'tree.swc')")
    page.click("#btn-open")
    state = server.wait(lambda s: s["source"] == "tree.swc" and s["n_branches"] == 5, what="tree reopened")
    page.click("#mode-data")
    server.wait(lambda s: s["mode"] == "data")
    projected = server.project(point=[15])
    start = G.to_page(page, projected["point"][0], projected["window_size"])
    G.drag(page, start, (start[0], start[1] + 50))
    server.wait(lambda s: s["pending"] == 1 and not s["dragging"], what="pending")
    page.click("#btn-update")
    state = server.wait(lambda s: s["history_length"] == 1, what="update")
    page.wait_for_timeout(1600)  # the autosave follows a change by a second
    pid = gui["server"].process.pid
    children = [int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit() and _parent_of(d) == pid]
    gui["server"].kill()
    restarted = G.GuiServer(gui["work"], gui["source"])
    gui["server"] = restarted
    after = restarted.state()
    assert after["history_length"] == 1 and after["n_points"] == state["n_points"]
    assert np.allclose(after["positions"], state["positions"])
    assert np.allclose(after["camera"]["position"], state["camera"]["position"])
    assert after["image"] == "angio.nii.gz" and after["slice"] is not None
    assert any("restored" in m for m in after["messages"])
    fresh = G.open_page(gui["browser"], restarted.url)
    G.settle(fresh)
    assert G.non_background_fraction(G.view_pixels(fresh)) > 0.01
    fresh.close()
    # the killed server's job worker does not outlive it (it watches its parent)
    deadline = time.monotonic() + 10.0
    while any(Path(f"/proc/{c}").exists() and _state_of(c) != "Z" for c in children) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert children and not any(Path(f"/proc/{c}").exists() and _state_of(c) != "Z" for c in children)


def _parent_of(proc_dir: Path) -> int:
    try:
        return int((proc_dir / "stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


def _state_of(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "X"
