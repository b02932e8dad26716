"""Loading a knowledge-base file checks every stored setting and learnt object, refuses files
that are not Turtle in one line, and survives mutated files (hypothesis and a seeded mutator):
each ends in DatasetError or a knowledge base whose predictions are finite probabilities."""

from __future__ import annotations

import gzip
import math
import random
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.datasets.annotations import observations_from_annotations
from affordgrasp.errors import DatasetError
from affordgrasp.knowledge.evidence import Observation
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.knowledge.store import load_graph, load_kb, save_kb

SCHEMA = default_schema()
OBSERVATIONS = observations_from_annotations(SCHEMA)[:6]
runner = CliRunner()


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    kb = KnowledgeBase(SCHEMA).fit(OBSERVATIONS)
    path = save_kb(kb, tmp_path_factory.mktemp("kb") / "kb.ttl")
    return path.read_text(encoding="utf-8")


def _setting(text: str, key: str, value: str) -> str:
    """The file with ag:key's object replaced by ``value`` (Turtle source)."""
    changed, count = re.subn(rf"(ag:{key}) [^;.\n]+( [;.])", lambda m: f"{m.group(1)} {value}{m.group(2)}", text,
                             count=1)
    assert count == 1, key
    return changed


def _write(tmp_path, text: str, name: str = "kb.ttl"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# -- every stored setting ------------------------------------------------------------------------
BAD_SETTINGS = [
    ("smoothing", '"abc"', "a finite number in (0, 1e+06]"),
    ("smoothing", '"NaN"^^xsd:double', "finite number"),
    ("smoothing", '"INF"^^xsd:double', "finite number"),
    ("smoothing", "0.0", "(0, 1e+06]"),
    ("smoothing", "-1", "(0, 1e+06]"),
    ("smoothing", "1e300", "(0, 1e+06]"),
    ("smoothing", "true", "finite number"),
    ("smoothing", "ag:one", "finite number"),
    ("smoothing", "1.0, 2.0", "one ag:smoothing"),
    ("threshold", "0", "(0, 1]"),
    ("threshold", "1.5", "(0, 1]"),
    ("threshold", '"half"@en', "(0, 1]"),
    ("treeMinSamplesLeaf", "1e20", "an integer in [1, 2147483647]"),
    ("treeMinSamplesLeaf", "100000000000000000000", "an integer in [1, 2147483647]"),
    ("treeMinSamplesLeaf", "0", "an integer in [1, "),
    ("treeMinSamplesLeaf", "2.5", "an integer"),
    ("treeMinSamplesLeaf", '"2"', "an integer"),
    ("randomState", "-1", "an integer in [0, 4294967295]"),
    ("randomState", "4294967296", "an integer in [0, 4294967295]"),
    ("randomState", "1.0", "an integer"),
    ("unsureMargin", "2.0", "a number in [0, 1]"),
    ("unsureMargin", "-0.1", "a number in [0, 1]"),
    ("unsureMargin", '"abc"^^xsd:string', "a number in [0, 1]"),
    ("voteBayesFactor", "0.5", "a finite number >= 1"),
    ("voteBayesFactor", '"INF"^^xsd:double', "a finite number >= 1"),
    ("formatVersion", "2", "format 1"),
    ("formatVersion", "true", "format 1"),
    ("formatVersion", '"1"', "format 1"),
]


@pytest.mark.parametrize(("key", "value", "expected"), BAD_SETTINGS)
def test_every_setting_is_checked(tmp_path, saved, key, value, expected):
    path = _write(tmp_path, _setting(saved, key, value))
    with pytest.raises(DatasetError) as caught:
        load_kb(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: expected")
    assert f"ag:{key}" in message and expected in message


@pytest.mark.parametrize(("key", "value"), [("smoothing", '"0.5"^^xsd:decimal'), ("threshold", "1"),
                                            ("treeMinSamplesLeaf", '"3"^^xsd:int'), ("unsureMargin", "0"),
                                            ("voteBayesFactor", "1e300")])
def test_valid_settings_in_other_number_types(tmp_path, saved, key, value):
    kb = load_kb(_write(tmp_path, _setting(saved, key, value)))
    _assert_finite(kb)


def test_missing_settings(tmp_path, saved):
    for key in ("smoothing", "threshold", "treeMinSamplesLeaf", "randomState", "formatVersion"):
        text = re.sub(rf"\s*ag:{key} [^;.\n]+ ;", "", saved, count=1)
        assert text != saved
        with pytest.raises(DatasetError, match=f"expected ag:{key} on ag:kb, got none"):
            load_kb(_write(tmp_path, text))
    # Files written before predictions could be unsure: the defaults.
    text = re.sub(r"\s*ag:unsureMargin [^;.\n]+ ;", "", saved, count=1)
    assert load_kb(_write(tmp_path, text)).uncertainty.margin == 0.1


# -- every learnt object -------------------------------------------------------------------------
def _first_object(text: str, predicate: str, value: str) -> str:
    pattern = rf"(ag:object_0 a ag:Object ;(?:\n    [^\n]*)*?\n    ag:{predicate}) (\"(?:[^\"\\]|\\.)*\"|[^;.\n]+)"
    changed, count = re.subn(pattern, lambda m: f"{m.group(1)} {value}", text, count=1)
    assert count == 1, predicate
    return changed


@pytest.mark.parametrize(("predicate", "value", "match"), [
    ("affordancesJson", r'"{\"to_contain\": NaN}"', "truth in \\[0, 1\\]"),
    ("affordancesJson", r'"{\"to_contain\": 2.0}"', "truth in \\[0, 1\\]"),
    ("affordancesJson", r'"{\"to_contain\": true}"', "truth in \\[0, 1\\]"),
    ("affordancesJson", r'"[1, 2]"', "truth in \\[0, 1\\]"),
    ("affordancesJson", r'"{\"to_fly\": 1.0}"', "to_fly"),
    ("affordancesJson", r'"{\"to_contain\": 1e400}"', "truth in \\[0, 1\\]"),
    ("affordancesJson", r'"{not json"', "as JSON"),
    ("affordancesJson", '"' + "[" * 100000 + '"', "as JSON"),
    ("posteriorsJson", r'"{\"shape\": {\"p\": [NaN, 1.0], \"source\": \"x\"}}"', "probabilities"),
    ("posteriorsJson", r'"{\"shape\": {\"p\": [1e300, 1e308, 0, 0, 0], \"source\": \"x\"}}"', "probabilities"),
    ("posteriorsJson", r'"{\"shape\": {\"p\": [-0.5, 1.5, 0, 0, 0], \"source\": \"x\"}}"', "probabilities"),
    ("posteriorsJson", r'"{\"shape\": {\"p\": [0.5], \"source\": \"x\"}}"', "probabilities"),
    ("posteriorsJson", r'"{\"shape\": {\"p\": \"0.5\", \"source\": \"x\"}}"', "posteriorsJson"),
    ("posteriorsJson", r'"{\"shape\": {\"p\": [true, false]}}"', "posteriorsJson"),
    ("posteriorsJson", r'"{\"smell\": {\"p\": [1.0], \"source\": \"x\"}}"', "smell"),
    ("posteriorsJson", "42", "posteriorsJson"),
    ("index", "-1", "ag:index"),
    ("index", '"first"', "ag:index"),
    ("index", "1", "distinct ag:index"),
])
def test_every_learnt_object_is_checked(tmp_path, saved, predicate, value, match):
    path = _write(tmp_path, _first_object(saved, predicate, value))
    with pytest.raises(DatasetError, match=match) as caught:
        load_kb(path)
    assert str(caught.value).startswith(str(path))


@pytest.mark.parametrize(("value", "match"), [('"{not json"', "ag:schemaJson on ag:kb as JSON"),
                                            ('"' + "[" * 100000 + '"', "ag:schemaJson on ag:kb as JSON"),
                                            ("42", "ag:schemaJson on ag:kb as JSON|format"),
                                            ('"{}", "[]"', "one ag:schemaJson")])
def test_the_stored_schema_is_checked(tmp_path, saved, value, match):
    text, count = re.subn(r'ag:schemaJson "(?:[^"\\]|\\.)*"', lambda m: f"ag:schemaJson {value}", saved, count=1)
    assert count == 1
    with pytest.raises(DatasetError, match=match):
        load_kb(_write(tmp_path, text))


def test_a_knowledge_base_without_objects(tmp_path, saved):
    text = re.sub(r"ag:object_\d+ a ag:Object", "ag:thing a ag:Thing", saved)
    with pytest.raises(DatasetError, match="learnt objects"):
        load_kb(_write(tmp_path, text))


# -- files that are not Turtle -------------------------------------------------------------------
RDF_XML = """<?xml version="1.0"?>
<rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#" xmlns:ag="urn:affordgrasp:">
  <rdf:Description rdf:about="urn:affordgrasp:kb"><ag:smoothing>1.0</ag:smoothing></rdf:Description>
</rdf:RDF>
"""


@pytest.mark.parametrize(("content", "match"), [
    (RDF_XML.encode(), "got RDF/XML"),
    (b'{"@context": {}, "@id": "urn:affordgrasp:kb"}', "got JSON"),
    (gzip.compress(b"@prefix ag: <urn:affordgrasp:> ."), "binary data"),
    (b"\xff\xfe\x00a\x00b", "binary data"),
    (b"ag:kb a ag:KnowledgeBase .", "Turtle"),
    (b"@prefix ag: <urn:affordgrasp:> .\nag:kb a ", "Turtle, got a syntax error at line"),
    (b"\xe9t\xe9 <urn:a> <urn:b> .", "Turtle"),
    (b"", "knowledge base \\(ag:kb\\)"),
    (b"@prefix ag: <urn:affordgrasp:> .\n"
     b"ag:kb a ag:KnowledgeBase ; ag:weight \"abc\"^^<http://www.w3.org/2001/XMLSchema#double> .",
     'literals valid for their datatype, got "abc"\\^\\^xsd:double for ag:weight'),
])
def test_what_is_not_a_turtle_knowledge_base(tmp_path, content, match):
    path = tmp_path / "kb.data"
    path.write_bytes(content)
    with pytest.raises(DatasetError, match=match) as caught:
        load_graph(path)
    assert str(caught.value).startswith(str(path)) and "\n" not in str(caught.value)


def test_a_directory_is_not_a_knowledge_base(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        load_kb(tmp_path)


@pytest.mark.parametrize("command", [["kb", "query", "ASK {}"], ["kb", "explain", "--evidence", "EVIDENCE"]])
def test_cli_rdf_xml_kb_is_one_line(tmp_path, command):
    path = _write(tmp_path, RDF_XML, "kb.rdf")
    evidence = _write(tmp_path, "hasShape(a,box)\n", "e.db")
    args = [str(evidence) if a == "EVIDENCE" else a for a in command]
    result = runner.invoke(app, [*args, "--kb", str(path)])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert lines == [f"error: {path}: expected a knowledge base in Turtle, got RDF/XML"]


@pytest.mark.parametrize(("key", "value"), [("smoothing", '"abc"'), ("smoothing", '"NaN"^^xsd:double'),
                                            ("treeMinSamplesLeaf", "1e20"), ("randomState", "-1")])
def test_cli_bad_setting_is_one_line(tmp_path, saved, key, value):
    path = _write(tmp_path, _setting(saved, key, value))
    evidence = _write(tmp_path, "hasShape(a,box)\n", "e.db")
    result = runner.invoke(app, ["kb", "predict", "--kb", str(path), "--evidence", str(evidence), "--json"])
    assert result.exit_code == 3, result.output
    assert result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"error: {path}: expected ag:{key} as ")


# -- mutated files -------------------------------------------------------------------------------
def _assert_finite(kb: KnowledgeBase) -> None:
    """Predictions on learnt and empty observations are finite probabilities."""
    for observation in [item.observation for item in kb.training_[:3]] + [Observation({}, "nothing")]:
        for reasoner in ("bayes", "tree"):
            prediction = kb.predict(observation, reasoner=reasoner)
            values = [p for _, p in prediction.affordances] + [prediction.margin, prediction.entropy]
            assert all(math.isfinite(v) for v in values), (reasoner, prediction)
            assert all(0.0 <= p <= 1.0 for _, p in prediction.affordances)


def _load_or_refuse(tmp_path, text: str | bytes) -> None:
    path = tmp_path / "mutated.ttl"
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", "surrogatepass"))
    try:
        kb = load_kb(path)
    except DatasetError as exc:
        assert str(exc).startswith(str(path)) and "\n" not in str(exc)
        return
    _assert_finite(kb)


# Values that break numbers, strings and JSON: non-finite, huge, negative, wrong types.
NASTY = ["NaN", '"NaN"^^xsd:double', "INF", "1e300", "-1e300", "1e-320", "-1", "0", "-0.0", "1e20",
         "99999999999999999999999", '"abc"', "true", '""', "ag:nothing", '"1"^^xsd:integer', "2.5",
         '"\\u00e9t\\u00e9"', "[]", "()", "_:b0"]
JSON_NASTY = ["NaN", "Infinity", "-1", "1e400", "2", "true", "null", '\\"x\\"', "[]", "{}", "0.5, 0.5"]
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?(?![\w])")


def _mutate(text: str, rng: random.Random, steps: int) -> str:
    """Apply ``steps`` random mutations of the kinds a damaged or hand-edited file shows."""
    for _ in range(steps):
        kind = rng.randrange(7)
        if kind == 0 and text:  # truncate
            text = text[: rng.randrange(len(text))]
        elif kind == 1 and text:  # flip characters
            i = rng.randrange(len(text))
            flipped = rng.choice(['"', "\\", ";", ".", "{", "}", "0", "9", "-", "e", "é", "\x00", " ", "\n"])
            text = text[:i] + flipped + text[i + 1:]
        elif kind == 2:  # a number replaced by a nasty value (settings, indexes, JSON contents)
            numbers = list(NUMBER.finditer(text))
            if numbers:
                m = rng.choice(numbers)
                inside_json = text.rfind('"', 0, m.start()) > text.rfind("\n", 0, m.start())
                value = rng.choice(JSON_NASTY if inside_json else NASTY)
                text = text[:m.start()] + value + text[m.end():]
        elif kind == 3:  # duplicated line
            lines = text.split("\n")
            i = rng.randrange(len(lines))
            lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif kind == 4:  # deleted line
            lines = text.split("\n")
            del lines[rng.randrange(len(lines))]
            text = "\n".join(lines)
        elif kind == 5:  # a predicate renamed (a missing or unknown field)
            names = re.findall(r"ag:\w+", text)
            if names:
                old = rng.choice(names)
                text = text.replace(old, old + rng.choice(["X", "_", "é"]), 1)
        else:  # a learnt object's JSON emptied or nested deeply
            text = re.sub(r'ag:(posteriors|affordances)Json "(?:[^"\\]|\\.)*"',
                          lambda m: f'ag:{m.group(1)}Json "{rng.choice(["", "{}", "[" * 5000, "null"])}"', text,
                          count=1)
    return text


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 3))
def test_mutated_files_load_or_are_refused(tmp_path, saved, seed, steps):
    _load_or_refuse(tmp_path, _mutate(saved, random.Random(seed), steps))


