"""Saying "unsure": the margin, the entropy, the flag, and the missing and conflicting evidence."""

from __future__ import annotations

import math

import pytest

from affordgrasp.errors import InputError
from affordgrasp.knowledge.evidence import LabelledObservation, observation_from_labels
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.prediction import UncertaintyOptions
from affordgrasp.knowledge.schema import Attribute, Schema
from affordgrasp.knowledge.store import load_kb, save_kb

TOY = Schema("toy", (Attribute("shape", "hasShape", ("box", "round")),
                     Attribute("category", "hasCategory", ("food", "toy"))),
             "hasAffordance", ("to_eat", "to_hand_over"))


def _toy(shape: str, category: str, *affordances: str) -> LabelledObservation:
    return LabelledObservation(observation_from_labels(TOY, {"shape": shape, "category": category}),
                               {z: 1.0 for z in affordances})


def _observe(**labels: str):
    return observation_from_labels(TOY, labels, name="thing")


# Round food is eaten as often as it is handed over: nothing tells the two apart.
BALANCED = [_toy("round", "food", "to_eat"), _toy("round", "food", "to_hand_over")] * 3
# Round food is eaten, box toys are handed over.
DECISIVE = [_toy("round", "food", "to_eat")] * 6 + [_toy("box", "toy", "to_hand_over")] * 6


@pytest.mark.parametrize("reasoner", ["bayes", "tree"])
def test_balanced_evidence_is_unsure_with_its_margin(reasoner):
    prediction = KnowledgeBase(TOY).fit(BALANCED).predict(_observe(shape="round", category="food"), reasoner=reasoner)
    (_, p1), (_, p2) = prediction.affordances
    assert prediction.margin == pytest.approx(p1 - p2) and prediction.margin < 0.1
    assert prediction.unsure
    assert prediction.entropy == pytest.approx(1.0)  # two equal probabilities
    assert prediction.summary.startswith("unsure: ")
    payload = prediction.to_dict()
    assert payload["unsure"] is True and payload["margin"] == pytest.approx(prediction.margin, abs=1e-6)


@pytest.mark.parametrize("reasoner", ["bayes", "tree"])
def test_decisive_evidence_is_sure(reasoner):
    prediction = KnowledgeBase(TOY).fit(DECISIVE).predict(_observe(shape="round", category="food"), reasoner=reasoner)
    assert prediction.best == "to_eat"
    assert prediction.margin > 0.5 and not prediction.unsure
    assert 0.0 <= prediction.entropy < 0.7
    assert prediction.conflicts == ()  # both attributes say to_eat
    assert prediction.summary.startswith("to_eat ") and "ahead of to_hand_over" in prediction.summary


def test_entropy_is_normalised_over_the_affordances():
    prediction = KnowledgeBase(TOY).fit(DECISIVE).predict(_observe(shape="round", category="food"))
    p = [p for _, p in prediction.affordances]
    q = [v / sum(p) for v in p]
    assert prediction.entropy == pytest.approx(-sum(v * math.log(v) for v in q) / math.log(2))


def test_the_threshold_is_an_option_of_the_knowledge_base_and_survives_saving(tmp_path):
    observation = _observe(shape="round", category="food")
    never = KnowledgeBase(TOY, uncertainty=UncertaintyOptions(margin=0.0)).fit(BALANCED)
    assert not never.predict(observation).unsure
    always = KnowledgeBase(TOY, uncertainty=UncertaintyOptions(margin=1.0, vote_bayes_factor=5.0)).fit(DECISIVE)
    assert always.predict(observation).unsure and always.predict(observation).unsure_margin == 1.0
    loaded = load_kb(save_kb(always, tmp_path / "kb.ttl"))
    assert loaded.uncertainty == UncertaintyOptions(margin=1.0, vote_bayes_factor=5.0)
    assert loaded.predict(observation).to_dict() == always.predict(observation).to_dict()


@pytest.mark.parametrize("margin", [-0.1, 1.5, float("nan"), True, "0.1"])
def test_the_threshold_is_checked(margin):
    with pytest.raises(InputError, match="expected margin as a number in \\[0, 1\\]"):
        UncertaintyOptions(margin=margin)


def test_missing_evidence_is_named():
    prediction = KnowledgeBase(TOY).fit(DECISIVE).predict(_observe(shape="round"))
    assert prediction.missing == ("category",)
    explanation = prediction.to_dict()["explanation"]
    assert explanation["missing_evidence"] == ["category"]
    assert "missing evidence: category" in explanation["summary"]


def test_conflicting_evidence_is_named():
    # Round things are eaten, toys are handed over: a round toy pits shape against category.
    prediction = KnowledgeBase(TOY).fit(DECISIVE).predict(_observe(shape="round", category="toy"))
    votes = {v.attribute: (v.entity, v.affordance) for v in prediction.conflicts}
    assert votes == {"shape": ("round", "to_eat"), "category": ("toy", "to_hand_over")}
    explanation = prediction.to_dict()["explanation"]
    assert {v["attribute"] for v in explanation["conflicting_evidence"]} == {"shape", "category"}
    # P(round | to_eat) / P(round | not to_eat) = (7 / 8) / (1 / 8), Laplace-smoothed counts
    assert [v["bayes_factor"] for v in explanation["conflicting_evidence"]] == [pytest.approx(7.0)] * 2
    assert ("conflicting evidence: shape (round) says to_eat, category (toy) says to_hand_over"
            in explanation["summary"])


def test_evidence_weaker_than_the_vote_bayes_factor_points_nowhere():
    observation = _observe(shape="round", category="toy")
    assert len(KnowledgeBase(TOY, uncertainty=UncertaintyOptions(vote_bayes_factor=6.9)).fit(DECISIVE)
               .votes(observation)) == 2
    strict = KnowledgeBase(TOY, uncertainty=UncertaintyOptions(vote_bayes_factor=7.1)).fit(DECISIVE)
    assert strict.votes(observation) == () and strict.predict(observation).conflicts == ()


@pytest.mark.parametrize("factor", [0.5, float("inf"), False])
def test_the_vote_bayes_factor_is_checked(factor):
    with pytest.raises(InputError, match="expected vote_bayes_factor as a finite number >= 1"):
        UncertaintyOptions(vote_bayes_factor=factor)


def test_an_attribute_never_learnt_casts_no_vote():
    only_shape = [LabelledObservation(observation_from_labels(TOY, {"shape": s}), {z: 1.0})
                  for s, z in [("round", "to_eat"), ("box", "to_hand_over")] * 3]
    kb = KnowledgeBase(TOY).fit(only_shape)
    votes = kb.votes(_observe(shape="round", category="toy"))
    assert [(v.attribute, v.affordance) for v in votes] == [("shape", "to_eat")]
    assert kb.predict(_observe(shape="round", category="toy")).conflicts == ()


def test_a_schema_of_one_affordance_has_no_second_best():
    one = Schema("one", (Attribute("shape", "hasShape", ("box", "round")),), "hasAffordance", ("to_eat",))
    data = [LabelledObservation(observation_from_labels(one, {"shape": "round"}), {"to_eat": 1.0}),
            LabelledObservation(observation_from_labels(one, {"shape": "box"}), {})] * 2
    prediction = KnowledgeBase(one).fit(data).predict(observation_from_labels(one, {"shape": "round"}))
    assert prediction.margin == pytest.approx(prediction.affordances[0][1])
    assert prediction.entropy == 0.0
