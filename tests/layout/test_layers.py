"""The package's layers: every import inside ``src/affordgrasp`` runs down the pipeline, never back up.

``ALLOWED`` is the table of directions: each part of the package names the parts it may import.
A part is a top-level module or sub-package of ``affordgrasp``; the shared errors, argument
checks, progress reports and stop signals (``BASE``) may be imported by every part. Imports
inside functions count like any other.
"""

from __future__ import annotations

import ast
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "src" / "affordgrasp"
BASE = frozenset({"errors", "_checks", "progress", "_signals"})
_CORE = frozenset({"io", "preprocess", "geometry", "perception", "knowledge", "pipeline", "datasets"})

# Pipeline order: stage 1 preprocess, stage 2 geometry, stage 3 perception, stage 4 knowledge, the
# pipeline that wires them, then what runs it (ros, batch), measures it (evaluation) and shows it
# (report, cli). Perception's posteriors are written in the knowledge base's vocabulary, so
# perception builds on the schema and evidence types, and knowledge never sees perception. Data
# sets are read into those types and are built through preprocessing, so they sit above them.
ALLOWED: dict[str, frozenset[str]] = {
    "errors": frozenset(),
    "progress": frozenset(),
    "_signals": frozenset(),
    "_checks": frozenset({"errors"}),
    "io": frozenset(),
    "geometry": frozenset(),
    "preprocess": frozenset({"io", "geometry"}),
    "knowledge": frozenset({"io"}),
    "perception": frozenset({"io", "geometry", "knowledge"}),
    "pipeline": frozenset({"io", "preprocess", "geometry", "perception", "knowledge"}),
    "datasets": frozenset({"io", "preprocess", "geometry", "perception", "knowledge"}),
    "ros": frozenset({"io", "geometry", "pipeline"}),
    "report": frozenset({"io"}),
    "batch": _CORE,
    "evaluation": _CORE | {"batch", "report"},
    # The command line reads the package's version from its root.
    "cli": _CORE | {"ros", "batch", "evaluation", "report", "service", "__init__"},
    # The HTTP service runs the pipeline as the command line does, beside it; its client
    # speaks HTTP and knows nothing of the package but its errors.
    "service": _CORE | {"ros", "__init__"},
    "client": frozenset(),
    "__init__": frozenset({"geometry"}),
}


def part_of(module: str) -> str | None:
    """The part of ``affordgrasp`` that a dotted module name belongs to (None outside the package)."""
    names = module.split(".")
    if names[0] != "affordgrasp":
        return None
    return names[1] if len(names) > 1 else "__init__"


def _is_part(name: str) -> bool:
    return (PACKAGE / name).is_dir() or (PACKAGE / f"{name}.py").is_file()


def module_name(path: Path) -> str:
    """The dotted name of a source file under ``PACKAGE``."""
    names = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(names[:-1] if names[-1] == "__init__" else names)


def imports_of(source: str, module: str, *, is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, dotted name)`` of every ``affordgrasp`` import in ``source``, the text of ``module``."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # ``from affordgrasp import cli`` imports the part named; ``from affordgrasp import __version__``, the root.
            found += [(node.lineno, f"{base}.{alias.name}" if base == "affordgrasp" and _is_part(alias.name) else base)
                      for alias in node.names]
    return sorted({(line, name) for line, name in found if part_of(name) is not None})


def violations(source: str, module: str, *, is_package: bool = False) -> list[str]:
    """The imports of ``module`` that go against ``ALLOWED``, one line each."""
    own = part_of(module)
    assert own is not None
    wrong = []
    for line, name in imports_of(source, module, is_package=is_package):
        target = part_of(name)
        if target != own and target not in BASE and target not in ALLOWED[own]:
            wrong.append(f"{module}:{line} ({own}) imports {name} ({target})")
    return wrong


def _sources() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_the_table_of_directions_has_no_cycle() -> None:
    try:
        TopologicalSorter(ALLOWED).prepare()
    except CycleError as error:
        pytest.fail(f"the layer table has a cycle: {error.args[1]}")


def test_every_part_of_the_package_is_in_the_table() -> None:
    parts = {part_of(module_name(path)) for path in _sources()}
    assert parts <= set(ALLOWED), f"parts missing from ALLOWED: {sorted(parts - set(ALLOWED))}"


def test_no_import_climbs_back_up_a_layer() -> None:
    wrong = [line for path in _sources()
             for line in violations(path.read_text(encoding="utf-8"), module_name(path),
                                    is_package=path.name == "__init__.py")]
    assert not wrong, "imports against the layer table:\n" + "\n".join(wrong)


def test_the_checker_finds_a_climbing_import_in_a_function() -> None:
    source = "import numpy\nfrom affordgrasp.errors import InputError\n\ndef f():\n    from ..pipeline import Pipeline\n"
    assert violations(source, "affordgrasp.geometry.hand") == [
        "affordgrasp.geometry.hand:5 (geometry) imports affordgrasp.pipeline (pipeline)"]


def test_the_checker_allows_imports_down_and_within_a_part() -> None:
    source = "from affordgrasp.geometry.plane import SupportPlane\nfrom . import steps\nimport affordgrasp.io.files\n"
    assert imports_of(source, "affordgrasp.preprocess", is_package=True) == [
        (1, "affordgrasp.geometry.plane"), (2, "affordgrasp.preprocess"), (3, "affordgrasp.io.files")]
    assert violations(source, "affordgrasp.preprocess", is_package=True) == []
