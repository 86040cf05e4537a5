"""The ``vascmesh`` command line: one subcommand per pipeline stage, each with ``--json``.

Each subcommand lives in its own module of this package, which defines
``register(app)``; the list below decides which are loaded.  The modules import
their heavy dependencies inside the command functions, so ``--help`` is instant.

Every command runs inside :func:`vascmesh.io._atomic.output_transaction`: the files
it writes are staged and all renamed into place only when the command succeeds, so
a command that fails at its last step (the OpenFOAM writer refusing a mesh, a full
disk) leaves nothing behind, and one killed mid-way leaves old or new outputs, never
a mix.
"""

from __future__ import annotations

import functools
import importlib

import typer


def _transactional(command):
    """``command`` run inside an output transaction (same signature, for typer)."""

    @functools.wraps(command)
    def run(*args, **kwargs):
        from vascmesh.io._atomic import output_transaction

        with output_transaction():
            return command(*args, **kwargs)

    return run


class _App(typer.Typer):
    """A Typer app whose every command commits its outputs together (see the module docstring)."""

    def command(self, *args, **kwargs):
        register = super().command(*args, **kwargs)

        def decorator(command):
            register(_transactional(command))
            return command

        return decorator


app = _App(
    name="vascmesh",
    help="From vascular centerlines to CFD-ready hexahedral meshes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# One module per stage; each defines register(app).
COMMAND_MODULES = ["info", "convert", "edit", "model", "mesh", "extract", "slice", "demo", "report", "gui", "measure",
                   "sweep"]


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
        print_error(str(exc))
        raise SystemExit(1) from None
    except MemoryError:
        print_error("not enough memory (see vascmesh.limits to bound the sizes a file may ask for)")
        raise SystemExit(1) from None
    except KeyboardInterrupt:
        print_error("interrupted; no output was written")
        raise SystemExit(130) from None


def print_error(message: str) -> None:
    """``error: MESSAGE`` on stderr, the message as plain text: file names and contents are
    data, and ``[/`` or ``[bold]`` in them must neither raise nor vanish as rich markup."""
    from rich.console import Console
    from rich.text import Text

    Console(stderr=True).print(Text.assemble(("error:", "bold red"), " ", message), highlight=False,
                               soft_wrap=True)
