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
     "affordance": {"predicate": "hasAffordance", "entities": [...]},
     "region": {"predicate": "graspRegion", "entities": [...]}}

The order of ``attributes`` is the knowledge base's hierarchy (thesis figure 4.4: shape ->
texture -> category -> environment). ``contexts`` (default 1) is how many values of the
attribute an object keeps: the thesis keeps the two most likely environments. Predicates are
the pracmln evidence predicates (``hasShape(cup1,cylinder)``). ``region`` (optional) names the
grasp regions an affordance is used with (``graspRegion(cup1,2)``): an output the knowledge base
learns, never an input attribute.

A *mapping* (:class:`SchemaMapping`) is the same JSON with ``entities`` left out wherever the
evidence should supply them: it maps predicate names to attributes, and
:meth:`Schema.from_evidence` turns it and an evidence file into a schema. The shipped mapping
``schemas/ardon2019.json`` is the vocabulary of Ardón et al.'s follow-up work (RA-L 2019,
"Learning Grasp Affordance Reasoning through Semantic Relations"): ``isA`` -> category,
``canBeFound`` -> environment, ``hasMaterial`` -> material, ``graspRegion`` -> the grasp region.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from affordgrasp.errors import DatasetError, UnknownLabelError

__all__ = ["Attribute", "Schema", "SchemaMapping", "default_schema", "builtin_schema", "builtin_mapping",
           "BUILTIN_SCHEMAS", "BUILTIN_MAPPINGS", "read_schema_or_mapping"]

FORMAT = "affordgrasp-schema"
FORMAT_VERSION = 1
#: Schemas that ship with the package, by name.
BUILTIN_SCHEMAS = ("ardon2018", "extended", "affordgrasp")
#: Mappings (schemas whose entities come from the evidence) that ship with the package.
BUILTIN_MAPPINGS = ("ardon2019",)
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")
# Entities are pracmln constants: grasp regions are numbers ("2", "-1", "3-2").
_ENTITY_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
# Predicates become IRIs (ag:hasShape): no blanks, no punctuation beyond '_' and '-'.
_PREDICATE_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")
_PREDICATE_RE = re.compile(r"^has([A-Z][A-Za-z0-9_]*)$")
#: The name the grasp region takes in a schema.
REGION = "region"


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


def _check_attribute(attribute: Attribute, where: str) -> None:
    if not attribute.entities:
        raise DatasetError(f"{where}: expected entities for {attribute.name!r}, got none")
    repeated = sorted({e for e in attribute.entities if attribute.entities.count(e) > 1})
    if repeated:
        raise DatasetError(f"{where}: expected distinct {attribute.name} entities, got {', '.join(repeated)} twice")
    contexts = attribute.contexts
    if isinstance(contexts, bool) or not isinstance(contexts, int) or not 1 <= contexts <= len(attribute.entities):
        raise DatasetError(f"{where}: expected 1..{len(attribute.entities)} contexts for "
                           f"{attribute.name!r}, got {contexts!r}")
    if not isinstance(attribute.name, str) or not _NAME_RE.match(attribute.name):
        raise DatasetError(f"{where}: expected names of letters, digits, '_' or '-', got {attribute.name!r}")
    if not isinstance(attribute.predicate, str) or not _PREDICATE_NAME_RE.match(attribute.predicate):
        raise DatasetError(f"{where}: expected predicate names of letters, digits, '_' or '-' starting with a "
                           f"letter, got {attribute.predicate!r}")
    for label in attribute.entities:
        if not isinstance(label, str) or not _ENTITY_RE.match(label):
            raise DatasetError(f"{where}: expected names of letters, digits, '_' or '-', got {label!r}")


