"""The 3-D scene of the GUI: one VTK renderer holding the four panes, the image slice and the
origin cursor, updated in place, and the picking that maps a click to a point, a branch,
a vessel, a control point or a mesh region.

Rendering choices, measured on the 2-core CPU machine with Mesa's llvmpipe (see
``benchmarks/bench_gui.py``):

- spheres are point splats (``vtkPointGaussianMapper`` with a sphere shader): one actor
  for all of them, a few milliseconds for BraVa's 2541 points where a ``vtkGlyph3D``
  mapper of 10 x 8 spheres took about 100 ms a frame;
- multisampling is off: it cost about 90 ms a frame at 1280 x 716 with llvmpipe;
- a mesh surface over :data:`LOD_FACES` faces is drawn during camera motion (and drags)
  from a coarse copy (every 4th section and wall node of each part, about 30 k faces for
  BraVa P1 at 24 nodes; as ParaView's level of detail does) and in full as soon as the
  motion stops: 0.4-0.6 s a frame for P1's 0.49 M faces, 40-70 ms for the copy.

Picking is done in numpy on the objects' own arrays (screen-space distances from the
camera's projection), so it costs the same for any number of points and never depends on
what a mapper keeps: a click selects the front-most point whose sphere covers it, or the
nearest polyline within a few pixels.
"""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import vtk  # noqa: E402
from vtk.util import numpy_support as ns  # noqa: E402

from vascmesh import views  # noqa: E402

#: mesh surfaces with more faces are drawn from a level of detail while the camera moves
#: (and in the first frame after an edit)
LOD_FACES = 150_000
#: picking tolerance for lines, pixels
LINE_PICK_PX = 6.0

COLOURS = {
    "background": (1.0, 1.0, 1.0),
    "data": (200, 30, 30), "selected": (255, 215, 0), "pending": (255, 140, 0),
    "line": (0, 0, 0),
    "inlet": (30, 160, 60), "outlet": (40, 90, 220), "furcation": (240, 140, 20), "confluence": (150, 60, 200),
    "isolated": (120, 120, 120),
    "branch": (80, 80, 80), "branch_selected": (220, 0, 180),
    "curve": (20, 90, 170), "curve_selected": (0, 170, 60),
    "control": (128, 128, 128), "section": (150, 60, 200),
    "mesh_plain": (200, 205, 215), "mesh_bad": (220, 20, 20), "mesh_edges": (40, 40, 40),
    "cursor": (255, 200, 0),
}

_SPHERE_SHADER = (
    "//VTK::Color::Impl\n"
    "float dist = dot(offsetVCVSOutput.xy, offsetVCVSOutput.xy);\n"
    "if (dist > 1.0) { discard; } else {\n"
    "  float z = sqrt(1.0 - dist);\n"
    "  diffuseColor *= 0.35 + 0.65 * z; ambientColor *= 0.35 + 0.65 * z;\n"
    "}\n"
)


def _rgb(name) -> np.ndarray:
    return np.array(COLOURS[name], dtype=np.uint8)


def _uint8_array(values: np.ndarray, name: str):
    array = ns.numpy_to_vtk(np.ascontiguousarray(values, dtype=np.uint8), deep=True,
                            array_type=vtk.VTK_UNSIGNED_CHAR)
    array.SetName(name)
    return array


def _quality_lut() -> np.ndarray:
    """(256, 3) uint8 colours for scaled Jacobians in (0, 1]: red through yellow to green."""
    t = np.linspace(0.0, 1.0, 256)
    red = np.clip(2.0 - 2.0 * t, 0, 1)
    green = np.clip(2.0 * t, 0, 1) * 0.8 + 0.1
    blue = np.full_like(t, 0.15)
    return (np.column_stack([red, green, blue]) * 255).astype(np.uint8)


_LUT = _quality_lut()


def quality_colours(scaled_jacobian: np.ndarray, flags: np.ndarray, mode: str) -> np.ndarray:
    """(F, 3) uint8 face colours of a mesh display mode.

    ``"quality"``: the scaled Jacobian through a red-yellow-green scale, cells <= 0 red;
    ``"check"``: light grey, the flagged sections and furcations red
    (:func:`vascmesh.views.quality_flags`); ``"plain"``: light grey.
    """
    n = scaled_jacobian.shape[0]
    if mode == "quality":
        index = np.clip((scaled_jacobian * 255).astype(np.int64), 0, 255)
        out = _LUT[index]
        out[scaled_jacobian <= 0] = _rgb("mesh_bad")
        return out
    out = np.tile(_rgb("mesh_plain"), (n, 1))
    if mode == "check":
        out[flags > 0] = _rgb("mesh_bad")
    return out


