"""Leave-one-object-out on a synthetic set: no fold ever learns from a view of its held-out object."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordgrasp.errors import DatasetError, InputError
from affordgrasp.evaluation import folds, head_folds, protocol, tuning
from affordgrasp.evaluation.head_folds import plan_heads
from affordgrasp.evaluation.loo_tables import format_interval
from affordgrasp.evaluation.metrics import METRICS, AffordanceScorer
from affordgrasp.evaluation.outputs import write_loo_outputs
from affordgrasp.evaluation.protocol import LeaveOneObjectOut
from affordgrasp.evaluation.tuning import TuningGrid
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import default_schema
from tests.evaluation.loo_fixtures import OBJECTS, VIEWS, synthetic_set

SCHEMA = default_schema()
NAMES = sorted(o[0] for o in OBJECTS)


def _protocol(**kwargs):
    return LeaveOneObjectOut(SCHEMA, blocks=4, scorer=AffordanceScorer(n_resamples=200), **kwargs)


class _Provenance:
    """Which objects' views stand behind every head model, posterior and knowledge base.

    A head model is behind its posteriors; posteriors are behind what is fused from them; a
    knowledge base has learnt from the objects of its training views and from everything behind
    their posteriors. Every application of a model to a view is checked against that; a fold
    begins with its tuning (folds run one after the other here), so every fit is also recorded
    with the fold it belongs to.
    """

    def __init__(self, data, monkeypatch):
        self.group_of_view = {item.name: item.group for item in data.items}
        self.row_of = {np.asarray(f, dtype=np.float64).tobytes(): i for i, f in enumerate(data.features)}
        self.groups = data.groups
        self.every = frozenset(data.groups)
        self.trained: dict[int, frozenset[str]] = {}  # id(model) -> objects of its training views
        self.behind: dict[int, frozenset[str]] = {}  # id(posterior) -> objects behind it
        self.kb_seen: dict[int, tuple[frozenset[str], frozenset[str]]] = {}  # id(kb) -> (its views', behind)
        self.head_fits: list[frozenset[str]] = []
        self.kb_fits: list[tuple[str, str, frozenset[str]]] = []  # (fold, tuning or final, everything seen)
        self.tunings: list[frozenset[str]] = []
        self.fold: str | None = None
        self.applications = 0
        self.keep: list[object] = []  # ids stay unique while their objects live
        self._patch(monkeypatch)

    def _kb(self, kind):
        record = self

        class RecordingKB(KnowledgeBase):
            def fit(self, labelled):
                views = frozenset(record.group_of_view[item.observation.name] for item in labelled)
                behind = frozenset().union(*(record.behind.get(id(p), frozenset())
                                             for item in labelled for p in item.observation.posteriors.values()))
                record.kb_seen[id(self)] = (views, behind)
                record.kb_fits.append((record.fold, kind, views | behind))
                record.keep.append(self)
                return super().fit(labelled)

            def _check(self, observation):
                group = record.group_of_view[observation.name]
                views, behind = record.kb_seen[id(self)]
                assert group not in views, "a knowledge base ranked a view of an object it learnt from"
                # The tuning's inner folds may learn from posteriors of heads that saw another inner
                # fold's object (its documented approximation); the final knowledge bases never.
                assert kind == "tuning" or group not in behind, "heads behind the knowledge base saw the object"
                for posterior in observation.posteriors.values():
                    assert group not in record.behind.get(id(posterior), frozenset())
                record.applications += 1

            def predict(self, observation, **kwargs):
                self._check(observation)
                return super().predict(observation, **kwargs)

            def bayes_log_odds(self, observation):
                self._check(observation)
                return super().bayes_log_odds(observation)

        return RecordingKB

    def _patch(self, monkeypatch):
        real_train, real_view, real_fuse, real_tune = (head_folds.train_attribute_model, head_folds._view_posteriors,
                                                       folds.fuse, folds.tune)
        record = self

        def train(schema, images, features, **kwargs):
            model = real_train(schema, images, features, **kwargs)
            record.trained[id(model)] = frozenset(image.group for image in images)
            record.head_fits.append(record.trained[id(model)])
            record.keep.append(model)
            return model

        def view_posteriors(perceiver, features, probs, fit, **kwargs):
            out = real_view(perceiver, features, probs, fit, **kwargs)
            behind = record.trained[id(perceiver.model)] if perceiver.model is not None else frozenset()
            group = record.groups[record.row_of[np.asarray(features, dtype=np.float64).tobytes()]]
            assert group not in behind, "a head model was applied to a view of an object it was trained on"
            for by in out.values():
                for posterior in by.values():
                    record.behind[id(posterior)] = behind
                    record.keep.append(posterior)
            return out

        def fuse(posteriors, **kwargs):
            out = real_fuse(posteriors, **kwargs)
            record.behind[id(out)] = frozenset().union(*(record.behind.get(id(p), frozenset()) for p in posteriors))
            record.keep.append(out)
            return out

        def tune(schema, candidates, labelled, groups, primary, **kwargs):
            (record.fold,) = record.every - frozenset(groups)  # the one object the fold leaves out
            record.tunings.append(frozenset(groups))
            return real_tune(schema, candidates, labelled, groups, primary, **kwargs)

        monkeypatch.setattr(head_folds, "train_attribute_model", train)
        monkeypatch.setattr(head_folds, "_view_posteriors", view_posteriors)
        monkeypatch.setattr(protocol, "_view_posteriors", view_posteriors)
        monkeypatch.setattr(folds, "fuse", fuse)
        monkeypatch.setattr(folds, "tune", tune)
        monkeypatch.setattr(folds, "KnowledgeBase", self._kb("final"))
        monkeypatch.setattr(tuning, "KnowledgeBase", self._kb("tuning"))


def test_no_fold_sees_a_view_of_its_held_out_object(monkeypatch):
    data = synthetic_set()
    record = _Provenance(data, monkeypatch)
    result = _protocol().evaluate(*data.arguments())

    assert [f.held_out for f in result.folds] == NAMES
    every = frozenset(NAMES)
    # Heads: one model per held-out object on all the others, one per pair of the 4 blocks.
    assert len(record.head_fits) == len(NAMES) + 6 == result.timing.head_fits
    assert {every - {name} for name in NAMES} <= set(record.head_fits)
    for fold in result.folds:
        # Every model the fold used was trained without the held-out object ...
        assert all(fold.held_out in excluded for excluded in fold.head_models)
        assert all(every - excluded in record.head_fits for excluded in fold.head_models)
        assert fold.train_objects == len(NAMES) - 1 and fold.test_views == VIEWS
        assert fold.held_out not in fold.tuning.groups
    # ... and the tuning of fold k (folds run in order here) saw only its training objects.
    assert record.tunings == [every - {name} for name in NAMES]
    # Knowledge bases, the tuning's and the final ones: no view of the fold's held-out object,
    # nor any head that saw one, is behind any of them.
    n_settings = len(result.conditions) + len(result.ablation)
    n_tuning = len(TuningGrid().candidates()) * 3
    assert len(record.kb_fits) == len(NAMES) * (n_settings + n_tuning)
    for name in NAMES:
        fits = [(kind, seen) for fold, kind, seen in record.kb_fits if fold == name]
        assert sorted({kind for kind, _ in fits}) == ["final", "tuning"] and len(fits) == n_settings + n_tuning
        assert all(name not in seen for _, seen in fits)
    assert record.applications > 0
    # Every held-out view was ranked, under every setting and reasoner.
    assert all(s.n_views == len(NAMES) * VIEWS for s in result.metrics.values())


def test_a_fold_does_not_change_when_its_object_is_relabelled():
    # Whatever the held-out object is annotated with, its fold learns and tunes the same: only
    # the scores against its annotation (and the room the robot is told) may change.
    data = synthetic_set()
    other = data.relabelled("apple", ("box", "cardboard", "personal", ("office", "bedroom"), ("to_wear", "to_brush")))
    first, second = _protocol().evaluate(*data.arguments()), _protocol().evaluate(*other.arguments())
    fold = {f.held_out: f for f in first.folds}["apple"]
    again = {f.held_out: f for f in second.folds}["apple"]
    assert fold.tuning.scores == again.tuning.scores and fold.tuning.chosen == again.tuning.chosen
    rows = [i for i, g in enumerate(data.groups) if g == "apple"]
    for setting in (*first.conditions, *first.ablation):
        if "room" in setting.name:
            continue
        for reasoner in ("bayes", "tree"):
            ranked = [first.thesis.views[i].ranked.get((setting.name, reasoner)) for i in rows]
            if ranked[0] is None:  # the thesis layout keeps the conditions only
                continue
            assert ranked == [second.thesis.views[i].ranked[(setting.name, reasoner)] for i in rows]
    assert first.scores().objects != second.scores().objects  # the annotation did change
    # The other folds learnt from apple's views, so they may change; apple's does not.
    assert fold.head_models == again.head_models


def test_loo_result_carries_the_metrics_the_tables_and_the_json(tmp_path):
    result = _protocol().evaluate(*synthetic_set().arguments())
    headline = result.scores()
    assert (result.headline, result.n_objects, result.n_views) == (("head", "bayes"), 7, 21)
    for name in METRICS:
        interval = headline.metric(name)
        assert 0.0 <= interval.low <= interval.value <= interval.high <= 1.0
    assert {"head", "imagenet", "superquadric"} <= set(result.perceived)
    assert result.source_attributes["superquadric"] == ("shape",)
    assert result.source_attributes["head"] == ("shape", "texture", "category", "environment")
    names = {s.name for s in result.ablation}
    assert {"only:head", "without:head", "only:superquadric", "without:imagenet", "all+room", "only:room",
            "prior"} <= names
    # The prior alone ignores the views: all the views of an object get the same answer.
    assert all(o.top1 in (0.0, 1.0) and o.top3 in (0.0, 1.0) for o in result.scores("prior", "bayes").objects)
    summary = result.to_dict()
    assert summary["protocol"] == "loo" and len(summary["per_object"]) == 7 and len(summary["folds"]) == 7
    assert summary["headline"]["balanced_top1"] == headline.balanced_top1.to_dict()
    assert set(summary["attribute_accuracy"]["shape"]) >= {"head", "superquadric", "fused"}
    tuned = summary["folds"][0]["tuned"]
    assert len(tuned["scores"]) == 24 and {"label_free_weight", "irregular_residual", "class_prior"} <= set(tuned)
    assert result.thesis.n_test_views == 21 and result.timing.total_s > 0.0

    written = write_loo_outputs(result, tmp_path / "out")
    for name in ("loo_headline", "loo_per_object", "loo_ablation", "loo_confusion", "loo_folds",
                 "table_4_2_attributes", "figure_4_8_affordances"):
        assert written[f"{name}.md"].is_file() and written[f"{name}.csv"].is_file()
    assert json.loads(written["evaluation.json"].read_text()) == json.loads(json.dumps(summary))
    per_object = (tmp_path / "out" / "loo_per_object.csv").read_text().splitlines()
    assert per_object[0].startswith("object,annotated") and len(per_object) == 8
    headline_md = (tmp_path / "out" / "loo_headline.md").read_text()
    assert "(headline)" in headline_md and format_interval(headline.balanced_top1) in headline_md
    ablation_rows = (tmp_path / "out" / "loo_ablation.csv").read_text().splitlines()
    assert "(reference)" in ablation_rows[1] and ablation_rows[1].endswith(",+0.0")


def test_plan_gives_every_pair_of_objects_a_model_without_both():
    groups = [name for name in NAMES for _ in range(2)]
    plan = plan_heads(groups, blocks=3)
    assert len(plan.fits) == len(NAMES) + 3
    assert sorted(n for block in plan.blocks for n in block) == NAMES
    for held_out in NAMES:
        assert plan.test_key(held_out) == {held_out}
        for other in NAMES:
            if other != held_out:
                key = plan.oof_key(held_out, other)
                assert {held_out, other} <= key and key in {f.excluded for f in plan.fits}
    views = {f.excluded: f.views for f in plan.fits}
    assert views[frozenset({"cup"})] == tuple(i for i, g in enumerate(groups) if g == "cup")
    with pytest.raises(DatasetError, match="at least 3 objects"):
        plan_heads(["a", "a", "b"])


def test_protocol_validates_its_settings_and_inputs():
    data = synthetic_set()
    with pytest.raises(InputError, match="blocks"):
        LeaveOneObjectOut(SCHEMA, blocks=2)
    with pytest.raises(InputError, match="headline"):
        LeaveOneObjectOut(SCHEMA, headline=("kitchen", "bayes"))
    with pytest.raises(InputError, match="label_free_weight"):
        TuningGrid(label_free_weight=(1.0, -1.0))
    with pytest.raises(DatasetError, match="one image, feature row"):
        _protocol().evaluate(data.items, data.images[:-1], data.features, data.probs, data.fits)


def test_augmented_copies_of_a_held_out_view_never_reach_its_fold(monkeypatch):
    data = synthetic_set()
    rng = np.random.default_rng(3)
    sources = np.repeat(np.arange(len(data.items)), 2)
    copies = data.features[sources] + rng.normal(0.0, 0.05, size=(len(sources), data.features.shape[1]))
    record = _Provenance(data, monkeypatch)
    sizes = []
    real_train = head_folds.train_attribute_model

    def counting(schema, images, features, **kwargs):
        sizes.append((len(images), frozenset(i.group for i in images)))
        return real_train(schema, images, features, **kwargs)

    monkeypatch.setattr(head_folds, "train_attribute_model", counting)
    result = _protocol().evaluate(*data.arguments(), augmented=(copies, sources))
    assert [f.held_out for f in result.folds] == NAMES
    # Each model trains on its objects' views and their two copies each, and no other copy.
    for n, groups in sizes:
        assert n == 3 * sum(VIEWS for name in NAMES if name in groups)
    # The provenance checks (heads, posteriors, knowledge bases) all ran and held.
    assert record.applications > 0


def test_augmented_copies_must_name_a_view():
    data = synthetic_set()
    bad = (data.features[:2], np.array([0, len(data.items)]))
    with pytest.raises(DatasetError, match="augmented features"):
        _protocol().evaluate(*data.arguments(), augmented=bad)
