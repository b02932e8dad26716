"""pracmln networks as a reasoner: the class read, refusals, and exact inference against brute force."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from affordgrasp.datasets.pracmln import read_evidence
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.knowledge.mln import mln_prediction, parse_mln, read_mln
from tests.knowledge.published_form import mln_text, published_records, write_published

DECLARATIONS = """// predicate declarations
hasShape(cluster,shape)
hasMaterial(cluster,material)
hasAffordance(cluster,affordance)
graspRegion(cluster,region)
"""
SHAPES, MATERIALS, AFFORDANCES, REGIONS = ("box", "ball"), ("wood", "glass"), ("to_a", "to_b", "to_c"), ("1", "2")


def test_a_learnt_network_is_read(tmp_path: Path) -> None:
    records = published_records(60)
    path = tmp_path / "learnt.mln"
    path.write_text(mln_text(records))
    network = read_mln(path)
    assert network.predicates["isA"] == ("cluster", "category")
    assert set(network.values("graspRegion")) == {r["graspRegion"] for r in records}
    assert all(len(f.literals) in (4, 5) for f in network.formulas)


@pytest.mark.parametrize("line, message", [
    ("1.0 hasShape(?c,box) v hasAffordance(?c,to_a)", "disjunctions"),
    ("1.0 hasShape(?c,box) => hasAffordance(?c,to_a)", "implications"),
    ("hasShape(?c,box) ^ hasAffordance(?c,to_a).", "hard formula"),
    ("inf hasShape(?c,box) ^ hasAffordance(?c,to_a)", "finite weight"),
    ("0.5 hasShape(?c,+?s) ^ hasAffordance(?c,to_a)", "expansions"),
    ("0.5 hasShape(?c,box) ^ hasAffordance(?d,to_a)", "one variable"),
    ("0.5 hasShape(?c,box) ^ isA(?c,tool)", "declared predicates"),
    ("0.5 hasShape(box,?c)", "a variable then a constant"),
    ("#unique{+?a,+?g}", "directive"),
    ("0.5 EXIST ?x hasShape(?x,box)", "quantifiers"),
    ("what is this", "expected a declaration"),
])
def test_what_is_out_of_class_is_refused_with_its_line(line: str, message: str) -> None:
    with pytest.raises(DatasetError, match=rf"net\.mln: line 6: .*{message}"):
        parse_mln(DECLARATIONS + line + "\n", source="net.mln")


def test_missing_and_empty_networks(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such file"):
        read_mln(tmp_path / "none.mln")
    with pytest.raises(DatasetError, match="weighted formulas, got none"):
        parse_mln(DECLARATIONS)
    network = parse_mln(DECLARATIONS + "1 hasShape(?c,box) ^ hasAffordance(?c,to_a)\n")
    with pytest.raises(InputError, match="reading"):
        network.reasoner(reading="gibbs")
    with pytest.raises(InputError, match="affordance predicate"):
        network.reasoner(affordance_predicate="affords")
    with pytest.raises(InputError, match="hard evidence"):
        network.reasoner().answer({("hasShape", "box"): 0.4})
    two = parse_mln(DECLARATIONS + "1 hasAffordance(?c,to_a) ^ hasAffordance(?c,to_b)\n")
    with pytest.raises(InputError, match="at most one"):
        two.reasoner(reading="declared")


def _literal(draw, predicate: str, values: tuple[str, ...]) -> tuple[str, str, bool]:
    return predicate, draw(st.sampled_from(values)), draw(st.booleans())


@st.composite
def networks(draw, *, one_affordance_literal: bool):
    formulas = []
    for _ in range(draw(st.integers(1, 8))):
        literals = []
        if draw(st.booleans()):
            literals.append(_literal(draw, "hasShape", SHAPES))
        if draw(st.booleans()):
            literals.append(_literal(draw, "hasMaterial", MATERIALS))
        for _ in range(1 if one_affordance_literal else draw(st.integers(0, 2))):
            if draw(st.booleans()):
                literals.append(_literal(draw, "hasAffordance", AFFORDANCES))
        for _ in range(draw(st.integers(0, 2))):
            literals.append(_literal(draw, "graspRegion", REGIONS))
        if not literals:
            literals.append(_literal(draw, "hasAffordance", AFFORDANCES))
        weight = draw(st.floats(-3, 3, allow_nan=False))
        formulas.append((weight, literals))
    return formulas


def _text(formulas) -> str:
    domains = (f"affordance = {{{', '.join(AFFORDANCES)}}}\nregion = {{{', '.join(REGIONS)}}}\n"
               f"shape = {{{', '.join(SHAPES)}}}\nmaterial = {{{', '.join(MATERIALS)}}}\n")
    body = "\n".join(f"{w!r} " + " ^ ".join(f"{'' if pos else '!'}{p}(?c,{v})" for p, v, pos in literals)
                     for w, literals in formulas)
    return DECLARATIONS + domains + body + "\n"


def _score(formulas, world: set[tuple[str, str]]) -> float:
    return sum(w for w, literals in formulas if all(((p, v) in world) == pos for p, v, pos in literals))


@settings(max_examples=60, deadline=None)
@given(networks(one_affordance_literal=False), st.sampled_from(SHAPES), st.sampled_from(MATERIALS))
def test_functional_reading_is_the_exact_sum_over_pairs(formulas, shape, material) -> None:
    reasoner = parse_mln(_text(formulas)).reasoner(reading="functional")
    evidence = {("hasShape", shape), ("hasMaterial", material)}
    joint = np.array([[math.exp(_score(formulas, evidence | {("hasAffordance", z), ("graspRegion", g)}))
                       for g in REGIONS] for z in AFFORDANCES])
    joint /= joint.sum()
    answer = reasoner.answer({a: 1.0 for a in evidence})
    got = dict(answer.affordances)
    for i, z in enumerate(AFFORDANCES):
        assert got[z] == pytest.approx(joint[i].sum(), rel=1e-9, abs=1e-12)
    best = AFFORDANCES.index(answer.affordances[0][0])
    regions = dict(answer.regions)
    for j, g in enumerate(REGIONS):
        assert regions[g] == pytest.approx(joint[best, j] / joint[best].sum(), rel=1e-9, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(networks(one_affordance_literal=True), st.sampled_from(SHAPES), st.sampled_from(MATERIALS))
def test_declared_reading_is_the_exact_sum_over_every_atom(formulas, shape, material) -> None:
    reasoner = parse_mln(_text(formulas)).reasoner(reading="declared")
    evidence = {("hasShape", shape), ("hasMaterial", material)}
    atoms = [("hasAffordance", z) for z in AFFORDANCES] + [("graspRegion", g) for g in REGIONS]
    weights, marginals = [], np.zeros(len(atoms))
    for values in itertools.product((False, True), repeat=len(atoms)):
        world = evidence | {a for a, on in zip(atoms, values) if on}
        weights.append(math.exp(_score(formulas, world)))
        marginals += weights[-1] * np.array(values)
    marginals /= sum(weights)
    answer = reasoner.answer({a: 1.0 for a in evidence})
    got = {**{("hasAffordance", z): p for z, p in answer.affordances},
           **{("graspRegion", g): p for g, p in answer.regions}}
    for atom, expected in zip(atoms, marginals):
        assert got[atom] == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_mln_predictions_on_the_published_form(tmp_path: Path) -> None:
    records = published_records(200, seed=4)
    network = parse_mln(mln_text(records))
    database = read_evidence(write_published(tmp_path / "data.txt", 200, seed=4))
    reasoner = network.reasoner()
    record = database.records[0]
    facts = {k: v for k, v in record.truth.items() if k[0] not in ("hasAffordance", "graspRegion")}
    prediction = mln_prediction(reasoner, record.entity, facts)
    assert prediction.reasoner == "mln-functional"
    assert sum(p for _, p in prediction.affordances) == pytest.approx(1.0)
    assert prediction.regions is not None and prediction.regions.affordance == prediction.best
    assert prediction.contributions[0].evidence in {f.text for f in network.formulas}
    # The formula named is true at the answer: it names the best affordance and region.
    assert f"hasAffordance(?c,{prediction.best})" in prediction.contributions[0].evidence
    assert f"graspRegion(?c,{prediction.regions.regions[0][0]})" in prediction.contributions[0].evidence
    assert prediction.to_dict()["regions"][0]["name"] == prediction.regions.regions[0][0]


_MLN_PIECES = st.sampled_from([
    "hasShape(cluster,shape)", "hasAffordance(cluster,affordance!)", "graspRegion(cluster,region)",
    "affordance = {to_a, to_b}", "0.5", "-1e3", "inf", "nan", "hasShape(?c,box)", "!hasShape(?c,box)",
    "hasAffordance(?c,to_a)", "graspRegion(?c,1)", "^", "v", "=>", "//", "/*", "*/", "#unique{+?a}", "(", ")",
    ",", "?c", "+?s", ".", "\n", " ", "\r\n", "\x00", "é",
])


@settings(max_examples=300, deadline=None)
@given(st.lists(_MLN_PIECES, max_size=30).map("".join))
def test_any_text_is_a_network_or_a_clear_error(text: str) -> None:
    try:
        network = parse_mln(text, source="fuzz.mln")
    except DatasetError as exc:
        assert str(exc).startswith("fuzz.mln:")
        return
    try:
        reasoner = network.reasoner()
    except InputError:
        return
    answer = reasoner.answer({("hasShape", "box"): 1.0})
    assert all(math.isfinite(p) for _, p in answer.affordances + answer.regions)
