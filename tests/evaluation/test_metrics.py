"""Affordance metrics on hand-made rankings."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.errors import InputError
from affordgrasp.evaluation.metrics import (
    METRICS,
    AffordanceScorer,
    RankedView,
    average_precision,
    balanced_top1,
    view_hits,
)

AFFORDANCES = ("to_contain", "to_eat", "to_hand_over", "to_clean", "to_wear", "to_brush", "to_squeeze")
# object -> annotated affordances, primary first: four classes of primary affordance
ANNOTATED = {"cup": ("to_contain", "to_hand_over"), "bowl": ("to_contain",), "jar": ("to_contain",),
             "apple": ("to_eat",), "lemon": ("to_eat", "to_squeeze"), "ball": ("to_hand_over", "to_squeeze"),
             "shirt": ("to_wear",)}


def _ranking(first: tuple[str, ...]) -> tuple[str, ...]:
    return (*first, *(a for a in AFFORDANCES if a not in first))


def _views(rank, views_per_object: int = 2) -> list[RankedView]:
    """``rank(object, view index)`` -> the affordances it puts first."""
    return [RankedView(f"{name}_{k}", name, affordances, _ranking(rank(name, k)))
            for name, affordances in ANNOTATED.items() for k in range(views_per_object)]


def test_a_constant_answer_scores_one_over_the_classes():
    scores = AffordanceScorer().score(_views(lambda name, k: ("to_contain",)), AFFORDANCES)
    assert scores.classes == ("to_contain", "to_eat", "to_hand_over", "to_wear")
    assert scores.balanced_top1.value == pytest.approx(1 / 4)
    # Objects are resampled within their class: every resample of a constant answer scores 1/4 too.
    assert scores.balanced_top1.low == pytest.approx(1 / 4) and scores.balanced_top1.high == pytest.approx(1 / 4)
    assert scores.top1_primary.value == pytest.approx(3 / 7)  # three of seven objects are containers
    assert scores.top1.value == pytest.approx(3 / 7)
    for answer in AFFORDANCES:  # whichever constant, at most one class is right
        constant = AffordanceScorer().score(_views(lambda name, k: (answer,)), AFFORDANCES)
        assert constant.balanced_top1.value <= 1 / 4 + 1e-12


def test_a_perfect_ranking_has_map_one_and_balanced_top1_one():
    scores = AffordanceScorer().score(_views(lambda name, k: tuple(reversed(ANNOTATED[name]))), AFFORDANCES)
    assert scores.mean_ap.value == pytest.approx(1.0)  # every acceptable one first, in any order
    assert scores.top1.value == scores.top3.value == 1.0
    # Reversed, the two-affordance objects' primary is second: top-1 in the acceptable set only.
    assert scores.top1_primary.value == pytest.approx(4 / 7)
    exact = AffordanceScorer().score(_views(lambda name, k: ANNOTATED[name]), AFFORDANCES)
    assert exact.balanced_top1.value == exact.top1_primary.value == exact.mean_ap.value == 1.0
    assert exact.balanced_top1.low == exact.balanced_top1.high == 1.0


def test_per_view_hits_and_average_precision():
    ranked = ("to_wear", "to_eat", "to_brush", "to_squeeze", "to_contain", "to_clean", "to_hand_over")
    assert average_precision(ranked, ("to_eat", "to_squeeze")) == pytest.approx((1 / 2 + 2 / 4) / 2)
    assert average_precision(ranked, ("to_wear",)) == 1.0
    assert view_hits(("to_eat", "to_squeeze"), ranked) == (0.0, 0.0, 1.0, pytest.approx(0.5))
    assert view_hits(("to_squeeze", "to_wear"), ranked)[:3] == (0.0, 1.0, 1.0)
    assert view_hits(("to_contain",), ranked)[:3] == (0.0, 0.0, 0.0)
    assert balanced_top1(["a", "a", "b"], [1.0, 0.0, 1.0]) == pytest.approx(0.75)
    with pytest.raises(InputError):
        average_precision(ranked, ())


def test_per_object_scores_are_means_over_views_and_the_confusion_counts_views():
    # The first view of each object is right, the second names to_brush.
    scores = AffordanceScorer().score(_views(lambda name, k: (ANNOTATED[name][0],) if k == 0 else ("to_brush",)),
                                      AFFORDANCES)
    by_name = {o.name: o for o in scores.objects}
    assert [o.name for o in scores.objects] == sorted(ANNOTATED)
    assert by_name["lemon"].top1_primary == 0.5 and by_name["lemon"].views == 2
    assert by_name["lemon"].predicted == "to_eat"  # a tie between the two: the first view's
    assert scores.balanced_top1.value == pytest.approx(0.5)
    assert scores.n_views == 14 and scores.confusion.sum() == 14
    assert scores.confusion[AFFORDANCES.index("to_contain"), AFFORDANCES.index("to_brush")] == 3
    assert scores.confusion[AFFORDANCES.index("to_eat"), AFFORDANCES.index("to_eat")] == 2


def test_bootstrap_intervals_contain_the_estimate_and_repeat_with_the_seed():
    rng = np.random.default_rng(3)
    # 28 objects, four of each annotation above, three views each ranked at random.
    views = [RankedView(f"{name}{copy}_{k}", f"{name}{copy}", affordances, tuple(rng.permutation(AFFORDANCES)))
             for name, affordances in ANNOTATED.items() for copy in range(4) for k in range(3)]
    first = AffordanceScorer(seed=7).score(views, AFFORDANCES)
    again = AffordanceScorer(seed=7).score(views, AFFORDANCES)
    other = AffordanceScorer(seed=8).score(views, AFFORDANCES)
    for name in METRICS:
        interval = first.metric(name)
        assert interval.low <= interval.value <= interval.high
        assert interval == again.metric(name)
    assert any(first.metric(m) != other.metric(m) for m in METRICS)
    narrow = AffordanceScorer(seed=7, confidence=0.5).score(views, AFFORDANCES).top3
    assert first.top3.low <= narrow.low <= narrow.high <= first.top3.high
    assert first.to_dict()["balanced_top1"] == first.balanced_top1.to_dict()


def test_scorer_validates_its_settings_and_views():
    with pytest.raises(InputError, match="confidence"):
        AffordanceScorer(confidence=1.0)
    with pytest.raises(InputError, match="n_resamples"):
        AffordanceScorer(n_resamples=0)
    with pytest.raises(InputError, match="at least one ranked view"):
        AffordanceScorer().score([], AFFORDANCES)
    with pytest.raises(InputError, match="'to_fly'"):
        AffordanceScorer().score([RankedView("v", "o", ("to_fly",), AFFORDANCES)], AFFORDANCES)
    with pytest.raises(InputError, match="one annotation"):
        AffordanceScorer().score([RankedView("v1", "o", ("to_eat",), AFFORDANCES),
                                  RankedView("v2", "o", ("to_wear",), AFFORDANCES)], AFFORDANCES)