class _Splats:
    """Spheres of given radii at points, drawn by one point-splat actor, coloured per point."""

    def __init__(self, renderer, name: str):
        self.poly = vtk.vtkPolyData()
        self.mapper = vtk.vtkPointGaussianMapper()
        self.mapper.SetInputData(self.poly)
        self.mapper.SetScaleArray("radius")
        self.mapper.SetScaleFactor(1.0)
        self.mapper.EmissiveOff()
        self.mapper.SetSplatShaderCode(_SPHERE_SHADER)
        self.mapper.SetScalarModeToUsePointFieldData()
        self.mapper.SelectColorArray("colour")
        self.mapper.SetColorModeToDirectScalars()
        self.actor = vtk.vtkActor()
        self.actor.SetMapper(self.mapper)
        self.actor.GetProperty().SetAmbient(0.25)
        self.actor.SetPickable(False)
        self.name = name
        renderer.AddActor(self.actor)
        self.xyz = np.zeros((0, 3))
        self.radius = np.zeros(0)
        self.colour = np.zeros((0, 3), dtype=np.uint8)
        self.scale = 1.0

    def set(self, xyz, radius, colour):
        self.xyz = np.ascontiguousarray(xyz, dtype=np.float64).reshape(-1, 3).copy()
        self.radius = np.ascontiguousarray(radius, dtype=np.float64).reshape(-1).copy()
        self.colour = np.ascontiguousarray(colour, dtype=np.uint8).reshape(-1, 3).copy()
        points = vtk.vtkPoints()
        self._xyz_vtk = ns.numpy_to_vtk(self.xyz, deep=False)
        points.SetData(self._xyz_vtk)
        self.poly.SetPoints(points)
        self._apply_radius()
        self._colour_vtk = ns.numpy_to_vtk(self.colour, deep=False, array_type=vtk.VTK_UNSIGNED_CHAR)
        self._colour_vtk.SetName("colour")
        self.poly.GetPointData().AddArray(self._colour_vtk)
        self.poly.Modified()

    def _apply_radius(self):
        self._scaled = np.ascontiguousarray(self.radius * self.scale)
        array = ns.numpy_to_vtk(self._scaled, deep=False)
        array.SetName("radius")
        self._radius_vtk = array
        self.poly.GetPointData().AddArray(array)

    def set_scale(self, scale: float):
        self.scale = float(scale)
        self._apply_radius()
        self.poly.Modified()

    def moved(self, idx=None):
        """Tell VTK the positions / colours / radii arrays changed in place."""
        self.poly.GetPoints().Modified()
        self._colour_vtk.Modified()
        if idx is not None:
            self._scaled[idx] = self.radius[idx] * self.scale
        self._radius_vtk.Modified()
        self.poly.Modified()


class _Lines:
    """Polylines (a pyvista PolyData) with per-cell colours.

    ``front``: drawn in front of the spheres they run through (a depth offset), so that a
    branch or a curve inside the data spheres stays visible.
    """

    def __init__(self, renderer, name: str, width: float = 1.5, front: bool = False):
        self.mapper = vtk.vtkPolyDataMapper()
        if front:
            self.mapper.SetResolveCoincidentTopologyToPolygonOffset()
            self.mapper.SetRelativeCoincidentTopologyLineOffsetParameters(0.0, -60000.0)
        self.actor = vtk.vtkActor()
        self.actor.SetMapper(self.mapper)
        self.actor.GetProperty().SetLineWidth(width)
        self.actor.GetProperty().LightingOff()
        self.actor.SetPickable(False)
        self.name = name
        self.poly = None
        renderer.AddActor(self.actor)

    def set(self, poly, colour):
        self.poly = poly
        colour = np.asarray(colour, dtype=np.uint8)
        if colour.ndim == 1:
            self.mapper.ScalarVisibilityOff()
            self.actor.GetProperty().SetColor(*(colour / 255.0))
        else:
            poly.GetCellData().AddArray(_uint8_array(colour, "colour"))
            self.mapper.SetScalarModeToUseCellFieldData()
            self.mapper.SelectColorArray("colour")
            self.mapper.SetColorModeToDirectScalars()
            self.mapper.ScalarVisibilityOn()
        self.mapper.SetInputData(poly)

    def recolour(self, colour):
        poly = self.poly
        if poly is None:
            return
        array = poly.GetCellData().GetArray("colour")
        if array is None or array.GetNumberOfTuples() != len(colour):
            self.set(poly, colour)
            return
        ns.vtk_to_numpy(array)[:] = colour
        array.Modified()
        poly.Modified()


class _Labels:
    """Text labels at 3-D points (one 2-D actor for all of them)."""

    def __init__(self, renderer, colour=(0.1, 0.1, 0.1)):
        self.poly = vtk.vtkPolyData()
        self.mapper = vtk.vtkLabeledDataMapper()
        self.mapper.SetInputData(self.poly)
        self.mapper.SetLabelModeToLabelFieldData()
        self.mapper.SetFieldDataName("label")
        prop = self.mapper.GetLabelTextProperty()
        prop.SetFontSize(13)
        prop.SetColor(*colour)
        prop.BoldOn()
        prop.ShadowOff()
        self.actor = vtk.vtkActor2D()
        self.actor.SetMapper(self.mapper)
        renderer.AddActor(self.actor)

    def set(self, positions, texts):
        poly = vtk.vtkPolyData()
        points = vtk.vtkPoints()
        points.SetData(ns.numpy_to_vtk(np.asarray(positions, dtype=np.float64).reshape(-1, 3), deep=True))
        poly.SetPoints(points)
        labels = vtk.vtkStringArray()
        labels.SetName("label")
        for text in texts:
            labels.InsertNextValue(text)
        poly.GetPointData().AddArray(labels)
        self.poly = poly
        self.mapper.SetInputData(poly)


