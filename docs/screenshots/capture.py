"""Capture the README's GUI screenshots (one per mode) in Debian's Chromium.

Usage::

    .venv/bin/python docs/screenshots/capture.py [--network FILE]

Opens the GUI on the ICA example of ``../shared/data`` (else the tests' planar tree),
with a synthetic angiogram of the network for the image slice, and writes
``docs/screenshots/{data,topology,model,mesh,image}.png`` (page screenshots reduced to
760 pixels wide and a 160-colour palette: a few tens of kB each).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from io import BytesIO
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "tests"))
import _gui as G  # noqa: E402

ICA = REPO.parent / "shared" / "data" / "centerlines" / "vascularmd" / "example_centerline_ICA.swc"


def save(page, name: str, width: int = 760) -> None:
    from PIL import Image

    image = Image.open(BytesIO(page.screenshot())).convert("RGB")
    image = image.resize((width, round(image.height * width / image.width)), Image.LANCZOS)
    image = image.quantize(160, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    image.save(HERE / f"{name}.png", optimize=True)
    print(f"{name}.png: {(HERE / f'{name}.png').stat().st_size // 1024} kB")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--network", type=Path, default=ICA if ICA.exists() else None)
    args = parser.parse_args()
    import vascmesh
    from playwright.sync_api import sync_playwright
    from test_gui_files import _write_nifti

    work = G.workdir("screenshots")
    if args.network is not None:
        source = work / args.network.name
        shutil.copy(args.network, source)
    else:
        source = G.write_tree(work)
    network = vascmesh.read(source)
    _write_nifti(work / "angio.nii.gz", network, spacing=0.25)
    server = G.GuiServer(work, source, extra=["--new"])
    try:
        with sync_playwright() as playwright:
            browser = G.launch(playwright)
            page = G.open_page(browser, server.url)
            server.wait(lambda s: s["model_ready"], timeout=120)
            # data: a point dragged, pending (orange / yellow)
            page.click("#mode-data")
            topo = network.topology()
            point = int(topo.branch(0)[len(topo.branch(0)) // 2])
            out = server.project(point=[point])
            start = G.to_page(page, out["point"][0], out["window_size"])
            G.drag(page, start, (start[0] + 25, start[1] - 30))
            server.wait(lambda s: s["pending"] == 1 and not s["dragging"])
            G.settle(page)
            save(page, "data")
            page.click("#btn-reset")
            # topology: key points, a selected branch, the angles
            page.click("#mode-topology")
            page.click("#cb-topo_angles")
            branch = int(topo.n_branches - 1)
            pts = topo.branch(branch)
            out = server.project(point=[int(pts[len(pts) // 2])])
            G.click(page, G.to_page(page, out["point"][0], out["window_size"]))
            page.click("#cb-show_data")
            G.settle(page)
            save(page, "topology")
            # model: curves, control points, furcation sections, model angles
            page.click("#cb-show_topology")
            page.click("#mode-model")
            for box in ("#cb-model_controls", "#cb-model_sections", "#cb-model_angles"):
                page.click(box)
            G.settle(page)
            save(page, "model")
            # mesh with quality colours
            for box in ("#cb-model_controls", "#cb-model_sections", "#cb-model_angles", "#cb-show_model"):
                page.click(box)
            page.click("#mode-mesh")
            page.fill("#mesh-nodes", "24")
            page.fill("#mesh-density", "0.5")
            page.click("#btn-mesh")
            server.wait(lambda s: s["mesh_hexahedra"] > 0, timeout=300)
            G.settle(page)
            save(page, "mesh")
            # image: the slice at the cursor, in 3-D and in the 2-D pane
            page.click("#cb-show_mesh")
            page.click("#cb-show_data")
            page.click("#mode-off")
            page.evaluate("window.trame.state.set('image_name', 'angio.nii.gz')")
            page.click("#btn-load-image")
            server.wait(lambda s: s.get("slice") is not None, timeout=60)
            G.settle(page)
            save(page, "image")
            browser.close()
    finally:
        server.stop()
        shutil.rmtree(work.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
