"""The vascmesh browser application (trame): see, edit, model and mesh a network over its image.

Layout (the editor paper's Fig. 1): a 3-D view rendered on the server; an edit-mode
toggle (off / data / topology / model / mesh) with undo and redo in the top bar; a side
panel with the import / export fields, the four superimposable panes (data, topology,
model, mesh, each with its own controls) and the image bar; a 2-D slice pane with
orientation letters; a message bar (guidance, algorithm output, errors, and the mesh's
corrections, each flying the camera to its place).

Remote rendering (``VtkRemoteView``): picking and dragging go through the server's VTK
interactor, whose events the application intercepts (:mod:`vascmesh.gui.interaction`).  The
measurements behind the choice are in ``benchmarks/bench_gui.py``'s docstring.

State kept on the server survives a browser reload (a new page gets the same session);
the session is autosaved into the working folder after every change and restored when
the server restarts there, so a crash loses nothing either.
"""

from __future__ import annotations

import asyncio
import base64
import io
import math
import os
import time
from pathlib import Path

import numpy as np

from vascmesh import views
from vascmesh.errors import EditError, VascmeshError
from vascmesh.gui import engine
from vascmesh.gui.jobs import Worker
from vascmesh.gui.interaction import Interaction
from vascmesh.gui.keys import KeySettings
from vascmesh.gui.scene import Scene
from vascmesh.gui.session import Session
from vascmesh.gui.workdir import Workdir, WorkdirError

#: networks with fewer points are fitted in the server process (well under a second);
#: larger ones in the background worker
INLINE_FIT_POINTS = 1200
#: seconds between a change and its autosave
AUTOSAVE_DELAY_S = 1.0
#: seconds between the last of a burst of data edits and the model's refit
MODEL_DELAY_S = 0.15
#: faces of the mesh's level of detail (drawn while the camera moves)
LOD_TARGET_FACES = 30_000
#: seconds between the coarse frame after a remesh and the frame of the whole surface
FULL_FRAME_DELAY_S = 0.15
#: frames rendered during a camera motion or a drag have this fraction of the view's
#: size (the browser scales them up): llvmpipe's cost is mostly per pixel for the splats
#: and the JPEG encoding (BraVa P1, three panes: 78 ms at 910 x 680, 40 ms at half size)
INTERACTIVE_RATIO = 0.5
#: VASCMESH_GUI_TRACE=1 prints the time of each drag step (for benchmarks)
TRACE = bool(os.environ.get("VASCMESH_GUI_TRACE"))
#: meshes kept with their states for an undo / redo (each a whole mesh's parts)
RECENT_MESHES = 2

CENTERLINE_SUFFIXES = (".swc", ".vtp", ".vtk", ".txt", ".csv", ".gxl.xml", ".stl", ".ply", ".obj")
IMAGE_SUFFIXES = (".nii", ".nii.gz", ".mha", ".mhd", ".nrrd", ".nhdr")
SURFACE_SUFFIXES = (".stl", ".vtp", ".vtk", ".ply", ".obj")

# state defaults of the views (saved with the session)
DISPLAY_DEFAULTS = {
    "mode": "off",
    "show_data": True, "data_opacity": 1.0, "data_size": 1.0, "resample": 1.0,
    "show_topology": False, "topo_opacity": 1.0, "topo_size": 1.0, "topo_angles": False,
    "show_model": False, "model_opacity": 1.0, "model_size": 1.0, "model_controls": False,
    "model_sections": False, "model_angles": False, "smooth_s": True, "smooth_r": False,
    "show_mesh": False, "mesh_opacity": 1.0, "mesh_display": "default", "mesh_colour": "quality",
    "mesh_parts_only": False, "auto_remesh": True,
    "mesh_nodes": 24, "mesh_density": 0.5, "mesh_layers": "0.2,0.4,0.4", "mesh_counts": "4,4",
    "mesh_grading": 0.0, "mesh_extensions": 0.0, "deform_surface": "", "deform_distance": 1.0,
    "show_image": True, "image_opacity": 1.0, "image_size_mm": 40.0, "image_follow": False,
    "image_level": 0.0, "image_width": 1.0, "image_preset": "auto",
}


