"""The knowledge base as RDF (Turtle), queryable with SPARQL through rdflib.

Everything lives in the namespace ``ag: <urn:affordgrasp:>``:

* ``ag:kb`` (a ``ag:KnowledgeBase``): its settings (``ag:smoothing``, ``ag:threshold``,
  ``ag:unsureMargin``, ``ag:voteBayesFactor``, ``ag:classPrior``, ...) and ``ag:schemaJson``, the schema it uses.
* Attributes ``ag:attr_shape`` (a ``ag:Attribute``, ``ag:rank`` = place in the hierarchy),
  entities ``ag:shape_box`` (a ``ag:Entity``, ``ag:ofAttribute``), affordances
  ``ag:affordance_to_contain`` (a ``ag:Affordance``); each has an ``rdfs:label``.
* Relations ``ag:Relation`` with ``ag:from``, ``ag:to`` and ``ag:weight`` (Psi).
* Every learnt observation ``ag:Object`` with ``rdfs:label``, ``ag:index``, the schema's
  predicates to its most likely entities (``ag:hasShape ag:shape_cylinder``; two
  ``ag:hasEnvironment`` for two contexts), ``ag:hasAffordance`` for the affordances that hold,
  and its full posteriors and affordance truths as JSON literals (``ag:posteriorsJson``,
  ``ag:affordancesJson``) from which :func:`load_kb` relearns the same knowledge base.
* With grasp regions (``Schema.region``): regions ``ag:region_2`` (a ``ag:GraspRegion``), each
  object's ``ag:graspRegion`` and ``ag:regionsJson``, and P(region | affordance) as
  ``ag:RegionRelation`` (also a ``ag:Relation``) from the affordance to the region.
* ``ag:schemaSha256`` on ``ag:kb``, and when learnt from a file, ``ag:sourceFile`` and
  ``ag:sourceSha256`` (SHA-256 of its bytes).
* Recorded predictions ``ag:Prediction`` with ``rdfs:label``, ``ag:predictedAffordance``
  (those that hold), ``ag:bestAffordance``, ``ag:probability``, ``ag:margin`` (over the
  second best), ``ag:unsure``, ``ag:reasoner``,
  ``ag:decidedBy`` (the attribute that moved it most) and ``ag:hasShape`` ... for the
  entities on its ranked path.

Example: which objects seen in the kitchen afford containing::

    PREFIX ag: <urn:affordgrasp:>
    SELECT ?name WHERE { ?o a ag:Object ; rdfs:label ?name ;
                            ag:hasEnvironment ag:environment_kitchen ;
                            ag:hasAffordance ag:affordance_to_contain . }

Which regions are used to pour, most likely first::

    SELECT ?region ?p WHERE { ?r a ag:RegionRelation ; ag:from ag:affordance_to_pour ;
                                 ag:to ?g ; ag:weight ?p . ?g rdfs:label ?region } ORDER BY DESC(?p)
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from affordgrasp.errors import DatasetError, InputError, ModelError
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation
from affordgrasp.knowledge.kb import CLASS_PRIORS, KnowledgeBase
from affordgrasp.knowledge.prediction import Prediction, UncertaintyOptions
from affordgrasp.knowledge.schema import Schema
from affordgrasp.knowledge.terms import INTEGER_TYPES as _INTEGER_TYPES
from affordgrasp.knowledge.terms import NAMESPACE, ill_typed, quiet_rdflib
from affordgrasp.knowledge.terms import NUMBER_TYPES as _NUMBER_TYPES
from affordgrasp.knowledge.terms import not_turtle as _other_format
from affordgrasp.knowledge.terms import parse_error as _syntax_error
from affordgrasp.knowledge.terms import short as _short
from affordgrasp.knowledge.terms import show as _show

__all__ = ["NAMESPACE", "kb_to_graph", "save_kb", "load_kb", "load_graph", "load_schema", "load_shipped_kb", "query",
           "record_predictions", "schema_digest"]

FORMAT_VERSION = 1
# A Laplace pseudo-count above this outweighs any evidence file many times over: larger values
# only move every answer towards the prior, and near the float limit their sums overflow.
MAX_SMOOTHING = 1e6
# The decision tree's min_samples_leaf is a C integer in scikit-learn; its seed is 32 bits.
MAX_MIN_SAMPLES_LEAF = 2**31 - 1
MAX_RANDOM_STATE = 2**32 - 1


def schema_digest(schema: Schema) -> str:
    """SHA-256 (hex) of the schema's JSON (keys sorted): equal for equal schemas, whatever their file."""
    return hashlib.sha256(json.dumps(schema.to_dict(), sort_keys=True).encode("utf-8")).hexdigest()