class Scene:
    """The renderer, the panes' actors and the picking.

    Parameters
    ----------
    size : initial render window size in pixels (the browser view resizes it).
    """

    PANES = ("data", "topology", "model", "mesh", "image")

    def __init__(self, size=(1024, 700)):
        self.renderer = vtk.vtkRenderer()
        self.renderer.SetBackground(*COLOURS["background"])
        self.render_window = vtk.vtkRenderWindow()
        self.render_window.SetMultiSamples(0)
        self.render_window.OffScreenRenderingOn()
        self.render_window.AddRenderer(self.renderer)
        self.render_window.SetSize(*size)
        self.interactor = vtk.vtkRenderWindowInteractor()
        self.interactor.SetRenderWindow(self.render_window)
        self.style = vtk.vtkInteractorStyleTrackballCamera()
        self.interactor.SetInteractorStyle(self.style)
        self.interactor.EnableRenderOff()
        r = self.renderer
        self.data_points = _Splats(r, "data")
        self.data_lines = _Lines(r, "data", 1.5)
        self.topo_points = _Splats(r, "topology")
        self.topo_lines = _Lines(r, "topology", 3.0, front=True)
        self.topo_labels = _Labels(r, (0.55, 0.0, 0.45))
        self.model_curves = _Lines(r, "model", 3.0, front=True)
        self.model_controls = _Splats(r, "model")
        self.model_polygon = _Lines(r, "model", 1.0)
        self.model_sections = _Lines(r, "model", 2.0)
        self.model_keys = _Splats(r, "model")
        self.model_labels = _Labels(r, (0.0, 0.3, 0.6))
        self.mesh_mapper = vtk.vtkPolyDataMapper()
        self.mesh_actor = vtk.vtkActor()
        self.mesh_actor.SetMapper(self.mesh_mapper)
        self.mesh_actor.SetPickable(False)
        r.AddActor(self.mesh_actor)
        self.cut_mapper = vtk.vtkDataSetMapper()
        self.cut_actor = vtk.vtkActor()
        self.cut_actor.SetMapper(self.cut_mapper)
        self.cut_actor.GetProperty().EdgeVisibilityOn()
        self.cut_actor.GetProperty().SetEdgeColor(*(np.array(COLOURS["mesh_edges"]) / 255))
        r.AddActor(self.cut_actor)
        self.slice_actor = vtk.vtkActor()
        self.slice_mapper = vtk.vtkPolyDataMapper()
        # the slice is drawn slightly behind what lies in its plane (the cursor, the centerline)
        self.slice_mapper.SetResolveCoincidentTopologyToPolygonOffset()
        self.slice_mapper.SetRelativeCoincidentTopologyPolygonOffsetParameters(2.0, 4.0)
        self.slice_actor.SetMapper(self.slice_mapper)
        self.slice_actor.GetProperty().LightingOff()
        self.slice_texture = vtk.vtkTexture()
        self.slice_texture.InterpolateOn()
        self.slice_actor.SetTexture(self.slice_texture)
        r.AddActor(self.slice_actor)
        self.cursor = _Splats(r, "cursor")
        self.layers = {
            "data": [self.data_points.actor, self.data_lines.actor],
            "topology": [self.topo_points.actor, self.topo_lines.actor],
            "topology_labels": [self.topo_labels.actor],
            "model": [self.model_curves.actor, self.model_keys.actor],
            "model_controls": [self.model_controls.actor, self.model_polygon.actor],
            "model_sections": [self.model_sections.actor],
            "model_labels": [self.model_labels.actor],
            "mesh": [self.mesh_actor],
            "mesh_cut": [self.cut_actor],
            "image": [self.slice_actor],
            "cursor": [self.cursor.actor],
        }
        for name in ("topology_labels", "model_labels", "model_controls", "model_sections", "mesh_cut", "image",
                     "cursor"):
            self.set_visible(name, False)
        self.network = None
        self.model = None
        self._curve_offsets = None
        self._control_offsets = None
        self._mesh_full = None
        self._mesh_lod = None
        self._mesh_face_region = None
        self._interacting = False
        self._branch_points = None
        self._branch_point_ids = None
        self._key_points = None
        self.sizes = {"data": 1.0, "topology": 1.0, "model": 1.0}

    # ------------------------------------------------------------ generic
    def set_visible(self, layer: str, visible: bool) -> None:
        for actor in self.layers[layer]:
            actor.SetVisibility(bool(visible))

    def visible(self, layer: str) -> bool:
        return bool(self.layers[layer][0].GetVisibility())

    def set_opacity(self, layer: str, opacity: float) -> None:
        for actor in self.layers[layer]:
            if isinstance(actor, vtk.vtkActor):
                actor.GetProperty().SetOpacity(float(opacity))

    def render(self) -> None:
        self.render_window.Render()

    def bounds(self) -> np.ndarray:
        return np.array(self.renderer.ComputeVisiblePropBounds())

    # ------------------------------------------------------------ network
    def show_network(self, network, selected=None, pending=None) -> None:
        """Draw the data pane: a sphere per point (radius r), the edges as black lines.

        Parameters
        ----------
        selected : the selected point index, or None.
        pending : ``{point: (xyz or None, r or None)}`` not yet committed changes.
        """
        self.network = network
        xyz = np.array(network.positions, dtype=np.float64)
        radius = np.array(network.radii, dtype=np.float64)
        colour = np.tile(_rgb("data"), (network.n_points, 1))
        for p, (pxyz, pr) in (pending or {}).items():
            if pxyz is not None:
                xyz[p] = pxyz
            if pr is not None:
                radius[p] = pr
            colour[p] = _rgb("pending")
        if selected is not None and 0 <= selected < network.n_points:
            colour[selected] = _rgb("selected")
        self.data_points.set(xyz, radius, colour)
        lines = views.network_lines(network)
        lines.points = xyz
        self.data_lines.set(lines, _rgb("line"))

    def refresh_network(self, network, selected=None, pending=None, angles: bool = False,
                        selected_branch=None) -> None:
        """Redraw the data and topology panes for ``network``: in place when only positions
        or radii changed since the last draw (same graph: a rotation, a move), else anew."""
        old = self.network
        same_graph = (old is not None and old.n_points == network.n_points and
                      (old.topology() is network.topology() or np.array_equal(old.edges, network.edges)))
        if not same_graph or self._key_points is None:
            self.show_network(network, selected, pending)
            self.data_points.set_scale(self.sizes["data"])
            self.show_topology(network, selected_branch, angles)
            return
        self.network = network
        xyz = self.data_points.xyz
        radius = self.data_points.radius
        xyz[:] = network.positions
        radius[:] = network.radii
        colour = self.data_points.colour
        colour[:] = _rgb("data")
        for p, (pxyz, pr) in (pending or {}).items():
            if pxyz is not None:
                xyz[p] = pxyz
            if pr is not None:
                radius[p] = pr
            colour[p] = _rgb("pending")
        if selected is not None and 0 <= selected < network.n_points:
            colour[selected] = _rgb("selected")
        self.data_points._scaled[:] = radius * self.data_points.scale
        self.data_points.moved()
        line_points = self.data_lines.poly.GetPoints()
        ns.vtk_to_numpy(line_points.GetData())[:] = xyz
        line_points.Modified()
        self.data_lines.poly.Modified()
        keys = self.topo_points
        keys.xyz[:] = network.positions[self._key_points]
        keys.moved()
        branch_points = self.topo_lines.poly.GetPoints()
        ns.vtk_to_numpy(branch_points.GetData())[:] = network.positions[self._branch_point_ids]
        branch_points.Modified()
        self.topo_lines.poly.Modified()
        self._branch_points = (network.positions[self._branch_point_ids], network.topology().branch_offsets)
        self.select_branch(selected_branch)
        if angles:
            records = views.topology_angles(network)
            self.topo_labels.set([r["position"] for r in records], [f"{r['angle_deg']:.1f}" for r in records])
        self.set_visible("topology_labels", angles)

    def move_data_point(self, point: int, xyz=None, radius=None, colour: str | None = None) -> None:
        """Move / resize / recolour one sphere in place (a drag step): no pipeline rebuild."""
        splats = self.data_points
        if xyz is not None:
            splats.xyz[point] = xyz
            line_points = self.data_lines.poly.GetPoints()
            line_points.SetPoint(int(point), *np.asarray(xyz, dtype=np.float64))
            line_points.Modified()
            self.data_lines.poly.Modified()
        if radius is not None:
            splats.radius[point] = radius
        if colour is not None:
            splats.colour[point] = _rgb(colour)
        splats.moved(point)

    def data_position(self, point: int) -> np.ndarray:
        return self.data_points.xyz[point].copy()

    def data_radius(self, point: int) -> float:
        return float(self.data_points.radius[point])

    def show_topology(self, network, selected_branch=None, angles: bool = False) -> None:
        """Draw the topology pane: key points coloured by kind, branches as polylines,
        optional topology-method angles as labels."""
        keys = views.topology_key_points(network)
        self._key_points = np.asarray(keys.point_data["point"])
        kinds = np.asarray(keys.point_data["kind"])
        palette = np.array([COLOURS[k] for k in views.KEY_KINDS], dtype=np.uint8)
        mean_r = float(np.mean(network.radii)) if network.n_points else 1.0
        radius = np.maximum(np.asarray(keys.point_data["radius"]), mean_r) * 1.25
        self.topo_points.set(np.asarray(keys.points), radius, palette[kinds])
        self.topo_points.set_scale(self.sizes["topology"])
        branches = views.topology_branches(network)
        self._branch_point_ids = np.asarray(branches.point_data["point"])
        self._branch_points = (np.asarray(branches.points), network.topology().branch_offsets)
        self.topo_lines.set(branches, self._branch_colours(network.topology().n_branches, selected_branch))
        if angles:
            records = views.topology_angles(network)
            self.topo_labels.set([r["position"] for r in records], [f"{r['angle_deg']:.1f}" for r in records])
        self.set_visible("topology_labels", angles)

    def _branch_colours(self, n: int, selected) -> np.ndarray:
        colour = np.tile(_rgb("branch"), (n, 1))
        if selected is not None and 0 <= selected < n:
            colour[selected] = _rgb("branch_selected")
        return colour

    def select_branch(self, selected) -> None:
        if self.network is not None and self.topo_lines.poly is not None:
            self.topo_lines.recolour(self._branch_colours(self.network.topology().n_branches, selected))

    # -------------------------------------------------------------- model
    def show_model(self, model, selected_vessel=None, selected_control=None, angles: bool = False) -> None:
        """Draw the model pane: spline curves, key points, control points and polygons,
        furcation sections and (optionally) the model-method angles."""
        self.model = model
        curves = views.model_curves(model)
        self._curve_offsets = np.asarray(curves.field_data["offsets"])
        self.model_curves.set(curves, self._curve_colours(len(model.vessels), selected_vessel))
        keys = views.model_key_points(model)
        kinds = np.asarray(keys.point_data["kind"])
        palette = np.array([COLOURS[k] for k in views.MODEL_KEY_KINDS], dtype=np.uint8)
        self.model_keys.set(np.asarray(keys.points), np.asarray(keys.point_data["radius"]) * 0.8, palette[kinds])
        self.model_keys.set_scale(self.sizes["model"])
        self._show_controls(model, selected_control)
        sections = views.model_sections(model)
        self.model_sections.set(sections, _rgb("section"))
        if angles:
            records = views.model_angles(model)
            self.model_labels.set([r["position"] for r in records], [r["label"] for r in records])
        self.set_visible("model_labels", angles)

    def show_sections(self, model) -> None:
        """Redraw the furcations' cross sections (after an edit rebuilt some furcations)."""
        self.model_sections.set(views.model_sections(model), _rgb("section"))

    def _show_controls(self, model, selected_control=None):
        controls = views.control_points(model)
        self._control_offsets = np.asarray(controls.field_data["offsets"])
        n = controls.n_points
        colour = np.tile(_rgb("control"), (n, 1))
        if selected_control is not None:
            v, k = selected_control
            if 0 <= v < len(model.vessels):
                colour[self._control_offsets[v] + k] = _rgb("selected")
        mean_r = np.mean([v.control_points[:, 3].mean() for v in model.vessels]) if model.vessels else 1.0
        self.model_controls.set(np.asarray(controls.points), np.full(n, 0.45 * mean_r), colour)
        self.model_controls.set_scale(self.sizes["model"])
        self.model_polygon.set(views.control_polygons(model), _rgb("control"))

    def _curve_colours(self, n, selected):
        colour = np.tile(_rgb("curve"), (n, 1))
        if selected is not None and 0 <= selected < n:
            colour[selected] = _rgb("curve_selected")
        return colour

    def select_vessel(self, selected) -> None:
        if self.model is not None:
            self.model_curves.recolour(self._curve_colours(len(self.model.vessels), selected))

    def update_vessels(self, model, vessels, selected_control=None) -> None:
        """Re-evaluate some vessels' curves and control points in place (a control-point drag)."""
        self.model = model
        curves = self.model_curves.poly
        pts = ns.vtk_to_numpy(curves.GetPoints().GetData())
        for v in vessels:
            a, b = int(self._curve_offsets[v]), int(self._curve_offsets[v + 1])
            pts[a:b] = model.vessels[v].evaluate(np.linspace(0.0, 1.0, b - a))[:, :3]
        curves.GetPoints().Modified()
        curves.Modified()
        counts = np.diff(self._control_offsets)
        if any(model.vessels[v].control_points.shape[0] != counts[v] for v in vessels):
            self._show_controls(model, selected_control)
            return
        splats = self.model_controls
        for v in vessels:
            a = int(self._control_offsets[v])
            cp = model.vessels[v].control_points
            splats.xyz[a:a + cp.shape[0]] = cp[:, :3]
        if selected_control is not None:
            splats.colour[:] = _rgb("control")
            splats.colour[self._control_offsets[selected_control[0]] + selected_control[1]] = _rgb("selected")
        splats.moved()
        polygon_points = self.model_polygon.poly.GetPoints()
        ns.vtk_to_numpy(polygon_points.GetData())[:] = splats.xyz
        polygon_points.Modified()
        self.model_polygon.poly.Modified()

    def control_point_xyz(self, vessel: int, index: int) -> np.ndarray:
        return self.model_controls.xyz[int(self._control_offsets[vessel]) + index].copy()

    def clear_model(self) -> None:
        self.model = None
        for layer in (self.model_curves, self.model_polygon, self.model_sections):
            layer.mapper.SetInputData(vtk.vtkPolyData())
            layer.poly = None
        for splats in (self.model_controls, self.model_keys):
            splats.set(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))

    # --------------------------------------------------------------- mesh
    def show_mesh(self, surface, display: str = "default", colour: str = "quality", parts=None,
                  cut=None, lod=None) -> None:
        """Draw the mesh pane.

        Parameters
        ----------
        surface : the mesh boundary (:func:`vascmesh.views.parts_surface` or
            :func:`vascmesh.views.mesh_surface`).
        display : ``"default"`` (coloured faces, edges when small enough), ``"solid"``,
            ``"wireframe"``, ``"section"`` (the cells of ``cut``, the wall faint).
        colour : ``"quality"``, ``"check"`` or ``"plain"`` (see :func:`quality_colours`).
        parts : None (whole mesh) or a set of (region_kind, region_id) to show.
        cut : for the section display, the cells a plane crosses (:func:`vascmesh.views.cells_grid`).
        lod : a coarse copy of ``surface`` (``vascmesh.views.parts_surface(..., stride=k)``) drawn
            during camera motion when the surface has over :data:`LOD_FACES` faces; None: a
            quadric-clustered copy is made on the first motion.
        """
        faces = self._filtered(surface, parts, colour)
        self._mesh_face_region = np.column_stack([np.asarray(faces.cell_data["region_kind"]),
                                                  np.asarray(faces.cell_data["region_id"])])
        self._mesh_full = faces
        big = faces.n_cells > LOD_FACES
        self._mesh_lod = self._filtered(lod, parts, colour) if (lod is not None and big) else None
        self._lod_pending = big and self._mesh_lod is None
        self.mesh_mapper.SetInputData(self._mesh_lod if self._interacting and self._mesh_lod is not None
                                      else faces)
        self.mesh_mapper.SetScalarModeToUseCellFieldData()
        self.mesh_mapper.SelectColorArray("colour")
        self.mesh_mapper.SetColorModeToDirectScalars()
        self.mesh_mapper.ScalarVisibilityOn()
        prop = self.mesh_actor.GetProperty()
        prop.SetEdgeColor(*(np.array(COLOURS["mesh_edges"]) / 255))
        prop.SetRepresentationToWireframe() if display == "wireframe" else prop.SetRepresentationToSurface()
        prop.SetEdgeVisibility(display == "default" and faces.n_cells <= LOD_FACES)
        prop.SetOpacity(0.25 if display == "section" else self._mesh_opacity())
        self.set_visible("mesh_cut", display == "section" and cut is not None)
        if display == "section" and cut is not None:
            cut.cell_data["colour"] = quality_colours(np.asarray(cut.cell_data["scaled_jacobian"]),
                                                      np.asarray(cut.cell_data["quality_flag"]), colour)
            self.cut_mapper.SetInputData(cut)
            self.cut_mapper.SetScalarModeToUseCellFieldData()
            self.cut_mapper.SelectColorArray("colour")
            self.cut_mapper.SetColorModeToDirectScalars()
            self.cut_mapper.ScalarVisibilityOn()

    @staticmethod
    def _filtered(surface, parts, colour):
        """``surface`` restricted to some (region_kind, region_id) parts, with face colours."""
        faces = surface
        if parts is not None:
            kind = np.asarray(faces.cell_data["region_kind"])
            rid = np.asarray(faces.cell_data["region_id"])
            keep = np.zeros(faces.n_cells, dtype=bool)
            for k, i in np.array(sorted(parts), dtype=np.int64).reshape(-1, 2):
                keep |= (kind == k) & (rid == i)
            faces = faces.extract_cells(np.flatnonzero(keep)).extract_surface(
                algorithm="dataset_surface", pass_pointid=False, pass_cellid=False)
        faces.cell_data["colour"] = quality_colours(np.asarray(faces.cell_data["scaled_jacobian"]),
                                                    np.asarray(faces.cell_data["quality_flag"]), colour)
        return faces

    @property
    def interacting(self) -> bool:
        return self._interacting

    def prepare_level_of_detail(self) -> None:
        """Make the camera-motion copy of a big mesh surface (about 0.3 s for 0.5 M faces),
        when it is not made yet: called once the still frame is out."""
        if getattr(self, "_lod_pending", False) and self._mesh_full is not None:
            self._mesh_lod = self._level_of_detail(self._mesh_full)
            self._lod_pending = False

    def _mesh_opacity(self) -> float:
        return getattr(self, "mesh_opacity", 1.0)

    @staticmethod
    def _level_of_detail(faces):
        clustering = vtk.vtkQuadricClustering()
        clustering.SetInputData(faces)
        clustering.AutoAdjustNumberOfDivisionsOn()
        clustering.SetNumberOfDivisions(160, 160, 160)
        clustering.CopyCellDataOn()
        clustering.Update()
        lod = vtk.vtkPolyData()
        lod.ShallowCopy(clustering.GetOutput())
        return lod

    def clear_mesh(self) -> None:
        self._mesh_full = self._mesh_lod = None
        self._lod_pending = False
        self.mesh_mapper.SetInputData(vtk.vtkPolyData())
        self.cut_mapper.SetInputData(vtk.vtkUnstructuredGrid())
        self.set_visible("mesh_cut", False)

    def set_interacting(self, interacting: bool) -> None:
        """Camera motion started / stopped: swap a big mesh for its level of detail."""
        self._interacting = bool(interacting)
        if interacting:
            self.prepare_level_of_detail()
        if self._mesh_full is not None and self._mesh_lod is not None:
            self.mesh_mapper.SetInputData(self._mesh_lod if interacting else self._mesh_full)

    @property
    def mesh_faces(self) -> int:
        return 0 if self._mesh_full is None else int(self._mesh_full.n_cells)

    # -------------------------------------------------------------- image
    def show_slice(self, slice_, window, opacity: float = 1.0, reference=None) -> None:
        """Draw an oblique image slice as a textured quad at its world corners."""
        plane, rgba = views.image_slice_plane(slice_, window, reference)
        image = vtk.vtkImageData()
        rows, cols = rgba.shape[:2]
        image.SetDimensions(cols, rows, 1)
        pixels = ns.numpy_to_vtk(np.ascontiguousarray(rgba[::-1].reshape(-1, 4)), deep=True,
                                 array_type=vtk.VTK_UNSIGNED_CHAR)
        pixels.SetName("rgba")
        image.GetPointData().SetScalars(pixels)
        self.slice_texture.SetInputData(image)
        self.slice_mapper.SetInputData(plane)
        self.slice_actor.GetProperty().SetOpacity(float(opacity))
        self.slice_actor.SetVisibility(True)

    def set_cursor(self, xyz, radius: float, visible: bool = True) -> None:
        self.cursor.set(np.asarray(xyz, dtype=np.float64).reshape(1, 3), [radius], [COLOURS["cursor"]])
        self.set_visible("cursor", visible)

    # ------------------------------------------------------------- camera
    def camera_state(self) -> dict:
        cam = self.renderer.GetActiveCamera()
        return {"position": list(cam.GetPosition()), "focal_point": list(cam.GetFocalPoint()),
                "view_up": list(cam.GetViewUp()), "view_angle": cam.GetViewAngle(),
                "parallel_scale": cam.GetParallelScale(), "parallel": bool(cam.GetParallelProjection())}

    def set_camera_state(self, state: dict) -> None:
        cam = self.renderer.GetActiveCamera()
        cam.SetPosition(*state["position"])
        cam.SetFocalPoint(*state["focal_point"])
        cam.SetViewUp(*state["view_up"])
        cam.SetViewAngle(state.get("view_angle", 30.0))
        cam.SetParallelScale(state.get("parallel_scale", 1.0))
        cam.SetParallelProjection(bool(state.get("parallel", False)))
        self.renderer.ResetCameraClippingRange()

    def view_direction(self) -> np.ndarray:
        """Unit vector from the camera towards its focal point (into the screen)."""
        cam = self.renderer.GetActiveCamera()
        d = np.array(cam.GetFocalPoint()) - np.array(cam.GetPosition())
        return d / np.linalg.norm(d)

    def view_up(self) -> np.ndarray:
        return np.array(self.renderer.GetActiveCamera().GetViewUp())

    def reset_camera(self) -> None:
        self.renderer.ResetCamera()

    def look_along(self, direction, up=(0.0, 1.0, 0.0)) -> None:
        """Point the camera along ``direction`` (into the screen) at the scene, ``up`` upwards."""
        self.renderer.ResetCamera()
        cam = self.renderer.GetActiveCamera()
        focal = np.array(cam.GetFocalPoint())
        distance = cam.GetDistance()
        direction = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
        cam.SetPosition(*(focal - distance * direction))
        cam.SetViewUp(*up)
        self.renderer.ResetCamera()

    def fly_to(self, point, radius: float) -> None:
        """Centre the camera on ``point`` with about ``radius`` mm around it in view."""
        cam = self.renderer.GetActiveCamera()
        direction = self.view_direction()
        point = np.asarray(point, dtype=np.float64)
        distance = max(float(radius), 1e-3) / np.tan(np.radians(cam.GetViewAngle() / 2.0))
        cam.SetFocalPoint(*point)
        cam.SetPosition(*(point - distance * direction))
        self.renderer.ResetCameraClippingRange()

    # ------------------------------------------------------------ picking
    def _matrix(self) -> np.ndarray:
        width, height = self.render_window.GetSize()
        cam = self.renderer.GetActiveCamera()
        aspect = width / max(height, 1)
        m = cam.GetCompositeProjectionTransformMatrix(aspect, -1, 1)
        return np.array([[m.GetElement(i, j) for j in range(4)] for i in range(4)])

    def world_to_display(self, points) -> np.ndarray:
        """(N, 3) display coordinates (x, y from the bottom left in pixels, depth in [0, 1])."""
        width, height = self.render_window.GetSize()
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        h = np.c_[points, np.ones(len(points))] @ self._matrix().T
        ndc = h[:, :3] / h[:, 3:4]
        vx0, vy0, vx1, vy1 = self.renderer.GetViewport()
        x = (vx0 + (ndc[:, 0] + 1) / 2 * (vx1 - vx0)) * width
        y = (vy0 + (ndc[:, 1] + 1) / 2 * (vy1 - vy0)) * height
        return np.column_stack([x, y, (ndc[:, 2] + 1) / 2])

    def display_to_world(self, x: float, y: float, depth: float) -> np.ndarray:
        ren = self.renderer
        ren.SetDisplayPoint(float(x), float(y), float(depth))
        ren.DisplayToWorld()
        w = np.array(ren.GetWorldPoint())
        return w[:3] / w[3]

    def _pixels_per_mm(self, points) -> np.ndarray:
        """Screen size in pixels of one millimetre at each point (perspective aware)."""
        cam = self.renderer.GetActiveCamera()
        height = self.render_window.GetSize()[1]
        if cam.GetParallelProjection():
            return np.full(len(points), height / (2.0 * cam.GetParallelScale()))
        depth = (np.asarray(points) - np.array(cam.GetPosition())) @ self.view_direction()
        return height / (2.0 * np.maximum(depth, 1e-6) * np.tan(np.radians(cam.GetViewAngle() / 2.0)))

    def _pick_spheres(self, xyz, radius, x, y, min_px: float = 4.0):
        if len(xyz) == 0:
            return None
        d = self.world_to_display(xyz)
        per_mm = self._pixels_per_mm(xyz)
        r_px = np.maximum(np.asarray(radius) * per_mm, min_px)
        dist_px = np.hypot(d[:, 0] - x, d[:, 1] - y)
        hit = np.flatnonzero((dist_px <= r_px) & (d[:, 2] >= 0) & (d[:, 2] <= 1))
        if hit.size == 0:
            return None
        # the sphere seen at that pixel: the smallest depth of the sphere surfaces hit there
        cam = np.array(self.renderer.GetActiveCamera().GetPosition())
        centre_depth = (np.asarray(xyz)[hit] - cam) @ self.view_direction()
        r_mm = r_px[hit] / per_mm[hit]
        surface = centre_depth - np.sqrt(np.maximum(r_mm ** 2 - (dist_px[hit] / per_mm[hit]) ** 2, 0.0))
        return int(hit[np.argmin(surface)])

    def pick_data_point(self, x, y):
        """Index of the front-most data sphere under display position (x, y), or None."""
        s = self.data_points
        if not s.actor.GetVisibility():
            return None
        return self._pick_spheres(s.xyz, s.radius * s.scale, x, y)

    def pick_cursor(self, x, y) -> bool:
        s = self.cursor
        return bool(s.actor.GetVisibility()) and self._pick_spheres(s.xyz, s.radius, x, y, 6.0) is not None

    def pick_control_point(self, x, y):
        """(vessel, index) of the front-most control point under (x, y), or None."""
        s = self.model_controls
        if not s.actor.GetVisibility() or self._control_offsets is None:
            return None
        k = self._pick_spheres(s.xyz, s.radius * s.scale, x, y, 5.0)
        if k is None:
            return None
        v = int(np.searchsorted(self._control_offsets, k, side="right") - 1)
        return v, int(k - self._control_offsets[v])

    def _pick_polyline(self, points, offsets, x, y):
        """Index of the polyline of ``points`` (CSR ``offsets``) nearest to (x, y) in pixels."""
        if points is None or len(points) < 2:
            return None
        d = self.world_to_display(points)
        a, b = d[:-1, :2], d[1:, :2]
        valid = np.ones(len(points) - 1, dtype=bool)
        valid[np.asarray(offsets[1:-1]) - 1] = False  # no segment across two polylines
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", np.array([x, y]) - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12),
                    0, 1)
        closest = a + t[:, None] * ab
        dist = np.hypot(closest[:, 0] - x, closest[:, 1] - y)
        dist[~valid] = np.inf
        depth = d[:-1, 2] + t * (d[1:, 2] - d[:-1, 2])
        near = np.flatnonzero(dist <= LINE_PICK_PX)
        if near.size == 0:
            return None
        seg = int(near[np.argmin(depth[near])])
        return int(np.searchsorted(offsets, seg, side="right") - 1)

    def pick_branch(self, x, y):
        """Topology branch id under (x, y), or None."""
        if self._branch_points is None or not self.topo_lines.actor.GetVisibility():
            return None
        return self._pick_polyline(*self._branch_points, x, y)

    def pick_vessel(self, x, y):
        """Model vessel id under (x, y), or None."""
        if self.model_curves.poly is None or not self.model_curves.actor.GetVisibility():
            return None
        pts = ns.vtk_to_numpy(self.model_curves.poly.GetPoints().GetData())
        return self._pick_polyline(pts, self._curve_offsets, x, y)

    def pick_mesh_region(self, x, y):
        """(region_kind, region_id) (0 vessel, 1 furcation) of the mesh face under (x, y), or None."""
        if self._mesh_full is None or not self.mesh_actor.GetVisibility():
            return None
        picker = vtk.vtkCellPicker()
        picker.SetTolerance(0.0005)
        picker.PickFromListOn()
        self.mesh_actor.SetPickable(True)
        picker.AddPickList(self.mesh_actor)
        self.mesh_mapper.SetInputData(self._mesh_full)
        try:
            picker.Pick(float(x), float(y), 0.0, self.renderer)
        finally:
            self.mesh_actor.SetPickable(False)
        cell = picker.GetCellId()
        if cell < 0:
            return None
        return tuple(int(v) for v in self._mesh_face_region[cell])

    def frame_pixels(self) -> np.ndarray:
        """The frame just rendered as (rows, cols, 3) uint8, top row first (no re-render)."""
        width, height = self.render_window.GetSize()
        pixels = vtk.vtkUnsignedCharArray()
        self.render_window.GetPixelData(0, 0, width - 1, height - 1, 0, pixels, 0)
        return ns.vtk_to_numpy(pixels).reshape(height, width, 3)[::-1]

    def screenshot(self) -> np.ndarray:
        """The current frame as (rows, cols, 3) uint8, top row first."""
        self.render_window.Render()
        grab = vtk.vtkWindowToImageFilter()
        grab.SetInput(self.render_window)
        grab.ReadFrontBufferOff()
        grab.Update()
        image = grab.GetOutput()
        width, height, _ = image.GetDimensions()
        pixels = ns.vtk_to_numpy(image.GetPointData().GetScalars()).reshape(height, width, -1)
        return pixels[::-1, :, :3].copy()



__all__ = ["Scene", "COLOURS", "LOD_FACES", "quality_colours"]