@settings(max_examples=30, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.binary(max_size=64), where=st.floats(0.0, 1.0))
def test_bytes_spliced_into_files_load_or_are_refused(tmp_path, saved, data, where):
    raw = saved.encode("utf-8")
    i = int(where * len(raw))
    _load_or_refuse(tmp_path, raw[:i] + data + raw[i:])


@settings(max_examples=30, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(key=st.sampled_from(["smoothing", "threshold", "treeMinSamplesLeaf", "randomState", "unsureMargin",
                            "voteBayesFactor"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(lambda v: f'"{v!r}"^^xsd:double'),
                       st.integers(-2**70, 2**70).map(str),
                       st.decimals(allow_nan=False, allow_infinity=False, places=3)
                       .map(lambda d: f'"{d}"^^xsd:decimal'),
                       st.text(max_size=8).map(lambda t: '"' + t.replace("\\", "").replace('"', "") + '"')))
def test_any_setting_value_loads_or_is_refused(tmp_path, saved, key, value):
    _load_or_refuse(tmp_path, _setting(saved, key, value))


def test_the_class_prior_round_trips_and_older_files_keep_the_training_shares(tmp_path):
    from affordgrasp.datasets.annotations import builtin_knowledge_base
    from affordgrasp.knowledge.store import load_kb, save_kb

    kb = builtin_knowledge_base()
    path = save_kb(kb, tmp_path / "kb.ttl")
    assert load_kb(path).class_prior == kb.class_prior == "balanced"
    text = path.read_text(encoding="utf-8")
    lines = [line for line in text.splitlines() if "classPrior" not in line]
    assert len(lines) < len(text.splitlines())
    older = tmp_path / "older.ttl"
    older.write_text("\n".join(lines) + "\n", encoding="utf-8")
    assert load_kb(older).class_prior == "training"
    bad = tmp_path / "bad.ttl"
    bad.write_text(text.replace('ag:classPrior "balanced"', 'ag:classPrior "uniform"'), encoding="utf-8")
    with pytest.raises(DatasetError, match="classPrior"):
        load_kb(bad)
