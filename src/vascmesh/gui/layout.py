"""The page of the GUI (trame + Vuetify 3): the top bar, the side panel, the 3-D view, the
2-D slice pane and the message bar; every control is bound to the application's state and
methods (:class:`vascmesh.gui.app.VascmeshApp`)."""

from __future__ import annotations


def build_layout(app) -> None:
    """Build the page of ``app`` (its trame server's layout); sets ``app.ctrl.view_update``."""
    from trame.ui.vuetify3 import VAppLayout
    from trame.widgets import html
    from trame.widgets import vtk as vtk_widgets
    from trame.widgets import vuetify3 as v3

    def checkbox(model, label, ident=None, **kw):
        return v3.VCheckbox(v_model=(model,), label=label, density="compact", hide_details=True,
                            id=ident or f"cb-{model}", **kw)

    def slider(model, label, lo, hi, step, ident=None):
        return v3.VSlider(v_model=(model,), label=label, min=lo, max=hi, step=step, density="compact",
                          hide_details=True, thumb_label=True, id=ident or f"sl-{model}",
                          classes="my-1")

    with VAppLayout(app.server, full_height=True) as layout:
        layout.root.classes = "vascmesh"
        with v3.VAppBar(density="compact", elevation=1):
            v3.VAppBarTitle("vascmesh", classes="text-h6")
            html.Div("{{ source_name }}", classes="text-caption mx-3", id="source-name")
            v3.VSpacer()
            html.Span("edit:", classes="text-caption mr-2")
            with v3.VBtnToggle(v_model=("mode",), mandatory=True, density="compact", divided=True,
                               variant="outlined", id="mode-toggle"):
                for mode in ("off", "data", "topology", "model", "mesh"):
                    v3.VBtn(mode, value=mode, id=f"mode-{mode}", size="small")
            v3.VBtn(icon="mdi-undo", click=app.undo, id="btn-undo", disabled=("!info.can_undo",), size="small")
            v3.VBtn(icon="mdi-redo", click=app.redo, id="btn-redo", disabled=("!info.can_redo",), size="small")
            v3.VBtn(icon="mdi-crop-free", click=app.reset_camera, id="btn-reset-camera", size="small")

        with v3.VNavigationDrawer(width=370, permanent=True, id="drawer"):
            with html.Div(classes="d-flex flex-wrap px-2 pt-1", id="panes"):
                html.Span("panes:", classes="text-caption mt-2 mr-1")
                for key, title in (("show_data", "data"), ("show_topology", "topology"), ("show_model", "model"),
                                   ("show_mesh", "mesh"), ("show_image", "image")):
                    checkbox(key, title, classes="mr-1")
            with v3.VExpansionPanels(multiple=True, variant="accordion",
                                     v_model=("open_panels", ["data", "topology", "model", "mesh", "image"])):
                with v3.VExpansionPanel(title="Import / export / session", value="io"):
                    with v3.VExpansionPanelText():
                        html.Div("working folder: {{ workdir_name }}", classes="text-caption")
                        v3.VSelect(v_model=("import_name",), items=("centerline_files",), label="centerline or "
                                   "surface file", density="compact", hide_details=True, id="import-select")
                        v3.VBtn("Open", click=app.import_selected, size="small", id="btn-open", classes="my-1")
                        v3.VFileInput(v_model=("upload_file",), label="upload (file picker)", density="compact",
                                      hide_details=True, id="upload", show_size=True)
                        v3.VSelect(v_model=("export_kind",), items=("export_kinds",), label="export",
                                   density="compact", hide_details=True, id="export-kind", classes="mt-2")
                        v3.VTextField(v_model=("export_name",), label="file name (in the working folder)",
                                      density="compact", hide_details=True, id="export-name")
                        v3.VBtn("Export", click=app.export, size="small", id="btn-export", classes="my-1")
                        html.A("{{ last_export }}", href=("'vascmesh/download/' + last_export.split(', ')[0]",),
                               v_if="last_export", classes="text-caption", id="last-export")
                        v3.VTextField(v_model=("session_name",), label="session name", density="compact",
                                      hide_details=True, id="session-name", classes="mt-2")
                        v3.VBtn("Save session", click=app.save_session, size="small", id="btn-save-session")
                        v3.VSelect(v_model=("open_session_name",), items=("session_files",),
                                   label="saved sessions", density="compact", hide_details=True,
                                   id="session-select")
                        v3.VBtn("Open session", click=app.open_session, size="small", id="btn-open-session")
                with v3.VExpansionPanel(value="data", title="Data"):
                    with v3.VExpansionPanelText():
                        slider("data_opacity", "opacity", 0, 1, 0.05)
                        slider("data_size", "size", 0.1, 2, 0.05)
                        slider("resample", "resample", 0.05, 1, 0.05)
                        with html.Div(classes="d-flex flex-wrap"):
                            v3.VBtn("Update", click=app.update_pending, size="small", id="btn-update",
                                    color="primary", classes="ma-1")
                            v3.VBtn("Reset", click=app.reset_pending, size="small", id="btn-reset",
                                    classes="ma-1")
                            v3.VBtn("Delete point", click=lambda: app._data_action("_key_delete"),
                                    size="small", id="btn-delete-point", classes="ma-1")
                            v3.VBtn("Add point", click=lambda: app._data_action("_key_add_point"),
                                    size="small", id="btn-add-point", classes="ma-1")
                            v3.VBtn("Add branch", click=lambda: app._data_action("_key_add_branch"),
                                    size="small", id="btn-add-branch", classes="ma-1")
                            v3.VBtn("Crop", click=app.crop, size="small", id="btn-crop", classes="ma-1")
                            v3.VBtn("Uncrop", click=app.uncrop, size="small", id="btn-uncrop", classes="ma-1")
                with v3.VExpansionPanel(value="topology", title="Topology"):
                    with v3.VExpansionPanelText():
                        slider("topo_opacity", "opacity", 0, 1, 0.05)
                        slider("topo_size", "size", 0.2, 3, 0.1)
                        checkbox("topo_angles", "show angles (topology method)")
                with v3.VExpansionPanel(value="model", title="Model"):
                    with v3.VExpansionPanelText():
                        slider("model_opacity", "opacity", 0, 1, 0.05)
                        slider("model_size", "size", 0.2, 3, 0.1)
                        with html.Div(classes="d-flex flex-wrap"):
                            checkbox("model_controls", "control points")
                            checkbox("model_sections", "furcation sections")
                            checkbox("model_angles", "show angles (model method)")
                        with html.Div(classes="d-flex"):
                            checkbox("smooth_s", "λs")
                            checkbox("smooth_r", "λr")
                        html.Div("vessel {{ info.selected_vessel }}: λs {{ (info.lambda_s || 0).toPrecision(3) }}"
                                 ", λr {{ (info.lambda_r || 0).toPrecision(3) }}",
                                 v_if="info.selected_vessel !== null && info.selected_vessel !== undefined",
                                 classes="text-caption", id="lambda-info")
                        v3.VProgressLinear(indeterminate=True, v_if="model_busy", color="primary")
                with v3.VExpansionPanel(value="mesh", title="Mesh"):
                    with v3.VExpansionPanelText():
                        with html.Div(classes="d-flex"):
                            v3.VTextField(v_model=("mesh_nodes",), label="nodes N", type="number",
                                          density="compact", hide_details=True, id="mesh-nodes", classes="mr-1")
                            v3.VTextField(v_model=("mesh_density",), label="density d", type="number",
                                          step=0.05, density="compact", hide_details=True, id="mesh-density")
                        with html.Div(classes="d-flex"):
                            v3.VTextField(v_model=("mesh_layers",), label="layer ratios", density="compact",
                                          hide_details=True, id="mesh-layers", classes="mr-1")
                            v3.VTextField(v_model=("mesh_counts",), label="layer counts", density="compact",
                                          hide_details=True, id="mesh-counts")
                        with html.Div(classes="d-flex"):
                            v3.VTextField(v_model=("mesh_grading",), label="grading (0: none)", type="number",
                                          density="compact", hide_details=True, id="mesh-grading", classes="mr-1")
                            v3.VTextField(v_model=("mesh_extensions",), label="flow extensions (radii)",
                                          type="number", density="compact", hide_details=True,
                                          id="mesh-extensions")
                        with html.Div(classes="d-flex"):
                            v3.VSelect(v_model=("deform_surface",), items=("surface_files",),
                                       label="deform onto", clearable=True, density="compact", hide_details=True,
                                       id="deform-surface", classes="mr-1")
                            v3.VTextField(v_model=("deform_distance",), label="max mm", type="number",
                                          density="compact", hide_details=True, id="deform-distance")
                        with html.Div(classes="d-flex align-center my-1"):
                            v3.VBtn("Mesh", click=app.run_mesh, color="primary", size="small", id="btn-mesh",
                                    disabled=("mesh_busy",))
                            v3.VBtn("Cancel", click=app.cancel_mesh, size="small", id="btn-cancel-mesh",
                                    v_if="mesh_busy", classes="ml-1")
                            checkbox("auto_remesh", "remesh after edits", classes="ml-2")
                        v3.VProgressLinear(model_value=("mesh_progress",), v_if="mesh_busy", height=8,
                                           color="primary", id="mesh-progress")
                        html.Div("{{ mesh_stage }}", v_if="mesh_busy", classes="text-caption")
                        v3.VSelect(v_model=("mesh_display",), items=(["default", "solid", "wireframe",
                                                                       "section"],),
                                   label="display", density="compact", hide_details=True, id="mesh-display")
                        v3.VSelect(v_model=("mesh_colour",), items=(["quality", "check", "plain"],),
                                   label="colour (quality: scaled Jacobian; check: invalid parts red)",
                                   density="compact", hide_details=True, id="mesh-colour")
                        checkbox("mesh_parts_only", "only the ctrl-clicked vessels")
                        slider("mesh_opacity", "opacity", 0, 1, 0.05)
                        html.Div("{{ (info.mesh_hexahedra || 0).toLocaleString() }} hexahedra",
                                 classes="text-caption", id="mesh-count")
                with v3.VExpansionPanel(value="image", title="Image"):
                    with v3.VExpansionPanelText():
                        v3.VSelect(v_model=("image_name",), items=("image_files",), label="image (NIfTI, "
                                   "MHA, NRRD)", density="compact", hide_details=True, id="image-select")
                        with html.Div(classes="d-flex flex-wrap"):
                            v3.VBtn("Load", click=lambda: app.load_image(app.state.image_name), size="small",
                                    id="btn-load-image", classes="ma-1")
                            v3.VBtn("Cut slice", click=app.cut_slice, size="small", id="btn-cut-slice",
                                    classes="ma-1")
                            v3.VBtn("Cursor to selection", click=app.cursor_to_selection, size="small",
                                    id="btn-cursor", classes="ma-1")
                        checkbox("image_follow", "follow the camera")
                        slider("image_opacity", "slice opacity", 0, 1, 0.05)
                        slider("image_size_mm", "slice size (mm)", 5, 200, 1)
                        v3.VSelect(v_model=("image_preset",), items=(["auto", "cta", "mra", "manual"],),
                                   label="window", density="compact", hide_details=True, id="image-preset")
                        v3.VSlider(v_model=("image_level",), label="level", min=("image_range[0]",),
                                   max=("image_range[1]",), step=("(image_range[1] - image_range[0]) / 500",),
                                   density="compact", hide_details=True, id="sl-image_level",
                                   disabled=("image_preset === 'cta' || image_preset === 'mra'",))
                        v3.VSlider(v_model=("image_width",), label="width", min=0,
                                   max=("image_range[1] - image_range[0]",),
                                   step=("(image_range[1] - image_range[0]) / 500",), density="compact",
                                   hide_details=True, id="sl-image_width",
                                   disabled=("image_preset === 'cta' || image_preset === 'mra'",))

        with v3.VMain():
            with html.Div(classes="d-flex", style="height: calc(100vh - 48px - 132px); width: 100%;"):
                with html.Div(id="view-wrap", tabindex="0", style="flex: 1 1 auto; position: relative; "
                              "outline: none; min-width: 200px;",
                              keydown=(app.on_key, "[$event.key, $event.shiftKey, $event.ctrlKey || "
                                                    "$event.metaKey]")):
                    view = vtk_widgets.VtkRemoteView(app.scene.render_window, ref="view",
                                                     interactive_ratio=("interactive_ratio",),
                                                     interactive_quality=60, still_quality=92)
                    app.ctrl.view_update = view.update
                    app.ctrl.view_reset_camera = view.reset_camera
                with html.Div(v_if="image_loaded && slice_png", id="slice-pane",
                              style="width: 300px; position: relative; background: #111; padding: 18px;"):
                    html.Img(src=("slice_png",), id="slice-image",
                             style="width: 264px; height: 264px; image-rendering: pixelated; display: block;")
                    label = "position: absolute; color: #ffd54f; font: bold 13px monospace;"
                    html.Div("{{ slice_labels.top }}", style=label + "top: 2px; left: 148px;", id="label-top")
                    html.Div("{{ slice_labels.bottom }}", style=label + "bottom: 2px; left: 148px;",
                             id="label-bottom")
                    html.Div("{{ slice_labels.left }}", style=label + "top: 142px; left: 2px;", id="label-left")
                    html.Div("{{ slice_labels.right }}", style=label + "top: 142px; right: 2px;",
                             id="label-right")
            with html.Div(id="message-bar", style="height: 132px; overflow-y: auto; border-top: 1px solid #ccc;"
                          " padding: 4px 10px; font: 12px/1.35 monospace; background: #fafafa;"):
                with html.Div(v_if="corrections.length", classes="mb-1", id="corrections"):
                    html.Span("corrections: ", classes="font-weight-bold")
                    v3.VChip("{{ c.text }}", v_for="c in corrections", key="c.index", size="x-small",
                             classes="ma-1", color=("c.fly ? 'error' : 'default'",),
                             click=(app.fly_to, "[c.index]"), id=("'correction-' + c.index",))
                html.Div("{{ m.time }} {{ m.text }}", v_for="(m, i) in messages.slice().reverse()", key="i",
                         style=("m.kind === 'error' ? 'color: #c62828' : (m.kind === 'guide' ? 'color: #1565c0'"
                                " : 'color: #333')",), classes="message")
