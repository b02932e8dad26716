"""The built-in annotation table as the knowledge base's training data.

Each object of ``affordgrasp/data/builtin_objects.csv`` (see :mod:`affordgrasp.datasets._assets`)
becomes one :class:`~affordgrasp.knowledge.evidence.LabelledObservation`: one-hot posteriors of
its shape, texture and category, equal mass on its two rooms, and truth 1 for each of its
affordances. No mesh is read and no image rendered, so this needs neither the meshes' packages
nor a built data set.
"""

from __future__ import annotations

from affordgrasp.datasets._assets import catalogue
from affordgrasp.errors import UnknownLabelError
from affordgrasp.knowledge.evidence import LabelledObservation, observation_from_labels
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import Schema, default_schema

__all__ = ["builtin_knowledge_base", "observations_from_annotations"]


def observations_from_annotations(schema: Schema, *, split: str | None = None) -> list[LabelledObservation]:
    """The built-in annotation table as labelled observations, one per object, in table order.

    Parameters
    ----------
    schema
        The attributes to keep (an annotated attribute the schema lacks is left out) and the
        vocabulary every label is checked against.
    split
        ``"train"`` or ``"test"`` keeps only that split's objects; None keeps all.

    Raises
    ------
    UnknownLabelError
        A label outside ``schema``, or a ``split`` that selects no object.
    """
    out = []
    for asset in catalogue():
        annotation = asset.annotation
        if split is not None and annotation.split != split:
            continue
        labels = {"shape": annotation.shape, "texture": annotation.texture, "category": annotation.category,
                  "environment": list(annotation.environments)}
        known = {k: v for k, v in labels.items() if k in schema.attribute_names}
        schema.check_labels("affordance", annotation.affordances)
        out.append(LabelledObservation(observation_from_labels(schema, known, name=asset.name),
                                       {z: 1.0 for z in annotation.affordances}))
    if not out:
        raise UnknownLabelError(f"expected split 'train' or 'test', got {split!r}")
    return out


def builtin_knowledge_base(schema: Schema | None = None) -> KnowledgeBase:
    """A knowledge base learnt from the built-in annotation table (every object, both splits):
    what :class:`~affordgrasp.pipeline.Pipeline` reasons with when no other is given.

    ``schema`` defaults to :func:`~affordgrasp.knowledge.schema.default_schema`.
    """
    schema = default_schema() if schema is None else schema
    return KnowledgeBase(schema).fit(observations_from_annotations(schema))
