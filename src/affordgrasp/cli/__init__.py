"""The ``affordgrasp`` command line. Only this package prints or exits."""

from __future__ import annotations

from affordgrasp.cli._app import app

# One module per command group; each registers its commands on ``app`` when imported, in this
# order, which is the order ``--help`` lists them in.
from affordgrasp.cli import train as _train  # noqa: E402,F401  isort: skip
from affordgrasp.cli import kb as _kb  # noqa: E402,F401  isort: skip
from affordgrasp.cli import evaluate as _evaluate  # noqa: E402,F401  isort: skip
from affordgrasp.cli import data as _data  # noqa: E402,F401  isort: skip
from affordgrasp.cli import demo as _demo  # noqa: E402,F401  isort: skip
from affordgrasp.cli import geometry as _geometry  # noqa: E402,F401  isort: skip
from affordgrasp.cli import predict as _predict  # noqa: E402,F401  isort: skip
from affordgrasp.cli import serve as _serve  # noqa: E402,F401  isort: skip


def main() -> None:
    """Console-script entry point."""
    app()


__all__ = ["app", "main"]
