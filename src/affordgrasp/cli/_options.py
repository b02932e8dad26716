"""Options, arguments and their value types that several commands share, declared once.

Typer reads an option's declaration afresh for every command it is the default of, so one
declaration can serve many commands. Options whose help differs between commands are made
by a function taking the help text.
"""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Any

import typer

from affordgrasp.datasets.builtin import DEFAULT_DIR

DATA_ROOT = Path(DEFAULT_DIR).parent
DEFAULT_MODEL = DATA_ROOT / "models" / "attributes.npz"
DEFAULT_CACHE = DATA_ROOT / "cache" / "features"


class SimSplit(str, enum.Enum):
    """Which objects' views are simulated (the built-in set's split, or all of them)."""

    test = "test"
    train = "train"
    all = "all"


class Units(str, enum.Enum):
    """Unit of the coordinates in the cloud file."""

    auto = "auto"
    m = "m"
    cm = "cm"
    mm = "mm"


class ReasonerName(str, enum.Enum):
    bayes = "bayes"
    tree = "tree"


class ExecutorName(str, enum.Enum):
    """Where per-item batch work runs (:mod:`affordgrasp.batch.executors`)."""

    local = "local"
    process = "process"
    ray = "ray"


# -- value types: files read, files and folders written ------------------------------------------
def input_file_option(default: Any, *flags: str, help: str, **kwargs: Any) -> Any:
    """An option naming a file that must exist."""
    return typer.Option(default, *flags, exists=True, dir_okay=False, help=help, **kwargs)


def output_file_option(default: Any, *flags: str, help: str, **kwargs: Any) -> Any:
    """An option naming a file to write (not a folder)."""
    return typer.Option(default, *flags, dir_okay=False, help=help, **kwargs)


def output_folder_option(default: Any, *flags: str, help: str, **kwargs: Any) -> Any:
    """An option naming a folder to write into (not a file)."""
    return typer.Option(default, *flags, file_okay=False, help=help, **kwargs)


# -- output ---------------------------------------------------------------------------------------
def json_option(help: str = "Print one JSON object.") -> Any:
    """``--json``: machine-readable output on stdout."""
    return typer.Option(False, "--json", help=help)


JSON_NOT_TABLES = json_option("Print one JSON object instead of tables.")
JSON_NOT_SUMMARY = json_option("Print one JSON object instead of a summary.")


def seed_option(help: str = "Seed of every random choice.") -> Any:
    return typer.Option(0, "--seed", min=0, help=help)


# -- clouds ---------------------------------------------------------------------------------------
UNITS = typer.Option(Units.auto, "--units",
                     help="Unit of the file's coordinates; 'auto' tells m, cm and mm apart by the object's size.")
VIEWPOINT = typer.Option(
    None, "--viewpoint", metavar="X,Y,Z",
    help="Camera centre in the cloud's frame and unit. Default: the PCD VIEWPOINT, else the origin (a cloud in its sensor frame).",
)
HAND = typer.Option("icub", "--hand", help="Hand profile: a shipped name (icub, franka_hand) or a JSON file.")
FRAME = typer.Option("camera", "--frame", help="Name of the cloud's frame, reported with every pose.")
ROOM = typer.Option(None, "--room", help="The room the robot is in (kitchen, office, ...).")

# -- knowledge ------------------------------------------------------------------------------------
KB = input_file_option(..., "--kb", help="Knowledge-base file.")
EVIDENCE = typer.Option(..., "--evidence", exists=True, help="pracmln evidence file (.db) or folder.")
REASONER = typer.Option(ReasonerName.bayes, "--reasoner", help="bayes (calibrated) or tree (thesis).")


def schema_option(help: str = "Schema file or built-in schema name.") -> Any:
    """``--schema``: a schema file or the name of one that ships with the package."""
    return typer.Option(None, "--schema", help=help)


# -- images and features --------------------------------------------------------------------------
CACHE = output_folder_option(DEFAULT_CACHE, "--cache", help="Feature cache folder.")

# -- where batch work runs ------------------------------------------------------------------------
EXECUTOR = typer.Option(ExecutorName.process, "--executor",
                        help="Where the per-image work runs: this process, a process pool, or a Ray cluster.")
WORKERS = typer.Option(None, "--workers", min=1, help="Processes or Ray workers (default: one per CPU).")
RAY_ADDRESS = typer.Option(None, "--ray-address", metavar="ADDR",
                           help="With --executor ray: the cluster to join (default: start a local one).")
