"""Leave-one-object-out over every annotated object: the honest held-out protocol.

For each object ``o`` in turn, everything that learns or is tuned does so without any view of
``o``:

1. Attribute heads on the views of every other object give ``o``'s head posteriors; the other
   objects' posteriors come from heads that saw neither ``o`` nor them
   (:mod:`~affordgrasp.evaluation.head_folds`).
2. The perception settings set by hand on this data -- the label-free sources' fusion weight
   and the superquadric's irregular-shape residual -- are chosen from a small grid by an inner
   grouped cross-validation of the knowledge base on the other objects, maximising balanced
   top-1 (:mod:`~affordgrasp.evaluation.tuning`).
3. With the chosen settings, one knowledge base per evidence setting
   (:mod:`~affordgrasp.evaluation.evidence_settings`: the environment conditions and the source
   ablation) learns from the other objects' out-of-fold posteriors and their annotated
   affordances, and ranks the affordances of ``o``'s views with both reasoners.

The knowledge base's threshold (which affordances "hold") changes no ranking, so no metric
depends on it and it is not tuned. What does not depend on the fold is computed once: the
label-free posteriors of every view (per shape-rules setting of the grid), the pair-of-blocks
head models, and each view's observation under a model, candidate and setting. BLAS runs on
one thread while the protocol runs (its matrices are small, and more threads only contend);
head models, then folds, run in parallel on the executor's workers.

The metrics (:mod:`~affordgrasp.evaluation.metrics`) are computed over every object's held-out
views, with bootstrap intervals over objects.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp._checks import check_count
from affordgrasp.batch.executors import Executor, LocalExecutor
from affordgrasp.datasets.labelled import LabelledImage
from affordgrasp.errors import AffordGraspError, DatasetError, InputError
from affordgrasp.evaluation.evidence_settings import ENVIRONMENT, Sources, ablation, conditions, perceived_sources
from affordgrasp.evaluation.folds import FoldData, run_fold
from affordgrasp.evaluation.head_folds import HeadData, HeadPlan, fit_and_perceive, plan_heads
from affordgrasp.evaluation.knowledge import AffordanceScore, EvaluationItem, KBEvaluation, ViewResult, _view_posteriors
from affordgrasp.evaluation.loo_results import FoldResult, LOOEvaluation, Timing
from affordgrasp.evaluation.metrics import AffordanceMetrics, AffordanceScorer, RankedView, view_hits
from affordgrasp.evaluation.tuning import TuningGrid
from affordgrasp.geometry.fitting import SuperquadricFit
from affordgrasp.knowledge.evidence import AttributePosterior, Observation
from affordgrasp.knowledge.kb import REASONERS
from affordgrasp.knowledge.schema import Schema
from affordgrasp.perception.heads import HeadOptions
from affordgrasp.perception.perceiver import AttributePerceiver, PerceptionOptions
from affordgrasp.progress import Progress

__all__ = ["LeaveOneObjectOut"]

logger = logging.getLogger(__name__)

Ranked = tuple[tuple[str, float], ...]


@contextlib.contextmanager
def _blas_threads(limit: int | None) -> Iterator[None]:
    if limit is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=limit):
        yield


class LeaveOneObjectOut:
    """The protocol of the module docstring.

    Parameters
    ----------
    schema : Schema
    head_options : HeadOptions
        Settings of every head.
    options : PerceptionOptions
        The perception settings the grid varies (its fusion weights and shape rules are the
        defaults the candidates scale or replace).
    grid : TuningGrid
        The candidates tried in every fold.
    blocks : int
        Blocks of objects for the out-of-fold heads (at least 3).
    tuning_folds : int
        Inner grouped folds of the tuning.
    headline : (str, str)
        Setting and reasoner of the headline, and of the tuning's setting (the reasoner tuned
        is always ``bayes``). Default: every perceived source, the environment from the image
        head (no room named), ``bayes``.
    scorer : AffordanceScorer
        Metrics and bootstrap settings.
    blas_threads : int or None
        BLAS threads in this process while the protocol runs (None: left alone).
    """

    def __init__(self, schema: Schema, *, head_options: HeadOptions = HeadOptions(),
                 options: PerceptionOptions = PerceptionOptions(), grid: TuningGrid = TuningGrid(), blocks: int = 6,
                 tuning_folds: int = 3, headline: tuple[str, str] = ("head", "bayes"),
                 scorer: AffordanceScorer | None = None, blas_threads: int | None = 1) -> None:
        check_count(blocks, "blocks")
        check_count(tuning_folds, "tuning_folds")
        check_count(blas_threads, "blas_threads", allow_none=True)
        if blocks < 3:
            raise InputError(f"expected blocks >= 3, got {blocks}")
        names = [s.name for s in conditions()]
        if len(headline) != 2 or headline[0] not in names or headline[1] not in REASONERS:
            raise InputError(f"expected a headline (setting in {', '.join(names)}, reasoner in "
                             f"{', '.join(REASONERS)}), got {headline!r}")
        self.schema = schema
        self.head_options = head_options
        self.options = options
        self.grid = grid
        self.blocks = blocks
        self.tuning_folds = tuning_folds
        self.headline = tuple(headline)
        self.scorer = AffordanceScorer() if scorer is None else scorer
        self.blas_threads = blas_threads

    # -- the run ------------------------------------------------------------------------------------
    def evaluate(self, items: Sequence[EvaluationItem], images: Sequence[LabelledImage],
                 features: NDArray[np.floating], imagenet_probs: NDArray[np.floating] | None,
                 fits: Sequence[SuperquadricFit | None], *, cues: Sequence[Any] | None = None,
                 augmented: tuple[NDArray[np.floating], NDArray[np.integer]] | None = None,
                 executor: Executor | None = None, progress: Progress | None = None) -> LOOEvaluation:
        """Run the protocol on ``items`` (every view of every annotated object).

        ``images`` (the labelled crops the heads train on), ``features`` (n, d), ``imagenet_probs``
        (n, 1000) or None, and ``fits`` (the superquadric fitted to each view's cloud, None
        where there is none) are row for row over ``items``; so are ``cues``, the measures of
        each view's cloud (:class:`~affordgrasp.geometry.cues.CloudCues` or None, from
        :func:`~affordgrasp.evaluation.knowledge.superquadric_fits` with ``with_cues=True``) for
        the schemas with cloud-cue attributes. ``augmented`` are the features of augmented copies
        of the views and the row of the view each was made from
        (:func:`~affordgrasp.perception.training.augmented_features`): heads train on the copies
        of their training objects' views as well.
        Head models and folds run on ``executor`` (default: this process). ``progress`` is called
        with the stages ``"label-free sources"`` (per view), ``"fitting heads"`` (per model) and
        ``"folds"`` (per held-out object).
        """
        n = len(items)
        if not (len(images) == len(features) == len(fits) == n) or (imagenet_probs is not None
                                                                    and len(imagenet_probs) != n):
            raise DatasetError(f"expected one image, feature row, ImageNet row and fit per item ({n}), got "
                               f"{len(images)}, {len(features)}, "
                               f"{'-' if imagenet_probs is None else len(imagenet_probs)}, {len(fits)}")
        if cues is not None and len(cues) != n:
            raise DatasetError(f"expected cloud cues per item ({n}), got {len(cues)}")
        mismatched = [i for i in range(n) if images[i].group != items[i].group]
        if mismatched:
            i = mismatched[0]
            raise DatasetError(f"expected images row for row with the items, got {images[i].group!r} for "
                               f"{items[i].group!r} at row {i}")
        run = _Run(self, items, executor or LocalExecutor(), progress)
        with _blas_threads(self.blas_threads):
            return run.execute(images, features, imagenet_probs, fits, cues, augmented)


class _Run:
    """One :meth:`LeaveOneObjectOut.evaluate` call."""

    def __init__(self, protocol: LeaveOneObjectOut, items: Sequence[EvaluationItem], executor: Executor,
                 progress: Progress | None) -> None:
        self.p = protocol
        self.schema = protocol.schema
        self.items = tuple(items)
        self.executor = executor
        self.progress = progress
        self.groups = [item.group for item in items]
        self.primary: dict[str, str] = {}
        for item in items:
            self.schema.check_labels("affordance", item.truth.affordances)
            if self.primary.setdefault(item.group, item.truth.affordances[0]) != item.truth.affordances[0]:
                raise DatasetError(f"expected one annotation per object, got two for {item.group!r}")
        self.candidates = protocol.grid.candidates(protocol.options)

    def _report(self, stage: str, done: int, total: int) -> None:
        if self.progress is not None:
            self.progress(stage, done, total)

    def _map(self, fn: Any, items: Sequence[Any], setup: Any, stage: str) -> list[Any]:
        results = self.executor.map(fn, items, setup=setup, progress=self.progress, stage=stage)
        failed = [r for r in results if not r.ok]
        if failed:
            raise AffordGraspError(f"expected every item of {stage!r} to succeed, got {len(failed)} failure(s); "
                                   f"first {failed[0].item!r}: {failed[0].error}")
        return [r.value for r in results]

    def execute(self, images: Sequence[LabelledImage], features: NDArray[np.floating],
                imagenet_probs: NDArray[np.floating] | None, fits: Sequence[SuperquadricFit | None],
                cues: Sequence[Any] | None,
                augmented: tuple[NDArray[np.floating], NDArray[np.integer]] | None) -> LOOEvaluation:
        start = time.perf_counter()
        plan = plan_heads(self.groups, blocks=self.p.blocks)
        label_free = self._label_free_sources(features, imagenet_probs, fits, cues)
        label_free_s = time.perf_counter() - start
        t = time.perf_counter()
        data = HeadData(self.schema, tuple(images), np.asarray(features), self.p.head_options, augmented)
        heads = {fit.excluded: value for fit, value in zip(plan.fits, self._map(fit_and_perceive, plan.fits, data,
                                                                                  "fitting heads"))}
        heads_s = time.perf_counter() - t
        every_view = [*(v for by in label_free.values() for v in by), *(v for by in heads.values() for v in by.values())]
        perceived = perceived_sources(every_view)
        has_environment = ENVIRONMENT in self.schema.attribute_names
        settings = (*conditions(), *ablation(perceived, with_room=has_environment))
        headline = next(s for s in settings if s.name == self.p.headline[0])
        shared = FoldData(self.schema, self.items, plan, heads, label_free, perceived, self.candidates, settings,
                          headline, headline.name, self.p.options, self.p.tuning_folds)
        t = time.perf_counter()
        outcomes = self._map(run_fold, plan.objects, shared, "folds")
        folds_wall_s = time.perf_counter() - t
        ranked: dict[tuple[str, str], dict[int, Ranked]] = {(s.name, r): {} for s in settings for r in REASONERS}
        observed: dict[int, Observation] = {}
        for outcome in outcomes:
            for key, by in outcome.ranked.items():
                ranked[key].update(by)
            observed.update(outcome.observations)
        folds = tuple(o.result for o in outcomes)
        metrics = {key: self.p.scorer.score([self._ranked_view(i, by[i]) for i in sorted(by)], self.schema.affordances)
                   for key, by in ranked.items()}
        accuracy = self._attribute_accuracy(plan, folds, heads, label_free, observed)
        thesis = self._thesis(ranked, metrics, observed, accuracy, len(plan.objects))
        timing = Timing(len(plan.fits), heads_s, label_free_s, sum(f.seconds for f in folds), folds_wall_s,
                        time.perf_counter() - start)
        logger.info("leave-one-object-out: %d objects, %d head models in %.1f s, folds %.1f s (wall %.1f s), "
                    "total %.1f s", len(plan.objects), len(plan.fits), heads_s, timing.folds_s, folds_wall_s,
                    timing.total_s)
        n_conditions = len(conditions())
        spoken = {(a, s) for view in every_view for a, by in view.items() for s in by}
        speaks = {s: tuple(a for a in self.schema.attribute_names if (a, s) in spoken) for s in sorted(perceived)}
        return LOOEvaluation(self.schema, settings[:n_conditions], settings[n_conditions:], tuple(sorted(perceived)),
                             (headline.name, self.p.headline[1]), metrics, folds, accuracy, self.p.grid, timing, thesis,
                             speaks)

    def _label_free_sources(self, features: NDArray[np.floating], imagenet_probs: NDArray[np.floating] | None,
                            fits: Sequence[SuperquadricFit | None],
                            cues: Sequence[Any] | None) -> dict[float, list[Sources]]:
        """Irregular residual -> every view's label-free posteriors. A posterior that a residual
        leaves unchanged is the same object under every residual (the folds' fusion cache keys
        on it)."""
        residuals = sorted({c.irregular_residual for c in self.candidates})
        n = len(self.items)
        out: dict[float, list[Sources]] = {}
        for r, residual in enumerate(residuals):
            options = next(c for c in self.candidates if c.irregular_residual == residual).perception(self.p.options)
            perceiver = AttributePerceiver(self.schema, options=options)
            views = []
            for i in range(n):
                found = _view_posteriors(perceiver, features[i], None if imagenet_probs is None else imagenet_probs[i],
                                         fits[i], cues=None if cues is None else cues[i])
                first = out[residuals[0]][i] if r else {}
                views.append({a: {s: _same(q, first.get(a, {}).get(s)) for s, q in by.items() if s != "fused"}
                              for a, by in found.items()})
                self._report("label-free sources", r * n + i + 1, len(residuals) * n)
            out[residual] = views
        return out

    # -- what is reported -----------------------------------------------------------------------------
    def _ranked_view(self, i: int, ranking: Ranked) -> RankedView:
        item = self.items[i]
        return RankedView(item.name, item.group, tuple(item.truth.affordances), tuple(a for a, _ in ranking))

    def _attribute_accuracy(self, plan: HeadPlan, folds: Sequence[FoldResult],
                            heads: Mapping[frozenset[str], Mapping[int, Sources]],
                            label_free: Mapping[float, Sequence[Sources]],
                            observed: Mapping[int, Observation]) -> dict[str, dict[str, float]]:
        """attribute -> source -> accuracy on the held-out views (``fused``: the headline's)."""
        chosen = {f.held_out: f.tuning.chosen for f in folds}
        hits: dict[str, dict[str, list[bool]]] = {}
        for i, item in enumerate(self.items):
            by_attribute: dict[str, dict[str, Any]] = {}
            for part in (heads[plan.test_key(item.group)][i], label_free[chosen[item.group].irregular_residual][i]):
                for attribute, by in part.items():
                    by_attribute.setdefault(attribute, {}).update(by)
            for attribute, fused in observed[i].posteriors.items():
                by_attribute.setdefault(attribute, {})["fused"] = fused
            for attribute, by in by_attribute.items():
                truth = _annotated(item, attribute)
                if truth is None:
                    continue
                for source, posterior in by.items():
                    hits.setdefault(attribute, {}).setdefault(source, []).append(posterior.best in truth)
        return {a: {s: float(np.mean(v)) for s, v in hits[a].items()} for a in self.schema.attribute_names if a in hits}

    def _thesis(self, ranked: Mapping[tuple[str, str], Mapping[int, Ranked]],
                metrics: Mapping[tuple[str, str], AffordanceMetrics], observed: Mapping[int, Observation],
                accuracy: Mapping[str, Mapping[str, float]], n_objects: int) -> KBEvaluation:
        """The three conditions in the split protocol's layout (view-level top-1 and top-3 in the
        acceptable set, as its tables say), with the headline setting's observations."""
        names = [s.name for s in conditions()]
        scores, confusion = [], {}
        for condition in names:
            for reasoner in REASONERS:
                by = ranked[(condition, reasoner)]
                hits = np.array([view_hits(self.items[i].truth.affordances, [a for a, _ in by[i]]) for i in sorted(by)])
                scores.append(AffordanceScore(condition, reasoner, float(hits[:, 1].mean()), float(hits[:, 2].mean()),
                                              len(by)))
                confusion[(condition, reasoner)] = metrics[(condition, reasoner)].confusion
        views = tuple(ViewResult(item.name, item.group, item.truth.to_dict(), observed[i],
                                 {(c, r): ranked[(c, r)][i] for c in names for r in REASONERS})
                      for i, item in enumerate(self.items))
        return KBEvaluation(self.schema, accuracy, tuple(scores), confusion, views, n_train_objects=n_objects - 1,
                            n_test_objects=n_objects, n_test_views=len(views))


def _same(posterior: AttributePosterior, earlier: AttributePosterior | None) -> AttributePosterior:
    """``earlier`` when it says the same as ``posterior``, else ``posterior``."""
    if earlier is not None and earlier.reason == posterior.reason \
            and np.array_equal(earlier.probabilities, posterior.probabilities):
        return earlier
    return posterior


def _annotated(item: EvaluationItem, attribute: str) -> frozenset[str] | None:
    """The entities an item's annotation gives ``attribute`` (both rooms for the environment),
    None when the annotation says nothing of it."""
    if attribute == ENVIRONMENT:
        return frozenset(item.truth.environments)
    value = getattr(item.truth, attribute, None)
    return frozenset({value}) if isinstance(value, str) else None
