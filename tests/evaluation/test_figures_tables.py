"""Figures and tables of the knowledge-base experiment, on a small hand-built evaluation."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from affordgrasp.errors import InputError
from affordgrasp.evaluation.thesis_figures import (
    PARALLEL_AXES,
    affordance_boxplots,
    annotated_posteriors,
    confusion_matrices,
    confusion_rates,
    parallel_coordinates,
    posterior_boxplots,
    standardised_posteriors,
    true_affordance_probs,
)
from affordgrasp.evaluation.knowledge import AffordanceScore, KBEvaluation, ViewResult
from affordgrasp.evaluation.tables import (
    Table,
    affordance_table,
    attribute_table,
    format_percent,
    to_markdown,
    write_csv,
)
from affordgrasp.knowledge.evidence import AttributePosterior, Observation
from affordgrasp.knowledge.schema import default_schema

SCHEMA = default_schema()
CONDITIONS = ("none", "room")
REASONERS = ("bayes", "tree")

# (name, shape, texture, category, rooms, affordances, confidence, wrong without / with the room)
OBJECTS = [
    ("cup", "cylinder", "plastic", "container", ("kitchen", "livingroom"), ("to_contain", "to_hand_over"), 0.9,
     (False, False)),
    ("apple", "round", "smooth", "food", ("kitchen", "livingroom"), ("to_eat",), 0.8, (True, False)),
    ("brush", "long", "plastic", "personal", ("bathroom", "bedroom"), ("to_brush",), 0.7, (False, False)),
    ("sponge", "box", "coarse", "utensils", ("kitchen", "bathroom"), ("to_clean", "to_squeeze"), 0.6,
     (True, True)),
    ("shirt", "irregular", "fabric", "personal", ("bedroom", "closet"), ("to_wear",), 0.95, (False, False)),
    ("ball", "round", "rubber", "miscellaneous", ("play-room", "livingroom"), ("to_hand_over", "to_squeeze"), 0.5,
     (True, False)),
    ("can", "cylinder", "aluminium", "food", ("kitchen", "office"), ("to_eat", "to_contain"), 0.85, (False, False)),
    ("bottle", "cylinder", "glass", "container", ("kitchen", "office"), ("to_contain",), 0.75, (False, False)),
]


def _posterior(name: str, entities: tuple[str, ...], confidence: float) -> AttributePosterior:
    """``confidence`` on the annotated entities (shared 2:1 between two rooms), the rest uniform."""
    attribute = SCHEMA.attribute(name)
    p = np.full(len(attribute.entities), (1.0 - confidence) / (len(attribute.entities) - len(entities)))
    shares = (1.0,) if len(entities) == 1 else (2 / 3, 1 / 3)
    for entity, share in zip(entities, shares):
        p[attribute.index(entity)] = confidence * share
    return AttributePosterior(name, attribute.entities, p, "fused")


def _ranked(truth: tuple[str, ...], wrong: bool, confidence: float) -> tuple[tuple[str, float], ...]:
    """Every affordance: the first annotated one (or, when wrong, one not annotated) best."""
    best = next(z for z in SCHEMA.affordances if z not in truth) if wrong else truth[0]
    probs = {z: 0.05 + 0.01 * k for k, z in enumerate(SCHEMA.affordances)}
    probs.update({z: 0.4 for z in truth})
    probs[best] = confidence
    return tuple(sorted(probs.items(), key=lambda item: -item[1]))


def _evaluation(*, environment: bool = True) -> KBEvaluation:
    views = []
    for name, shape, texture, category, rooms, affordances, confidence, wrong in OBJECTS:
        truth = {"shape": shape, "texture": texture, "category": category, "environments": list(rooms),
                 "affordances": list(affordances), "split": "test"}
        posteriors = {"shape": _posterior("shape", (shape,), confidence),
                      "texture": _posterior("texture", (texture,), confidence),
                      "category": _posterior("category", (category,), confidence)}
        if environment:
            posteriors["environment"] = _posterior("environment", rooms, confidence)
        ranked = {(c, r): _ranked(affordances, wrong[k], 0.5 + 0.4 * (k == 1 or not wrong[k]))
                  for k, c in enumerate(CONDITIONS) for r in REASONERS}
        views.append(ViewResult(f"{name}_0.png", name, truth, Observation(posteriors, name), ranked))
    confusion, scores = {}, []
    for c in CONDITIONS:
        for r in REASONERS:
            matrix = np.zeros((len(SCHEMA.affordances),) * 2, dtype=np.int64)
            for v in views:
                matrix[SCHEMA.affordance_index(v.truth["affordances"][0]),
                       SCHEMA.affordance_index(v.ranked[(c, r)][0][0])] += 1
            confusion[(c, r)] = matrix
            top1 = np.mean([v.ranked[(c, r)][0][0] in v.truth["affordances"] for v in views])
            top3 = np.mean([bool({a for a, _ in v.ranked[(c, r)][:3]} & set(v.truth["affordances"]))
                            for v in views])
            scores.append(AffordanceScore(c, r, float(top1), float(top3), len(views)))
    accuracy = {"shape": {"head": 0.875, "superquadric": 0.5, "fused": 0.9},
                "texture": {"head": 0.75, "fused": 0.75},
                "category": {"head": 0.625, "imagenet": 0.5, "fused": 0.8283},
                "environment": {"head": 0.25}}
    return KBEvaluation(SCHEMA, accuracy, tuple(scores), confusion, tuple(views), n_train_objects=20,
                        n_test_objects=len(views), n_test_views=len(views))


@pytest.fixture(scope="module")
def evaluation() -> KBEvaluation:
    return _evaluation()


# ----------------------------------------------------------------------------------- numbers

def test_annotated_posteriors_group_views_by_their_annotated_entity(evaluation: KBEvaluation) -> None:
    groups = annotated_posteriors(evaluation)
    assert list(groups) == ["shape", "texture", "category", "environment"]
    # schema order, entities nobody is annotated with left out
    assert list(groups["shape"]) == ["box", "cylinder", "irregular", "long", "round"]
    assert "cardboard" not in groups["texture"]
    np.testing.assert_allclose(groups["shape"]["cylinder"], [0.9, 0.85, 0.75])
    np.testing.assert_allclose(groups["category"]["personal"], [0.7, 0.95])
    # a view counts for both its rooms, each with the probability given to that room
    kitchen = groups["environment"]["kitchen"]
    assert len(kitchen) == 5
    np.testing.assert_allclose(kitchen, np.array([0.9, 0.8, 0.6, 0.85, 0.75]) * 2 / 3)
    np.testing.assert_allclose(groups["environment"]["office"], [0.85 / 3, 0.75 / 3])


def test_annotated_posteriors_leave_out_attributes_without_posteriors() -> None:
    assert "environment" not in annotated_posteriors(_evaluation(environment=False))


def test_true_affordance_probs_count_every_annotated_affordance(evaluation: KBEvaluation) -> None:
    probs = true_affordance_probs(evaluation, "room")
    assert list(probs) == list(SCHEMA.affordances)
    assert len(probs["to_contain"]) == 3 and len(probs["to_squeeze"]) == 2
    # the sponge is wrong in both conditions: its first affordance gets the runner-up 0.4
    np.testing.assert_allclose(probs["to_clean"], [0.4])
    np.testing.assert_allclose(probs["to_eat"], [0.9, 0.9])
    np.testing.assert_allclose(true_affordance_probs(evaluation, "none")["to_eat"], [0.4, 0.9])


def test_missing_condition_is_an_input_error_naming_it(evaluation: KBEvaluation) -> None:
    with pytest.raises(InputError, match="head/bayes"):
        true_affordance_probs(evaluation, "head")
    with pytest.raises(InputError, match="head/bayes"):
        confusion_matrices(evaluation, Path("unused.png"), conditions=("none", "head"))


def test_confusion_rates_normalise_rows_and_average_the_filled_diagonal() -> None:
    counts = np.array([[3, 1, 0], [0, 0, 0], [1, 0, 1]])
    rates, diagonal = confusion_rates(counts)
    np.testing.assert_allclose(rates, [[0.75, 0.25, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.5]])
    assert diagonal == pytest.approx((0.75 + 0.5) / 2)
    with pytest.raises(InputError, match="empty"):
        confusion_rates(np.zeros((2, 2)))
    with pytest.raises(InputError, match="square"):
        confusion_rates(np.zeros((2, 3)))


def test_confusion_of_the_evaluation_matches_its_top1(evaluation: KBEvaluation) -> None:
    # every view here is predicted its first affordance or a wrong one, so the weighted
    # diagonal is the top-1 accuracy
    counts = evaluation.confusion[("room", "bayes")]
    rates, _ = confusion_rates(counts)
    weighted = float(np.sum(np.diag(rates) * counts.sum(axis=1)) / counts.sum())
    assert weighted == pytest.approx(evaluation.score("room", "bayes").top1)


def test_standardised_posteriors_are_zero_mean_unit_spread_per_axis(evaluation: KBEvaluation) -> None:
    values = standardised_posteriors(evaluation)
    assert values.shape == (len(OBJECTS), len(PARALLEL_AXES))
    np.testing.assert_allclose(values.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(values.std(axis=0), 1.0)
    # the most confident view is the highest on every axis
    assert np.all(np.argmax(values, axis=0) == 4)


def test_standardised_posteriors_mark_missing_attributes_nan() -> None:
    values = standardised_posteriors(_evaluation(environment=False))
    assert np.all(np.isnan(values[:, 3:])) and np.all(np.isfinite(values[:, :3]))


# ----------------------------------------------------------------------------------- figures

FIGURES = [posterior_boxplots, affordance_boxplots, confusion_matrices, parallel_coordinates]


@pytest.mark.parametrize("draw", FIGURES, ids=lambda f: f.__name__)
def test_every_figure_writes_a_png_with_content(draw, evaluation: KBEvaluation, tmp_path: Path) -> None:
    path = draw(evaluation, tmp_path / "figure.png")
    assert path == tmp_path / "figure.png"
    assert [p.name for p in tmp_path.iterdir()] == ["figure.png"]  # no temporary file left
    assert path.stat().st_size > 20_000
    with Image.open(path) as image:
        assert image.format == "PNG"
        pixels = np.asarray(image.convert("L"), dtype=float)
    assert min(pixels.shape) > 300
    # far from blank: many pixels drawn, in many grey levels
    assert np.mean(pixels < 250) > 0.03 and len(np.unique(pixels)) > 50


@pytest.mark.parametrize("draw", FIGURES, ids=lambda f: f.__name__)
def test_figures_are_deterministic(draw, evaluation: KBEvaluation, tmp_path: Path) -> None:
    first = draw(evaluation, tmp_path / "a.png").read_bytes()
    assert draw(evaluation, tmp_path / "b.png").read_bytes() == first


def test_figures_draw_without_environment_posteriors(tmp_path: Path) -> None:
    evaluation = _evaluation(environment=False)
    assert parallel_coordinates(evaluation, tmp_path / "p.png").stat().st_size > 10_000
    assert posterior_boxplots(evaluation, tmp_path / "b.png").stat().st_size > 10_000


def test_figure_of_an_evaluation_without_views_is_an_input_error(evaluation: KBEvaluation, tmp_path: Path) -> None:
    empty = KBEvaluation(SCHEMA, evaluation.attribute_accuracy, evaluation.affordance, evaluation.confusion, ())
    with pytest.raises(InputError, match="held-out views"):
        parallel_coordinates(empty, tmp_path / "p.png")
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------ tables

def test_format_percent() -> None:
    assert format_percent(0.8283) == "82.8 %"
    assert format_percent(1.0) == "100.0 %"
    assert format_percent(None) == "-"


def test_attribute_table_lists_sources_in_order_with_the_thesis(evaluation: KBEvaluation) -> None:
    table = attribute_table(evaluation)
    assert table.columns == ("attribute", "head", "superquadric", "imagenet", "fused", "thesis")
    assert table.rows[0] == ("shape", "87.5 %", "50.0 %", "-", "90.0 %", "95.7 %")
    assert table.rows[2] == ("category", "62.5 %", "-", "50.0 %", "82.8 %", "99.9 %")
    assert table.rows[3] == ("environment", "25.0 %", "-", "-", "-", "76.5 %")
    assert "8 held-out views" in table.title


def test_affordance_table_pairs_conditions_with_the_thesis_figure(evaluation: KBEvaluation) -> None:
    table = affordance_table(evaluation)
    assert table.columns == ("environment", "reasoner", "top-1", "top-3", "n", "thesis top-1")
    by_key = {(row[0], row[1]): row for row in table.rows}
    assert by_key[("none", "bayes")] == ("none", "bayes", "62.5 %", "100.0 %", "8", "92.6 %")
    assert by_key[("room", "tree")] == ("room", "tree", "87.5 %", "100.0 %", "8", "96.8 %")


def test_markdown_has_title_header_alignment_and_rows(evaluation: KBEvaluation) -> None:
    lines = to_markdown(affordance_table(evaluation)).splitlines()
    assert lines[0].startswith("**Affordance accuracy") and lines[1] == ""
    assert lines[2] == "| environment | reasoner | top-1 | top-3 | n | thesis top-1 |"
    assert lines[3] == "|:---|:---|---:|---:|---:|---:|"
    assert lines[4] == "| none | bayes | 62.5 % | 100.0 % | 8 | 92.6 % |"
    assert len(lines) == 4 + len(CONDITIONS) * len(REASONERS)


def test_markdown_escapes_pipes() -> None:
    text = to_markdown(Table("a | b", ("x",), (("1|2",),)))
    assert "**a \\| b**" in text and "| 1\\|2 |" in text


def test_csv_round_trips_through_the_csv_module(evaluation: KBEvaluation, tmp_path: Path) -> None:
    table = attribute_table(evaluation)
    path = write_csv(table, tmp_path / "attributes.csv")
    rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8"))))
    assert tuple(rows[0]) == table.columns
    assert [tuple(r) for r in rows[1:]] == list(table.rows)
    assert [p.name for p in tmp_path.iterdir()] == ["attributes.csv"]


def test_table_rows_must_match_the_columns() -> None:
    with pytest.raises(InputError, match="expected 2 cells"):
        Table("t", ("a", "b"), (("1", "2"), ("3",)))
