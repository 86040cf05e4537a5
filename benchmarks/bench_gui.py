"""GUI interaction figures, measured in Debian's Chromium (headless, Playwright) on BraVa P1.

Usage::

    .venv/bin/python benchmarks/bench_gui.py [--network FILE] [--no-mesh] [--no-local] [--json]

It starts ``vascmesh gui`` on the network (default ``../shared/data/centerlines/vascularmd/
P1_whole_brain_BraVa.swc``), drives the page like a user and prints, next to the issue's
targets:

1. data mode with the data, topology and model panes shown: select a sphere and drag it;
   for every mouse move, the time from the browser's pointer event to the first frame in
   which the selected (yellow) sphere is drawn under the pointer (the frames are decoded
   in the page and the yellow pixels located), median and 90th percentile (<= 150 ms);
2. topology mode: a branch with about 20 branches downstream, one ``r`` press: from the
   key event to the first frame whose pixels changed (<= 300 ms);
3. the mesh at ``--nodes 24 --density 0.5``: frames per second shown while the camera
   turns (>= 10), with the server's render times of the full surface and of its level of
   detail;
4. model mode: drag one control point; from the release to the frame showing the remeshed
   vessel (<= 0.5 s; today the whole mesh is rebuilt in the background);
5. the same mesh surface in a local (vtk.js, WebGL in the browser) view: frames per second
   while turning it, for the remote-or-local decision.

Figures depend on the load of the machine; run it alone.  Measured on this project's
2-core machine without a GPU (Mesa llvmpipe for the server, SwiftShader for the browser's
WebGL); see the GUI issue's closing note for the numbers.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
import _gui as G  # noqa: E402  (the browser tests' server / page helpers)

DEFAULT_NETWORK = REPO.parent / "shared" / "data" / "centerlines" / "vascularmd" / "P1_whole_brain_BraVa.swc"

# frame analysis in the page: every frame of the remote view is decoded into a canvas;
# the yellow (selected) sphere is located inside window.__track, or the frame is compared
# with the previous one (window.__diff)
PAGE_SCRIPT = """
window.__frames = []; window.__moves = []; window.__keys = []; window.__yellow = []; window.__changes = [];
window.__track = null; window.__diff = false; window.__prev = null;
document.addEventListener('pointermove', e => window.__moves.push([performance.now(), e.clientX, e.clientY]), true);
document.addEventListener('pointerup', e => window.__moves.push([performance.now(), e.clientX, e.clientY, 'up']), true);
document.addEventListener('keydown', e => window.__keys.push([performance.now(), e.key]), true);
document.addEventListener('load', e => {
  const img = e.target;
  if (img.tagName !== 'IMG' || !img.src.startsWith('blob:')) return;
  const t = performance.now();
  window.__frames.push(t);
  if (!window.__track && !window.__diff) return;
  const rect = img.getBoundingClientRect();
  const w = img.naturalWidth, h = img.naturalHeight, sx = w / rect.width, sy = h / rect.height;
  const c = window.__canvas || (window.__canvas = document.createElement('canvas'));
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  const ctx = c.getContext('2d', {willReadFrequently: true});
  ctx.drawImage(img, 0, 0);
  if (window.__track) {
    const b = window.__track;
    const x0 = Math.max(0, Math.floor((b[0] - rect.left) * sx)), y0 = Math.max(0, Math.floor((b[1] - rect.top) * sy));
    const x1 = Math.min(w, Math.ceil((b[2] - rect.left) * sx)), y1 = Math.min(h, Math.ceil((b[3] - rect.top) * sy));
    if (x1 <= x0 || y1 <= y0) return;
    const d = ctx.getImageData(x0, y0, x1 - x0, y1 - y0).data;
    let n = 0, sxp = 0, syp = 0;
    for (let y = 0; y < y1 - y0; y++) for (let x = 0; x < x1 - x0; x++) {
      const k = 4 * (y * (x1 - x0) + x);
      if (d[k] > 200 && d[k + 1] > 175 && d[k + 2] < 90) { n++; sxp += x; syp += y; }
    }
    if (n) window.__yellow.push([t, rect.left + (x0 + sxp / n) / sx, rect.top + (y0 + syp / n) / sy, n]);
  }
  if (window.__diff) {
    const d = ctx.getImageData(0, 0, w, h).data;
    if (window.__prev && window.__prev.length === d.length) {
      let changed = 0;
      for (let k = 0; k < d.length; k += 16) {
        if (Math.abs(d[k] - window.__prev[k]) + Math.abs(d[k + 1] - window.__prev[k + 1]) > 60) changed++;
      }
      window.__changes.push([t, changed]);
    }
    window.__prev = d;
  }
}, true);
"""


def _ms(values):
    values = [v for v in values if v is not None]
    if not values:
        return {"n": 0}
    return {"n": len(values), "median": round(statistics.median(values), 1),
            "p90": round(float(np.percentile(values, 90)), 1), "min": round(min(values), 1),
            "max": round(max(values), 1)}


def _front_points(server, page, network, margin_px=40):
    """Data points whose sphere nothing covers, inside the view, by distance to the view centre."""
    window = None
    display = []
    for start in range(0, network.n_points, 300):
        out = server.project(point=list(range(start, min(start + 300, network.n_points))))
        window = out["window_size"]
        display += out["point"]
    display = np.array(display)
    w, h = window
    inside = (display[:, 0] > margin_px) & (display[:, 0] < w - margin_px) & \
             (display[:, 1] > margin_px) & (display[:, 1] < h - margin_px)
    topo = network.topology()
    chain = (topo.in_degree == 1) & (topo.out_degree == 1)
    order = np.argsort(np.hypot(display[:, 0] - w / 2, display[:, 1] - h / 2))
    picked = []
    for p in order:
        if not (inside[p] and chain[p]):
            continue
        near = np.hypot(display[:, 0] - display[p, 0], display[:, 1] - display[p, 1]) < 30
        near[p] = False
        if (display[near, 2] < display[p, 2]).any():  # something nearer the camera close by on screen
            continue
        picked.append(int(p))
        if len(picked) >= 10:
            break
    return picked, display, window


def zoom(page, server, clicks: int = 6):
    """Zoom the view in around its centre with the mouse wheel (as a user does to edit)."""
    box = G.view_box(page)
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    before = server.state()["camera"]["position"]
    for _ in range(clicks):
        page.mouse.wheel(0, -120)
        page.wait_for_timeout(120)
    G.settle(page)
    return server.wait(lambda s: s["camera"]["position"] != before, what="the zoom")


def drag_round_trip(server, page, network, moves=30, gap_ms=110, step=(4.0, -3.0)):
    """Median time from a pointer move to the first frame with the dragged sphere under it."""
    page.click("#mode-data")
    server.wait(lambda s: s["mode"] == "data")
    zoom(page, server)
    candidates, display, window = _front_points(server, page, network)
    tried = []
    for point in candidates:
        start = G.to_page(page, display[point], window)
        end = (start[0] + moves * step[0], start[1] + moves * step[1])
        pad = 40
        page.evaluate(f"window.__track = [{min(start[0], end[0]) - pad}, {min(start[1], end[1]) - pad}, "
                      f"{max(start[0], end[0]) + pad}, {max(start[1], end[1]) + pad}]; window.__yellow = [];"
                      "window.__moves = [];")
        page.mouse.move(*start)
        page.mouse.down()
        for k in range(1, moves + 1):
            page.mouse.move(start[0] + k * step[0], start[1] + k * step[1])
            page.wait_for_timeout(gap_ms)
        page.wait_for_timeout(400)
        page.mouse.up()
        page.wait_for_timeout(300)
        state = server.state()
        yellow = page.evaluate("window.__yellow")
        events = [m for m in page.evaluate("window.__moves") if len(m) == 3]
        page.evaluate("window.__track = null")
        page.click("#btn-reset")
        server.wait(lambda s: s["pending"] == 0)
        if state["selected_point"] is None or not yellow:
            continue
        # a move is shown by the first frame after it with the sphere under that move's
        # position or a later one's (a frame may skip moves that came in quick succession)
        positions = np.array([[x, y] for _, x, y in events])
        latencies = []
        for k, (t, _, _) in enumerate(events[1:], start=1):
            hit = None
            for f in yellow:
                if f[0] > t and np.min(np.hypot(*(positions[k:] - [f[1], f[2]]).T)) <= 3.0:
                    hit = f
                    break
            latencies.append(hit[0] - t if hit is not None else None)
        found = [v for v in latencies if v is not None]
        tried.append({"point": state["selected_point"], "moves": len(latencies), "matched": len(found),
                      "frames_with_yellow": len(yellow), "first_moves": [[round(v, 1) for v in m] for m in events[:4]],
                      "first_yellow": [[round(v, 1) for v in f] for f in yellow[:6]]})
        if len(found) >= 0.8 * len(latencies):
            return {"point": state["selected_point"], "moves": len(latencies), "matched": len(found),
                    "round_trip_ms": _ms(found), "server_drag_step_ms": round(1000 * state["timings"].get(
                        "drag_step", float("nan")), 1)}
    return {"error": "no draggable sphere found", "tried": tried}


def rotate_key(server, page, network, presses=5):
    """Time from an r key press to the first changed frame, on a branch with ~20 downstream."""
    topo = network.topology()
    counts = np.array([len(topo.downstream_branches(b)) for b in range(topo.n_branches)])
    order = np.argsort(np.abs(counts - 20))
    page.click("#mode-topology")
    server.wait(lambda s: s["mode"] == "topology")
    G.settle(page)
    chosen = None
    for branch in order[:15]:
        pts = topo.branch(int(branch))
        for k in (len(pts) // 2, len(pts) // 3, 2 * len(pts) // 3):
            out = server.project(point=[int(pts[k])])
            G.click(page, G.to_page(page, out["point"][0], out["window_size"]))
            page.wait_for_timeout(250)
            if server.state()["selected_branch"] == int(branch):
                chosen = int(branch)
                break
        if chosen is not None:
            break
    if chosen is None:
        return {"error": "could not select a branch with ~20 downstream"}
    G.settle(page)
    page.focus("#view-wrap")
    page.evaluate("window.__diff = true; window.__changes = []; window.__keys = []; window.__prev = null;")
    page.wait_for_timeout(300)
    latencies = []
    for _ in range(presses):
        page.evaluate("window.__changes = []; window.__keys = [];")
        page.keyboard.press("r")
        page.wait_for_timeout(1500)
        key_t = page.evaluate("window.__keys")[0][0]
        changes = page.evaluate("window.__changes")
        hit = next((c for c in changes if c[0] > key_t and c[1] > 20), None)
        latencies.append(hit[0] - key_t if hit is not None else None)
    page.evaluate("window.__diff = false")
    state = server.state()
    return {"branch": chosen, "downstream_branches": int(counts[chosen]), "presses": presses,
            "key_to_frame_ms": _ms(latencies), "server_key_ms": round(1000 * state["timings"].get(
                "key:rotate_cw", float("nan")), 1), "history_length": state["history_length"]}


def mesh_and_rotate(server, page, seconds=4.0, gap_ms=30):
    """Mesh at 24 nodes / density 0.5, then count frames while the camera turns."""
    page.click("#mode-mesh")
    page.fill("#mesh-nodes", "24")
    page.fill("#mesh-density", "0.5")
    start = time.perf_counter()
    page.click("#btn-mesh")
    server.wait(lambda s: s["mesh_busy"], timeout=30, what="the mesh job")
    state = server.wait(lambda s: s["mesh_hexahedra"] > 0 and not s["mesh_busy"], timeout=900, what="the mesh")
    wall = time.perf_counter() - start
    for key in ("show_data", "show_topology", "show_model"):
        if state["panes"][key]:
            page.click(f"#cb-{key}")
    server.wait(lambda s: not any(s["panes"][k] for k in ("show_data", "show_topology", "show_model")))
    page.click("#mode-off")
    G.settle(page, quiet_ms=800)
    box = G.view_box(page)
    x0, y0 = box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.5
    page.mouse.move(x0, y0)
    page.mouse.down()
    n0 = G.frames(page)
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < seconds:
        k += 1
        page.mouse.move(x0 + 3 * (k % 120), y0 + np.sin(k / 10) * 20)
        page.wait_for_timeout(gap_ms)
    n1 = G.frames(page)
    elapsed = time.perf_counter() - t0
    page.mouse.up()
    G.settle(page)
    times = server.get("vascmesh/api/render-times?n=5")
    return {"hexahedra": state["mesh_hexahedra"], "surface_faces": state["mesh_faces"],
            "mesh_wall_s": round(wall, 1), "fps_while_rotating": round((n1 - n0) / elapsed, 1),
            "server_render_ms": {"still": _ms(times["still_ms"]), "in_motion": _ms(times["motion_ms"]),
                                 "lod_faces": times["lod_faces"], "window": times["window_size"]}}


def control_point_remesh(server, page, network, timeout=120):
    """Drag a control point (mesh shown); time from the release (the page's pointer-up) to the
    page showing the first frame the server published after remeshing the touched parts
    (the server's trace, ``VASCMESH_GUI_TRACE``, gives the remesh and frame times; the
    clocks are the same machine's)."""
    page.click("#cb-show_model")
    page.click("#mode-model")
    server.wait(lambda s: s["mode"] == "model" and s["panes"]["show_model"])
    page.click("#cb-model_controls")
    G.settle(page)
    origin = page.evaluate("performance.timeOrigin")
    n_vessels = server.state()["n_vessels"]
    for vessel in range(n_vessels):
        out = server.project(control=[f"{vessel}:2"])
        start = G.to_page(page, out["control"][0], out["window_size"])
        box = G.view_box(page)
        if not (box["x"] + 40 < start[0] < box["x"] + box["width"] - 40 and
                box["y"] + 40 < start[1] < box["y"] + box["height"] - 40):
            continue
        before = server.state()["history_length"]
        page.evaluate("window.__moves = []")
        G.drag(page, start, (start[0] + 12, start[1] - 8), steps=8, pause_ms=60)
        state = server.wait(lambda s: not s["dragging"], what="the release")
        if state["history_length"] == before:
            continue
        server.wait(lambda s: s["timings"].get("remesh_parts") is not None and not s["mesh_busy"], timeout=timeout)
        page.wait_for_timeout(2000)
        ups = [m for m in page.evaluate("window.__moves") if len(m) == 4]
        loads = [(origin + f) / 1000 for f in page.evaluate("window.__frames")]
        trace = [line.split() for line in server.log().splitlines() if line.startswith("trace ")]
        remeshed = [float(t[3]) for t in trace if t[1] == "remeshed"]
        frames = [float(t[2]) for t in trace if t[1] == "frame"]
        if not ups or not remeshed:
            return {"error": "no release or no remesh in the trace"}
        up = (origin + ups[-1][0]) / 1000
        done = remeshed[-1]
        first = next((f for f in frames if f > done), None)
        shown = next((t for t in loads if first is not None and t > first), None)
        state = server.state()
        return {"vessel": state["selected_control"], "server_remesh_parts_s": round(state["timings"]["remesh_parts"], 3),
                "release_to_remeshed_s": round(done - up, 3),
                "release_to_frame_published_s": round(first - up, 3) if first else None,
                "release_to_frame_shown_s": round(shown - up, 3) if shown else None}
    return {"error": "no control point in view"}


def local_view(browser, surface_path, seconds=4.0):
    """The mesh surface in a vtk.js (WebGL) view: frames drawn per second while turning it."""
    import subprocess

    port = G.free_port()
    process = subprocess.Popen([sys.executable, __file__, "--serve-local", str(surface_path), "--port", str(port)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        page = browser.new_page(viewport=G.VIEWPORT)
        page.add_init_script("""
          window.__draws = 0; window.__frames = 0; window.__drawn = false;
          for (const k of ['drawElements', 'drawArrays']) {
            const f = WebGL2RenderingContext.prototype[k];
            WebGL2RenderingContext.prototype[k] = function (...a) { window.__drawn = true; return f.apply(this, a); };
          }
          const loop = () => { if (window.__drawn) { window.__frames++; window.__drawn = false; }
                               requestAnimationFrame(loop); };
          requestAnimationFrame(loop);
        """)
        deadline = time.time() + 120
        while True:
            try:
                page.goto(f"http://127.0.0.1:{port}/")
                break
            except Exception:  # noqa: BLE001 - the server is still starting
                if time.time() > deadline:
                    raise
                time.sleep(1)
        start = time.perf_counter()
        page.wait_for_function("window.__frames > 0", timeout=180_000)
        first = time.perf_counter() - start
        page.wait_for_timeout(1500)
        box = page.locator("canvas").first.bounding_box()
        x0, y0 = box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.5
        page.mouse.move(x0, y0)
        page.mouse.down()
        n0 = page.evaluate("window.__frames")
        t0 = time.perf_counter()
        k = 0
        while time.perf_counter() - t0 < seconds:
            k += 1
            page.mouse.move(x0 + 3 * (k % 120), y0 + np.sin(k / 10) * 20)
            page.wait_for_timeout(30)
        n1 = page.evaluate("window.__frames")
        elapsed = time.perf_counter() - t0
        page.mouse.up()
        page.close()
        return {"first_frame_s": round(first, 1), "fps_while_rotating": round((n1 - n0) / elapsed, 1)}
    finally:
        process.terminate()
        process.wait(timeout=10)


def serve_local(surface_path, port):
    """A trame page showing a surface file in a vtk.js local view (for :func:`local_view`)."""
    import os

    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import vtk
    from trame.app import get_server
    from trame.ui.vuetify3 import VAppLayout
    from trame.widgets import vtk as vtk_widgets

    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(surface_path))
    reader.Update()
    mapper = vtk.vtkPolyDataMapper()
    mapper.SetInputConnection(reader.GetOutputPort())
    actor = vtk.vtkActor()
    actor.SetMapper(mapper)
    actor.GetProperty().SetColor(0.8, 0.82, 0.86)
    renderer = vtk.vtkRenderer()
    renderer.AddActor(actor)
    renderer.SetBackground(1, 1, 1)
    window = vtk.vtkRenderWindow()
    window.AddRenderer(renderer)
    window.OffScreenRenderingOn()
    interactor = vtk.vtkRenderWindowInteractor()
    interactor.SetRenderWindow(window)
    interactor.GetInteractorStyle().SetCurrentStyleToTrackballCamera()
    renderer.ResetCamera()
    server = get_server("bench-local", client_type="vue3")
    with VAppLayout(server, full_height=True):
        vtk_widgets.VtkLocalView(window, style="width: 100%; height: 100vh;")
    server.start(port=port, host="127.0.0.1", open_browser=False, show_connection_info=False)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--network", type=Path, default=DEFAULT_NETWORK)
    parser.add_argument("--no-mesh", action="store_true", help="skip the mesh figures (3, 4, 5)")
    parser.add_argument("--no-local", action="store_true", help="skip the local-rendering figure (5)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--local-only", type=Path, metavar="WALL.vtp",
                        help="only figure 5, on this surface file")
    parser.add_argument("--serve-local", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve_local:
        sys.argv = sys.argv[:1]
        serve_local(args.serve_local, args.port)
        return
    if args.local_only:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as playwright:
            browser = G.launch(playwright)
            print(json.dumps({"local_view": local_view(browser, args.local_only)}, indent=1))
            browser.close()
        return
    if not args.network.exists():
        print(f"network not found: {args.network} (../shared/data is needed)")
        return
    reason = G.skip_reason()
    if reason:
        print(reason)
        return
    import vascmesh
    from playwright.sync_api import sync_playwright

    network = vascmesh.read(args.network)
    results = {"network": args.network.name, "points": network.n_points,
               "branches": network.topology().n_branches}
    work = Path(tempfile.mkdtemp(prefix="bench-gui-")) / "work"
    work.mkdir()
    source = work / args.network.name
    shutil.copy(args.network, source)
    start = time.perf_counter()
    import os

    os.environ["VASCMESH_GUI_TRACE"] = "1"  # the server prints its remesh and frame times
    server = G.GuiServer(work, source, extra=["--new"], timeout=180)
    results["server_start_s"] = round(time.perf_counter() - start, 1)
    try:
        with sync_playwright() as playwright:
            browser = G.launch(playwright)
            page = browser.new_page(viewport=G.VIEWPORT)
            page.add_init_script(PAGE_SCRIPT)
            start = time.perf_counter()
            page.goto(server.url)
            page.wait_for_function("window.__frames.length > 0", timeout=120_000)
            results["first_frame_s"] = round(time.perf_counter() - start, 1)
            state = server.wait(lambda s: s["model_ready"], timeout=300, what="the model")
            results["fit_s"] = round(state["timings"].get("fit", float("nan")), 2)
            for key in ("show_topology", "show_model"):
                page.click(f"#cb-{key}")
            server.wait(lambda s: s["panes"]["show_topology"] and s["panes"]["show_model"])
            results["window_size"] = server.state()["window_size"]
            results["drag"] = drag_round_trip(server, page, network)
            print("drag", json.dumps(results["drag"]), flush=True)
            results["rotate"] = rotate_key(server, page, network)
            print("rotate", json.dumps(results["rotate"]), flush=True)
            page.focus("#view-wrap")
            page.keyboard.press("Control+z")
            if not args.no_mesh:
                results["mesh"] = mesh_and_rotate(server, page)
                print("mesh", json.dumps(results["mesh"]), flush=True)
                results["remesh"] = control_point_remesh(server, page, network)
                print("remesh", json.dumps(results["remesh"]), flush=True)
            page.close()
            server.stop()
            if not args.no_mesh and not args.no_local:
                from vascmesh.export import write_mesh
                from vascmesh.gui import engine

                wall = work / "wall.vtp"
                result = engine.mesh(engine.fit(network), engine.MeshParams(24, 0.5))
                write_mesh(result.mesh, wall, allow_invalid=True)
                results["local_view"] = local_view(browser, wall)
                print("local_view", json.dumps(results["local_view"]), flush=True)
            browser.close()
    finally:
        server.stop()
    targets = {"drag round trip median <= 150 ms": results.get("drag", {}).get("round_trip_ms", {}).get("median"),
               "rotate key to frame <= 300 ms": results.get("rotate", {}).get("key_to_frame_ms", {}).get("median"),
               "mesh fps while rotating >= 10": results.get("mesh", {}).get("fps_while_rotating"),
               "refit + remesh visible <= 0.5 s": results.get("remesh", {}).get("release_to_frame_shown_s"),
               "local (vtk.js) mesh fps": results.get("local_view", {}).get("fps_while_rotating")}
    results["targets"] = targets
    if args.json:
        print(json.dumps(results, indent=1))
        return
    print(json.dumps(results, indent=1))
    print("\ntarget                                measured")
    for name, value in targets.items():
        print(f"{name:38s} {value}")


if __name__ == "__main__":
    main()