def _rdf():  # rdflib is imported on use: reading clouds or fitting needs none of it
    import rdflib
    from rdflib.namespace import RDF, RDFS, XSD
    return rdflib, RDF, RDFS, XSD


def _ns():
    rdflib, *_ = _rdf()
    return rdflib.Namespace(NAMESPACE)


def entity_iri(attribute: str, entity: str) -> Any:
    return _ns()[f"{attribute}_{entity}"]


def _new_graph():
    rdflib, *_ = _rdf()
    graph = rdflib.Graph()
    graph.bind("ag", _ns())
    return graph


def kb_to_graph(kb: KnowledgeBase) -> Any:
    """The fitted knowledge base as an ``rdflib.Graph``."""
    rdflib, RDF, RDFS, XSD = _rdf()
    ag = _ns()
    lit = rdflib.Literal
    schema = kb.schema
    graph = _new_graph()
    node = ag.kb
    graph.add((node, RDF.type, ag.KnowledgeBase))
    graph.add((node, ag.formatVersion, lit(FORMAT_VERSION)))
    graph.add((node, ag.schemaJson, lit(json.dumps(schema.to_dict(), sort_keys=True))))
    for key, value in (("smoothing", kb.smoothing), ("threshold", kb.threshold),
                       ("unsureMargin", kb.uncertainty.margin), ("voteBayesFactor", kb.uncertainty.vote_bayes_factor)):
        graph.add((node, ag[key], lit(float(value), datatype=XSD.double)))
    graph.add((node, ag.treeMinSamplesLeaf, lit(int(kb.tree_min_samples_leaf))))
    graph.add((node, ag.randomState, lit(int(kb.random_state))))
    graph.add((node, ag.classPrior, lit(kb.class_prior)))

    for rank, attribute in enumerate(schema.attributes):
        attr_node = ag[f"attr_{attribute.name}"]
        graph.add((attr_node, RDF.type, ag.Attribute))
        graph.add((attr_node, RDFS.label, lit(attribute.name)))
        graph.add((attr_node, ag.rank, lit(rank)))
        graph.add((attr_node, ag.predicate, ag[attribute.predicate]))
        for entity in attribute.entities:
            e = entity_iri(attribute.name, entity)
            graph.add((e, RDF.type, ag.Entity))
            graph.add((e, ag.ofAttribute, attr_node))
            graph.add((e, RDFS.label, lit(entity)))
    for affordance in schema.affordances:
        a = entity_iri("affordance", affordance)
        graph.add((a, RDF.type, ag.Affordance))
        graph.add((a, RDFS.label, lit(affordance)))

    for k, (upper, i, lower, j, weight) in enumerate(kb.relations()):
        rel = ag[f"relation_{k}"]
        graph.add((rel, RDF.type, ag.Relation))
        graph.add((rel, ag["from"], entity_iri(upper, i)))
        graph.add((rel, ag.to, entity_iri(lower, j)))
        graph.add((rel, ag.weight, lit(weight, datatype=XSD.double)))
    _add_regions(graph, kb)

    for index, item in enumerate(kb.training_):
        obs = ag[f"object_{index}"]
        graph.add((obs, RDF.type, ag.Object))
        graph.add((obs, RDFS.label, lit(item.observation.name or f"object_{index}")))
        graph.add((obs, ag["index"], lit(index)))
        _add_entities(graph, obs, schema, item.observation)
        for affordance, truth in item.affordances.items():
            if truth >= 0.5:
                graph.add((obs, ag[schema.affordance_predicate], entity_iri("affordance", affordance)))
        posteriors = {name: {"p": p.probabilities.tolist(), "source": p.source}
                      for name, p in item.observation.posteriors.items()}
        graph.add((obs, ag.posteriorsJson, lit(json.dumps(posteriors))))
        graph.add((obs, ag.affordancesJson, lit(json.dumps(dict(item.affordances)))))
        if item.regions and schema.region is not None:
            for region, truth in item.regions.items():
                if truth >= 0.5:
                    graph.add((obs, ag[schema.region.predicate], entity_iri("region", region)))
            graph.add((obs, ag.regionsJson, lit(json.dumps(dict(item.regions)))))
    return graph


