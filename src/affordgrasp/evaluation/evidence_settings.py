"""What the knowledge base is shown of a view: which sources, fused with which weights.

A view's *sources* are ``attribute -> source name -> posterior``, before fusion: ``head`` (the
trained image heads), ``superquadric``, ``imagenet`` and whatever other label-free source the
perceiver has for the schema (cloud cues, WordNet meanings, ...), each under the ``source``
name its posteriors carry. ``room`` is the room the robot is told: the object's first
annotated environment, as :func:`~affordgrasp.perception.sources.environment_from_room` turns it
into a posterior.

An :class:`EvidenceSetting` names the sources the knowledge base may use, the same in training
and in test; per attribute, the allowed sources' posteriors are fused
(:func:`~affordgrasp.perception.fusion.fuse`), and an attribute none of them speaks of is
missing evidence. The thesis's environment conditions (:func:`conditions`) and the source
ablation (:func:`ablation`) are settings.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from affordgrasp.errors import InputError
from affordgrasp.knowledge.evidence import AttributePosterior, Observation
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.fusion import FusionOptions, fuse
from affordgrasp.perception.sources import SourceOptions, environment_from_room

__all__ = ["ENVIRONMENT", "HEAD", "ROOM", "EvidenceSetting", "Sources", "ablation", "conditions", "observe",
           "perceived_sources", "room_posterior"]

#: attribute -> source name -> posterior (no ``fused`` entry).
Sources = Mapping[str, Mapping[str, AttributePosterior]]

HEAD = "head"
ROOM = "room"
ENVIRONMENT = "environment"
_FUSED = "fused"


@dataclass(frozen=True)
class EvidenceSetting:
    """Which sources the knowledge base is shown.

    Attributes
    ----------
    name : str
        Short key (``"head"``, ``"only:superquadric"``, ``"without:head"``, ...).
    label : str
        Words for tables.
    sources : frozenset of str, or None
        The sources every attribute may use; None: every perceived source (not ``room``).
    environment : frozenset of str, or None
        The sources the environment may use instead (empty: the environment is left out);
        None: as ``sources``.
    """

    name: str
    label: str
    sources: frozenset[str] | None = None
    environment: frozenset[str] | None = None

    def allowed(self, attribute: str, perceived: frozenset[str]) -> frozenset[str]:
        """The sources ``attribute`` may use, ``perceived`` being every perceived source."""
        if attribute == ENVIRONMENT and self.environment is not None:
            return self.environment
        return perceived if self.sources is None else self.sources

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "label": self.label,
                "sources": None if self.sources is None else sorted(self.sources),
                "environment": None if self.environment is None else sorted(self.environment)}


def conditions() -> tuple[EvidenceSetting, ...]:
    """The thesis's environment conditions (figure 4.8, without / with environment): ``none``
    (environment left out), ``head`` (every perceived source; the environment from the image
    head) and ``room`` (the room named, alone, for the environment)."""
    return (EvidenceSetting("none", "without environment", environment=frozenset()),
            EvidenceSetting("head", "environment from the image head"),
            EvidenceSetting("room", "environment: the room named", environment=frozenset({ROOM})))


def ablation(perceived: Iterable[str], *, with_room: bool = True) -> tuple[EvidenceSetting, ...]:
    """Every perceived source alone and every one removed, all of them with the room (fused with
    the environment's perceived sources), the room alone, and no source at all (the knowledge
    base's prior). Their reference, every perceived source without the room, is the ``head``
    condition of :func:`conditions`. ``with_room`` False (a schema without an environment)
    leaves the room's settings out."""
    names = sorted(set(perceived) - {ROOM, _FUSED})
    every = frozenset(names)
    out = [*(EvidenceSetting(f"only:{s}", f"{s} alone", frozenset({s})) for s in names),
           *(EvidenceSetting(f"without:{s}", f"all but {s}", every - {s}) for s in names if len(names) > 1)]
    if with_room:
        out += [EvidenceSetting("all+room", "all perceived sources and the room", every | {ROOM}),
                EvidenceSetting(f"only:{ROOM}", "the room alone", frozenset({ROOM}))]
    out.append(EvidenceSetting("prior", "no source (prior only)", frozenset()))
    return tuple(out)


def perceived_sources(views: Iterable[Sources]) -> frozenset[str]:
    """Every source name the views' posteriors carry (``room`` and ``fused`` aside)."""
    return frozenset(s for view in views for by in view.values() for s in by) - {ROOM, _FUSED}


def observe(schema: Schema, sources: Sources, setting: EvidenceSetting, *, perceived: frozenset[str],
            fusion: FusionOptions, room: AttributePosterior | None = None, name: str = "",
            fuser: Callable[..., AttributePosterior] = fuse) -> Observation:
    """The :class:`Observation` the knowledge base is shown of one view under ``setting``.

    ``room`` is the posterior of the room named (:func:`room_posterior`; needed when the
    setting allows :data:`ROOM` for the environment); ``fusion`` weighs the sources, ``fuser``
    fuses them (:func:`~affordgrasp.perception.fusion.fuse`, or a cache of it).
    """
    chosen: dict[str, AttributePosterior] = {}
    for attribute in schema.attributes:
        allowed = setting.allowed(attribute.name, perceived)
        found = [p for s, p in sources.get(attribute.name, {}).items() if s in allowed and s not in (ROOM, _FUSED)]
        if attribute.name == ENVIRONMENT and ROOM in allowed:
            if room is None:
                raise InputError(f"{name}: expected the room named for setting {setting.name!r}, got none")
            found.append(room)
        if found:
            chosen[attribute.name] = fuser(found, options=fusion)
    return Observation(chosen, name)


def room_posterior(schema: Schema, room: str, *, options: SourceOptions = SourceOptions()) -> AttributePosterior | None:
    """The environment posterior of a room named (None for a schema without an environment)."""
    if ENVIRONMENT not in schema.attribute_names:
        return None
    return environment_from_room(schema.attribute(ENVIRONMENT), room, options=options)