@dataclass(frozen=True)
class Schema:
    """Attributes in hierarchical order, the affordances they lead to, and (optionally) the grasp
    regions an affordance is used with (``region``: an :class:`Attribute` named ``"region"``)."""

    name: str
    attributes: tuple[Attribute, ...]
    affordance_predicate: str
    affordances: tuple[str, ...]
    description: str = ""
    region: Attribute | None = None

    def __post_init__(self) -> None:
        where = f"schema {self.name!r}"
        if not self.attributes:
            raise DatasetError(f"{where}: expected at least one attribute, got none")
        if not self.affordances:
            raise DatasetError(f"{where}: expected at least one affordance, got none")
        names = [a.name for a in self.attributes]
        predicates = [a.predicate for a in self.attributes] + [self.affordance_predicate]
        if self.region is not None:
            names.append(self.region.name)
            predicates.append(self.region.predicate)
        for kind, values in (("attribute names", names), ("predicates", predicates),
                             ("affordances", list(self.affordances))):
            repeated = sorted({v for v in values if values.count(v) > 1})
            if repeated:
                raise DatasetError(f"{where}: expected distinct {kind}, got {', '.join(repeated)} twice")
        for attribute in (*self.attributes, *([self.region] if self.region is not None else [])):
            _check_attribute(attribute, where)
        affordance = Attribute("affordance", self.affordance_predicate, self.affordances)
        _check_attribute(affordance, where)

    # -- lookup -------------------------------------------------------------------------------
    @property
    def attribute_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.attributes)

    @property
    def regions(self) -> tuple[str, ...]:
        """The grasp regions (empty without a region)."""
        return () if self.region is None else self.region.entities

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
        (``"affordance"`` checks affordances, ``"region"`` the grasp regions)."""
        if attribute == "affordance":
            allowed = self.affordances
        elif attribute == REGION and self.region is not None:
            allowed = self.region.entities
        else:
            allowed = self.attribute(attribute).entities
        unknown = sorted({label for label in labels if label not in allowed})
        if unknown:
            raise UnknownLabelError(f"expected {attribute} labels in {', '.join(allowed)}, "
                                    f"got unknown {', '.join(map(repr, unknown))}")

    # -- (de)serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out = {
            "format": FORMAT, "version": FORMAT_VERSION, "name": self.name, "description": self.description,
            "attributes": [{"name": a.name, "predicate": a.predicate, "entities": list(a.entities),
                            "contexts": a.contexts} for a in self.attributes],
            "affordance": {"predicate": self.affordance_predicate, "entities": list(self.affordances)},
        }
        if self.region is not None:  # absent otherwise, so schemas without regions keep their digest
            out["region"] = {"predicate": self.region.predicate, "entities": list(self.region.entities)}
        return out

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "schema") -> Schema:
        """Inverse of :meth:`to_dict`; :class:`DatasetError` naming ``where`` if malformed (a
        mapping without entities included: read it with :meth:`SchemaMapping.from_dict`)."""
        mapping = SchemaMapping.from_dict(data, where=where)
        missing = [role for role, entities in mapping.entities_by_role() if not entities]
        if missing:
            raise DatasetError(f"{where}: expected entities for {', '.join(map(repr, missing))}, got none "
                               "(a schema without entities is a mapping, to learn with evidence: kb fit --evidence)")
        return mapping.resolve([], order="mapping")

    @classmethod
    def from_file(cls, path: str | Path) -> Schema:
        """Read a schema file (JSON, format above)."""
        path = Path(path)
        return cls.from_dict(_read_json(path), where=str(path))

    @classmethod
    def from_evidence(cls, facts: Iterable[tuple[str, str]], *, name: str = "evidence",
                      affordance_predicate: str = "hasAffordance",
                      domains: Mapping[str, Sequence[str]] | None = None,
                      mapping: SchemaMapping | None = None) -> Schema:
        """The vocabulary an evidence file uses.

        Every unary-over-value predicate (``predicate(entity, value)``) other than the affordance
        and the region becomes an attribute: the one ``mapping`` names for it, else ``x`` for
        ``hasX`` (lower-cased first letter), else the predicate's own name. Without ``mapping``,
        the follow-up vocabulary (:func:`builtin_mapping` ``"ardon2019"``: ``isA`` -> category,
        ``canBeFound`` -> environment, ``graspRegion`` -> the region) names the predicates it
        knows and attributes come in order of first appearance; with one, in its order, then
        the others in order of first appearance. Values become entities in order of first
        appearance (after those the mapping lists). ``domains`` (pracmln's ``x = {a, b}``
        declarations, by attribute name) add entities never observed.
        """
        if mapping is None:
            mapping = dataclasses.replace(builtin_mapping("ardon2019"), name=name,
                                          description=f"vocabulary read from {name}",
                                          affordance_predicate=affordance_predicate)
            order = "evidence"
        else:
            order = "mapping"
        return mapping.resolve(facts, domains=domains, order=order, source=name)


@dataclass(frozen=True)
class SchemaMapping:
    """Predicate names -> attributes, with entities where the mapping lists them.

    ``attributes`` are ``(name, predicate, contexts, entities)`` in hierarchical order; an
    empty ``entities`` is filled from the evidence by :meth:`resolve`. ``region_predicate``
    names the grasp regions (None: a predicate called ``graspRegion`` still is one).
    """

    name: str
    attributes: tuple[tuple[str, str, int, tuple[str, ...]], ...]
    affordance_predicate: str = "hasAffordance"
    affordances: tuple[str, ...] = ()
    region_predicate: str | None = None
    regions: tuple[str, ...] = ()
    description: str = ""

    def entities_by_role(self) -> list[tuple[str, tuple[str, ...]]]:
        out = [(name, entities) for name, _, _, entities in self.attributes]
        out.append(("affordance", self.affordances))
        if self.region_predicate is not None:
            out.append((REGION, self.regions))
        return out

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "schema") -> SchemaMapping:
        """The schema JSON format, ``entities`` optional; :class:`DatasetError` naming ``where``."""
        if not isinstance(data, Mapping) or data.get("format") != FORMAT:
            raise DatasetError(f"{where}: expected a JSON object with format {FORMAT!r}, got "
                               f"{data.get('format') if isinstance(data, Mapping) else type(data).__name__!r}")
        if data.get("version") != FORMAT_VERSION:
            raise DatasetError(f"{where}: expected schema version {FORMAT_VERSION}, got {data.get('version')!r}")
        try:
            attributes = []
            for entry in data["attributes"]:
                contexts = entry.get("contexts", 1)
                # JSON gives 1.7, true or 1e400 (inf) as numbers: refuse them rather than truncate.
                if isinstance(contexts, bool) or not isinstance(contexts, int) or contexts < 1:
                    raise DatasetError(f"{where}: expected contexts of {entry.get('name')!r} as a whole number "
                                       f">= 1, got {contexts!r}")
                attributes.append((_text(entry["name"], "attribute name", where),
                                   _text(entry["predicate"], "predicate", where), contexts,
                                   _entities(entry.get("entities", ()), where)))
            affordance = data["affordance"]
            region = data.get("region")
            if region is not None and not isinstance(region, Mapping):
                raise DatasetError(f"{where}: expected region as an object with a predicate, got {region!r}")
            return cls(name=_text(data["name"], "name", where), attributes=tuple(attributes),
                       affordance_predicate=_text(affordance["predicate"], "predicate", where),
                       affordances=_entities(affordance.get("entities", ()), where),
                       region_predicate=None if region is None else _text(region["predicate"], "predicate", where),
                       regions=() if region is None else _entities(region.get("entities", ()), where),
                       description=str(data.get("description", "")))
        except (KeyError, TypeError, AttributeError) as exc:
            raise DatasetError(f"{where}: expected attributes and affordance as documented, got {exc!r}") from None

    @classmethod
    def from_file(cls, path: str | Path) -> SchemaMapping:
        path = Path(path)
        return cls.from_dict(_read_json(path), where=str(path))

    def resolve(self, facts: Iterable[tuple[str, str]], *, domains: Mapping[str, Sequence[str]] | None = None,
                order: str = "mapping", source: str | None = None) -> Schema:
        """The schema of ``facts`` ((predicate, value) pairs) under this mapping (see
        :meth:`Schema.from_evidence`); ``order`` is ``"mapping"`` or ``"evidence"``."""
        where = source or self.name
        observed: dict[str, list[str]] = {}
        for predicate, value in facts:
            values = observed.setdefault(predicate, [])
            if value not in values:
                values.append(value)
        region_predicate = self.region_predicate or "graspRegion"
        by_predicate = {predicate: (name, contexts, entities)
                        for name, predicate, contexts, entities in self.attributes}
        if observed and self.affordance_predicate not in observed and not self.affordances:
            raise DatasetError(f"{where}: expected {self.affordance_predicate}(...) facts to learn from, got none")
        mapped = [p for _, p, _, _ in self.attributes]
        if order == "evidence":
            predicates = [p for p in observed if p not in (self.affordance_predicate, region_predicate)]
        else:
            predicates = mapped + [p for p in observed if p not in mapped
                                   and p not in (self.affordance_predicate, region_predicate)]
        attributes = []
        for predicate in predicates:
            name, contexts, listed = by_predicate.get(predicate, (_attribute_name(predicate), 1, ()))
            declared = tuple((domains or {}).get(name, ()))
            entities = _extend(listed, [*observed.get(predicate, ()), *declared])
            if entities:
                # A mapping's contexts are at most what the evidence alone gives the entities.
                attributes.append(Attribute(name=name, predicate=predicate, entities=entities,
                                            contexts=contexts if listed else min(contexts, len(entities))))
        regions = _extend(self.regions, [*observed.get(region_predicate, ()), *(domains or {}).get(REGION, ())])
        region = Attribute(REGION, region_predicate, regions) if regions else None
        affordances = _extend(self.affordances, observed.get(self.affordance_predicate, ()))
        return Schema(name=self.name if source is None else source, attributes=tuple(attributes),
                      affordance_predicate=self.affordance_predicate, affordances=affordances,
                      description=self.description, region=region)


def _extend(listed: tuple[str, ...], more: Iterable[str]) -> tuple[str, ...]:
    """``listed`` as given (a repeat in it is the schema's error to report), then the new ones of ``more``."""
    return listed + tuple(v for v in dict.fromkeys(more) if v not in listed)


def _attribute_name(predicate: str) -> str:
    """``x`` for ``hasX``, else the predicate itself."""
    match = _PREDICATE_RE.match(predicate)
    if match is None:
        return predicate
    return match.group(1)[0].lower() + match.group(1)[1:]


def _text(value: Any, what: str, where: str) -> str:
    if not isinstance(value, str):
        raise DatasetError(f"{where}: expected the {what} as a string, got {value!r}")
    return value


def _entities(values: Any, where: str) -> tuple[str, ...]:
    if isinstance(values, str) or not isinstance(values, Sequence):
        raise DatasetError(f"{where}: expected entities as a list of strings, got {values!r}")
    return tuple(_text(v, "entity", where) for v in values)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: expected a schema file, got no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise DatasetError(f"{path}: expected a JSON schema, got {exc}") from None


def _builtin_json(name: str) -> Any:
    text = resources.files("affordgrasp.knowledge").joinpath("schemas", f"{name}.json").read_text(encoding="utf-8")
    return json.loads(text)


@functools.cache
def builtin_schema(name: str) -> Schema:
    """One of :data:`BUILTIN_SCHEMAS`, read from the package."""
    if name not in BUILTIN_SCHEMAS:
        raise UnknownLabelError(f"expected a schema in {', '.join(BUILTIN_SCHEMAS)}, got {name!r}")
    return Schema.from_dict(_builtin_json(name), where=f"schema {name!r}")


@functools.cache
def builtin_mapping(name: str) -> SchemaMapping:
    """One of :data:`BUILTIN_MAPPINGS` (or of :data:`BUILTIN_SCHEMAS`, as a mapping)."""
    if name not in BUILTIN_MAPPINGS + BUILTIN_SCHEMAS:
        raise UnknownLabelError(f"expected a mapping in {', '.join(BUILTIN_MAPPINGS + BUILTIN_SCHEMAS)}, "
                                f"got {name!r}")
    return SchemaMapping.from_dict(_builtin_json(name), where=f"schema {name!r}")


def read_schema_or_mapping(value: str) -> Schema | SchemaMapping:
    """A built-in name or a JSON file: a :class:`Schema` when every entity is listed, else a
    :class:`SchemaMapping` (entities to come from the evidence)."""
    if value in BUILTIN_SCHEMAS:
        return builtin_schema(value)
    if value in BUILTIN_MAPPINGS:
        return builtin_mapping(value)
    path = Path(value)
    if not path.is_file():
        raise UnknownLabelError(f"expected a schema file or one of {', '.join(BUILTIN_SCHEMAS + BUILTIN_MAPPINGS)}, "
                                f"got {value!r}")
    mapping = SchemaMapping.from_file(path)
    if all(entities for _, entities in mapping.entities_by_role()):
        return mapping.resolve([], order="mapping")
    return mapping


def default_schema() -> Schema:
    """The thesis's vocabulary (table 4.1 and its seven affordance groups)."""
    return builtin_schema("ardon2018")
