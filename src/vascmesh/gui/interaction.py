"""Mouse handling of the 3-D view on the server's VTK interactor, by edit mode."""

from __future__ import annotations

import math
import time

import numpy as np

from vascmesh.errors import VascmeshError
from vascmesh.gui import engine

#: clicks that move the mouse less than this (pixels) between press and release pick
CLICK_PX = 4.0


class Interaction:
    """Mouse handling on the server's VTK interactor, by edit mode.

    A press on something draggable (a data sphere in data mode, a control point in model
    mode, the image cursor in any mode) starts a drag in the view plane at that object's
    depth; any other press goes to the camera (trackball), and a press released without
    moving picks: a branch (topology), a vessel (model), a mesh part (mesh, with ctrl).
    """

    def __init__(self, app: VascmeshApp):
        self.app = app
        self.press = None
        style = app.scene.style
        style.AddObserver("LeftButtonPressEvent", self.on_press)
        style.AddObserver("MouseMoveEvent", self.on_move)
        style.AddObserver("LeftButtonReleaseEvent", self.on_release)
        style.AddObserver("StartInteractionEvent", self.on_start)
        style.AddObserver("EndInteractionEvent", self.on_end)
        self.style = style

    def _position(self):
        return self.app.scene.interactor.GetEventPosition()

    def on_press(self, _obj, _event):
        app = self.app
        if app.session is None:
            self.style.OnLeftButtonDown()
            return
        x, y = self._position()
        iren = app.scene.interactor
        scene = app.scene
        mode = app.state.mode
        with app.state:
            if app.image is not None and app.state.show_image and scene.pick_cursor(x, y):
                depth = scene.world_to_display(app._cursor_xyz())[0, 2]
                app.drag = {"kind": "cursor", "depth": depth}
                scene.set_interacting(True)
                return
            if mode == "data":
                point = scene.pick_data_point(x, y)
                if point is not None:
                    depth = scene.world_to_display(scene.data_position(point))[0, 2]
                    app.drag = {"kind": "point", "point": point, "depth": depth, "moved": False, "at": (x, y)}
                    scene.set_interacting(True)
                    app.select_point(point)
                    app._update_info()
                    app._push()
                    return
            if mode == "model" and app.session.model is not None and app.state.model_controls:
                hit = scene.pick_control_point(x, y)
                if hit is not None:
                    vessel, index = hit
                    if index < app.session.model.vessels[vessel].fixed_start:
                        app.say(f"control point {index} of vessel {vessel} is pinned to its parent's end", "guide")
                        return
                    depth = scene.world_to_display(scene.control_point_xyz(vessel, index))[0, 2]
                    app.drag = {"kind": "control", "vessel": vessel, "index": index, "depth": depth,
                                "work": app.session.model, "xyz": None}
                    scene.set_interacting(True)
                    app.selection["control"] = (vessel, index)
                    app.select_vessel(vessel)
                    scene.update_vessels(app.session.model, [vessel], (vessel, index))
                    app._update_info()
                    app._push()
                    return
        self.press = (x, y, bool(iren.GetControlKey()), bool(iren.GetShiftKey()))
        self.style.OnLeftButtonDown()

    def on_move(self, _obj, _event):
        app = self.app
        drag = app.drag
        if drag is None:
            self.style.OnMouseMove()
            return
        start = time.perf_counter()
        x, y = self._position()
        scene = app.scene
        if not drag.get("moved", True) and math.hypot(x - drag["at"][0], y - drag["at"][1]) < 1.0:
            return  # the pointer has not left the pixel it pressed: a click, not a drag (yet)
        xyz = scene.display_to_world(x, y, drag["depth"])
        if drag["kind"] == "point":
            p = drag["point"]
            current = app.pending.get(p, [None, None])
            app.pending[p] = [xyz, current[1]]
            drag["moved"] = True
            scene.move_data_point(p, xyz=xyz, colour="selected")
        elif drag["kind"] == "control":
            try:
                edit = engine.move_control_point(app.session.model, drag["vessel"], drag["index"], xyz=xyz)
            except VascmeshError as exc:
                app.say(str(exc), "error")
                return
            drag["xyz"], drag["work"] = xyz, edit.model
            scene.update_vessels(edit.model, edit.vessels, (drag["vessel"], drag["index"]))
        elif drag["kind"] == "cursor":
            app._cursor = xyz
            app._draw_cursor()
        app.timings["drag_step"] = time.perf_counter() - start
        # one frame once the queued events are handled: moves that arrive faster than
        # frames render merge into one frame instead of piling up behind each other
        app._push()
        app.timings["drag_frame"] = time.perf_counter() - start
        if app.trace:
            print(f"trace move {time.time():.3f} step {1000 * app.timings['drag_step']:.1f} ms "
                  f"frame {1000 * app.timings['drag_frame']:.1f} ms", flush=True)

    def on_release(self, _obj, _event):
        app = self.app
        drag = app.drag
        if drag is None:
            self.style.OnLeftButtonUp()
            press, self.press = self.press, None
            if press is not None:
                x, y = self._position()
                if math.hypot(x - press[0], y - press[1]) <= CLICK_PX:
                    self.click(x, y, press[2] or press[3])
            return
        app.drag = None
        if app.trace:
            print(f"trace release {drag['kind']} {time.time():.3f}", flush=True)
        with app.state:
            if drag["kind"] == "point":
                if drag["moved"]:
                    app.say(f"point {drag['point']} moved ({len(app.pending)} pending change(s)): Update keeps, "
                            "Reset discards", "guide")
                app._update_info()
            elif drag["kind"] == "control" and drag["xyz"] is not None:
                app.apply({"op": "control_point", "vessel": drag["vessel"], "index": drag["index"],
                           "xyz": [float(c) for c in drag["xyz"]]}, model=drag["work"])
                if app.mesh_result is not None and app.state.auto_remesh:
                    app.run_mesh()
            elif drag["kind"] == "cursor":
                app.say(f"cursor at {np.round(app._cursor, 2).tolist()} mm", "output")
                if app.image is not None:
                    app.cut_slice()
                app._autosave_soon()
        if not app._full_frame_pending and not app._camera_moving:  # else the remesh's full frame follows
            app.scene.set_interacting(False)
        app._push()

    def click(self, x, y, modifier: bool):
        app = self.app
        mode = app.state.mode
        scene = app.scene
        with app.state:
            if mode == "topology":
                app.select_branch(scene.pick_branch(x, y))
            elif mode == "model":
                vessel = scene.pick_vessel(x, y)
                app.selection["control"] = None
                app.select_vessel(vessel)
            elif mode == "data":
                app.select_point(None)
            elif mode == "mesh" and modifier and app.mesh_result is not None:
                region = scene.pick_mesh_region(x, y)
                if region is not None:
                    kind, rid = ("vessel", region[1]) if region[0] == 0 else ("furcation", region[1])
                    vessel = rid if kind == "vessel" else app.mesh_result.model.furcations[rid].parent
                    parts = app.selection["parts"]
                    parts.symmetric_difference_update({int(vessel)})
                    app.say(f"{kind} {rid} picked; parts shown: {sorted(parts)}", "output")
                    if app.state.mesh_parts_only:
                        app._draw_mesh()
            app._update_info()
        app._push()

    def on_start(self, _obj, _event):
        self.app._camera_moving = True
        self.app.scene.set_interacting(True)

    def on_end(self, _obj, _event):
        app = self.app
        app._camera_moving = False
        if app.drag is None:
            app.scene.set_interacting(False)
        if app.image is not None and app.state.image_follow:
            with app.state:
                app.cut_slice()
        if app.mesh_result is not None and app.state.mesh_display == "section":
            app._draw_mesh()
        app._autosave_soon()
        app._push()
