"""The ``affordgrasp`` command line. Only this package prints or exits."""

from __future__ import annotations

from affordgrasp.cli._app import app

# Each command module registers its commands on ``app`` when imported.
from affordgrasp.cli import data as _data  # noqa: E402,F401  isort: skip
from affordgrasp.cli import demo as _demo  # noqa: E402,F401  isort: skip
from affordgrasp.cli import evaluate_grasps as _evaluate_grasps  # noqa: E402,F401  isort: skip
from affordgrasp.cli import geometry as _geometry  # noqa: E402,F401  isort: skip
from affordgrasp.cli import knowledge as _knowledge  # noqa: E402,F401  isort: skip
from affordgrasp.cli import predict as _predict  # noqa: E402,F401  isort: skip


def main() -> None:
    """Console-script entry point."""
    app()


__all__ = ["app", "main"]
