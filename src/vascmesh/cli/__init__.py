"""The ``vascmesh`` command line: one subcommand per pipeline stage, each with ``--json``.

Each subcommand lives in its own module of this package, which defines
``register(app)``; the list below decides which are loaded.  The modules import
their heavy dependencies inside the command functions, so ``--help`` is instant.
"""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(
    name="vascmesh",
    help="From vascular centerlines to CFD-ready hexahedral meshes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# One module per stage; each defines register(app).
COMMAND_MODULES = ["info", "convert", "edit", "model", "mesh", "extract", "slice", "demo", "report"]


def _register() -> None:
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"vascmesh.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"vascmesh.cli.{name}":
                continue  # that stage is not built yet
            raise
        module.register(app)


_register()


def main() -> None:
    """Entry point of the console script: VascmeshErrors become a one-line message and exit 1."""
    from vascmesh.errors import VascmeshError

    try:
        app()
    except VascmeshError as exc:
        from rich.console import Console

        Console(stderr=True).print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        raise SystemExit(1) from None
