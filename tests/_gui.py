"""Helpers of the GUI's browser tests: a GUI server in a subprocess, Debian's Chromium through
Playwright (headless, never ``playwright install``), coordinates and pixels of the 3-D view."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np

CHROMIUM = os.environ.get("VASCMESH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 860}

# counts the frames the remote view shows: each one is an <img> whose blob source loads
FRAME_COUNTER = """
window.__frames = [];
document.addEventListener('load', e => {
  if (e.target.tagName === 'IMG' && e.target.src.startsWith('blob:')) window.__frames.push(performance.now());
}, true);
"""


def skip_reason() -> str | None:
    """Why the browser tests cannot run here, or None."""
    try:
        import playwright  # noqa: F401
        import trame  # noqa: F401
    except ImportError as exc:
        return f"GUI test dependencies missing: {exc}"
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        return f"no Chromium at {CHROMIUM} (make chromium installs Debian's)"
    return None


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class GuiServer:
    """``python -m vascmesh.gui FILE --workdir W --port P`` in a subprocess.

    Parameters
    ----------
    workdir : the working folder.  source : the file to open (or None).
    extra : more command-line arguments (e.g. ``["--new"]``).
    """

    def __init__(self, workdir, source=None, extra=(), timeout: float = 90.0):
        self.workdir = Path(workdir)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}/"
        args = [sys.executable, "-m", "vascmesh.gui"]
        if source is not None:
            args.append(str(source))
        args += ["--workdir", str(workdir), "--port", str(self.port), *extra]
        env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow", OPENBLAS_NUM_THREADS="1")
        self.log_path = self.workdir.parent / f"gui-server-{self.port}.log"
        self._log = open(self.log_path, "wb")
        self.process = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, env=env)
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"the GUI server exited: {self.log()}")
            try:
                self.state()
                return
            except OSError:
                time.sleep(0.3)
        self.stop()
        raise RuntimeError(f"the GUI server did not answer in {timeout} s: {self.log()}")

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")[-4000:]

    def get(self, path: str):
        try:
            with urllib.request.urlopen(self.url + path, timeout=60) as response:
                return json.loads(response.read())
        except TimeoutError as exc:
            raise TimeoutError(f"the GUI server did not answer {path} in 60 s; its log ends with:\n{self.log()}") from exc

    def state(self) -> dict:
        """The server's session summary (``/vascmesh/api/session``)."""
        return self.get("vascmesh/api/session")

    def project(self, **query) -> dict:
        from urllib.parse import urlencode

        return self.get("vascmesh/api/project?" + urlencode(query, doseq=True))

    def wait(self, predicate, timeout: float = 30.0, what: str = "the server state"):
        """Poll the state until ``predicate(state)`` is true; return that state."""
        deadline = time.time() + timeout
        state = None
        while time.time() < deadline:
            state = self.state()
            if predicate(state):
                return state
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what}; last state: "
                             f"{ {k: v for k, v in (state or {}).items() if not isinstance(v, list)} }")

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
        self._log.close()

    def kill(self) -> None:
        """End the server abruptly (a crash)."""
        self.process.kill()
        self.process.wait(timeout=10)
        self._log.close()


def workdir(prefix: str) -> Path:
    """A fresh working folder outside pytest's numbered temporary folders (which concurrent
    pytest runs of the same user rotate away, possibly under a running server)."""
    import tempfile

    root = Path(tempfile.mkdtemp(prefix=f"vascmesh-{prefix}-"))
    (root / "work").mkdir()
    return root / "work"


