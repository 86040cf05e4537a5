"""``vascmesh gui``: the browser application on a network, served on the loopback interface."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def gui(
    source: Optional[Path] = typer.Argument(None, metavar="[FILE]", help="Centerline or surface file to open."),
    port: int = typer.Option(8080, "--port", help="TCP port to listen on (0: any free port)."),
    workdir: Optional[Path] = typer.Option(None, "--workdir", help="Working folder: every import, export, upload "
                                           "and session stays inside it (default: FILE's folder, else the current "
                                           "folder)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind; the default serves this machine only."),
    units: str = typer.Option("mm", "--units", help="Length unit of FILE: mm, cm or m."),
    new: bool = typer.Option(False, "--new", help="Start over instead of restoring the working folder's "
                             "autosaved session."),
    open_browser: bool = typer.Option(False, "--open", help="Open the URL in the system browser."),
) -> None:
    """Serve the GUI (see, edit, model and mesh a network over its image) and print its URL."""
    import contextvars

    from vascmesh.gui import serve

    if host not in ("127.0.0.1", "localhost", "::1"):
        typer.echo(f"warning: serving on {host}: anyone who reaches this address can read and write the working "
                   "folder through the GUI", err=True)
    # Every command runs in one output transaction that commits its files when it ends; a
    # server runs until stopped, so it runs outside it (in an empty context) and each
    # export commits its own files (vascmesh.gui.engine.export).
    contextvars.Context().run(serve, source=source, port=port, host=host, workdir=workdir, units=units,
                              restore=not new, open_browser=open_browser)


def register(app: typer.Typer) -> None:
    app.command("gui")(gui)