def _add_regions(graph: Any, kb: KnowledgeBase) -> None:
    """Grasp regions (``ag:region_2``, a ``ag:GraspRegion``) and P(region | affordance) as
    ``ag:RegionRelation`` (also an ``ag:Relation``) from the affordance to the region."""
    rdflib, RDF, RDFS, XSD = _rdf()
    ag = _ns()
    model = getattr(kb, "regions_", None)
    for region in kb.schema.regions:
        node = entity_iri("region", region)
        graph.add((node, RDF.type, ag.GraspRegion))
        graph.add((node, RDFS.label, rdflib.Literal(region)))
    if model is None:
        return
    for k, (affordance, region, weight) in enumerate(model.relations()):
        rel = ag[f"region_relation_{k}"]
        graph.add((rel, RDF.type, ag.Relation))
        graph.add((rel, RDF.type, ag.RegionRelation))
        graph.add((rel, ag["from"], entity_iri("affordance", affordance)))
        graph.add((rel, ag.to, entity_iri("region", region)))
        graph.add((rel, ag.weight, rdflib.Literal(weight, datatype=XSD.double)))


def _add_entities(graph: Any, node: Any, schema: Schema, observation: Observation) -> None:
    ag = _ns()
    for name, posterior in observation.posteriors.items():
        attribute = schema.attribute(name)
        for entity, p in posterior.ranked(attribute.contexts):
            if p > 0.0:
                graph.add((node, ag[attribute.predicate], entity_iri(name, entity)))


def _write_graph(graph: Any, path: Path) -> None:
    data = graph.serialize(format="turtle").encode("utf-8")
    atomic_write_bytes(path, data)


def save_kb(kb: KnowledgeBase, path: str | Path, *, source: str | None = None,
            source_sha256: str | None = None) -> Path:
    """Write the fitted knowledge base as Turtle (atomically); returns the path. ``source`` and
    ``source_sha256`` (the evidence file it was learnt from and the SHA-256 of its bytes) are
    stored as ``ag:sourceFile`` and ``ag:sourceSha256``; ``ag:schemaSha256`` is always stored."""
    rdflib, *_ = _rdf()
    path = Path(path)
    graph = kb_to_graph(kb)
    graph.add((_ns().kb, _ns().schemaSha256, rdflib.Literal(schema_digest(kb.schema))))
    for key, value in (("sourceFile", source), ("sourceSha256", source_sha256)):
        if value is not None:
            graph.add((_ns().kb, _ns()[key], rdflib.Literal(str(value))))
    _write_graph(graph, path)
    return path


def load_graph(path: str | Path) -> Any:
    """Parse a knowledge-base Turtle file; :class:`DatasetError` if it is not one (not Turtle,
    not a knowledge base, or holding a literal that is not valid for its XSD datatype)."""
    rdflib, RDF, *_ = _rdf()
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: expected a knowledge-base file (Turtle), got no such file")
    try:
        with path.open("rb") as stream:
            other = _other_format(stream.read(4096))
    except OSError as exc:
        raise DatasetError(f"{path}: expected a readable knowledge-base file, got {exc.strerror or exc}") from None
    if other is not None:
        raise DatasetError(f"{path}: expected a knowledge base in Turtle, got {other}")
    graph = _new_graph()
    with quiet_rdflib():
        try:
            graph.parse(path, format="turtle")
        except Exception as exc:  # rdflib raises parser-specific types with no common base
            raise DatasetError(f"{path}: expected Turtle, got {_syntax_error(exc)}") from None
    for _, predicate, obj in graph:
        if isinstance(obj, rdflib.Literal) and ill_typed(obj):
            raise DatasetError(f"{path}: expected literals valid for their datatype, got {_show(obj)} "
                               f"for {_short(predicate)}")
    if (_ns().kb, RDF.type, _ns().KnowledgeBase) not in graph:
        raise DatasetError(f"{path}: expected an affordgrasp knowledge base (ag:kb), got other RDF")
    return graph


