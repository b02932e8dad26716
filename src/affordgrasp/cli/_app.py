"""Root typer application; each command group lives in its own module and registers here."""

from __future__ import annotations

import sys
from typing import Any

import typer
from typer.core import TyperGroup

from affordgrasp import __version__


class _OneLineErrors(TyperGroup):
    """Usage errors as one line on stderr (``error: ...``) with click's exit code 2."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            code = super().main(*args, standalone_mode=False, **kwargs)
        except typer.TyperException as exc:
            typer.echo(f"error: {exc.format_message()}", err=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


app = typer.Typer(
    name="affordgrasp",
    cls=_OneLineErrors,
    help="Grasp affordances from point clouds: what an object is for, where and how to grasp it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """affordgrasp command line."""
    from affordgrasp.cli._common import show_library_warnings

    show_library_warnings()
