"""The affordance knowledge base: schema, evidence, reasoners, RDF store (thesis section 4.2)."""

from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.prediction import Prediction
from affordgrasp.knowledge.schema import Schema, default_schema
from affordgrasp.knowledge.store import load_kb, query, save_kb

__all__ = ["AttributePosterior", "KnowledgeBase", "LabelledObservation", "Observation", "Prediction", "Schema",
           "default_schema", "load_kb", "query", "save_kb"]
