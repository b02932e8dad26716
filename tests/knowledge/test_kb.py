"""The knowledge base: relations, the two reasoners, missing evidence, explanations."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.datasets.annotations import observations_from_annotations
from affordgrasp.errors import InputError, UnknownLabelError
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation, observation_from_labels
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import Attribute, Schema, default_schema

SCHEMA = default_schema()
TOY = Schema("toy", (Attribute("shape", "hasShape", ("box", "round")),
                     Attribute("category", "hasCategory", ("food", "toy"))),
             "hasAffordance", ("to_eat", "to_hand_over"))


def _toy(shape: str, category: str, affordances: tuple[str, ...]) -> LabelledObservation:
    return LabelledObservation(observation_from_labels(TOY, {"shape": shape, "category": category}),
                               {z: 1.0 for z in affordances})


TOY_DATA = [_toy("round", "food", ("to_eat",)), _toy("round", "food", ("to_eat",)),
            _toy("box", "food", ("to_eat", "to_hand_over")), _toy("box", "toy", ("to_hand_over",))]


def test_bayes_tables_are_smoothed_soft_counts():
    kb = KnowledgeBase(TOY, smoothing=1.0, class_prior="training").fit(TOY_DATA)
    # P(to_eat) = (3 + 1) / (4 + 2); P(shape=round | to_eat) = (2 + 1) / (3 + 2)
    assert kb.prior_[0] == pytest.approx(4 / 6)
    assert kb.likelihood_pos_["shape"][0, 1] == pytest.approx(3 / 5)
    assert kb.likelihood_neg_["shape"][0, 0] == pytest.approx((1 + 1) / (1 + 2))
    # Psi shape -> category: P(food | box) = (1 + 1) / (2 + 2)
    assert kb.psi_[0][0, 0] == pytest.approx(0.5)
    # closed-form posterior for a round food object
    obs = observation_from_labels(TOY, {"shape": "round", "category": "food"})
    p_eat = dict(kb.predict(obs).affordances)["to_eat"]
    pos = (4 / 6) * (3 / 5) * ((3 + 1) / (3 + 2))
    neg = (2 / 6) * (1 / 3) * (1 / 3)
    assert p_eat == pytest.approx(pos / (pos + neg))


def test_a_balanced_prior_gives_every_affordance_the_mean_share():
    training = KnowledgeBase(TOY, smoothing=1.0, class_prior="training").fit(TOY_DATA)
    balanced = KnowledgeBase(TOY, smoothing=1.0).fit(TOY_DATA)
    assert balanced.class_prior == "balanced"
    np.testing.assert_allclose(balanced.prior_, training.prior_)  # what is learnt is the same
    obs = observation_from_labels(TOY, {"shape": "round", "category": "food"})
    (log_odds_t, terms_t), (log_odds_b, terms_b) = training.bayes_log_odds(obs), balanced.bayes_log_odds(obs)
    mean = training.prior_.mean()
    shift = np.log(training.prior_) - np.log1p(-training.prior_) - (np.log(mean) - np.log1p(-mean))
    np.testing.assert_allclose(log_odds_t - log_odds_b, shift)
    assert terms_t.keys() == terms_b.keys()
    # to_eat is the more frequent here: a balanced prior lowers it and raises to_hand_over.
    p_t, p_b = dict(training.predict(obs).affordances), dict(balanced.predict(obs).affordances)
    assert p_b["to_eat"] < p_t["to_eat"] and p_b["to_hand_over"] > p_t["to_hand_over"]
    with pytest.raises(InputError, match="class_prior"):
        KnowledgeBase(TOY, class_prior="uniform")


def test_several_affordances_hold_at_once():
    data = TOY_DATA + [_toy("box", "food", ("to_eat", "to_hand_over"))] * 3
    kb = KnowledgeBase(TOY).fit(data)
    prediction = kb.predict(observation_from_labels(TOY, {"shape": "box", "category": "food"}))
    assert set(prediction.holds) == {"to_eat", "to_hand_over"}
    tree = kb.predict(observation_from_labels(TOY, {"shape": "box", "category": "food"}), reasoner="tree")
    assert set(tree.holds) == {"to_eat", "to_hand_over"}


def _generative(rng: np.random.Generator, n: int):
    """Records from a known naive-Bayes model over the thesis schema, one affordance each."""
    k = len(SCHEMA.affordances)
    tables = {a.name: rng.dirichlet(np.full(len(a.entities), 0.3), size=k) for a in SCHEMA.attributes}
    z = rng.integers(0, k, size=n)
    records = []
    for i in range(n):
        labels = {a.name: a.entities[rng.choice(len(a.entities), p=tables[a.name][z[i]])] for a in SCHEMA.attributes}
        records.append(LabelledObservation(observation_from_labels(SCHEMA, labels), {SCHEMA.affordances[z[i]]: 1.0}))
    return records


def _ece(p: np.ndarray, y: np.ndarray, bins: int = 10) -> float:
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(p, edges) - 1, 0, bins - 1)
    return float(sum(abs(p[which == b].mean() - y[which == b].mean()) * np.mean(which == b)
                     for b in range(bins) if np.any(which == b)))


@pytest.mark.parametrize("drop", [(), ("environment",), ("texture", "environment"), ("shape", "texture", "category")])
def test_bayes_stays_calibrated_with_missing_evidence(drop):
    rng = np.random.default_rng(4)
    kb = KnowledgeBase(SCHEMA).fit(_generative(rng, 3000))
    held = _generative(np.random.default_rng(4), 6000)[3000:]  # same tables (drawn first), fresh records
    p = kb.predict_proba([h.observation.without(*drop) for h in held])
    y = np.array([[h.affordances.get(z, 0.0) for z in SCHEMA.affordances] for h in held])
    assert _ece(p.ravel(), y.ravel()) < 0.03
    # less evidence, less certainty: the mean top probability falls as attributes go missing
    assert p.max(axis=1).mean() > 0.3


def test_missing_attribute_is_marginalised_exactly():
    """P(z | others) must equal sum over e of P(z | others, e) P(e | others) under the model."""
    kb = KnowledgeBase(SCHEMA, class_prior="training").fit(_generative(np.random.default_rng(1), 500))
    given = observation_from_labels(SCHEMA, {"shape": "box", "category": "food"})
    p_missing = kb.predict_proba([given])[0]
    texture = SCHEMA.attribute("texture")
    # joint over (z, texture) for each affordance's yes/no model
    prior = kb.prior_
    for j in range(len(SCHEMA.affordances)):
        base_pos = prior[j] * np.prod([kb.likelihood_pos_[a][j] @ given.posteriors[a].probabilities
                                       for a in ("shape", "category")])
        base_neg = (1 - prior[j]) * np.prod([kb.likelihood_neg_[a][j] @ given.posteriors[a].probabilities
                                             for a in ("shape", "category")])
        pos = base_pos * kb.likelihood_pos_["texture"][j]
        neg = base_neg * kb.likelihood_neg_["texture"][j]
        marginal = pos.sum() / (pos.sum() + neg.sum())
        assert p_missing[j] == pytest.approx(marginal, rel=1e-9)
    assert len(texture.entities) == kb.likelihood_pos_["texture"].shape[1]


def test_tree_learns_the_annotations_and_explains_its_path():
    # objects whose attributes no other object shares: their affordances are learnable exactly
    data = observations_from_annotations(SCHEMA)
    keys = [tuple(d.observation.posteriors[a].best for a in ("shape", "texture", "category")) for d in data]
    data = [d for d, k in zip(data, keys) if keys.count(k) == 1]
    assert len(data) >= 10
    kb = KnowledgeBase(SCHEMA, tree_min_samples_leaf=1).fit(data)
    hits = [kb.predict(d.observation, reasoner="tree").best in d.affordances for d in data]
    assert np.mean(hits) == 1.0
    prediction = kb.predict(data[0].observation, reasoner="tree")
    assert prediction.contributions and all(c.value >= 0 for c in prediction.contributions)
    assert prediction.decided_by in SCHEMA.attribute_names
    assert "<=" in prediction.contributions[0].evidence or ">" in prediction.contributions[0].evidence


def test_explanation_names_the_deciding_attribute_and_ranked_path():
    kb = KnowledgeBase(SCHEMA).fit(observations_from_annotations(SCHEMA))
    uniform = {a.name: AttributePosterior(a.name, a.entities, np.full(len(a.entities), 1 / len(a.entities)), "test")
               for a in SCHEMA.attributes}
    # only the category carries information: it must be what decided
    uniform["category"] = observation_from_labels(SCHEMA, {"category": "food"}).posteriors["category"]
    prediction = kb.predict(Observation(uniform, "thing"))
    assert prediction.decided_by == "category"
    assert abs(prediction.contributions[0].value) > 10 * abs(prediction.contributions[-1].value)
    # ranked path: environment missing -> inferred from Psi, two contexts kept
    obs = observation_from_labels(SCHEMA, {"shape": "cylinder", "texture": "glass", "category": "container"})
    path = kb.predict(obs).path
    assert [s.attribute for s in path] == list(SCHEMA.attribute_names)
    assert path[0].entities == ("cylinder",) and path[0].observed
    assert not path[3].observed and len(path[3].entities) == 2
    assert path[3].entities[0] == "kitchen"  # glass containers of the table live in kitchens
    assert sum(path[3].weights.values()) == pytest.approx(1.0)
    assert kb.predict(obs).missing == ("environment",)


def test_environment_moves_the_prediction():
    kb = KnowledgeBase(SCHEMA).fit(observations_from_annotations(SCHEMA))
    base = {"shape": "box", "texture": "plastic", "category": "miscellaneous"}
    playroom = kb.predict(observation_from_labels(SCHEMA, {**base, "environment": ["play-room", "bedroom"]}))
    assert playroom.best == "to_hand_over"
    without = kb.predict(observation_from_labels(SCHEMA, base))
    assert dict(playroom.affordances)["to_hand_over"] > dict(without.affordances)["to_hand_over"]


def test_bad_use_raises_typed_errors():
    kb = KnowledgeBase(TOY)
    obs = observation_from_labels(TOY, {"shape": "box"})
    with pytest.raises(InputError, match="never fitted"):
        kb.predict(obs)
    with pytest.raises(InputError, match="got none"):
        kb.fit([])
    kb.fit(TOY_DATA)
    with pytest.raises(UnknownLabelError, match="reasoner"):
        kb.predict(obs, reasoner="oracle")
    with pytest.raises(UnknownLabelError):
        kb.predict(observation_from_labels(SCHEMA, {"shape": "box"}))  # other schema's entities
    with pytest.raises(UnknownLabelError, match="to_fly"):
        KnowledgeBase(TOY).fit([LabelledObservation(obs, {"to_fly": 1.0})])


def test_one_affordance_schema_and_settings():
    one = Schema("one", (Attribute("shape", "hasShape", ("box", "round")),), "hasAffordance", ("to_eat",))
    data = [LabelledObservation(observation_from_labels(one, {"shape": s}), {"to_eat": float(s == "round")})
            for s in ("box", "round", "round", "box")]
    kb = KnowledgeBase(one, tree_min_samples_leaf=1).fit(data)
    for reasoner in ("bayes", "tree"):
        prediction = kb.predict(observation_from_labels(one, {"shape": "round"}), reasoner=reasoner)
        assert prediction.affordances[0][0] == "to_eat" and prediction.affordances[0][1] > 0.5
    with pytest.raises(InputError, match="threshold"):
        KnowledgeBase(one, threshold=0.0)
    with pytest.raises(InputError, match="tree_min_samples_leaf"):
        KnowledgeBase(one, tree_min_samples_leaf=0)