def _one(graph: Any, subject: Any, predicate: Any, path: Path, *, required: bool = True) -> Any:
    """The single object of (subject, predicate); a duplicate would make the choice arbitrary."""
    found = list(graph.objects(subject, predicate))
    if len(found) > 1:
        raise DatasetError(f"{path}: expected one {_short(predicate)} on {_short(subject)}, got {len(found)}")
    if not found:
        if required:
            raise DatasetError(f"{path}: expected {_short(predicate)} on {_short(subject)}, got none")
        return None
    return found[0]


def _number(graph: Any, path: Path, key: str, expected: str, accept: Any, *, integer: bool = False,
            required: bool = True) -> float | int | None:
    """The setting ``ag:key`` of ``ag:kb`` as a number ``accept(value)`` holds for, or None if
    absent and not required; else :class:`DatasetError` naming the file, the setting and
    ``expected``."""
    rdflib, *_ = _rdf()
    term = _one(graph, _ns().kb, _ns()[key], path, required=required)
    if term is None:
        return None
    ok_type = isinstance(term, rdflib.Literal) and str(term.datatype) in (_INTEGER_TYPES if integer else _NUMBER_TYPES)
    value = term.value if ok_type else None
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "as_tuple"):
        value = None
    if value is not None:
        value = int(value) if integer else float(value)
    if value is None or not (integer or math.isfinite(value)) or not accept(value):
        raise DatasetError(f"{path}: expected ag:{key} as {expected}, got {_show(term)}")
    return value


def _schema_of(graph: Any, path: Path) -> Schema:
    return Schema.from_dict(_json_of(graph, _ns().kb, _ns().schemaJson, path), where=str(path))


def load_schema(path: str | Path) -> Schema:
    """The schema of a knowledge-base file, without relearning the knowledge base."""
    path = Path(path)
    return _schema_of(load_graph(path), path)


def _settings(graph: Any, path: Path) -> dict[str, Any]:
    """The knowledge base's settings, each checked for type, range and finiteness."""
    version = _one(graph, _ns().kb, _ns().formatVersion, path)
    if str(getattr(version, "datatype", "")) not in _INTEGER_TYPES or version.value != FORMAT_VERSION:
        raise DatasetError(f"{path}: expected ag:formatVersion as knowledge-base format {FORMAT_VERSION}, "
                           f"got {_show(version)}")
    defaults = UncertaintyOptions()
    margin = _number(graph, path, "unsureMargin", "a number in [0, 1]", lambda v: 0.0 <= v <= 1.0, required=False)
    factor = _number(graph, path, "voteBayesFactor", "a finite number >= 1", lambda v: v >= 1.0, required=False)
    # Files written before predictions could be unsure have neither of the last two: the defaults then.
    prior = _one(graph, _ns().kb, _ns().classPrior, path, required=False)
    if prior is not None and (not isinstance(prior, _rdf()[0].Literal) or str(prior) not in CLASS_PRIORS):
        raise DatasetError(f"{path}: expected ag:classPrior as one of {', '.join(CLASS_PRIORS)}, got {_show(prior)}")
    return {
        # Files written before the prior was a setting learnt with the training shares.
        "class_prior": "training" if prior is None else str(prior),
        "smoothing": _number(graph, path, "smoothing", f"a finite number in (0, {MAX_SMOOTHING:g}]",
                             lambda v: 0.0 < v <= MAX_SMOOTHING),
        "threshold": _number(graph, path, "threshold", "a number in (0, 1]", lambda v: 0.0 < v <= 1.0),
        "tree_min_samples_leaf": _number(graph, path, "treeMinSamplesLeaf",
                                         f"an integer in [1, {MAX_MIN_SAMPLES_LEAF}]",
                                         lambda v: 1 <= v <= MAX_MIN_SAMPLES_LEAF, integer=True),
        "random_state": _number(graph, path, "randomState", f"an integer in [0, {MAX_RANDOM_STATE}]",
                                lambda v: 0 <= v <= MAX_RANDOM_STATE, integer=True),
        "uncertainty": UncertaintyOptions(margin=defaults.margin if margin is None else margin,
                                          vote_bayes_factor=defaults.vote_bayes_factor if factor is None else factor),
    }


