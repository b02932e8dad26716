"""Evidence settings (which sources the knowledge base is shown) and the per-fold tuning."""

from __future__ import annotations

import math

import numpy as np
import pytest

from affordgrasp.errors import InputError
from affordgrasp.evaluation.evidence_settings import ablation, conditions, observe, perceived_sources, room_posterior
from affordgrasp.evaluation.tuning import Candidate, TuningGrid, bayes_ranking, cross_validated_balanced_top1, tune
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.perception.fusion import FusionOptions
from affordgrasp.perception.perceiver import PerceptionOptions

SCHEMA = default_schema()


def _posterior(attribute: str, best: str, source: str, p: float = 0.7) -> AttributePosterior:
    entities = SCHEMA.attribute(attribute).entities
    probabilities = np.full(len(entities), (1.0 - p) / (len(entities) - 1))
    probabilities[entities.index(best)] = p
    return AttributePosterior(attribute, entities, probabilities, source)


SOURCES = {
    "shape": {"head": _posterior("shape", "cylinder", "head"), "superquadric": _posterior("shape", "box", "superquadric")},
    "texture": {"head": _posterior("texture", "glass", "head")},
    "category": {"head": _posterior("category", "container", "head"),
                 "imagenet": _posterior("category", "food", "imagenet")},
    "environment": {"head": _posterior("environment", "office", "head")},
}
PERCEIVED = perceived_sources([SOURCES])
ROOM = room_posterior(SCHEMA, "kitchen")


def _observe(setting_name: str):
    settings = {s.name: s for s in (*conditions(), *ablation(PERCEIVED))}
    return observe(SCHEMA, SOURCES, settings[setting_name], perceived=PERCEIVED, fusion=FusionOptions(), room=ROOM,
                   name="view")


def test_conditions_choose_the_environment_and_fuse_the_rest():
    assert PERCEIVED == {"head", "superquadric", "imagenet"}
    none, head, room = (_observe(n) for n in ("none", "head", "room"))
    assert "environment" not in none.posteriors and set(head.posteriors) == set(SCHEMA.attribute_names)
    assert head.posteriors["environment"].best == "office" and room.posteriors["environment"].best == "kitchen"
    assert head.posteriors["shape"].source == "fused" and head.posteriors["texture"].source == "head"
    assert head.posteriors["shape"].probabilities.tolist() == none.posteriors["shape"].probabilities.tolist()


def test_the_ablation_keeps_only_the_sources_it_names():
    names = [s.name for s in ablation(PERCEIVED)]
    assert names == ["only:head", "only:imagenet", "only:superquadric", "without:head", "without:imagenet",
                     "without:superquadric", "all+room", "only:room", "prior"]
    assert "all+room" not in [s.name for s in ablation(PERCEIVED, with_room=False)]
    only = _observe("only:superquadric")
    assert set(only.posteriors) == {"shape"} and only.posteriors["shape"].best == "box"
    without = _observe("without:head")
    assert set(without.posteriors) == {"shape", "category"}
    assert _observe("only:room").posteriors["environment"].best == "kitchen"
    fused = _observe("all+room").posteriors["environment"]
    assert fused.source == "fused" and fused.best == "kitchen"  # the room (w = 2) outweighs the head
    assert _observe("prior").posteriors == {}
    with pytest.raises(InputError, match="room named"):
        observe(SCHEMA, SOURCES, conditions()[2], perceived=PERCEIVED, fusion=FusionOptions(), name="view")


def test_a_candidate_scales_the_label_free_weights_and_sets_the_residual():
    candidate = Candidate(label_free_weight=2.0, irregular_residual=0.1)
    fusion = candidate.fusion(FusionOptions(), ["head", "superquadric", "imagenet", "cavity", "room"])
    defaults = FusionOptions().weights
    assert fusion.weights["head"] == defaults["head"] and fusion.weights["room"] == defaults["room"]
    assert fusion.weights["superquadric"] == 2.0 * defaults["superquadric"]
    assert fusion.weights["imagenet"] == 2.0 * defaults["imagenet"]
    assert fusion.weights["cavity"] == 2.0  # a source without a default weight has 1
    options = candidate.perception(PerceptionOptions())
    assert options.shape_rules.irregular_residual == 0.1 and options.fusion == PerceptionOptions().fusion


