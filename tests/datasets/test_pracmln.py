from __future__ import annotations

import logging
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from affordgrasp.datasets.pracmln import inspect_pracmln, observations_from_evidence, parse_evidence, read_evidence
from affordgrasp.errors import DatasetError, UnknownLabelError
from affordgrasp.knowledge.schema import default_schema
from tests.datasets.fixtures import EvidenceLine, thesis_evidence, write_evidence

SCHEMA = default_schema()


def expected(database: list[EvidenceLine]) -> tuple[str, dict, dict]:
    entity = database[0].entity
    facts: dict[str, list[str]] = {}
    for line in database:
        if line.truth > 0:
            facts.setdefault(line.predicate, []).append(line.value)
    truth = {(line.predicate, line.value): line.truth for line in database}
    return entity, {k: tuple(v) for k, v in facts.items()}, truth


def test_round_trip_records(tmp_path: Path) -> None:
    databases = thesis_evidence()
    path = write_evidence(tmp_path / "objects.db", databases)
    db = read_evidence(path)
    assert db.skipped == ()
    assert db.paths == (path,)
    assert len(db.records) == len(databases)
    for i, (record, written) in enumerate(zip(db.records, databases)):
        entity, facts, truth = expected(written)
        assert record.entity == entity
        assert dict(record.facts) == facts
        assert dict(record.truth) == pytest.approx(truth)
        assert (record.source, record.database) == (str(path), i)
    cup = db.records[0]
    assert cup.truth[("hasShape", "box")] == 0.0 and "box" not in cup.facts["hasShape"]
    assert cup.truth[("inEnvironment", "kitchen")] == 0.7
    assert db.records[1].truth[("hasAffordance", "cut")] == pytest.approx(0.75)


def test_comments_blank_lines_spaces_and_domains() -> None:
    text = (
        "/* a block comment\n"
        "   over two lines, with // inside */\n"
        "shape = {box, cylinder, round}\n"
        "---\n"  # a separator before any evidence starts nothing
        "hasShape( cup1 , cylinder )   // trailing comment\n"
        "\n"
        "hasTexture(cup1,glass)\n"
        "---\n"
        "---\n"
        "hasShape(cup2,box) // a line comment with /* inside\n"
        "hasShape(plate1,round)\n"
    )
    db = parse_evidence(text, source="mem.db")
    assert db.skipped == ()
    assert dict(db.domains) == {"shape": ("box", "cylinder", "round")}
    assert [(r.entity, r.database) for r in db.records] == [("cup1", 1), ("cup2", 2), ("plate1", 2)]
    assert dict(db.records[0].facts) == {"hasShape": ("cylinder",), "hasTexture": ("glass",)}


@pytest.mark.parametrize(("line", "reason"), [
    ("hasShape(cup1,cylinder", "balanced"),
    ("hasShape(cup1,cylinder))", "balanced"),
    ("hasShapecup1,cylinder)", "balanced"),
    ("hasShape(cup1)", "2 arguments, got 1"),
    ("hasShape(cup1,a,b)", "2 arguments, got 3"),
    ("hasShape(?x,box)", "no ?variables"),
    ("?hasShape(cup1,box)", "unknown literal"),
    ("1.5 hasShape(cup1,box)", "in [0, 1], got 1.5"),
    ("0.x hasShape(cup1,box)", "truth value before the atom"),
    ('#include "other.db"', "#include"),
    ("shape = {box, cylinder", "domain declaration"),
])
def test_rejected_lines_name_their_line_and_drop_only_their_database(line: str, reason: str) -> None:
    text = "hasShape(a,box)\n---\nhasShape(b,box)\n" + line + "\n---\nhasShape(c,round)\n"
    db = parse_evidence(text, source="x.db")
    assert [r.entity for r in db.records] == ["a", "c"]
    assert len(db.skipped) == 1
    assert db.skipped[0].path == "x.db"
    assert db.skipped[0].reason.startswith("line 4: ")
    assert reason in db.skipped[0].reason


def test_conflicting_truth_for_one_atom_is_rejected() -> None:
    db = parse_evidence("p(a,b)\n0.5 p(a,b)\n", source="y.db")
    assert db.records == ()
    assert "one truth per atom" in db.skipped[0].reason and db.skipped[0].reason.startswith("line 2")
    assert parse_evidence("p(a,b)\np(a,b)\n").skipped == ()  # a repeat with the same truth is fine


def test_unclosed_block_comment_is_reported() -> None:
    db = parse_evidence("p(a,b)\n/* never closed\np(c,d)\n", source="z.db")
    assert [r.entity for r in db.records] == ["a"]
    assert db.skipped[0].reason.startswith("line 2: expected '*/'")


