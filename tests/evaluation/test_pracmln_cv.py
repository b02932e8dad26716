"""Cross-validation of the reasoners on a pracmln file, beside a frequency table and an MLN."""

from __future__ import annotations

from pathlib import Path

import pytest

from affordgrasp.datasets.pracmln import parse_evidence, read_evidence
from affordgrasp.errors import DatasetError, InputError
from affordgrasp.evaluation.pracmln_cv import cross_validate, holdout, score_table
from affordgrasp.knowledge.mln import parse_mln
from affordgrasp.knowledge.schema import Schema
from tests.knowledge.published_form import mln_text, published_records, published_text, write_published


def _data(tmp_path: Path, n: int = 200, seed: int = 0):
    database = read_evidence(write_published(tmp_path / "data.txt", n, seed=seed))
    facts = [(p, v) for r in database.records for (p, v), t in r.truth.items() if t > 0]
    return Schema.from_evidence(facts, name="data"), database.records


def test_k_fold_scores_every_labelled_record_once_and_is_seeded(tmp_path: Path) -> None:
    schema, records = _data(tmp_path)
    network = parse_mln(mln_text(published_records(200)))
    result = cross_validate(schema, records, folds=5, seed=1, mln=network)
    assert [s.method for s in result.scores] == ["bayes", "tree", "frequency", "mln-functional", "mln-declared"]
    assert all(s.n == len(records) == s.n_regions for s in result.scores)
    assert result.folds == 5 and result.protocol == "5-fold"
    for s in result.scores:
        assert 0.0 <= s.top1 <= s.top3 <= 1.0 and s.top1 <= s.pattern_top1 + 1e-12
        assert s.log_loss >= 0.0 and s.saw_test_records == s.method.startswith("mln-")
    assert cross_validate(schema, records, folds=5, seed=1, mln=network) == result
    assert cross_validate(schema, records, folds=5, seed=2).scores[0] != result.scores[0]
    # The attributes separate the kinds in part only: the first affordance's share is the ceiling.
    assert 0.5 < result.ceiling_top1 < 1.0


def test_the_knowledge_base_beats_the_pattern_table_on_noisy_patterns(tmp_path: Path) -> None:
    # With noise, many held-out patterns were never seen whole: the table falls back to the overall
    # counts, the knowledge base combines the attributes one by one.
    schema, records = _data(tmp_path, n=240, seed=5)
    result = holdout(schema, records, test_fraction=0.3, seed=0)
    bayes, table = result.score("bayes"), result.score("frequency")
    assert bayes.n == table.n == 72
    assert bayes.top1 >= table.top1 and bayes.top3 >= table.top3
    assert bayes.log_loss < table.log_loss
    assert bayes.region_top1 is not None and bayes.region_top1 >= 0.5


def test_records_without_affordance_are_counted_and_bad_settings_refused(tmp_path: Path) -> None:
    records = published_records(30)
    for k in (3, 7):
        del records[k]["hasAffordance"]
    database = parse_evidence(published_text(records))
    facts = [(p, v) for r in database.records for (p, v), t in r.truth.items() if t > 0]
    schema = Schema.from_evidence(facts)
    result = cross_validate(schema, database.records, folds=4)
    assert result.unlabelled == 2 and result.n_records == 28
    with pytest.raises(InputError, match="folds"):
        cross_validate(schema, database.records, folds=1)
    with pytest.raises(InputError, match="folds"):
        cross_validate(schema, database.records, folds=29)
    with pytest.raises(InputError, match="test_fraction"):
        holdout(schema, database.records, test_fraction=1.0)
    with pytest.raises(InputError, match="readings"):
        cross_validate(schema, database.records, folds=4, mln=parse_mln(mln_text(published_records(5))),
                       readings=("gibbs",))
    with pytest.raises(DatasetError, match="at least 2 records"):
        cross_validate(schema, database.records[3:4], folds=2)


def test_the_table_says_the_network_saw_the_held_out_records(tmp_path: Path) -> None:
    schema, records = _data(tmp_path, n=60)
    result = holdout(schema, records, mln=parse_mln(mln_text(published_records(60))), readings=("functional",))
    table = score_table(result)
    assert "saw every held-out record" in table.title
    assert [row[0] for row in table.rows] == ["bayes", "tree", "frequency", "mln-functional *"]
    assert "ceiling" in table.title and len(table.columns) == 7