def test_the_grid_prefers_the_defaults_on_ties():
    candidates = TuningGrid().candidates(PerceptionOptions())
    assert len(candidates) == 24 and len(set(candidates)) == 24
    default = PerceptionOptions().shape_rules.irregular_residual
    closest = min(TuningGrid().irregular_residual, key=lambda r: abs(math.log(r / default)))
    assert candidates[0] == Candidate(1.0, closest) == Candidate(1.0, closest, "balanced")
    # Every balanced candidate comes before every training-prior one.
    assert [c.class_prior for c in candidates] == ["balanced"] * 12 + ["training"] * 12
    assert candidates[12] == Candidate(1.0, closest, "training") and candidates[12].perceptual == candidates[0]
    assert len(TuningGrid(class_prior=("training",)).candidates()) == 12
    with pytest.raises(InputError, match="irregular_residual"):
        TuningGrid(irregular_residual=())
    with pytest.raises(InputError, match="class_prior"):
        TuningGrid(class_prior=("uniform",))
    with pytest.raises(InputError, match="class_prior"):
        Candidate(1.0, 0.12, "frequent")


def _labelled(shape: str, affordance: str, name: str) -> LabelledObservation:
    from affordgrasp.knowledge.evidence import Observation

    return LabelledObservation(Observation({"shape": _posterior("shape", shape, "head", 0.9)}, name), {affordance: 1.0})


def test_tuning_scores_candidates_by_inner_balanced_top1_and_picks_the_best():
    # Candidate 0 shows shapes that say nothing of the affordance, candidate 1 shapes that do.
    objects = [("cup", "to_contain"), ("mug", "to_contain"), ("jar", "to_contain"), ("ball", "to_hand_over"),
               ("toy", "to_hand_over"), ("block", "to_hand_over")]
    shape = {"to_contain": "cylinder", "to_hand_over": "round"}
    groups = [g for g, _ in objects for _ in range(2)]
    primary = [a for _, a in objects for _ in range(2)]
    useless = [_labelled("box", a, f"{g}_{k}") for g, a in objects for k in range(2)]
    useful = [_labelled(shape[a], a, f"{g}_{k}") for g, a in objects for k in range(2)]
    candidates = (Candidate(1.0, 0.12), Candidate(2.0, 0.12))
    result = tune(SCHEMA, candidates, [useless, useful], groups, primary, folds=3)
    assert result.chosen == candidates[1] and result.scores[1] == 1.0 and result.scores[0] <= 0.5
    assert result.groups == frozenset(groups)
    tie = tune(SCHEMA, candidates, [useful, useful], groups, primary, folds=3)
    assert tie.chosen == candidates[0]  # ties go to the preferred (first) candidate
    assert math.isnan(cross_validated_balanced_top1(SCHEMA, useful[:2], groups[:2], primary[:2]))
    with pytest.raises(InputError, match="one set of views per candidate"):
        tune(SCHEMA, candidates, [useful], groups, primary)


def test_tuning_chooses_the_class_prior_on_the_inner_folds():
    # One container among hand-over objects, the shape a weak cue: the inner folds score the
    # training prior higher here, and the fold keeps it; where both score alike, the balanced
    # prior (the preferred candidate) stays.
    objects = [("cup", "to_contain", "cylinder"), ("ball", "to_hand_over", "round"), ("toy", "to_hand_over", "round"),
               ("block", "to_hand_over", "round"), ("brick", "to_hand_over", "cylinder"),
               ("duck", "to_hand_over", "cylinder")]
    groups = [g for g, _, _ in objects for _ in range(2)]
    primary = [a for _, a, _ in objects for _ in range(2)]
    views = [_labelled(shape, a, f"{g}_{k}") for g, a, shape in objects for k in range(2)]
    balanced = cross_validated_balanced_top1(SCHEMA, views, groups, primary, class_prior="balanced")
    training = cross_validated_balanced_top1(SCHEMA, views, groups, primary, class_prior="training")
    assert training > balanced
    candidates = (Candidate(1.0, 0.12, "balanced"), Candidate(1.0, 0.12, "training"))
    result = tune(SCHEMA, candidates, [views, views], groups, primary, folds=3)
    assert result.scores == (balanced, training) and result.chosen == candidates[1]
    assert result.to_dict()["class_prior"] == "training"
    same = [_labelled("box", a, f"{g}_{k}") for g, a, _ in objects for k in range(2)]
    tie = tune(SCHEMA, candidates, [same, same], groups, primary, folds=3)
    assert tie.scores[0] == tie.scores[1] and tie.chosen == candidates[0]

def test_bayes_ranking_is_the_order_predict_gives():
    labelled = [_labelled(s, a, f"v{k}") for k, (s, a) in enumerate(
        [("cylinder", "to_contain"), ("round", "to_eat"), ("round", "to_hand_over"), ("long", "to_brush")] * 2)]
    kb = KnowledgeBase(SCHEMA).fit(labelled)
    for item in labelled:
        assert bayes_ranking(kb, item.observation) == tuple(a for a, _ in kb.predict(item.observation).affordances)