def launch(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def open_page(browser, url: str):
    """A page on the GUI, once the 3-D view shows its first frame."""
    page = browser.new_page(viewport=VIEWPORT)
    page.add_init_script(FRAME_COUNTER)
    page.goto(url)
    page.wait_for_function("window.__frames.length > 0", timeout=60_000)
    page.wait_for_timeout(300)
    return page


def frames(page) -> int:
    return page.evaluate("window.__frames.length")


def wait_frame(page, after: int, timeout: float = 10_000) -> None:
    """Wait until the view showed more than ``after`` frames."""
    page.wait_for_function(f"window.__frames.length > {after}", timeout=timeout)


def settle(page, quiet_ms: int = 400, timeout_ms: int = 10_000) -> None:
    """Wait until no new frame arrived for ``quiet_ms``."""
    deadline = time.time() + timeout_ms / 1000
    last = frames(page)
    quiet_since = time.time()
    while time.time() < deadline:
        page.wait_for_timeout(50)
        now = frames(page)
        if now != last:
            last, quiet_since = now, time.time()
        elif (time.time() - quiet_since) * 1000 >= quiet_ms:
            return


def view_box(page) -> dict:
    return page.locator("#view-wrap").bounding_box()


def to_page(page, display_xy, window_size) -> tuple[float, float]:
    """Page coordinates of a render-window display position (x right, y up, pixels)."""
    box = view_box(page)
    x, y = display_xy[0], display_xy[1]
    return (box["x"] + x * box["width"] / window_size[0],
            box["y"] + box["height"] - y * box["height"] / window_size[1])


def drag(page, start, end, steps: int = 12, pause_ms: int = 40) -> None:
    """Press at ``start``, move to ``end`` in steps (< 200 ms apart: the remote view ends a
    drag whose moves pause longer), release."""
    page.mouse.move(*start)
    page.mouse.down()
    for k in range(1, steps + 1):
        t = k / steps
        page.mouse.move(start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]))
        page.wait_for_timeout(pause_ms)
    page.mouse.up()


def click(page, xy) -> None:
    page.mouse.move(*xy)
    page.mouse.down()
    page.wait_for_timeout(60)
    page.mouse.up()


def view_pixels(page) -> np.ndarray:
    """(rows, cols, 3) uint8 screenshot of the 3-D view."""
    from io import BytesIO

    from PIL import Image

    png = page.locator("#view-wrap").screenshot()
    if os.environ.get("VASCMESH_GUI_SHOTS"):  # keep every screenshot the tests look at
        folder = Path(os.environ["VASCMESH_GUI_SHOTS"])
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"view-{len(list(folder.glob('view-*.png'))):03d}.png").write_bytes(png)
    return np.asarray(Image.open(BytesIO(png)).convert("RGB"))


def colour_fraction(pixels: np.ndarray, rgb, tolerance: int = 40) -> float:
    """Fraction of the pixels within ``tolerance`` (per channel) of colour ``rgb``."""
    diff = np.abs(pixels.astype(np.int64) - np.asarray(rgb, dtype=np.int64)[None, None, :])
    return float(np.mean(np.all(diff <= tolerance, axis=2)))


def reddish_fraction(pixels: np.ndarray) -> float:
    """Fraction of clearly red pixels (the data spheres, the invalid mesh cells)."""
    p = pixels.astype(np.int64)
    return float(np.mean((p[..., 0] > 120) & (p[..., 0] > 2 * p[..., 1] + 20) & (p[..., 0] > 2 * p[..., 2] + 20)))


def non_background_fraction(pixels: np.ndarray) -> float:
    """Fraction of pixels that are not the white background."""
    return float(np.mean(np.any(pixels < 235, axis=2)))


# A planar two-generation tree (mm): trunk along +x, daughter 1 at -35 deg carrying two
# daughters of its own, daughter 2 at +35 deg; in-plane jitter on the interior points so
# that smoothing changes the model's curves (a straight line is a spline at any lambda).
TREE = """# id length radius n_points angle_deg parent_id
0 20 2.0 21 0 -1
1 15 1.5 16 -35 0
2 15 1.5 16 35 0
3 10 1.0 11 30 1
4 10 1.0 11 -30 1
"""


def write_tree(folder, name: str = "tree.swc", jitter_mm: float = 0.15, seed: int = 3) -> Path:
    """Write :data:`TREE` with in-plane (y) jitter on the interior points as an SWC file."""
    import vascmesh

    folder = Path(folder)
    text = folder / "tree_ideal.txt"
    text.write_text(TREE)
    net = vascmesh.read(text)
    text.unlink()
    topo = net.topology()
    key = np.zeros(net.n_points, dtype=bool)
    key[np.concatenate([topo.inlets, topo.outlets, topo.furcations])] = True
    rng = np.random.default_rng(seed)
    positions = net.positions.copy()
    positions[~key, 1] += rng.normal(0.0, jitter_mm, int((~key).sum()))
    radii = net.radii * (1.0 + rng.normal(0.0, 0.03, net.n_points) * ~key)
    path = folder / name
    vascmesh.write(net.replace(positions=positions, radii=radii), path)
    return path
