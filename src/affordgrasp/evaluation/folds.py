"""One fold of the leave-one-object-out protocol: tune, learn the knowledge bases, rank the held-out views.

:func:`run_fold` is the work of one held-out object (top-level, for the batch executors), on a
:class:`FoldData` that every fold shares: the views, their label-free posteriors per shape-rules
setting and their head posteriors per head model. In the fold of object ``o``:

1. every training view (a view of another object) is shown with the posteriors of the head
   model that saw neither ``o`` nor the view's object (:meth:`HeadPlan.oof_key`);
2. :func:`~affordgrasp.evaluation.tuning.tune` chooses a candidate on those views alone;
3. per evidence setting, a knowledge base learns from them (chosen candidate) and ranks ``o``'s
   views, shown with the posteriors of the heads trained without ``o``, with both reasoners.

A worker keeps what folds share: each view's fused posteriors per head model, candidate and
setting (fusing is most of a fold's work otherwise).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from affordgrasp.evaluation.evidence_settings import EvidenceSetting, Sources, observe, room_posterior
from affordgrasp.evaluation.head_folds import HeadPlan
from affordgrasp.evaluation.knowledge import EvaluationItem
from affordgrasp.evaluation.loo_results import FoldResult
from affordgrasp.evaluation.tuning import Candidate, tune
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation
from affordgrasp.knowledge.kb import REASONERS, KnowledgeBase
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.fusion import FusionOptions, fuse
from affordgrasp.perception.perceiver import PerceptionOptions

__all__ = ["FoldData", "FoldOutcome", "run_fold"]

Ranked = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class FoldOutcome:
    """What one fold returns: its record, and per held-out view (index into the run's views) the
    ranked affordances per (setting, reasoner) and the observation of the ``observed`` setting."""

    result: FoldResult
    ranked: Mapping[tuple[str, str], Mapping[int, Ranked]]
    observations: Mapping[int, Observation]


@dataclass(frozen=True)
class FoldData:
    """What every fold reads (the batch executors' setup: sent to each worker once).

    Attributes
    ----------
    schema : Schema
    items : tuple of EvaluationItem
        Every view of the run.
    plan : HeadPlan
    heads : Mapping[frozenset[str], Mapping[int, Sources]]
        Head model (the objects it was trained without) -> view index -> head posteriors.
    label_free : Mapping[float, Sequence[Sources]]
        Irregular residual of the shape rules -> every view's label-free posteriors.
    perceived : frozenset of str
        Every perceived source name.
    candidates : tuple of Candidate
        The grid, in preference order.
    settings : tuple of EvidenceSetting
        The settings a knowledge base is learnt for.
    tuning_setting : EvidenceSetting
        The setting the candidates are scored under.
    observed : str
        The setting whose held-out observations are returned.
    options : PerceptionOptions
        The defaults the candidates scale (fusion) or replace (shape rules).
    tuning_folds : int
    """

    schema: Schema
    items: tuple[EvaluationItem, ...]
    plan: HeadPlan
    heads: Mapping[frozenset[str], Mapping[int, Sources]]
    label_free: Mapping[float, Sequence[Sources]]
    perceived: frozenset[str]
    candidates: tuple[Candidate, ...]
    settings: tuple[EvidenceSetting, ...]
    tuning_setting: EvidenceSetting
    observed: str
    options: PerceptionOptions
    tuning_folds: int

    def build(self) -> _FoldState:
        return _FoldState(self)


@dataclass
class _FoldState:
    """:class:`FoldData` and the caches of one worker."""

    data: FoldData
    fusion: dict[Candidate, FusionOptions] = field(default_factory=dict)
    fused: dict[tuple[Any, ...], tuple[tuple[AttributePosterior, ...], AttributePosterior]] = field(default_factory=dict)
    labelled: dict[tuple[Any, ...], LabelledObservation] = field(default_factory=dict)
    rooms: dict[str, AttributePosterior | None] = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = self.data
        self.groups = [item.group for item in d.items]
        self.primary = {item.group: item.truth.affordances[0] for item in d.items}

    def sources(self, i: int, key: frozenset[str], residual: float) -> Sources:
        heads = self.data.heads[key][i]
        label_free = self.data.label_free[residual][i]
        return {a: {**heads.get(a, {}), **label_free.get(a, {})} for a in {*heads, *label_free}}

    def _fusion_of(self, candidate: Candidate) -> FusionOptions:
        candidate = candidate.perceptual
        if candidate not in self.fusion:
            self.fusion[candidate] = candidate.fusion(self.data.options.fusion, self.data.perceived)
        return self.fusion[candidate]

    def _fuse(self, posteriors: Sequence[AttributePosterior], *, options: FusionOptions) -> AttributePosterior:
        """:func:`fuse`, remembered by the inputs' ids (the entry keeps the inputs alive, so that
        no id is reused while it is remembered) and weights."""
        key = (tuple(id(p) for p in posteriors), tuple(options.weights.get(p.source, 1.0) for p in posteriors),
               options.uniform_mix)
        if key not in self.fused:
            self.fused[key] = (tuple(posteriors), fuse(posteriors, options=options))
        return self.fused[key][1]

    def _room(self, room: str) -> AttributePosterior | None:
        if room not in self.rooms:
            self.rooms[room] = room_posterior(self.data.schema, room, options=self.data.options.sources)
        return self.rooms[room]

    def observation(self, i: int, key: frozenset[str], candidate: Candidate, setting: EvidenceSetting) -> Observation:
        item = self.data.items[i]
        return observe(self.data.schema, self.sources(i, key, candidate.irregular_residual), setting,
                       perceived=self.data.perceived, fusion=self._fusion_of(candidate),
                       room=self._room(item.truth.environments[0]), name=item.name, fuser=self._fuse)

    def training_view(self, i: int, key: frozenset[str], candidate: Candidate,
                      setting: EvidenceSetting) -> LabelledObservation:
        cache_key = (i, key, candidate.perceptual, setting.name)
        if cache_key not in self.labelled:
            self.labelled[cache_key] = LabelledObservation(self.observation(i, key, candidate, setting),
                                                           {z: 1.0 for z in self.data.items[i].truth.affordances})
        return self.labelled[cache_key]


def run_fold(state: _FoldState, held_out: str) -> FoldOutcome:
    """The fold of ``held_out`` (see the module docstring)."""
    start = time.perf_counter()
    d = state.data
    train = [i for i, g in enumerate(state.groups) if g != held_out]
    test = [i for i, g in enumerate(state.groups) if g == held_out]
    keys = {i: d.plan.oof_key(held_out, state.groups[i]) for i in train}
    groups = [state.groups[i] for i in train]
    primary = [state.primary[g] for g in groups]
    tuning = tune(d.schema, d.candidates,
                  [[state.training_view(i, keys[i], c, d.tuning_setting) for i in train] for c in d.candidates],
                  groups, primary, folds=d.tuning_folds)
    chosen = tuning.chosen
    test_key = d.plan.test_key(held_out)
    ranked: dict[tuple[str, str], dict[int, Ranked]] = {}
    observations: dict[int, Observation] = {}
    for setting in d.settings:
        kb = KnowledgeBase(d.schema, class_prior=chosen.class_prior).fit(
            [state.training_view(i, keys[i], chosen, setting) for i in train])
        for i in test:
            observation = state.observation(i, test_key, chosen, setting)
            if setting.name == d.observed:
                observations[i] = observation
            for reasoner in REASONERS:
                ranked.setdefault((setting.name, reasoner), {})[i] = kb.predict(observation,
                                                                                reasoner=reasoner).affordances
    result = FoldResult(held_out, tuning, tuple(sorted({test_key, *keys.values()}, key=sorted)), len(set(groups)),
                        len(train), len(test), time.perf_counter() - start)
    return FoldOutcome(result, ranked, observations)