def test_directory_of_files_and_unreadable_file(tmp_path: Path) -> None:
    write_evidence(tmp_path / "b" / "two.db", thesis_evidence()[1:])
    write_evidence(tmp_path / "a.db", thesis_evidence()[:1])
    (tmp_path / "c.db").write_bytes(b"\xff\xfe\x00bad")
    (tmp_path / "notes.txt").write_text("ignored")
    db = read_evidence(tmp_path)
    assert [p.name for p in db.paths] == ["a.db", "two.db", "c.db"]  # sorted by full path
    assert [r.entity for r in db.records] == ["cup1", "knife1", "ball1"]
    assert [Path(s.path).name for s in db.skipped] == ["c.db"]
    assert "UTF-8" in db.skipped[0].reason


def test_inspect_counts_and_labels(tmp_path: Path) -> None:
    path = write_evidence(tmp_path / "objects.db", thesis_evidence())
    with path.open("a") as f:
        f.write("---\nhasShape(broken,box\n")
    report = inspect_pracmln(path)
    assert dict(report.counts) == {"files": 1, "databases": 3, "records": 3, "facts": 15,
                                   "predicates": 5, "entities": 3}
    assert report.labels["hasShape=cylinder"] == 1
    assert report.labels["inEnvironment=kitchen"] == 1
    assert "hasShape=box" not in report.labels  # only given as false
    assert "hasAffordance=cut" in report.labels  # 0.25 on the negation: 0.75 true
    assert len(report.skipped) == 1 and "line" in report.skipped[0].reason


@pytest.mark.parametrize("make", ["missing", "empty_dir"])
def test_bad_root_raises_naming_the_path(tmp_path: Path, make: str) -> None:
    target = tmp_path / "evidence"
    if make == "empty_dir":
        target.mkdir()
    with pytest.raises(DatasetError, match="expected") as info:
        read_evidence(target)
    assert str(target) in str(info.value)


DB = """
hasShape(cup,cylinder)
0.8 hasTexture(cup,smooth)
!hasTexture(cup,glass)
hasAffordance(cup,to_contain)
hasAffordance(cup,to_hand_over)
hasGraspRegion(cup,handle)
---
hasCategory(apple,food)
hasAffordance(apple,to_eat)
"""


def test_evidence_records_to_observations(caplog):
    database = parse_evidence(DB, source="test.db")
    with caplog.at_level(logging.WARNING):
        cup, apple = observations_from_evidence(SCHEMA, database.records)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "hasGraspRegion" in warnings[0].getMessage()
    texture = cup.observation.posteriors["texture"]
    assert texture.probabilities[texture.entities.index("smooth")] == pytest.approx(0.8)
    assert texture.probabilities[texture.entities.index("glass")] == 0.0
    # what is left of 1 is shared among the six textures not mentioned
    assert texture.probabilities[texture.entities.index("plastic")] == pytest.approx(0.2 / 6)
    assert dict(cup.affordances) == {"to_contain": 1.0, "to_hand_over": 1.0}
    assert set(apple.observation.posteriors) == {"category"}
    assert apple.observation.name == "apple"


def test_unknown_values_in_evidence_are_named():
    database = parse_evidence("hasShape(x,sphere)\nhasAffordance(x,to_eat)\n")
    with pytest.raises(UnknownLabelError, match="'sphere'"):
        observations_from_evidence(SCHEMA, database.records)
    database = parse_evidence("hasShape(x,box)\nhasAffordance(x,to_fly)\n")
    with pytest.raises(UnknownLabelError, match="'to_fly'"):
        observations_from_evidence(SCHEMA, database.records)


_EVIDENCE_PIECES = st.sampled_from([
    "hasShape(x,box)", "isA(x,stationery)", "graspRegion(x,3-2)", "graspRegion(x,-1)", "!hasShape(x,box)", "0.5 ",
    "1.5 ", "---", "\n", "\r\n", " ", "//", "/*", "*/", "shape = {box, ball}", "(", ")", ",", "?", "x", "#include",
    "\x00", "é", "{", "}",
])


@settings(max_examples=300, deadline=None)
@given(st.lists(_EVIDENCE_PIECES, max_size=40).map("".join))
def test_any_text_gives_records_and_named_problems(text: str) -> None:
    database = parse_evidence(text, source="fuzz.db")
    for problem in database.skipped:
        assert problem.path == "fuzz.db" and problem.reason.startswith("line ")
    for record in database.records:
        assert all(0.0 <= t <= 1.0 for t in record.truth.values())
        assert all(record.truth[(p, v)] > 0.0 for p, values in record.facts.items() for v in values)
