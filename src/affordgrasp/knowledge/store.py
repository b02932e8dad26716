"""The knowledge base as RDF (Turtle), queryable with SPARQL through rdflib.

Everything lives in the namespace ``ag: <urn:affordgrasp:>``:

* ``ag:kb`` (a ``ag:KnowledgeBase``): its settings (``ag:smoothing``, ``ag:threshold``,
  ``ag:unsureMargin``, ``ag:voteBayesFactor``, ...) and ``ag:schemaJson``, the schema it uses.
* Attributes ``ag:attr_shape`` (a ``ag:Attribute``, ``ag:rank`` = place in the hierarchy),
  entities ``ag:shape_box`` (a ``ag:Entity``, ``ag:ofAttribute``), affordances
  ``ag:affordance_to_contain`` (a ``ag:Affordance``); each has an ``rdfs:label``.
* Relations ``ag:Relation`` with ``ag:from``, ``ag:to`` and ``ag:weight`` (Psi).
* Every learnt observation ``ag:Object`` with ``rdfs:label``, ``ag:index``, the schema's
  predicates to its most likely entities (``ag:hasShape ag:shape_cylinder``; two
  ``ag:hasEnvironment`` for two contexts), ``ag:hasAffordance`` for the affordances that hold,
  and its full posteriors and affordance truths as JSON literals (``ag:posteriorsJson``,
  ``ag:affordancesJson``) from which :func:`load_kb` relearns the same knowledge base.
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
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from affordgrasp.errors import DatasetError, InputError, ModelError
from affordgrasp.io.files import atomic_write_bytes
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.prediction import Prediction, UncertaintyOptions
from affordgrasp.knowledge.schema import Schema

__all__ = ["NAMESPACE", "kb_to_graph", "save_kb", "load_kb", "load_graph", "load_schema", "load_shipped_kb", "query",
           "record_predictions", "schema_digest"]

NAMESPACE = "urn:affordgrasp:"
_DECLARE_AG = "PREFIX ag:"
# query() prepends these to a query that does not declare ag: itself.
_QUERY_PREFIXES = f"{_DECLARE_AG} <{NAMESPACE}>\nPREFIX rdfs: <http://www.w3.org/2000/01/rdf-schema#>\n"
FORMAT_VERSION = 1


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
    return graph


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


def save_kb(kb: KnowledgeBase, path: str | Path) -> Path:
    """Write the fitted knowledge base as Turtle (atomically); returns the path."""
    path = Path(path)
    _write_graph(kb_to_graph(kb), path)
    return path


def load_graph(path: str | Path) -> Any:
    """Parse a knowledge-base Turtle file; :class:`DatasetError` if it is not one."""
    rdflib, RDF, *_ = _rdf()
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: expected a knowledge-base file (Turtle), got no such file")
    graph = _new_graph()
    try:
        graph.parse(path, format="turtle")
    except Exception as exc:  # rdflib raises parser-specific types with no common base
        raise DatasetError(f"{path}: expected Turtle, got a parse error: {str(exc).splitlines()[0]}") from None
    if (_ns().kb, RDF.type, _ns().KnowledgeBase) not in graph:
        raise DatasetError(f"{path}: expected an affordgrasp knowledge base (ag:kb), got other RDF")
    return graph


def _schema_of(graph: Any, path: Path) -> Schema:
    text = graph.value(_ns().kb, _ns().schemaJson)
    if text is None:
        raise DatasetError(f"{path}: expected ag:schemaJson on ag:kb, got none")
    try:
        data = json.loads(str(text))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: expected the schema as JSON in ag:schemaJson, got {exc}") from None
    return Schema.from_dict(data, where=str(path))


def load_schema(path: str | Path) -> Schema:
    """The schema of a knowledge-base file, without relearning the knowledge base."""
    path = Path(path)
    return _schema_of(load_graph(path), path)


def load_kb(path: str | Path) -> KnowledgeBase:
    """Read a knowledge base written by :func:`save_kb` and relearn it from its observations
    (learning is deterministic, so the result predicts as the saved one did)."""
    path = Path(path)
    graph = load_graph(path)
    ag = _ns()
    kb_node = ag.kb

    def value(predicate: Any) -> Any:
        found = graph.value(kb_node, predicate)
        if found is None:
            raise DatasetError(f"{path}: expected ag:{predicate.split(':')[-1]} on ag:kb, got none")
        return found.toPython()

    version = value(ag.formatVersion)
    if version != FORMAT_VERSION:
        raise DatasetError(f"{path}: expected knowledge-base format {FORMAT_VERSION}, got {version}")
    schema = _schema_of(graph, path)
    _, RDF, RDFS, _ = _rdf()
    try:
        rows = []
        for obs in graph.subjects(RDF.type, ag.Object):
            index = int(graph.value(obs, ag["index"]).toPython())
            name = str(graph.value(obs, RDFS.label))
            posteriors = {
                attr: AttributePosterior(attr, schema.attribute(attr).entities, np.array(entry["p"]),
                                         entry["source"])
                for attr, entry in json.loads(str(graph.value(obs, ag.posteriorsJson))).items()}
            affordances = json.loads(str(graph.value(obs, ag.affordancesJson)))
            rows.append((index, LabelledObservation(Observation(posteriors, name), affordances)))
    except (AttributeError, KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: expected learnt objects with posteriors and affordances, got {exc!r}") from None
    # Files written before predictions could be unsure have neither setting: the defaults then.
    settings = {name: graph.value(kb_node, ag[key]) for name, key in (("margin", "unsureMargin"),
                                                                       ("vote_bayes_factor", "voteBayesFactor"))}
    try:
        uncertainty = UncertaintyOptions(**{k: float(v.toPython()) for k, v in settings.items() if v is not None})
    except (InputError, TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: expected ag:unsureMargin in [0, 1] and ag:voteBayesFactor >= 1, got {exc}") from None
    kb = KnowledgeBase(schema, smoothing=float(value(ag.smoothing)), threshold=float(value(ag.threshold)),
                       tree_min_samples_leaf=int(value(ag.treeMinSamplesLeaf)),
                       random_state=int(value(ag.randomState)), uncertainty=uncertainty)
    return kb.fit([row for _, row in sorted(rows, key=lambda r: r[0])])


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


def query(path: str | Path, sparql: str) -> list[dict[str, Any]]:
    """Run a SPARQL query on a knowledge-base file; rows as {variable: value} (IRIs in the
    ``ag:`` namespace shortened to ``ag:name``). ASK queries give one row ``{"ask": bool}``."""
    graph = load_graph(path)
    text = sparql if _DECLARE_AG in sparql else _QUERY_PREFIXES + sparql
    try:
        result = graph.query(text)
    except Exception as exc:  # pyparsing / rdflib errors share no base class
        raise InputError(f"expected a SPARQL query, got an error: {str(exc).splitlines()[0]}") from None
    if result.type == "ASK":
        return [{"ask": bool(result.askAnswer)}]
    if result.type != "SELECT":
        raise InputError(f"expected a SELECT or ASK query, got {result.type}")
    rows = []
    for row in result:
        out = {}
        for var in result.vars:
            value = row[var]
            if value is None:
                out[str(var)] = None
            elif str(value).startswith(NAMESPACE):
                out[str(var)] = "ag:" + str(value)[len(NAMESPACE):]
            else:
                out[str(var)] = value.toPython() if hasattr(value, "toPython") else str(value)
        rows.append(out)
    return rows
