"""The ``affordgrasp`` command line. Only this package prints or exits.

Importing the package is cheap: the commands, and NumPy, SciPy, torch and the rest they import,
load in :func:`main` once it has made Ctrl-C and SIGTERM end the process with one line (loading
takes seconds), or on the first use of ``app`` (``from affordgrasp.cli import app``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from affordgrasp._signals import exit_now, handling

if TYPE_CHECKING:
    import typer

    app: typer.Typer


def _load_app() -> typer.Typer:
    """The root application with every command group registered on it."""
    from affordgrasp.cli._app import app

    # One module per command group; each registers its commands on ``app`` when imported, in this
    # order, which is the order ``--help`` lists them in.
    from affordgrasp.cli import train as _train  # noqa: F401  isort: skip
    from affordgrasp.cli import kb as _kb  # noqa: F401  isort: skip
    from affordgrasp.cli import evaluate as _evaluate  # noqa: F401  isort: skip
    from affordgrasp.cli import data as _data  # noqa: F401  isort: skip
    from affordgrasp.cli import demo as _demo  # noqa: F401  isort: skip
    from affordgrasp.cli import geometry as _geometry  # noqa: F401  isort: skip
    from affordgrasp.cli import predict as _predict  # noqa: F401  isort: skip
    from affordgrasp.cli import serve as _serve  # noqa: F401  isort: skip

    return app


def __getattr__(name: str) -> Any:
    if name == "app":
        globals()["app"] = app = _load_app()
        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    """Console-script entry point."""
    # Until the application's own handling takes over (it raises, so that the command's cleanup
    # runs), a stop has nothing to clean up and ends the process at once.
    with handling(exit_now):
        _load_app()()


__all__ = ["app", "main"]