def _floats(text: str, count: int, name: str) -> tuple:
    try:
        values = tuple(float(v) for v in str(text).split(",") if v.strip())
    except ValueError:
        raise VascmeshError(f"{name}: expected {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count:
        raise VascmeshError(f"{name}: expected {count} comma-separated numbers, got {text!r}")
    return values


class VascmeshApp:
    """The application: one trame server, one scene, one session.

    Parameters
    ----------
    server : a trame server (``trame.app.get_server``), or None for a new one.
    workdir : the working folder: every import, export and session file stays inside it.
    source : a file to open at start (a name inside ``workdir`` or a path, copied in
        when outside), or None.
    units : units of ``source``.
    restore : restore the working folder's autosaved session when there is one (for the
        same source, when ``source`` is given).
    """

    def __init__(self, server=None, workdir=".", source=None, units: str = "mm", restore: bool = True):
        from trame.app import get_server

        self.server = server or get_server("vascmesh", client_type="vue3")
        self.state, self.ctrl = self.server.state, self.server.controller
        self.workdir = Workdir(workdir)
        try:
            self.keys = KeySettings.load(self.workdir.root)
            key_message = None
        except VascmeshError as exc:
            self.keys, key_message = KeySettings(), str(exc)
        self.scene = Scene()
        self.worker = Worker()
        self.session: Session | None = None
        self.pending: dict[int, list] = {}
        self.selection = {"point": None, "branch": None, "vessel": None, "control": None, "parts": set()}
        self.drag = None
        self.image = None
        self.image_slice = None
        self.mesh_result = None
        self.mesh_surface = None
        self.mesh_lod = None
        self.mesh_snapshot = None
        #: the last meshes built, with their states: an undo / redo to one of them shows it at once
        self._recent_meshes: list[tuple] = []
        self._surface_cache: dict = {}
        self._jobs: dict[int, dict] = {}
        self._autosave_handle = None
        self._restoring = False
        self._camera_moving = False
        self._full_frame_pending = False
        self.trace = TRACE
        self.timings: dict[str, float] = {}
        self._init_state()
        self._build_ui()
        self._bind_changes()
        Interaction(self)
        # the page resizes the view (and halves it during interactions): publish a frame of
        # the new size at once rather than waiting for the protocol's threaded encoder
        self.scene.render_window.AddObserver("WindowResizeEvent", lambda *_: self._later(0.02, self._push))
        self.ctrl.on_server_ready.add(self._on_ready)
        self.ctrl.on_server_bind.add(self._bind_routes)
        if key_message:
            self.say(key_message, "error")
        self._open_at_start(source, units, restore)

    # ================================================================ state
    def _init_state(self) -> None:
        s = self.state
        s.trame__title = "vascmesh"
        for key, value in DISPLAY_DEFAULTS.items():
            s[key] = value
        s.messages = []
        s.corrections = []
        s.info = {}
        s.history = []
        s.mesh_busy = False
        s.mesh_progress = 0
        s.mesh_stage = ""
        s.model_busy = False
        s.workdir_name = str(self.workdir.root)
        s.centerline_files = []
        s.image_files = []
        s.surface_files = []
        s.session_files = []
        s.import_name = None
        s.upload_file = None
        s.image_name = None
        s.export_kind = "mesh_vtu"
        s.export_name = "mesh.vtu"
        s.export_kinds = [{"title": title, "value": kind} for kind, (title, _) in engine.EXPORTS.items()]
        s.last_export = ""
        s.session_name = "my-session"
        s.open_session_name = None
        s.image_loaded = False
        s.image_range = [0.0, 1.0]
        s.slice_png = ""
        s.slice_labels = {"top": "", "bottom": "", "left": "", "right": ""}
        s.interactive_ratio = INTERACTIVE_RATIO
        s.source_name = ""
        self._refresh_files()

    def say(self, text: str, kind: str = "info") -> None:
        """Add a line to the message bar (``kind``: info, guide, output, error)."""
        stamp = time.strftime("%H:%M:%S")
        messages = list(self.state.messages or [])[-49:]
        messages.append({"text": text, "kind": kind, "time": stamp})
        self.state.messages = messages

    def _refresh_files(self) -> None:
        s = self.state
        s.centerline_files = self.workdir.files(CENTERLINE_SUFFIXES)
        s.image_files = self.workdir.files(IMAGE_SUFFIXES)
        s.surface_files = self.workdir.files(SURFACE_SUFFIXES)
        sessions = self.workdir.root / "sessions"
        s.session_files = sorted(p.name for p in sessions.iterdir() if (p / "session.json").exists()) \
            if sessions.is_dir() else []

    # ============================================================== opening
    def _open_at_start(self, source, units, restore) -> None:
        name = None
        if source is not None:
            path = Path(source)
            if path.is_file():
                try:
                    name = self.workdir.relative(path.resolve())
                except WorkdirError:  # outside: work on a copy inside the working folder
                    name = path.name
                    copy = self.workdir.resolve(name)
                    if not copy.exists() or copy.read_bytes() != path.read_bytes():
                        copy.write_bytes(path.read_bytes())
                    self.say(f"working on a copy of {path} in the working folder: {name}", "info")
            else:
                name = str(source)  # a name inside the working folder
        autosave = self.workdir.root / ".vascmesh" / "autosave"
        if restore and (autosave / "session.json").exists():
            try:
                session = Session.load(autosave)
                if name is None or session.source == name:
                    self._start_session(session, restored=True)
                    self.say(f"restored the autosaved session of {session.source} "
                             f"({session.applied} edit(s)); open a file to start over", "info")
                    return
            except VascmeshError as exc:
                self.say(f"the autosaved session could not be restored: {exc}", "error")
        if name is not None:
            self.open_file(name, units)
        else:
            self.say("open a centerline or surface file from the working folder, or upload one", "guide")

    def open_file(self, name: str, units: str = "mm") -> None:
        """Open a centerline (or surface: ROSA runs) file of the working folder as a new session."""
        try:
            path = self.workdir.resolve(name, must_exist=True)
            start = time.perf_counter()
            network, extracted = engine.load_any(path, units=units)
        except VascmeshError as exc:
            self.say(f"cannot open {name}: {exc}", "error")
            return
        topo = network.topology()
        how = "centerline extracted by ROSA from" if extracted else "read"
        self.say(f"{how} {name}: {network.n_points} points, {topo.n_branches} branches, "
                 f"{len(topo.furcations)} furcations ({time.perf_counter() - start:.2f} s)", "output")
        for warning in network.warnings[:5]:
            self.say(warning, "output")
        self._start_session(Session(network, source=name, units=units), restored=False)

    def _start_session(self, session: Session, restored: bool) -> None:
        self.session = session
        self.pending.clear()
        self.selection = {"point": None, "branch": None, "vessel": None, "control": None, "parts": set()}
        self.drag = None
        self._clear_mesh()
        self.state.source_name = session.source or ""
        display = session.settings.get("display", {}) if restored else {}
        self._restoring = True
        with self.state:
            for key, default in DISPLAY_DEFAULTS.items():
                self.state[key] = display.get(key, default)
        self._restoring = False
        self.scene.network = None  # a new session: draw everything anew
        self._draw_network()
        self._apply_display()
        camera = session.settings.get("camera") if restored else None
        if camera:
            self.scene.set_camera_state(camera)
        else:
            self.scene.reset_camera()
        image = session.settings.get("image") if restored else None
        if image and image.get("name"):
            self.load_image(image["name"], cursor=image.get("cursor"), cut=False)
            if image.get("slice"):
                self.cut_slice(origin=image["slice"]["origin"], normal=image["slice"]["normal"])
        self._ensure_model()
        self._update_info()
        self._push()
        if not restored:
            self.say("choose an edit mode at the top: data (drag points), topology (remove / rotate branches), "
                     "model (control points, smoothing), mesh", "guide")
        self._autosave_soon()

    # ============================================================= drawing
    def _draw_network(self) -> None:
        self.scene.sizes["data"] = float(self.state.data_size)
        self.scene.refresh_network(self.session.network, self.selection["point"], self._pending_for_scene(),
                                   bool(self.state.topo_angles), self.selection["branch"])

    def _pending_for_scene(self) -> dict:
        return {p: (v[0], v[1]) for p, v in self.pending.items()}

    def _draw_model(self) -> None:
        model = self.session.model if self.session else None
        if model is None:
            self.scene.clear_model()
            return
        control = self.selection["control"]
        self.scene.show_model(model, self.selection["vessel"], control, bool(self.state.model_angles))
        self.scene.set_visible("model_controls", bool(self.state.show_model and self.state.model_controls))
        self.scene.set_visible("model_sections", bool(self.state.show_model and self.state.model_sections))
        self.scene.set_visible("model_labels", bool(self.state.show_model and self.state.model_angles))

    def _apply_display(self) -> None:
        s, sc = self.state, self.scene
        sc.set_visible("data", s.show_data)
        sc.set_opacity("data", s.data_opacity)
        sc.set_visible("topology", s.show_topology)
        sc.set_visible("topology_labels", bool(s.show_topology and s.topo_angles))
        sc.set_opacity("topology", s.topo_opacity)
        sc.set_visible("model", s.show_model)
        sc.set_visible("model_controls", bool(s.show_model and s.model_controls))
        sc.set_visible("model_sections", bool(s.show_model and s.model_sections))
        sc.set_visible("model_labels", bool(s.show_model and s.model_angles))
        for layer in ("model", "model_controls", "model_sections"):
            sc.set_opacity(layer, s.model_opacity)
        sc.set_visible("mesh", bool(s.show_mesh and self.mesh_surface is not None))
        sc.mesh_opacity = float(s.mesh_opacity)
        sc.set_visible("image", bool(s.show_image and self.image_slice is not None))
        sc.set_visible("cursor", bool(s.show_image and self.image is not None))

    def _push(self, now: bool = False) -> None:
        """Send a new frame to the browser: rendered and published once the current event is
        handled (several updates in one event make one frame).

        ``now``: render it before returning (a frame that must go out before more work).
        """
        if not self.server.protocol:
            return
        publisher = getattr(self, "_publisher", None)
        if publisher is None or self._view_id not in publisher.tracking_views:
            self.ctrl.view_update()  # the page has not subscribed yet: the protocol's own path
            return
        if now:
            self._frame_scheduled = False
            self._publish_frame(publisher)
            return
        if getattr(self, "_frame_scheduled", False):
            return
        self._frame_scheduled = True

        def frame():
            if self._frame_scheduled:
                self._frame_scheduled = False
                self._publish_frame(publisher)

        try:
            loop = asyncio.get_event_loop()
        except RuntimeError:
            loop = None
        if loop is not None and loop.is_running():
            loop.call_soon(frame)
        else:
            frame()

    def _publish_frame(self, publisher) -> None:
        """Render, encode (JPEG, libjpeg-turbo through Pillow: ~7 ms at 910 x 680) and publish a
        frame at once.

        The protocol's own path encodes in a thread and publishes the previous frame when the
        new one is not encoded yet, re-sending later (0.25 - 0.5 s on a loaded machine): a key
        press then shows a quarter of a second late.  The view stream of the page uses the
        message's ``id``, ``image``, ``size``, ``memsize`` and ``workTime`` only.
        """
        from PIL import Image as PILImage

        start = time.perf_counter()
        window = self.scene.render_window
        self.scene.render()
        pixels = self.scene.frame_pixels()
        quality = int(publisher.tracking_views[self._view_id].get("quality", 90))
        buffer = io.BytesIO()
        PILImage.fromarray(pixels).save(buffer, format="JPEG", quality=max(10, min(quality, 95)))
        data = buffer.getvalue()
        width, height = window.GetSize()
        reply = {"stale": False, "mtime": 0, "size": [width, height], "memsize": len(data), "format": "jpeg",
                 "global_id": self._view_id, "localTime": 0, "id": self._view_id,
                 "workTime": round(1000 * (time.perf_counter() - start)), "image": publisher.addAttachment(data)}
        publisher.publish("viewport.image.push.subscription", reply)
        self.timings["frame"] = time.perf_counter() - start
        if TRACE:
            print(f"trace frame {time.time():.3f} {width}x{height} q{quality} {1000 * self.timings['frame']:.0f} ms",
                  flush=True)

    def _ensure_model(self) -> None:
        """Compute the current state's model if it has none (inline when small, else in the worker)."""
        session = self.session
        if session is None or session.model is not None:
            if session is not None and self.scene.model is session.model and self.drag is None and \
                    isinstance(session.current.edit, engine.ModelEdit):
                # a control-point drag just committed: the scene already shows this model,
                # its curves updated during the drag; only the furcation sections may differ
                # (drawn when shown: ~0.2 s for BraVa P1's 78 furcations)
                if self.scene.visible("model_sections"):
                    self.scene.show_sections(session.model)
                else:
                    self._sections_stale = True
                return
            self._draw_model()
            self._follow_with_mesh()
            return
        snapshot = session.current
        if any(job.get("snapshot") is snapshot and job["kind"] == "fit" for job in self._jobs.values()):
            return
        parent = snapshot.parent
        if snapshot.touched is not None and parent is not None and parent.model is not None:
            # points moved inside branches: refit those vessels alone, to the moved data
            start = time.perf_counter()
            inputs = session.model_inputs(snapshot)
            try:
                edit = engine.model_after_edit(parent.model, snapshot.network, snapshot.touched, snapshot.lambdas,
                                               inputs["lambda_s"], inputs["lambda_r"])
                model = edit.model
                for record in snapshot.control_edits[len(parent.control_edits):]:
                    model = engine.move_control_point(model, *record).model
            except VascmeshError as exc:
                self.say(f"refit of vessel(s) {snapshot.touched} failed ({exc}); refitting the network", "output")
            else:
                session.set_model(snapshot, model)
                snapshot.model_edit = engine.ModelEdit(model, edit.vessels, edit.furcations)
                self.timings["refit"] = time.perf_counter() - start
                self._model_ready(snapshot)
                return
        if self._rotate_model(snapshot):
            return
        if snapshot.network.n_points <= INLINE_FIT_POINTS:
            start = time.perf_counter()
            try:
                model = engine.model_for(**session.model_inputs(snapshot))
            except VascmeshError as exc:
                self.say(f"the network cannot be modelled: {exc}", "error")
                self._draw_model()
                return
            session.set_model(snapshot, model)
            self.timings["fit"] = time.perf_counter() - start
            self._model_ready(snapshot)
            return
        self.scene.clear_model()
        self.state.model_busy = True
        self.say(f"fitting the model of {snapshot.network.n_points} points in the background...", "output")
        job = self.worker.submit("fit", session.model_inputs(snapshot))
        self._jobs[job] = {"kind": "fit", "snapshot": snapshot, "start": time.perf_counter()}
        self._watch_jobs()

    def _rotate_model(self, snapshot) -> bool:
        """A branch rotation of a state whose model is known: the model rotated, not fitted
        again (its parts downstream then move with it).  A fit of the rotated network gives
        the same model up to round-off when no control point was moved by hand (they are
        dropped by a refit), so only then; False when not done."""
        parent, op = snapshot.parent, snapshot.op
        if not op or op["op"] != "rotate_branch" or parent is None or parent.model is None or parent.control_edits:
            return False
        start = time.perf_counter()
        try:
            edit = engine.rotate_branch(parent.model, snapshot.network, int(op["branch"]), float(op["angle_deg"]),
                                        axis=op.get("axis"))
        except VascmeshError as exc:
            self.say(f"rotating the model failed ({exc}); refitting the network", "output")
            return False
        self.session.set_model(snapshot, edit.model)
        snapshot.model_edit = edit
        self.timings["refit"] = time.perf_counter() - start
        self._model_ready(snapshot)
        return True

    def _model_ready(self, snapshot) -> None:
        if self.session is None or snapshot is not self.session.current:
            return
        model = snapshot.model
        problems = engine.check(model)
        for problem in problems[:3]:
            self.say(f"model: {problem}", "output")
        self._draw_model()
        self._update_info()
        self._push()
        self._follow_with_mesh()

    # ============================================================== meshing
    def _mesh_params(self) -> engine.MeshParams:
        s = self.state
        nodes = int(s.mesh_nodes)
        if nodes < 8 or nodes % 8:
            raise VascmeshError(f"nodes must be a multiple of 8 (>= 8), got {nodes}")
        grading = float(s.mesh_grading or 0.0)
        deform = None
        if s.deform_surface:
            deform = str(self.workdir.resolve(s.deform_surface, must_exist=True))
        return engine.MeshParams(nodes=nodes, density=float(s.mesh_density),
                                 layers=_floats(s.mesh_layers, 3, "layers"),
                                 counts=tuple(int(c) for c in _floats(s.mesh_counts, 2, "counts")),
                                 grading=grading if grading > 0 else None,
                                 extensions_radii=float(s.mesh_extensions or 0.0),
                                 deform_surface=deform, deform_max_mm=float(s.deform_distance or 1.0))

    def run_mesh(self) -> None:
        """Mesh the current model: a remesh of the touched parts (in the server, a fraction of a
        second) when the mesh shown is the previous state's, else a background job."""
        session = self.session
        if session is None:
            return
        if session.model is None:
            self.say("the model is still being computed; the mesh follows when it is ready", "guide")
            return
        try:
            params = self._mesh_params()
        except VascmeshError as exc:
            self.say(str(exc), "error")
            return
        snapshot = session.current
        self._cancel_mesh_jobs()
        previous = self.mesh_result
        edit = snapshot.model_edit if (self.mesh_snapshot is not None and snapshot.parent is self.mesh_snapshot) \
            else None
        if edit is not None and engine.REMESH_IS_INCREMENTAL and engine.can_remesh(previous, params):
            start = time.perf_counter()
            try:
                result = engine.remesh(previous, edit, params)
            except VascmeshError as exc:
                self.say(f"remesh failed: {exc}", "error")
                return
            self.timings["remesh_parts"] = time.perf_counter() - start
            if TRACE:
                print(f"trace remeshed parts {time.time():.3f} ({1000 * self.timings['remesh_parts']:.0f} ms)",
                      flush=True)
            self._mesh_done(snapshot, {"result": result}, start)
            return
        self.state.mesh_busy = True
        self.state.mesh_progress = 0
        self.state.mesh_stage = "starting"
        self.say(f"meshing ({params.nodes} nodes, density {params.density:g}) in the background; "
                 "the view stays usable", "output")
        job = self.worker.submit("mesh", {"model": session.model, "params": params})
        self._jobs[job] = {"kind": "mesh", "snapshot": snapshot, "start": time.perf_counter()}
        self._watch_jobs()

    def cancel_mesh(self) -> None:
        if any(job["kind"] == "mesh" for job in self._jobs.values()):
            self.worker.cancel()
            self._jobs.clear()
            self.state.mesh_busy = False
            self.state.model_busy = False
            self.state.mesh_stage = "cancelled"
            self.say("meshing cancelled", "output")
            self._ensure_model()

    def _follow_with_mesh(self) -> None:
        """Keep the mesh shown that of the current state once its model is known (after an
        undo / redo, a lambda change): a mesh job started for another state is stopped, a mesh
        built earlier for this state is shown again, else it is remeshed (auto remesh)."""
        session = self.session
        if session is None or self.mesh_result is None or session.model is None:
            return
        current = session.current
        if self.mesh_snapshot is current:
            self._cancel_mesh_jobs(keep=current)
            return
        known = next((result for snapshot, result in self._recent_meshes if snapshot is current), None)
        if known is not None and known.params == self._mesh_params_or_none():
            self._cancel_mesh_jobs(keep=current)
            self._mesh_done(current, {"result": known}, time.perf_counter())
        elif self.state.auto_remesh and not any(job["kind"] == "mesh" and job["snapshot"] is current
                                                for job in self._jobs.values()):
            self.run_mesh()

    def _mesh_params_or_none(self):
        try:
            return self._mesh_params()
        except VascmeshError:
            return None

    def _cancel_mesh_jobs(self, keep=None) -> None:
        """Stop the mesh jobs of states other than ``keep`` (the worker restarts: its fit
        jobs go too, and the current state's model is fitted again if it was among them)."""
        if not any(job["kind"] == "mesh" and job["snapshot"] is not keep for job in self._jobs.values()):
            return
        self.worker.cancel()
        self._jobs = {}
        self.state.mesh_busy = False
        self.state.model_busy = False
        if self.session is not None and self.session.model is None:
            self._ensure_model()

    def _mesh_done(self, snapshot, payload, start) -> None:
        result = payload["result"]
        self.mesh_result = result
        self.mesh_snapshot = snapshot
        self._recent_meshes = [(snapshot, result)] + [
            (s, r) for s, r in self._recent_meshes if s is not snapshot][:RECENT_MESHES - 1]
        if result.edit_model is not None and result.edit_model is not snapshot.model and self.session is not None:
            # the pipeline corrected the model to mesh it (outlets recut, junctions
            # regularised...): the model pane shows, and edits act on, what was meshed
            self.session.set_model(snapshot, result.edit_model)
            if snapshot is self.session.current:
                self._draw_model()
        self.mesh_lod = None
        if result.parts is not None:
            self.mesh_surface = views.parts_surface(result.parts, self._surface_cache)
            stride = int(math.ceil(math.sqrt(self.mesh_surface.n_cells / LOD_TARGET_FACES)))
            if stride > 1:
                self.mesh_lod = views.parts_surface(result.parts, self._surface_cache, stride=stride)
        else:
            self.mesh_surface = views.mesh_surface(result.mesh)
        seconds = time.perf_counter() - start
        self.timings["mesh"] = seconds
        quality = result.quality()
        self.state.mesh_busy = False
        self.state.mesh_progress = 100
        self.state.mesh_stage = "done"
        self.state.corrections = [
            {"index": k, "text": c["message"], "fly": c.get("location") is not None}
            for k, c in enumerate(result.corrections)]
        self.state.show_mesh = True
        quick = self.mesh_lod is not None
        if quick:  # the coarse copy first (tens of ms), the whole surface right after
            self.scene.set_interacting(True)
        self._draw_mesh()
        self._update_info()
        self._push()
        self.timings["mesh_shown"] = time.perf_counter() - start
        if quick:
            self._full_frame_pending = True

            def full():
                self._full_frame_pending = False
                if self.drag is None and not self._camera_moving:
                    self.scene.set_interacting(False)
                    self._push()
            # late enough for the coarse frame to leave the socket before the whole surface
            # (0.4-0.6 s to render) holds the event loop
            self._later(FULL_FRAME_DELAY_S, full)
        self._later(0.3, self.scene.prepare_level_of_detail)
        self.say(f"mesh: {quality['cells']:,} hexahedra, {self.mesh_surface.n_cells:,} boundary faces, "
                 f"scaled Jacobian min {quality['min']:.3f} mean {quality['mean']:.3f}, "
                 f"{quality['inverted']} inverted cell(s) ({seconds:.2f} s)", "output")

    def _draw_mesh(self) -> None:
        if self.mesh_result is None or self.mesh_surface is None:
            self.scene.clear_mesh()
            return
        s = self.state
        parts = None
        if s.mesh_parts_only and self.selection["parts"]:
            parts = {(0, int(v)) for v in self.selection["parts"]}
            for f in self.mesh_result.model.furcations:
                if parts & {(0, int(f.parent)), *((0, int(d)) for d in f.daughters)}:
                    parts.add((1, int(f.id)))
        cut = None
        if s.mesh_display == "section":
            hexmesh = self.mesh_result.mesh
            cells = views.plane_cells(hexmesh, self._cursor_xyz(), self.scene.view_direction())
            cut = views.cells_grid(hexmesh, cells)
        self.scene.show_mesh(self.mesh_surface, s.mesh_display, s.mesh_colour, parts, cut, self.mesh_lod)
        self.scene.set_visible("mesh", bool(s.show_mesh))

    def _clear_mesh(self) -> None:
        self.mesh_result = None
        self.mesh_surface = None
        self.mesh_lod = None
        self.mesh_snapshot = None
        self._recent_meshes = []
        self._surface_cache = {}
        self.scene.clear_mesh()
        self.state.corrections = []

    # ================================================================ jobs
    def _watch_jobs(self) -> None:
        if getattr(self, "_watching", False):
            return
        self._watching = True
        try:
            asyncio.get_event_loop().create_task(self._poll_jobs())
        except RuntimeError:  # no event loop yet (before the server starts): poll at start
            self._watching = False

    async def _poll_jobs(self) -> None:
        try:
            while self._jobs:
                await asyncio.sleep(0.1)
                events = self.worker.poll()
                if not events:
                    continue
                with self.state:
                    for event in events:
                        self._on_event(event)
        finally:
            self._watching = False

    def _on_event(self, event) -> None:
        job = self._jobs.get(event.job)
        if job is None:
            return
        if event.kind == "progress":
            if job["kind"] == "mesh":
                self.state.mesh_progress = int(round(100 * event.fraction))
                self.state.mesh_stage = event.stage
            return
        del self._jobs[event.job]
        if event.kind == "error":
            if job["kind"] == "mesh":
                self.state.mesh_busy = False
                self.state.mesh_stage = "failed"
            else:
                self.state.model_busy = False
            self.say(f"{job['kind']} failed: {event.message}", "error")
            return
        if job["kind"] == "fit":
            self.state.model_busy = False
            self.session.set_model(job["snapshot"], event.result["model"])
            self.timings["fit"] = time.perf_counter() - job["start"]
            self.say(f"model fitted ({self.timings['fit']:.1f} s)", "output")
            self._model_ready(job["snapshot"])
        elif self.session is not None and job["snapshot"] is not self.session.current:
            # meshed for a state the user left (an undo while it ran): kept for a redo, not shown
            self.state.mesh_busy = False
            self._recent_meshes = ([(job["snapshot"], event.result["result"])] + self._recent_meshes)[:RECENT_MESHES]
            self._follow_with_mesh()
        else:
            self._mesh_done(job["snapshot"], event.result, job["start"])

    # ================================================================ edits
    def apply(self, op: dict, model=None, redraw_model: bool = True) -> bool:
        """Apply an operation to the session, redraw, and refit / remesh as needed."""
        if self.session is None:
            return False
        start = time.perf_counter()
        try:
            snapshot = self.session.apply(op, model=model)
        except VascmeshError as exc:
            self.say(str(exc), "error")
            return False
        self.timings[f"op:{op['op']}"] = time.perf_counter() - start
        if snapshot.edit is not None and getattr(snapshot.edit, "topology_changed", False):
            mapping = engine.branch_map(snapshot.edit)
            self._remap_selection(mapping)
        self.say(snapshot.description, "output")
        self._after_change(redraw_model)
        return True

    def _remap_selection(self, mapping) -> None:
        sel = self.selection
        sel["point"] = None
        sel["control"] = None
        if mapping is not None and sel["branch"] is not None and sel["branch"] < len(mapping):
            new = int(mapping[sel["branch"]])
            sel["branch"] = new if new >= 0 else None
        else:
            sel["branch"] = None
        sel["vessel"] = sel["branch"] if sel["vessel"] is not None else None
        sel["parts"] = set()

    def _after_change(self, redraw_model: bool = True) -> None:
        self._draw_network()
        if redraw_model:
            self._ensure_model_soon()
        self._update_info()
        self._push()
        self._autosave_soon()

    def _ensure_model_soon(self) -> None:
        """Compute the model a little after the last of a burst of edits (ten r presses
        refit once); a model already known is drawn at once."""
        if self.session is None or self.session.model is not None:
            self._ensure_model()
            return
        self.scene.clear_model()
        try:
            loop = asyncio.get_event_loop()
        except RuntimeError:
            loop = None
        if loop is None or not loop.is_running():
            self._ensure_model()
            return
        if getattr(self, "_model_handle", None) is not None:
            self._model_handle.cancel()

        def run():
            self._model_handle = None
            with self.state:
                self._ensure_model()

        self._model_handle = loop.call_later(MODEL_DELAY_S, run)

    def undo(self) -> None:
        if self.drag is not None:
            return
        if self.pending:
            self.reset_pending()
            return
        try:
            snapshot = self.session.undo()
        except (EditError, AttributeError):
            self.say("nothing to undo", "guide")
            return
        self.say(f"undone; now: {snapshot.description}", "output")
        self._remap_selection(None)
        self._after_change()

    def redo(self) -> None:
        try:
            snapshot = self.session.redo()
        except (EditError, AttributeError):
            self.say("nothing to redo", "guide")
            return
        self.say(f"redone: {snapshot.description}", "output")
        self._remap_selection(None)
        self._after_change()

    def update_pending(self) -> None:
        """The data pane's Update: keep the pending moves and radius changes (one undo step)."""
        if not self.pending:
            self.say("nothing to update: drag a point or change its radius first", "guide")
            return
        points = sorted(self.pending)
        xyz = [None if self.pending[p][0] is None else list(map(float, self.pending[p][0])) for p in points]
        radii = [None if self.pending[p][1] is None else float(self.pending[p][1]) for p in points]
        op = {"op": "move_points", "points": points,
              "xyz": [x if x is not None else [None, None, None] for x in xyz], "radii": radii}
        self.pending.clear()
        self.apply(op)

    def reset_pending(self) -> None:
        """The data pane's Reset: discard the pending changes."""
        n = len(self.pending)
        self.pending.clear()
        self._draw_network()
        self._update_info()
        self._push()
        self.say(f"discarded {n} pending change(s)", "output")

    # selection helpers
    def select_point(self, point) -> None:
        self.selection["point"] = point
        self._draw_network()
        if point is not None:
            net = self.session.network
            r = self.pending.get(point, [None, None])[1] or float(net.radii[point])
            self.say(f"point {point} selected (r = {r:.3f} mm): drag it in the view plane; "
                     f"{self._key('radius_up')} / {self._key('radius_down')} change its radius; "
                     f"{self._key('update')} or Update keeps, {self._key('reset')} or Reset discards", "guide")

    def select_branch(self, branch) -> None:
        self.selection["branch"] = branch
        self.scene.select_branch(branch)
        if branch is not None:
            topo = self.session.network.topology()
            n_down = len(topo.downstream_branches(branch))
            self.say(f"branch {branch} selected ({len(topo.branch(branch))} points, {n_down} branch(es) from it "
                     f"downstream): {self._key('delete')} removes them; {self._key('rotate_cw')} / "
                     f"{self._key('rotate_ccw')} rotate clockwise / counter-clockwise about the view axis", "guide")

    def select_vessel(self, vessel) -> None:
        self.selection["vessel"] = vessel
        self.scene.select_vessel(vessel)
        if vessel is not None:
            ls, lr = self.session.lambdas_of(vessel)
            self.say(f"vessel {vessel} selected (lambda_s {ls:.3g}, lambda_r {lr:.3g}): "
                     f"{self._key('lambda_up')} / {self._key('lambda_down')} change the checked lambda, "
                     f"{self._key('lambda_aic')} goes back to AIC", "guide")

    def _key(self, action: str) -> str:
        return self.keys.keys.get(action, ["?"])[0]

    # ============================================================ key presses
    def on_key(self, key: str, shift: bool = False, ctrl: bool = False) -> None:
        """A key pressed over the 3-D view."""
        start = time.perf_counter()
        action = self.keys.action(str(key), bool(shift), bool(ctrl))
        if action is None or self.session is None:
            return
        handler = getattr(self, f"_key_{action}", None)
        if TRACE:
            print(f"trace key {key} start {time.time():.3f}", flush=True)
        if handler is not None:
            with self.state:
                handler()
        self.timings[f"key:{action}"] = time.perf_counter() - start
        if TRACE:
            print(f"trace key {key} end {time.time():.3f} ({1000 * self.timings[f'key:{action}']:.0f} ms)", flush=True)

    def _key_undo(self):
        self.undo()

    def _key_redo(self):
        self.redo()

    def _key_update(self):
        if self.state.mode == "data":
            self.update_pending()

    def _key_reset(self):
        if self.state.mode == "data":
            self.reset_pending()

    def _radius_step(self, factor):
        p = self.selection["point"]
        if self.state.mode != "data" or p is None:
            return
        current = self.pending.get(p, [None, None])
        r = (current[1] if current[1] is not None else float(self.session.network.radii[p])) * factor
        self.pending[p] = [current[0], r]
        self.scene.move_data_point(p, radius=r, colour="selected")
        self.say(f"point {p}: r = {r:.3f} mm (pending)", "output")
        self._update_info()
        self._push()

    def _key_radius_up(self):
        self._radius_step(self.keys.radius_factor)

    def _key_radius_down(self):
        self._radius_step(1.0 / self.keys.radius_factor)

    def _key_delete(self):
        mode = self.state.mode
        if mode == "data" and self.selection["point"] is not None:
            self.apply({"op": "delete_point", "point": int(self.selection["point"])})
        elif mode == "topology" and self.selection["branch"] is not None:
            self.apply({"op": "remove_branch", "branch": int(self.selection["branch"])})

    def _key_add_point(self):
        if self.state.mode == "data" and self.selection["point"] is not None:
            self.apply({"op": "add_point", "point": int(self.selection["point"])})

    def _key_add_branch(self):
        p = self.selection["point"]
        if self.state.mode != "data" or p is None:
            return
        net = self.session.network
        topo = net.topology()
        b = int(topo.branch_of_point[p])
        pts = topo.branch(b)
        k = int(np.flatnonzero(pts == p)[0]) if p in pts else 0
        tangent = net.positions[pts[min(k + 1, len(pts) - 1)]] - net.positions[pts[max(k - 1, 0)]]
        direction = np.cross(self.scene.view_direction(), tangent)
        if np.linalg.norm(direction) < 1e-9:
            direction = self.scene.view_up()
        self.apply({"op": "add_branch", "point": int(p), "direction": (direction / np.linalg.norm(direction)).tolist()})

    def _rotate(self, sign):
        b = self.selection["branch"]
        if self.state.mode != "topology" or b is None:
            return
        axis = [round(float(a), 12) for a in self.scene.view_direction()]
        self.apply({"op": "rotate_branch", "branch": int(b), "axis": axis,
                    "angle_deg": sign * float(self.keys.rotation_step_deg)})

    def _key_rotate_cw(self):
        self._rotate(+1.0)

    def _key_rotate_ccw(self):
        self._rotate(-1.0)

    def _lambda_step(self, factor):
        v = self.selection["vessel"]
        if self.state.mode != "model" or v is None or self.session.model is None:
            return
        ls, lr = self.session.lambdas_of(v)

        def step(value):
            if factor is None:
                return None
            base = max(float(value), 1e-4)
            return base * factor

        new_s = step(ls) if self.state.smooth_s else ls
        new_r = step(lr) if self.state.smooth_r else lr
        if factor is None:
            new_s = None if self.state.smooth_s else ls
            new_r = None if self.state.smooth_r else lr
        if self.apply({"op": "lambda", "vessel": int(v), "lambda_s": new_s, "lambda_r": new_r}):
            ls2, lr2 = self.session.lambdas_of(v)
            self.say(f"vessel {v}: lambda_s {ls2:.4g}, lambda_r {lr2:.4g}", "output")

    def _key_lambda_up(self):
        self._lambda_step(self.keys.lambda_factor)

    def _key_lambda_down(self):
        self._lambda_step(1.0 / self.keys.lambda_factor)

    def _key_lambda_aic(self):
        self._lambda_step(None)

    def _key_slice(self):
        self.cut_slice()

    def _key_cursor_to_selection(self):
        self.cursor_to_selection()

    # ================================================================ image
    def load_image(self, name: str, cursor=None, cut: bool = True) -> None:
        """Load a NIfTI / MetaImage / NRRD image of the working folder under the network."""
        from vascmesh import image as vimage

        try:
            path = self.workdir.resolve(name, must_exist=True)
            img = vimage.load(path)
        except VascmeshError as exc:
            self.say(f"cannot load the image {name}: {exc}", "error")
            return
        self.image = img
        self.state.image_name = name
        self.state.image_loaded = True
        finite = img.data[np.isfinite(img.data)]
        sample = finite[:: max(1, finite.size // 1_000_000)]
        low, high = (np.percentile(sample, [1.0, 99.0]) if sample.size else (0.0, 1.0))
        lo, hi = (float(sample.min()), float(sample.max())) if sample.size else (0.0, 1.0)
        self.state.image_range = [lo, max(hi, lo + 1e-6)]
        if not self._restoring and self.state.image_preset == "auto" or self.state.image_width <= 0:
            self.state.image_level = float((low + high) / 2)
            self.state.image_width = float(max(high - low, 1e-6))
        self._image_reference = sample
        self._cursor = np.asarray(cursor, dtype=np.float64) if cursor is not None else self._default_cursor()
        self.say(f"image {name}: {img.shape[0]} x {img.shape[1]} x {img.shape[2]} voxels of "
                 f"{' x '.join(f'{s:.3g}' for s in img.spacing_mm)} mm, {''.join(img.orientation)}; drag the "
                 f"yellow cursor, then Cut slice ({self._key('slice')})", "output")
        self._draw_cursor()
        if cut:
            self.cut_slice()
        self._push()
        self._autosave_soon()

    def _default_cursor(self) -> np.ndarray:
        if self.session is not None and self.session.network.n_points:
            net = self.session.network
            if self.image is not None:
                inside = self.image.contains(net.positions)
                if inside.any():
                    return net.positions[inside].mean(axis=0)
            return net.positions.mean(axis=0)
        return np.asarray(self.image.center_mm, dtype=np.float64) if self.image is not None else np.zeros(3)

    def _cursor_xyz(self) -> np.ndarray:
        return np.asarray(getattr(self, "_cursor", None) if getattr(self, "_cursor", None) is not None
                          else self._default_cursor())

    def _draw_cursor(self) -> None:
        size = float(self.state.image_size_mm)
        self.scene.set_cursor(self._cursor_xyz(), max(0.6, size / 80.0), bool(self.state.show_image))

    def _window(self):
        level, width = float(self.state.image_level), max(float(self.state.image_width), 1e-9)
        preset = self.state.image_preset
        if preset in ("cta", "mra"):
            from vascmesh.image import window_bounds

            return window_bounds(preset, self._image_reference)
        return (level - width / 2.0, level + width / 2.0)

    def cut_slice(self, origin=None, normal=None) -> None:
        """Cut the image at the cursor, normal to the view direction (or the given plane)."""
        from vascmesh import image as vimage

        if self.image is None:
            self.say("load an image first (image bar)", "guide")
            return
        origin = self._cursor_xyz() if origin is None else np.asarray(origin, dtype=np.float64)
        normal = self.scene.view_direction() if normal is None else np.asarray(normal, dtype=np.float64)
        try:
            cut = vimage.slice(self.image, origin, normal, size_mm=float(self.state.image_size_mm))
        except VascmeshError as exc:
            self.say(f"cannot cut the slice: {exc}", "error")
            return
        self.image_slice = cut
        window = self._window()
        self.scene.show_slice(cut, window, float(self.state.image_opacity))
        self.scene.set_visible("image", bool(self.state.show_image))
        self._slice_picture(cut, window)
        self._push()
        self._autosave_soon()

    def _slice_picture(self, cut, window) -> None:
        from PIL import Image as PILImage

        from vascmesh.image import to_uint8

        grey = to_uint8(cut.data, window)
        picture = PILImage.fromarray(grey, mode="L")
        if max(picture.size) < 256:
            scale = int(math.ceil(256 / max(picture.size)))
            picture = picture.resize((picture.size[0] * scale, picture.size[1] * scale), PILImage.NEAREST)
        buffer = io.BytesIO()
        picture.save(buffer, format="PNG")
        self.state.slice_png = "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")
        self.state.slice_labels = views.orientation_labels(cut.u_axis, cut.v_axis)

    def cursor_to_selection(self) -> None:
        """Snap the origin cursor to the selected point (data) or vessel middle (model)."""
        target = None
        if self.selection["point"] is not None:
            target = self.scene.data_position(self.selection["point"])
        elif self.selection["branch"] is not None:
            pts = self.session.network.topology().branch(self.selection["branch"])
            target = self.session.network.positions[pts[len(pts) // 2]]
        elif self.selection["vessel"] is not None and self.session.model is not None:
            target = self.session.model.vessels[self.selection["vessel"]].evaluate(0.5)[0, :3]
        if target is None:
            self.say("select a point, a branch or a vessel first", "guide")
            return
        self._cursor = np.asarray(target, dtype=np.float64)
        self._draw_cursor()
        if self.image is not None:
            self.cut_slice()
        self._push()

    # ========================================================= import/export
    def import_selected(self) -> None:
        if self.state.import_name:
            self.open_file(self.state.import_name)

    def on_upload(self, upload) -> None:
        """A file picked in the browser: saved into the working folder, then opened (or
        loaded as the image when it is one)."""
        if not upload:
            return
        files = upload if isinstance(upload, list) else [upload]
        for item in files:
            content = item.get("content")
            if isinstance(content, list):
                content = b"".join(content)
            if content is None:
                continue
            try:
                path = self.workdir.save_upload(item.get("name", "upload"), bytes(content))
            except VascmeshError as exc:
                self.say(str(exc), "error")
                continue
            name = self.workdir.relative(path)
            self.say(f"uploaded {name} ({len(content):,} bytes)", "output")
            self._refresh_files()
            if any(name.lower().endswith(s) for s in IMAGE_SUFFIXES):
                self.load_image(name)
            else:
                self.open_file(name)

    def export(self) -> None:
        """Write the chosen export into the working folder."""
        kind, name = self.state.export_kind, str(self.state.export_name or "").strip()
        if self.session is None:
            return
        try:
            target = self.workdir.resolve(name)
            target.parent.mkdir(parents=True, exist_ok=True)
            start = time.perf_counter()
            written = engine.export(kind, target, network=self.session.network, model=self.session.model,
                                    mesh_result=self.mesh_result)
        except VascmeshError as exc:
            self.say(f"export failed: {exc}", "error")
            return
        names = [self.workdir.relative(p) for p in written]
        self.state.last_export = ", ".join(names)
        self.say(f"wrote {', '.join(names)} ({time.perf_counter() - start:.2f} s)", "output")
        self._refresh_files()

    def save_session(self) -> None:
        name = str(self.state.session_name or "").strip()
        try:
            folder = self.workdir.resolve(f"sessions/{name}")
        except VascmeshError as exc:
            self.say(str(exc), "error")
            return
        self._store_settings()
        self.session.save(folder)
        self.say(f"session saved to sessions/{name}", "output")
        self._refresh_files()

    def open_session(self) -> None:
        name = self.state.open_session_name
        if not name:
            return
        try:
            folder = self.workdir.resolve(f"sessions/{name}", must_exist=True)
            session = Session.load(folder)
        except VascmeshError as exc:
            self.say(str(exc), "error")
            return
        self._start_session(session, restored=True)
        self.say(f"session {name} opened ({session.applied} edit(s))", "output")

    # ============================================================ autosave
    def _store_settings(self) -> None:
        if self.session is None:
            return
        settings = self.session.settings
        settings["display"] = {key: self.state[key] for key in DISPLAY_DEFAULTS}
        settings["camera"] = self.scene.camera_state()
        image = {"name": self.state.image_name if self.image is not None else None,
                 "cursor": self._cursor_xyz().tolist() if self.image is not None else None}
        if self.image_slice is not None:
            image["slice"] = {"origin": self.image_slice.origin_mm.tolist(),
                              "normal": self.image_slice.normal.tolist()}
        settings["image"] = image

    def autosave(self) -> None:
        """Save the session into the working folder's ``.vascmesh/autosave`` now."""
        if self.session is None:
            return
        self._store_settings()
        self.session.save(self.workdir.session_folder / "autosave")

    def _later(self, seconds: float, function):
        """Run ``function`` after ``seconds`` on the event loop (now when there is none);
        returns the handle (None when run now)."""
        try:
            loop = asyncio.get_event_loop()
        except RuntimeError:
            loop = None
        if loop is None or not loop.is_running():
            function()
            return None
        return loop.call_later(seconds, function)

    def _autosave_soon(self) -> None:
        try:
            loop = asyncio.get_event_loop()
        except RuntimeError:
            return
        if not loop.is_running():
            self.autosave()
            return
        if self._autosave_handle is not None:
            self._autosave_handle.cancel()
        self._autosave_handle = loop.call_later(AUTOSAVE_DELAY_S, self.autosave)

    # =========================================================== info (tests)
    def _update_info(self) -> None:
        self.state.info = self.summary(small=True)
        self.state.history = self.session.descriptions()[-30:] if self.session else []

    def summary(self, small: bool = False) -> dict:
        """What the session holds, for the page's status line and the tests' /api/session."""
        session = self.session
        if session is None:
            return {"loaded": False}
        net = session.network
        topo = net.topology()
        out = {
            "loaded": True, "source": session.source, "n_points": net.n_points, "n_edges": net.n_edges,
            "n_branches": topo.n_branches, "n_furcations": int(topo.furcations.size),
            "history_length": session.index, "can_undo": session.can_undo, "can_redo": session.can_redo,
            "pending": len(self.pending), "dragging": self.drag is not None, "mode": self.state.mode,
            "jobs": sorted(job["kind"] for job in self._jobs.values()),
            "mesh_current": self.mesh_result is not None and self.mesh_snapshot is session.current,
            "selected_point": self.selection["point"], "selected_branch": self.selection["branch"],
            "selected_vessel": self.selection["vessel"],
            "selected_control": list(self.selection["control"]) if self.selection["control"] else None,
            "model_ready": session.model is not None,
            "n_vessels": len(session.model.vessels) if session.model is not None else 0,
            "mesh_hexahedra": self.mesh_result.quality()["cells"] if self.mesh_result is not None else 0,
            "mesh_faces": self.scene.mesh_faces,
            "image": self.state.image_name if self.image is not None else None,
        }
        if self.selection["vessel"] is not None and session.model is not None:
            ls, lr = session.lambdas_of(self.selection["vessel"])
            out["lambda_s"], out["lambda_r"] = ls, lr
        if small:
            return out
        p = self.selection["point"]
        if p is not None:
            out["selected_point_xyz"] = self.scene.data_position(p).tolist()
            out["selected_point_radius"] = self.scene.data_radius(p)
        out["positions"] = net.positions.tolist() if net.n_points <= 5000 else None
        out["radii"] = net.radii.tolist() if net.n_points <= 5000 else None
        out["angles"] = _angles(net)
        out["history"] = session.descriptions()
        out["ops"] = session.ops[: session.applied]
        out["panes"] = {k: bool(self.state[k]) for k in ("show_data", "show_topology", "show_model", "show_mesh",
                                                           "show_image")}
        out["visible"] = {layer: self.scene.visible(layer) for layer in self.scene.layers}
        out["camera"] = self.scene.camera_state()
        out["view_direction"] = self.scene.view_direction().tolist()
        out["window_size"] = list(self.scene.render_window.GetSize())
        if session.model is not None and self.selection["vessel"] is not None:
            v = session.model.vessels[self.selection["vessel"]]
            out["selected_curve"] = v.evaluate(np.linspace(0, 1, 9))[:, :3].tolist()
        if session.model is not None and self.selection["control"] is not None:
            v, k = self.selection["control"]
            out["selected_control_xyz"] = session.model.vessels[v].control_points[k, :3].tolist()
        if self.mesh_result is not None:
            quality = self.mesh_result.quality()
            out["mesh"] = {"hexahedra": quality["cells"], "min_scaled_jacobian": quality["min"],
                           "inverted": quality["inverted"], "display": self.state.mesh_display,
                           "assembled": self.mesh_result.assembled,
                           "colour": self.state.mesh_colour, "params": self.mesh_result.params.to_dict(),
                           "corrections": [c["message"] for c in self.mesh_result.corrections]}
        out["mesh_busy"] = bool(self.state.mesh_busy)
        out["model_busy"] = bool(self.state.model_busy)
        if self.image_slice is not None:
            out["slice"] = {"origin": self.image_slice.origin_mm.tolist(), "normal": self.image_slice.normal.tolist(),
                            "corners": self.image_slice.corners_mm.tolist(), "labels": dict(self.state.slice_labels),
                            "window": list(self._window())}
        out["cursor"] = self._cursor_xyz().tolist() if self.image is not None else None
        out["timings"] = dict(self.timings)
        out["messages"] = [m["text"] for m in (self.state.messages or [])[-10:]]
        out["workdir"] = str(self.workdir.root)
        return out

    def _bind_routes(self, wslink_server) -> None:
        from aiohttp import web

        async def session_json(request):
            return web.json_response(self.summary(), dumps=_dumps)

        async def screenshot(request):
            from PIL import Image as PILImage

            buffer = io.BytesIO()
            PILImage.fromarray(self.scene.screenshot()).save(buffer, format="PNG")
            return web.Response(body=buffer.getvalue(), content_type="image/png")

        async def download(request):
            try:
                path = self.workdir.resolve(request.match_info["name"], must_exist=True)
            except VascmeshError as exc:
                return web.Response(status=404, text=str(exc))
            if not path.is_file():
                return web.Response(status=404, text="not a file")
            return web.FileResponse(path, headers={"Content-Disposition": f'attachment; filename="{path.name}"'})

        async def project(request):
            """Display positions (x, y from the bottom left, pixels of the render window) of
            data points (``point=i``), control points (``control=v:k``) or world points
            (``world=x,y,z``), for scripts that drive the page."""
            out = {"window_size": list(self.scene.render_window.GetSize())}
            try:
                for key, parse in (("point", lambda t: self.scene.data_position(int(t))),
                                   ("control", lambda t: self.scene.control_point_xyz(*map(int, t.split(":")))),
                                   ("world", lambda t: np.array([float(c) for c in t.split(",")]))):
                    values = request.query.getall(key, [])
                    out[key] = [self.scene.world_to_display(parse(v))[0].tolist() for v in values]
            except (ValueError, IndexError, TypeError) as exc:
                return web.Response(status=400, text=str(exc))
            return web.json_response(out)

        async def render_times(request):
            """Milliseconds of server renders (camera turned 2 degrees each), of the scene as shown and,
            when the mesh has a level of detail, of the scene during camera motion (for benchmarks)."""
            n = max(1, min(int(request.query.get("n", "5")), 50))
            return web.json_response(self.render_times(n))

        wslink_server.app.router.add_get("/vascmesh/api/render-times", render_times)
        wslink_server.app.router.add_get("/vascmesh/api/session", session_json)
        wslink_server.app.router.add_get("/vascmesh/api/project", project)
        wslink_server.app.router.add_get("/vascmesh/api/screenshot.png", screenshot)
        wslink_server.app.router.add_get("/vascmesh/download/{name:.+}", download)

    def render_times(self, n: int = 5) -> dict:
        """Render ``n`` frames turning the camera (then turn it back), still and in motion."""
        scene = self.scene
        camera = scene.renderer.GetActiveCamera()
        out = {"window_size": list(scene.render_window.GetSize()), "mesh_faces": scene.mesh_faces,
               "lod_faces": int(scene._mesh_lod.GetNumberOfCells()) if scene._mesh_lod is not None else None}
        for label, moving in (("still_ms", False), ("motion_ms", True)):
            scene.set_interacting(moving)
            times = []
            for _ in range(n):
                camera.Azimuth(2.0)
                start = time.perf_counter()
                scene.render()
                times.append(1000 * (time.perf_counter() - start))
            camera.Azimuth(-2.0 * n)
            out[label] = times
        scene.set_interacting(False)
        scene.render()
        return out

    def _on_ready(self, **_kwargs) -> None:
        # Still frames are encoded asynchronously: the protocol re-sends a frame that was
        # not ready after 0.5 s; 20 ms makes a key press show within one frame time.
        pair = self.server.protocol.getRPCMethod("viewport.image.push")
        if pair:
            self._publisher = pair[0]
            self._publisher.delta_stale_time_before_render = 0.02
            self._view_id = str(self.state["viewId"])
        if self._jobs:
            self._watch_jobs()
        self._push()

    # ==================================================================== UI
    def _bind_changes(self) -> None:
        state = self.state

        @state.change("show_data", "data_opacity", "show_topology", "topo_opacity", "show_model", "model_opacity",
                      "model_controls", "model_sections", "show_image", "image_opacity", "show_mesh", "mesh_opacity")
        def _visibility(**_):
            if self._restoring or self.session is None:
                return
            self._apply_display()
            if getattr(self, "_sections_stale", False) and self.scene.visible("model_sections") and \
                    self.session.model is not None:
                self.scene.show_sections(self.session.model)
                self._sections_stale = False
            if self.image_slice is not None:
                self.scene.slice_actor.GetProperty().SetOpacity(float(state.image_opacity))
            if self.mesh_result is not None:
                self.scene.mesh_actor.GetProperty().SetOpacity(
                    0.25 if state.mesh_display == "section" else float(state.mesh_opacity))
            self._push()
            self._autosave_soon()

        @state.change("data_size")
        def _data_size(data_size, **_):
            if self.session is not None and not self._restoring:
                self.scene.sizes["data"] = float(data_size)
                self.scene.data_points.set_scale(float(data_size))
                self._push()

        @state.change("topo_size", "model_size")
        def _sizes(topo_size, model_size, **_):
            if self.session is None or self._restoring:
                return
            self.scene.sizes.update(topology=float(topo_size), model=float(model_size))
            self.scene.topo_points.set_scale(float(topo_size))
            self.scene.model_keys.set_scale(float(model_size))
            self.scene.model_controls.set_scale(float(model_size))
            self._push()

        @state.change("topo_angles")
        def _topo_angles(**_):
            if self.session is not None and not self._restoring:
                self.scene.show_topology(self.session.network, self.selection["branch"], bool(state.topo_angles))
                self.scene.set_visible("topology_labels", bool(state.show_topology and state.topo_angles))
                self._push()

        @state.change("model_angles")
        def _model_angles(**_):
            if self.session is not None and not self._restoring:
                self._draw_model()
                self._push()

        @state.change("mesh_display", "mesh_colour", "mesh_parts_only")
        def _mesh_display(**_):
            if self.mesh_result is not None and not self._restoring:
                self._draw_mesh()
                self._push()

        @state.change("mode")
        def _mode(mode, **_):
            if self._restoring or self.session is None:
                return
            guide = {
                "data": "data: click a sphere to select it and drag it; Update keeps, Reset discards",
                "topology": "topology: click a vessel; Delete removes it and everything downstream, r / R rotate it",
                "model": "model: drag a control point (show them first) or click a vessel and change lambda by keys",
                "mesh": "mesh: Mesh builds in the background; ctrl-click a vessel to show parts; the corrections "
                        "are listed below",
            }
            if guide.get(mode):
                self.say(guide[mode], "guide")
            if mode == "topology" and not state.show_topology:
                state.show_topology = True
            if mode == "model" and not state.show_model:
                state.show_model = True
            self._update_info()

        @state.change("resample")
        def _resample(resample, **_):
            if self.session is None or self._restoring:
                return
            fraction = float(resample)
            if fraction >= 0.999:
                return
            net = self.session.history[self.session.index - 1].network if (
                self.session.current.op and self.session.current.op["op"] == "resample") else self.session.network
            spacing = float(np.mean(net.edge_lengths_mm)) / max(fraction, 0.02)
            self.apply({"op": "resample", "spacing_mm": spacing})

        @state.change("image_level", "image_width", "image_preset")
        def _window(**_):
            if self.image_slice is not None and not self._restoring:
                self.scene.show_slice(self.image_slice, self._window(), float(state.image_opacity))
                self.scene.set_visible("image", bool(state.show_image))
                self._slice_picture(self.image_slice, self._window())
                self._push()

        @state.change("image_size_mm")
        def _image_size(**_):
            if self.image is not None and not self._restoring:
                self._draw_cursor()
                self.cut_slice(origin=self.image_slice.origin_mm if self.image_slice is not None else None,
                               normal=self.image_slice.normal if self.image_slice is not None else None)

        @state.change("upload_file")
        def _upload(upload_file, **_):
            if upload_file:
                self.on_upload(upload_file)
                state.upload_file = None

        @state.change("export_kind")
        def _export_kind(export_kind, **_):
            suffix = engine.EXPORTS.get(export_kind, ("", ""))[1]
            stem = {"centerline_swc": "centerline", "centerline_vtp": "centerline", "model_vtp": "model",
                    "wall_stl": "wall", "wall_vtp": "wall", "mesh_vtu": "mesh", "mesh_msh": "mesh",
                    "openfoam": "openfoam-case"}.get(export_kind, "export")
            state.export_name = stem + suffix

    def fly_to(self, index) -> None:
        """Fly the camera to a correction of the mesh and show its vessel / furcation."""
        if self.mesh_result is None:
            return
        index = int(index)
        if not 0 <= index < len(self.mesh_result.corrections):
            return
        correction = self.mesh_result.corrections[index]
        if correction.get("location") is None:
            return
        radius = 3.0 * float(np.mean(self.session.network.radii)) if self.session else 5.0
        self.scene.fly_to(correction["location"], radius)
        if correction.get("vessel") is not None:
            self.selection["parts"] = {int(correction["vessel"])}
        self.state.mesh_colour = "check"
        self.say(correction["message"], "output")
        self._draw_mesh()
        self._push()

    def reset_camera(self) -> None:
        self.scene.reset_camera()
        self._push()

    def crop(self) -> None:
        branch = self.selection["branch"] if self.selection["branch"] is not None else (
            self.selection["vessel"] if self.selection["vessel"] is not None else None)
        if branch is None and self.selection["point"] is not None:
            branch = int(self.session.network.topology().branch_of_point[self.selection["point"]])
        if branch is None:
            self.say("select a vessel (topology or model mode) or a point to crop to", "guide")
            return
        self.apply({"op": "crop", "branches": [int(branch)]})
        self.scene.reset_camera()
        self._push()

    def uncrop(self) -> None:
        self.apply({"op": "uncrop"})
        self.scene.reset_camera()
        self._push()

    def _build_ui(self) -> None:
        from vascmesh.gui.layout import build_layout

        build_layout(self)

    def _data_action(self, name: str) -> None:
        if self.state.mode != "data":
            self.state.mode = "data"
        getattr(self, name)()


def _angles(network) -> list[dict]:
    from vascmesh import edit

    return edit.branch_angles(network)


def _dumps(value) -> str:
    import json

    def convert(obj):
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, (np.floating, np.integer)):
            return obj.item()
        if isinstance(obj, set):
            return sorted(obj)
        raise TypeError(f"not JSON serialisable: {type(obj).__name__}")

    return json.dumps(value, default=convert)


def serve(source=None, port: int = 8080, host: str = "127.0.0.1", workdir=None, units: str = "mm",
          restore: bool = True, open_browser: bool = False, timeout: int = 0) -> None:
    """Start the GUI server (blocking) and print its URL.

    Parameters
    ----------
    source : a file to open (see :class:`VascmeshApp`).
    port : TCP port (0: any free one).  host : the address to bind (loopback by default).
    workdir : the working folder (default: the source's folder, else the current folder).
    """
    from threadpoolctl import threadpool_limits

    from trame.app import get_server

    threadpool_limits(1)
    if workdir is None:
        workdir = Path(source).resolve().parent if source is not None else Path.cwd()
    server = get_server("vascmesh", client_type="vue3")
    VascmeshApp(server, workdir=workdir, source=source, units=units, restore=restore)
    print(f"vascmesh GUI: working folder {Path(workdir).resolve()}", flush=True)
    server.start(port=port, host=host, open_browser=open_browser, timeout=timeout, show_connection_info=True)


__all__ = ["VascmeshApp", "serve", "DISPLAY_DEFAULTS", "INLINE_FIT_POINTS"]
