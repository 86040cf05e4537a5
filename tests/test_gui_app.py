"""The GUI in Debian's Chromium (Playwright, headless): load, panes, pick and drag, Update, Undo,
remove a branch by key, rotate by key, change lambda by key, Mesh, reload.

One GUI server (a subprocess) serves every test of this module, on a small planar tree
written by the test; the tests run in order and each leaves the session as the next
expects.  Every test asserts the server's state (``/vascmesh/api/session``) and the
pixels of a screenshot of the 3-D view.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import _gui as G

pytestmark = pytest.mark.skipif(G.skip_reason() is not None, reason=G.skip_reason() or "")

GREEN_INLET = (30, 160, 60)
BLUE_OUTLET = (40, 90, 220)
ORANGE_FURCATION = (240, 140, 20)
YELLOW_SELECTED = (255, 215, 0)
CURVE = (20, 90, 170)


@pytest.fixture(scope="module")
def gui():
    work = G.workdir("gui")
    source = G.write_tree(work)
    server = G.GuiServer(work, source, extra=["--new"])
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = G.launch(playwright)
        page = G.open_page(browser, server.url)
        try:
            yield {"server": server, "page": page, "source": source, "browser": browser}
        finally:
            browser.close()
            server.stop()
            shutil.rmtree(work.parent, ignore_errors=True)


def _branches(source):
    import vascmesh

    net = vascmesh.read(source)
    topo = net.topology()
    trunk_daughters = [b for b in range(topo.n_branches) if topo.branch_parent[b] == 0]
    lower = next(b for b in trunk_daughters if net.positions[topo.branch(b)[-1], 1] < 0)
    upper = next(b for b in trunk_daughters if net.positions[topo.branch(b)[-1], 1] > 0)
    middle = {b: int(topo.branch(b)[len(topo.branch(b)) // 2]) for b in range(topo.n_branches)}
    return net, lower, upper, middle


def _parent_angle(state, branch):
    for record in state["angles"]:
        if branch in record["daughter_branches"]:
            return record["parent_angles_deg"][record["daughter_branches"].index(branch)]
    raise AssertionError(f"branch {branch} starts at no furcation")


def _point_on_page(gui, point):
    projected = gui["server"].project(point=[int(point)])
    return G.to_page(gui["page"], projected["point"][0], projected["window_size"])


def _set_mode(gui, mode):
    gui["page"].click(f"#mode-{mode}")
    gui["server"].wait(lambda s: s["mode"] == mode, what=f"mode {mode}")


def test_load_example_and_toggle_each_pane(gui):
    server, page = gui["server"], gui["page"]
    net, *_ = _branches(gui["source"])
    state = server.state()
    assert state["n_points"] == net.n_points and state["n_branches"] == net.topology().n_branches == 5
    assert state["model_ready"] and state["n_vessels"] == 5
    G.settle(page)
    assert G.reddish_fraction(G.view_pixels(page)) > 0.01  # the data spheres
    checks = [("show_data", "data"), ("show_topology", "topology"), ("show_model", "model")]
    for key, layer in checks:
        before = server.state()["panes"][key]
        page.click(f"#cb-{key}")
        state = server.wait(lambda s: s["panes"][key] != before, what=f"{key} toggled")
        assert state["visible"][layer] == (not before)
    state = server.state()
    assert not state["panes"]["show_data"] and state["panes"]["show_topology"] and state["panes"]["show_model"]
    G.settle(page)
    pixels = G.view_pixels(page)
    assert G.reddish_fraction(pixels) < 0.002  # data hidden
    assert G.colour_fraction(pixels, GREEN_INLET, 45) > 1e-4  # topology: the inlet
    assert G.colour_fraction(pixels, BLUE_OUTLET, 45) > 1e-4  # the outlets
    assert G.colour_fraction(pixels, ORANGE_FURCATION, 45) > 1e-4  # the furcations
    assert G.colour_fraction(pixels, CURVE, 45) > 1e-4  # model: the spline curves
    page.click("#cb-show_data")
    page.click("#cb-show_model")
    state = server.wait(lambda s: s["panes"]["show_data"] and not s["panes"]["show_model"], what="panes back")
    assert state["visible"]["data"] and not state["visible"]["model"]


def test_pick_and_drag_a_point_update_undo(gui):
    server, page = gui["server"], gui["page"]
    net, *_ = _branches(gui["source"])
    _set_mode(gui, "data")
    point = 10  # on the trunk
    before = np.array(server.state()["positions"][point])
    start = _point_on_page(gui, point)
    G.drag(page, start, (start[0] + 10, start[1] - 70))
    state = server.wait(lambda s: s["pending"] == 1 and not s["dragging"], what="a pending move")
    assert state["selected_point"] == point
    moved = np.array(state["selected_point_xyz"])
    assert np.linalg.norm(moved - before) > 2.0 and abs(moved[2] - before[2]) < 1e-6  # in the view plane (z)
    assert np.allclose(state["positions"][point], before)  # not kept yet
    G.settle(page)
    pixels = G.view_pixels(page)
    assert G.colour_fraction(pixels, YELLOW_SELECTED, 40) > 5e-4  # the selected sphere
    page.click("#btn-update")
    state = server.wait(lambda s: s["history_length"] == 1 and s["pending"] == 0, what="Update")
    assert np.allclose(state["positions"][point], moved)
    server.wait(lambda s: s["model_ready"], what="the vessel refitted")
    page.focus("#view-wrap")
    page.keyboard.press("Control+z")
    state = server.wait(lambda s: s["history_length"] == 0, what="undo")
    assert np.allclose(state["positions"][point], before)
    assert state["can_redo"]


def test_remove_a_branch_by_key_drops_its_subtree(gui):
    from vascmesh import edit

    server, page = gui["server"], gui["page"]
    net, lower, upper, middle = _branches(gui["source"])
    _set_mode(gui, "topology")
    G.click(page, _point_on_page(gui, middle[lower]))
    state = server.wait(lambda s: s["selected_branch"] == lower, what="branch selected")
    subtree = len(net.topology().downstream_branches(lower))
    assert subtree == 3
    G.settle(page)
    pixels = G.view_pixels(page)
    assert G.colour_fraction(pixels, (220, 0, 180), 40) > 5e-5  # the selected branch in magenta
    page.focus("#view-wrap")
    page.keyboard.press("Delete")
    expected = edit.remove_branch(net, lower).network.topology().n_branches  # the core's own count
    state = server.wait(lambda s: s["n_branches"] == expected, what="branch removed")
    assert expected == 5 - subtree - 1  # the subtree goes; the furcation left goes, joining two branches
    G.settle(page)
    assert G.reddish_fraction(G.view_pixels(page)) > 0.003
    page.keyboard.press("Control+z")
    state = server.wait(lambda s: s["n_branches"] == 5, what="undo")
    assert not state["can_undo"] or state["history_length"] == 0


def test_rotate_by_r_ten_times(gui):
    server, page = gui["server"], gui["page"]
    net, lower, upper, middle = _branches(gui["source"])
    _set_mode(gui, "topology")
    state = server.state()
    assert np.allclose(state["view_direction"], [0, 0, -1], atol=1e-9)  # the tree lies in the view plane
    G.click(page, _point_on_page(gui, middle[lower]))
    state = server.wait(lambda s: s["selected_branch"] == lower, what="branch selected")
    angle0 = _parent_angle(state, lower)
    downstream0 = [r for r in state["angles"] if r["parent_branch"] == lower][0]
    length0 = state["history_length"]
    before = G.view_pixels(page)
    page.focus("#view-wrap")
    for _ in range(10):
        page.keyboard.press("r")
    step = np.degrees(0.1)
    state = server.wait(lambda s: abs(_parent_angle(s, lower) - angle0 - 10 * step) < 1e-6, what="10 rotations")
    assert state["history_length"] == length0 + 1  # ten presses, one undo step
    after_downstream = [r for r in state["angles"] if r["parent_branch"] == lower][0]
    assert np.allclose(after_downstream["daughter_angles_deg"], downstream0["daughter_angles_deg"], atol=1e-9)
    assert np.allclose(after_downstream["parent_angles_deg"], downstream0["parent_angles_deg"], atol=1e-9)
    G.settle(page)
    after = G.view_pixels(page)
    assert np.mean(np.any(np.abs(after.astype(int) - before.astype(int)) > 60, axis=2)) > 0.005  # the view changed
    page.keyboard.press("Control+z")
    server.wait(lambda s: abs(_parent_angle(s, lower) - angle0) < 1e-9, what="undo the rotation")


def test_change_lambda_by_key(gui):
    server, page = gui["server"], gui["page"]
    net, lower, upper, middle = _branches(gui["source"])
    _set_mode(gui, "model")
    G.settle(page)
    G.click(page, _point_on_page(gui, middle[upper]))
    state = server.wait(lambda s: s["selected_vessel"] == upper, what="vessel selected")
    lambda0, curve0 = state["lambda_s"], np.array(state["selected_curve"])
    lambda_r0 = state["lambda_r"]
    page.focus("#view-wrap")
    for _ in range(6):
        page.keyboard.press("+")
    expected = max(lambda0, 1e-4) * 2 ** 6  # six presses, each x 2
    state = server.wait(lambda s: abs(s["lambda_s"] - expected) <= 1e-9 * expected, what="lambda_s x 64")
    assert state["lambda_r"] == pytest.approx(lambda_r0, rel=1e-9)  # only the checked lambda
    assert np.abs(np.array(state["selected_curve"]) - curve0).max() > 0.01  # the curve moved
    G.settle(page)
    assert G.colour_fraction(G.view_pixels(page), (0, 170, 60), 40) > 2e-4  # the selected curve in green
    page.keyboard.press("0")  # back to AIC
    state = server.wait(lambda s: s["lambda_s"] == pytest.approx(lambda0, rel=1e-9), what="lambda_s back to AIC")


def test_mesh_in_background_with_quality_colours(gui):
    import vascmesh
    from vascmesh import mesh, model

    server, page = gui["server"], gui["page"]
    _set_mode(gui, "mesh")
    page.fill("#mesh-nodes", "16")
    page.fill("#mesh-density", "0.5")
    page.click("#cb-show_data")  # hide the spheres that cover the wall
    page.click("#btn-mesh")
    state = server.wait(lambda s: s["mesh_hexahedra"] > 0, timeout=120, what="the mesh")
    net = vascmesh.Network(np.array(state["positions"]), np.array(state["radii"]),
                           vascmesh.read(gui["source"]).edges)
    reference = mesh.build(model.fit(net), nodes=16, density=0.5, allow_invalid=True)
    assert state["mesh"]["hexahedra"] == reference.n_cells  # the core's count for the session's network
    assert state["mesh"]["params"]["nodes"] == 16
    assert state["mesh_faces"] == len(reference.boundary_faces)
    G.settle(page)
    pixels = G.view_pixels(page).astype(np.int64)
    greenish = (pixels[..., 1] > 120) & (pixels[..., 1] > pixels[..., 2] + 60)  # scaled Jacobian near 1
    assert np.mean(greenish) > 0.01
    page.click("#cb-show_data")
    server.wait(lambda s: s["panes"]["show_data"], what="data back")


def test_mesh_displays_and_quality_check(gui):
    server, page = gui["server"], gui["page"]
    assert server.state()["mesh_hexahedra"] > 0
    page.click("#cb-show_data")
    for display in ("wireframe", "section", "solid", "default"):
        page.evaluate(f"window.trame.state.set('mesh_display', {display!r})")
        state = server.wait(lambda s: s["mesh"]["display"] == display, what=f"display {display}")
        assert state["visible"]["mesh_cut"] == (display == "section")
    page.evaluate("window.trame.state.set('mesh_colour', 'check')")
    server.wait(lambda s: s["mesh"]["colour"] == "check", what="check colours")
    G.settle(page)
    pixels = G.view_pixels(page).astype(np.int64)
    plain = np.all(np.abs(pixels - [200, 205, 215]) < 40, axis=2)
    assert np.mean(plain) > 0.01 and G.reddish_fraction(pixels.astype(np.uint8)) < 0.001  # valid mesh: no red
    page.evaluate("window.trame.state.set('mesh_colour', 'quality')")
    page.click("#cb-show_data")
    server.wait(lambda s: s["panes"]["show_data"] and s["mesh"]["colour"] == "quality")


def test_point_edits_by_key_and_resampling(gui):
    server, page = gui["server"], gui["page"]
    _set_mode(gui, "data")
    first = server.wait(lambda s: not s["jobs"], timeout=60, what="no job running")
    n0, hexahedra0 = first["n_points"], first["mesh_hexahedra"]
    assert first["mesh_current"] and hexahedra0 > 0
    G.click(page, _point_on_page(gui, 12))
    server.wait(lambda s: s["selected_point"] is not None, what="a point selected")
    page.focus("#view-wrap")
    page.keyboard.press("a")
    state = server.wait(lambda s: s["n_points"] == n0 + 1, what="a point added")
    assert state["pending"] == 0  # a click selects, it does not move the point
    page.keyboard.press("Control+z")
    server.wait(lambda s: s["n_points"] == n0, what="undo the added point")
    G.click(page, _point_on_page(gui, 12))
    server.wait(lambda s: s["selected_point"] is not None)
    page.keyboard.press("Delete")
    server.wait(lambda s: s["n_points"] == n0 - 1, what="the point deleted")
    page.keyboard.press("Control+z")
    server.wait(lambda s: s["n_points"] == n0, what="undo the deletion")
    page.evaluate("window.trame.state.set('resample', 0.5)")
    state = server.wait(lambda s: s["n_points"] < 0.7 * n0, what="resampled")
    assert state["n_branches"] == 5
    page.evaluate("window.trame.state.set('resample', 1.0)")
    page.focus("#view-wrap")
    page.keyboard.press("Control+z")
    server.wait(lambda s: s["n_points"] == n0, what="undo the resampling")
    # each edit remeshed (auto remesh); after the undos the mesh is the first one again,
    # whether the edits' mesh jobs finished before the undos or not
    last = server.wait(lambda s: not s["jobs"], timeout=60, what="no job running")
    assert last["mesh_current"] and last["mesh_hexahedra"] == hexahedra0


def test_reload_finds_the_session(gui):
    server, page = gui["server"], gui["page"]
    # the undo that ended the last test left the state meshed before: no job may run on
    # (a mesh job of the undone state, finishing late, once replaced the mesh shown)
    state = server.wait(lambda s: not s["jobs"], timeout=60, what="no job running")
    assert state["mesh_current"]
    page.reload()
    page.wait_for_function("window.__frames.length > 0", timeout=60_000)
    G.settle(page)
    after = server.state()
    for key in ("n_points", "n_branches", "history_length", "mesh_hexahedra", "mode"):
        assert after[key] == state[key]
    assert np.allclose(after["positions"], state["positions"])
    assert np.allclose(after["camera"]["position"], state["camera"]["position"])
    assert "v-btn--active" in page.locator(f"#mode-{after['mode']}").get_attribute("class")  # the page's mode too
    pixels = G.view_pixels(page).astype(np.int64)
    assert np.mean((pixels[..., 1] > 120) & (pixels[..., 1] > pixels[..., 2] + 60)) > 0.01  # the mesh is back
