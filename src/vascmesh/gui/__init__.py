"""The vascmesh GUI: a browser application (trame) to see, edit, model and mesh a network over its image.

Start it with ``vascmesh gui [FILE]`` (or ``make gui``) and open the printed URL.  The
only package of vascmesh that imports trame; its parts:

- :mod:`~vascmesh.gui.app`: the trame application (state, edits, jobs, frames) and :func:`serve`;
- :mod:`~vascmesh.gui.layout`: the page (Vuetify widgets bound to the state);
- :mod:`~vascmesh.gui.interaction`: mouse picking and dragging on the server's interactor;
- :mod:`~vascmesh.gui.scene`: the VTK scene (panes, picking), no trame;
- :mod:`~vascmesh.gui.session`: the session (edits, undo / redo, save / restore), no trame, no VTK;
- :mod:`~vascmesh.gui.engine`: the one adapter to the pipeline (load, fit, mesh, remesh, export);
- :mod:`~vascmesh.gui.jobs`: background meshing in a worker process;
- :mod:`~vascmesh.gui.workdir`: the working-folder sandbox for imports, exports and uploads;
- :mod:`~vascmesh.gui.edits`: the point-level network edits of the data pane;
- :mod:`~vascmesh.gui.keys`: the key bindings.
"""


def serve(*args, **kwargs):
    """Start the GUI server; see :func:`vascmesh.gui.app.serve`."""
    from vascmesh.gui.app import serve as _serve

    return _serve(*args, **kwargs)


__all__ = ["serve"]
