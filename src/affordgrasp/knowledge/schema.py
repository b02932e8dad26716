"""The vocabulary the knowledge base reasons in: attributes, their entities, affordances.

A schema is data. The default, ``schemas/ardon2018.json`` beside this module, is thesis
table 4.1 with the thesis's seven affordance groups; ``schemas/extended.json`` is a wider
vocabulary (materials apart from textures, tool affordances) that loads with the same code;
``schemas/affordgrasp.json`` adds to the thesis's attributes the cues that carry over to
objects never seen: an open cavity, proportions and size from the cloud, and the meaning of
the ImageNet classes seen in the crop.
A schema file is JSON::

    {"format": "affordgrasp-schema", "version": 1, "name": "...", "description": "...",
     "attributes": [{"name": "shape", "predicate": "hasShape", "entities": [...]},
                    ...,
                    {"name": "environment", "predicate": "hasEnvironment", "entities": [...],
                     "contexts": 2}],
     "affordance": {"predicate": "hasAffordance", "entities": [...]}}

The order of ``attributes`` is the knowledge base's hierarchy (thesis figure 4.4: shape ->
texture -> category -> environment). ``contexts`` (default 1) is how many values of the
attribute an object keeps: the thesis keeps the two most likely environments. Predicates are
the pracmln evidence predicates (``hasShape(cup1,cylinder)``).
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from affordgrasp.errors import DatasetError, UnknownLabelError

__all__ = ["Attribute", "Schema", "default_schema", "builtin_schema", "BUILTIN_SCHEMAS"]

FORMAT = "affordgrasp-schema"
FORMAT_VERSION = 1
#: Schemas that ship with the package, by name.
BUILTIN_SCHEMAS = ("ardon2018", "extended", "affordgrasp")
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")
_PREDICATE_RE = re.compile(r"^has([A-Z][A-Za-z0-9_]*)$")


@dataclass(frozen=True)
class Attribute:
    """One attribute of the hierarchy.

    Attributes
    ----------
    name : str
        ``"shape"``, ``"texture"``, ...
    predicate : str
        Its evidence predicate (``"hasShape"``).
    entities : tuple of str
        Its values, in the schema's order (the order of every posterior vector over them).
    contexts : int
        How many of its values an object keeps (2 for the thesis's environment).
    """

    name: str
    predicate: str
    entities: tuple[str, ...]
    contexts: int = 1

    def index(self, entity: str) -> int:
        """Position of ``entity`` in :attr:`entities`; :class:`UnknownLabelError` if absent."""
        try:
            return self.entities.index(entity)
        except ValueError:
            raise UnknownLabelError(f"expected a {self.name} in {', '.join(self.entities)}, got {entity!r}") from None


@dataclass(frozen=True)
class Schema:
    """Attributes in hierarchical order, and the affordances they lead to."""

    name: str
    attributes: tuple[Attribute, ...]
    affordance_predicate: str
    affordances: tuple[str, ...]
    description: str = ""

    def __post_init__(self) -> None:
        where = f"schema {self.name!r}"
        if not self.attributes:
            raise DatasetError(f"{where}: expected at least one attribute, got none")
        if not self.affordances:
            raise DatasetError(f"{where}: expected at least one affordance, got none")
        names = [a.name for a in self.attributes]
        predicates = [a.predicate for a in self.attributes] + [self.affordance_predicate]
        for kind, values in (("attribute names", names), ("predicates", predicates),
                             ("affordances", list(self.affordances))):
            repeated = sorted({v for v in values if values.count(v) > 1})
            if repeated:
                raise DatasetError(f"{where}: expected distinct {kind}, got {', '.join(repeated)} twice")
        for attribute in self.attributes:
            if not attribute.entities:
                raise DatasetError(f"{where}: expected entities for {attribute.name!r}, got none")
            repeated = sorted({e for e in attribute.entities if attribute.entities.count(e) > 1})
            if repeated:
                raise DatasetError(f"{where}: expected distinct {attribute.name} entities, got {', '.join(repeated)} twice")
            if not 1 <= attribute.contexts <= len(attribute.entities):
                raise DatasetError(f"{where}: expected 1..{len(attribute.entities)} contexts for "
                                   f"{attribute.name!r}, got {attribute.contexts}")
            for label in (attribute.name, *attribute.entities):
                if not _NAME_RE.match(label):
                    raise DatasetError(f"{where}: expected names of letters, digits, '_' or '-', got {label!r}")

    # -- lookup -------------------------------------------------------------------------------
    @property
    def attribute_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.attributes)

    def attribute(self, name: str) -> Attribute:
        """The attribute called ``name``; :class:`UnknownLabelError` if the schema has none."""
        for attribute in self.attributes:
            if attribute.name == name:
                return attribute
        raise UnknownLabelError(f"expected an attribute in {', '.join(self.attribute_names)}, got {name!r}")

    def attribute_of_predicate(self, predicate: str) -> Attribute | None:
        """The attribute whose evidence predicate is ``predicate``, None if there is none."""
        return next((a for a in self.attributes if a.predicate == predicate), None)

    def affordance_index(self, affordance: str) -> int:
        try:
            return self.affordances.index(affordance)
        except ValueError:
            raise UnknownLabelError(f"expected an affordance in {', '.join(self.affordances)}, "
                                    f"got {affordance!r}") from None

    def check_labels(self, attribute: str, labels: Iterable[str]) -> None:
        """Raise :class:`UnknownLabelError` naming every label of ``labels`` outside the attribute
        (``"affordance"`` checks affordances)."""
        allowed = self.affordances if attribute == "affordance" else self.attribute(attribute).entities
        unknown = sorted({label for label in labels if label not in allowed})
        if unknown:
            raise UnknownLabelError(f"expected {attribute} labels in {', '.join(allowed)}, "
                                    f"got unknown {', '.join(map(repr, unknown))}")

    # -- (de)serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT, "version": FORMAT_VERSION, "name": self.name, "description": self.description,
            "attributes": [{"name": a.name, "predicate": a.predicate, "entities": list(a.entities),
                            "contexts": a.contexts} for a in self.attributes],
            "affordance": {"predicate": self.affordance_predicate, "entities": list(self.affordances)},
        }

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "schema") -> Schema:
        """Inverse of :meth:`to_dict`; :class:`DatasetError` naming ``where`` if malformed."""
        if not isinstance(data, Mapping) or data.get("format") != FORMAT:
            raise DatasetError(f"{where}: expected a JSON object with format {FORMAT!r}, got "
                               f"{data.get('format') if isinstance(data, Mapping) else type(data).__name__!r}")
        if data.get("version") != FORMAT_VERSION:
            raise DatasetError(f"{where}: expected schema version {FORMAT_VERSION}, got {data.get('version')!r}")
        try:
            attributes = tuple(
                Attribute(name=str(a["name"]), predicate=str(a["predicate"]),
                          entities=tuple(str(e) for e in a["entities"]), contexts=int(a.get("contexts", 1)))
                for a in data["attributes"])
            affordance = data["affordance"]
            return cls(name=str(data["name"]), attributes=attributes,
                       affordance_predicate=str(affordance["predicate"]),
                       affordances=tuple(str(e) for e in affordance["entities"]),
                       description=str(data.get("description", "")))
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{where}: expected attributes and affordance as documented, got {exc!r}") from None

    @classmethod
    def from_file(cls, path: str | Path) -> Schema:
        """Read a schema file (JSON, format above)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise DatasetError(f"{path}: expected a schema file, got no such file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: expected a JSON schema, got {exc}") from None
        return cls.from_dict(data, where=str(path))

    @classmethod
    def from_evidence(cls, facts: Iterable[tuple[str, str]], *, name: str = "evidence",
                      affordance_predicate: str = "hasAffordance",
                      domains: Mapping[str, Sequence[str]] | None = None) -> Schema:
        """The vocabulary an evidence file uses: every ``hasX(entity, value)`` predicate other than
        ``affordance_predicate`` becomes attribute ``x`` (lower-cased first letter), in order of
        first appearance; values become its entities in order of first appearance. ``domains``
        (pracmln's ``x = {a, b}`` declarations, by lower-case name) add entities never observed.
        """
        entities: dict[str, list[str]] = {}
        for predicate, value in facts:
            entities.setdefault(predicate, [])
            if value not in entities[predicate]:
                entities[predicate].append(value)
        if affordance_predicate not in entities:
            raise DatasetError(f"{name}: expected {affordance_predicate}(...) facts to learn from, got none")
        attributes = []
        for predicate, values in entities.items():
            if predicate == affordance_predicate:
                continue
            match = _PREDICATE_RE.match(predicate)
            if match is None:
                raise DatasetError(f"{name}: expected attribute predicates named hasX, got {predicate!r}")
            attr_name = match.group(1)[0].lower() + match.group(1)[1:]
            declared = list((domains or {}).get(attr_name, ()))
            attributes.append(Attribute(name=attr_name, predicate=predicate,
                                        entities=tuple(dict.fromkeys([*values, *declared]))))
        return cls(name=name, attributes=tuple(attributes), affordance_predicate=affordance_predicate,
                   affordances=tuple(entities[affordance_predicate]),
                   description=f"vocabulary read from {name}")


@functools.cache
def builtin_schema(name: str) -> Schema:
    """One of :data:`BUILTIN_SCHEMAS`, read from the package."""
    if name not in BUILTIN_SCHEMAS:
        raise UnknownLabelError(f"expected a schema in {', '.join(BUILTIN_SCHEMAS)}, got {name!r}")
    text = resources.files("affordgrasp.knowledge").joinpath("schemas", f"{name}.json").read_text(encoding="utf-8")
    return Schema.from_dict(json.loads(text), where=f"schema {name!r}")


def default_schema() -> Schema:
    """The thesis's vocabulary (table 4.1 and its seven affordance groups)."""
    return builtin_schema("ardon2018")