def _json_of(graph: Any, node: Any, predicate: Any, path: Path) -> Any:
    rdflib, *_ = _rdf()
    term = _one(graph, node, predicate, path)
    if not isinstance(term, rdflib.Literal):
        raise DatasetError(f"{path}: expected {_short(predicate)} on {_short(node)} as a JSON literal, "
                           f"got {_show(term)}")
    try:
        return json.loads(str(term))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise DatasetError(f"{path}: expected {_short(predicate)} on {_short(node)} as JSON, got {exc}") from None


def _is_probability(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and 0.0 <= value <= 1.0


def _learnt_object(graph: Any, node: Any, schema: Schema, path: Path) -> tuple[int, LabelledObservation]:
    """One ``ag:Object``: its index and the labelled observation it was learnt from."""
    rdflib, _, RDFS, _ = _rdf()
    ag = _ns()
    index_term = _one(graph, node, ag["index"], path)
    index = index_term.value if str(getattr(index_term, "datatype", "")) in _INTEGER_TYPES else None
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise DatasetError(f"{path}: expected ag:index on {_short(node)} as an integer >= 0, got {_show(index_term)}")
    label = _one(graph, node, RDFS.label, path)
    if not isinstance(label, rdflib.Literal):
        raise DatasetError(f"{path}: expected rdfs:label on {_short(node)} as a literal, got {_show(label)}")
    posteriors_data = _json_of(graph, node, ag.posteriorsJson, path)
    affordances = _json_of(graph, node, ag.affordancesJson, path)
    where = f"{path}: {_short(node)}"
    if not isinstance(posteriors_data, dict) or not all(
            isinstance(entry, dict) and isinstance(entry.get("source"), str) and isinstance(entry.get("p"), list)
            and all(_is_probability(p) for p in entry["p"])
            for entry in posteriors_data.values()):
        raise DatasetError(f"{where}: expected ag:posteriorsJson as {{attribute: {{\"p\": [probabilities], "
                           f"\"source\": text}}}}, got {str(graph.value(node, ag.posteriorsJson))[:80]!r}")
    if not isinstance(affordances, dict) or not all(_is_probability(v) for v in affordances.values()):
        raise DatasetError(f"{where}: expected ag:affordancesJson as {{affordance: truth in [0, 1]}}, "
                           f"got {str(graph.value(node, ag.affordancesJson))[:80]!r}")
    try:
        posteriors = {attr: AttributePosterior(attr, schema.attribute(attr).entities, np.array(entry["p"], dtype=float),
                                               entry["source"])
                      for attr, entry in posteriors_data.items()}
        observation = Observation(posteriors, str(label))
        observation.check(schema)
        schema.check_labels("affordance", affordances)
    except (InputError, OverflowError) as exc:  # unknown names, not a distribution, an integer beyond a float
        raise DatasetError(f"{where}: {exc}") from None
    regions: dict[str, float] = {}
    if schema.region is not None and graph.value(node, ag.regionsJson) is not None:
        data = _json_of(graph, node, ag.regionsJson, path)
        if not isinstance(data, dict) or not all(_is_probability(v) for v in data.values()):
            raise DatasetError(f"{where}: expected ag:regionsJson as {{region: truth in [0, 1]}}, "
                               f"got {str(data)[:80]!r}")
        try:
            schema.check_labels("region", data)
        except InputError as exc:
            raise DatasetError(f"{where}: {exc}") from None
        regions = {str(k): float(v) for k, v in data.items()}
    return index, LabelledObservation(observation, {str(k): float(v) for k, v in affordances.items()}, regions)


def load_kb(path: str | Path) -> KnowledgeBase:
    """Read a knowledge base written by :func:`save_kb` and relearn it from its observations
    (learning is deterministic, so the result predicts as the saved one did).

    Every setting is checked for type, range and finiteness, and every learnt object for
    valid posteriors and affordance truths: a damaged file raises :class:`DatasetError`
    naming the file, what is wrong and what was expected, never a knowledge base whose
    probabilities are not numbers.
    """
    path = Path(path)
    graph = load_graph(path)
    settings = _settings(graph, path)
    schema = _schema_of(graph, path)
    _, RDF, _, _ = _rdf()
    rows = [_learnt_object(graph, node, schema, path) for node in graph.subjects(RDF.type, _ns().Object)]
    if not rows:
        raise DatasetError(f"{path}: expected learnt objects (ag:Object), got none")
    indexes = [index for index, _ in rows]
    if len(set(indexes)) != len(indexes):
        raise DatasetError(f"{path}: expected a distinct ag:index on every ag:Object, got a repeated one")
    try:
        return KnowledgeBase(schema, **settings).fit([row for _, row in sorted(rows, key=lambda r: r[0])])
    except InputError as exc:
        raise DatasetError(f"{path}: {exc}") from None


@functools.cache
def load_shipped_kb() -> KnowledgeBase:
    """The knowledge base that ships with the package, ``affordgrasp/data/model/kb.ttl`` (one
    object per process, shared: do not refit it). It was learnt from the posteriors the shipped
    attribute heads give objects they never saw (``affordgrasp train shipped``).

    Raises
    ------
    ModelError
        The installed package lacks the file, or it is damaged.
    """
    found = resources.files("affordgrasp").joinpath("data", "model", "kb.ttl")
    if not found.is_file():
        raise ModelError("expected the shipped knowledge base affordgrasp/data/model/kb.ttl in the installed package, "
                         "got none: regenerate it with 'affordgrasp train shipped'")
    with resources.as_file(found) as path:
        try:
            return load_kb(path)
        except DatasetError as exc:
            raise ModelError(f"the shipped knowledge base is damaged: {exc}") from None


def record_predictions(path: str | Path, predictions: Sequence[Prediction], observations: Sequence[Observation]) -> None:
    """Add predictions (with the observations they came from) to a knowledge-base file, so
    queries can ask what was seen and which attribute decided it."""
    rdflib, RDF, RDFS, XSD = _rdf()
    if len(predictions) != len(observations):
        raise InputError(f"expected one observation per prediction, got {len(observations)} for {len(predictions)}")
    path = Path(path)
    graph = load_graph(path)
    ag = _ns()
    schema = _schema_of(graph, path)
    for prediction, observation in zip(predictions, observations):
        key = hashlib.sha256(json.dumps([prediction.to_dict(), observation.to_dict()], sort_keys=True).encode())
        node = ag[f"prediction_{key.hexdigest()[:16]}"]
        graph.add((node, RDF.type, ag.Prediction))
        graph.add((node, RDFS.label, rdflib.Literal(prediction.name)))
        graph.add((node, ag.reasoner, rdflib.Literal(prediction.reasoner)))
        graph.add((node, ag.bestAffordance, entity_iri("affordance", prediction.best)))
        graph.add((node, ag.probability, rdflib.Literal(prediction.affordances[0][1], datatype=XSD.double)))
        graph.add((node, ag.margin, rdflib.Literal(prediction.margin, datatype=XSD.double)))
        graph.add((node, ag.unsure, rdflib.Literal(bool(prediction.unsure))))
        for affordance in prediction.holds:
            graph.add((node, ag.predictedAffordance, entity_iri("affordance", affordance)))
        if prediction.decided_by is not None:
            graph.add((node, ag.decidedBy, ag[f"attr_{prediction.decided_by}"]))
        _add_entities(graph, node, schema, observation)
    _write_graph(graph, path)


def query(path: str | Path, sparql: str, *, timeout_s: float = 10.0, max_rows: int = 200_000) -> list[dict[str, Any]]:
    """Run a read-only SPARQL query (SELECT, ASK, CONSTRUCT or DESCRIBE) on a knowledge-base
    file within ``timeout_s`` seconds; rows of JSON values (IRIs in the ``ag:`` namespace
    shortened to ``ag:name``). What is refused, and how each value is given, is in
    :mod:`affordgrasp.knowledge.sparql`."""
    from affordgrasp.knowledge.sparql import QueryOptions, query_graph

    options = QueryOptions(timeout_s=timeout_s, max_rows=max_rows)
    return query_graph(load_graph(path), sparql, options)
