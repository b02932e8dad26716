"""SPARQL over the knowledge base: read-only and local, time-limited, every literal as JSON,
evaluation errors as the library's own; the same through ``affordgrasp kb query``."""

from __future__ import annotations

import json
import multiprocessing
import signal
import socket
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.datasets.annotations import observations_from_annotations
from affordgrasp.errors import InputError, QueryTimeoutError
from affordgrasp.knowledge import sparql
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.knowledge.schema import default_schema
from affordgrasp.knowledge.sparql import QueryOptions, parse_query, query_graph, term_to_json
from affordgrasp.knowledge.store import load_graph, query, save_kb

SCHEMA = default_schema()
runner = CliRunner()
# Three unbound triple patterns: |KB|^3 solutions, far more than any time limit allows.
CARTESIAN = "SELECT (COUNT(*) AS ?n) WHERE { ?a ?b ?c . ?d ?e ?f . ?g ?h ?i }"


@pytest.fixture(scope="module")
def kb_path(tmp_path_factory):
    kb = KnowledgeBase(SCHEMA).fit(observations_from_annotations(SCHEMA)[:10])
    return save_kb(kb, tmp_path_factory.mktemp("kb") / "kb.ttl")


@pytest.fixture(scope="module")
def graph(kb_path):
    return load_graph(kb_path)


@pytest.fixture()
def listener():
    """A local TCP port that records whether anything connected to it."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.settimeout(0.5)

    def connected() -> bool:
        try:
            conn, _ = server.accept()
        except (TimeoutError, socket.timeout):
            return False
        conn.close()
        return True

    yield server.getsockname()[1], connected
    server.close()


# -- read-only and local -------------------------------------------------------------------------
@pytest.mark.parametrize(("text", "keyword"), [
    ("LOAD <http://127.0.0.1:9/data.ttl>", "LOAD"),
    ("INSERT DATA { ag:a ag:b ag:c }", "INSERT DATA"),
    ("DELETE DATA { ag:kb a ag:KnowledgeBase }", "DELETE DATA"),
    ("DELETE WHERE { ?s ?p ?o }", "DELETE WHERE"),
    ("DELETE { ?s ?p ?o } INSERT { ?s ?p 1 } WHERE { ?s ?p ?o }", "DELETE/INSERT"),
    ("CLEAR ALL", "CLEAR"),
    ("DROP DEFAULT", "DROP"),
    ("CREATE GRAPH <urn:g>", "CREATE"),
    ("COPY DEFAULT TO <urn:g>", "COPY"),
    ("MOVE DEFAULT TO <urn:g>", "MOVE"),
    ("ADD DEFAULT TO <urn:g>", "ADD"),
])
def test_updates_are_refused_before_evaluation(text, keyword):
    with pytest.raises(InputError, match="read-only") as caught:
        parse_query(text)
    assert keyword in str(caught.value)


@pytest.mark.parametrize(("text", "match"), [
    ("SELECT * WHERE { SERVICE <http://127.0.0.1:9/sparql> { ?s ?p ?o } }", "SERVICE"),
    ("SELECT * WHERE { ?x a ag:Object OPTIONAL { SERVICE SILENT <http://127.0.0.1:9/> { ?x ?p ?o } } }", "SERVICE"),
    ("SELECT * FROM <file:///etc/hostname> WHERE { ?s ?p ?o }", "FROM <file:///etc/hostname>"),
    ("SELECT * FROM NAMED <http://127.0.0.1:9/g> WHERE { ?s ?p ?o }", "FROM NAMED"),
    ("ASK FROM <http://127.0.0.1:9/g> { ?s ?p ?o }", "FROM"),
    ("SELECT * WHERE { GRAPH ?g { ?s ?p ?o } }", "GRAPH"),
    ("SELECT * WHERE { GRAPH <http://127.0.0.1:9/g> { ?s ?p ?o } }", "GRAPH"),
    ("SELECT * WHERE { { SELECT ?s WHERE { GRAPH ?g { ?s ?p ?o } } } }", "GRAPH"),
    ("SELECT * WHERE { ?s ?p ?o FILTER EXISTS { GRAPH ?g { ?s ?p ?o } } }", "GRAPH"),
    ("SELECT * WHERE { ?s ?p ?o FILTER NOT EXISTS { SERVICE <http://127.0.0.1:9/> { ?s ?p ?o } } }", "SERVICE"),
    ('SELECT * WHERE { ?s ?p ?o FILTER NOT EXISTS { ?s ?p "x"^^xsd:double } }', "xsd:double"),
    ('SELECT * WHERE { ?s ?p "abc"^^xsd:integer }', 'abc"\\^\\^xsd:integer'),
    ('SELECT * WHERE { ?s ?p ?o FILTER(?o > "2020-13-01"^^xsd:date) }', "xsd:date"),
    ('ASK { ?s ag:unsure "maybe"^^xsd:boolean }', "xsd:boolean"),
])
def test_what_reaches_beyond_the_graph_is_refused(text, match):
    with pytest.raises(InputError, match=match):
        parse_query(text)


def test_service_sends_nothing_over_the_network(graph, listener):
    port, connected = listener
    with pytest.raises(InputError, match="SERVICE"):
        query_graph(graph, f"SELECT * WHERE {{ SERVICE <http://127.0.0.1:{port}/sparql> {{ ?s ?p ?o }} }}")
    assert not connected()


def test_the_worker_cannot_reach_the_network_even_past_the_checks(graph, listener, monkeypatch):
    # The audit hook behind the algebra checks: with the checks off, SERVICE reaches rdflib's
    # HTTP client, whose connection the worker's guard stops.
    port, connected = listener
    monkeypatch.setattr(sparql, "check_query", lambda query: None)
    with pytest.raises(InputError, match="network") as caught:
        query_graph(graph, f"SELECT * WHERE {{ SERVICE <http://127.0.0.1:{port}/sparql> {{ ?s ?p ?o }} }}",
                    start_method="fork")
    assert "evaluated" in str(caught.value)
    assert not connected()


def test_the_worker_cannot_open_files(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("42")
    sparql._audit("open", (str(tmp_path / "module.py"), "r", 0))  # reading Python modules is allowed
    for args in ((str(secret), "r", 0), (str(tmp_path / "new.py"), "w", 0), (str(secret).encode(), "rb", 0)):
        with pytest.raises(PermissionError, match="open files"):
            sparql._audit("open", args)
    with pytest.raises(PermissionError, match="network"):
        sparql._audit("socket.connect", (None, ("127.0.0.1", 80)))


def test_read_only_forms_are_answered(graph):
    assert query_graph(graph, "ASK { ag:shape_box a ag:Entity }") == [{"ask": True}]
    assert query_graph(graph, "ASK { ag:shape_box a ag:Relation }") == [{"ask": False}]
    constructed = query_graph(graph, "CONSTRUCT { ?a ag:named ?l } WHERE { ?a a ag:Attribute ; rdfs:label ?l }")
    assert constructed == sorted(({"subject": f"ag:attr_{a.name}", "predicate": "ag:named", "object": a.name}
                                  for a in SCHEMA.attributes), key=lambda t: t["subject"])
    described = query_graph(graph, "DESCRIBE ag:attr_shape")
    assert {"subject": "ag:attr_shape", "predicate": "ag:rank", "object": 0} in described
    assert all(t["subject"] == "ag:attr_shape" for t in described)
    ranks = query_graph(graph, "SELECT ?a ?r WHERE { ?a a ag:Attribute ; ag:rank ?r } ORDER BY ?r")
    assert ranks == [{"a": f"ag:attr_{a.name}", "r": i} for i, a in enumerate(SCHEMA.attributes)]


def test_a_solution_that_binds_nothing_is_still_a_row(graph):
    assert query_graph(graph, "SELECT ?x WHERE { OPTIONAL { ?a ag:noSuchPredicate ?x } }") == [{"x": None}]
    assert query_graph(graph, "SELECT (1/0 AS ?z) WHERE {}") == [{"z": None}]


def test_the_querys_own_prefix_wins(graph):
    rows = query_graph(graph, "PREFIX ag: <urn:other:> ASK { ag:shape_box a ?t }")
    assert rows == [{"ask": False}]


# -- time and size limits ------------------------------------------------------------------------
def test_a_cartesian_product_ends_in_a_timeout(graph):
    with pytest.raises(QueryTimeoutError, match="within 1 s"):
        query_graph(graph, CARTESIAN, QueryOptions(timeout_s=1.0))
    assert not [p for p in multiprocessing.active_children() if p.name == "affordgrasp-sparql"]


def test_too_many_rows_are_refused(graph):
    total = len(graph)
    assert len(query_graph(graph, "SELECT * WHERE { ?s ?p ?o }", QueryOptions(max_rows=total))) == total
    with pytest.raises(InputError, match="at most 10 rows.*LIMIT"):
        query_graph(graph, "SELECT * WHERE { ?s ?p ?o }", QueryOptions(max_rows=10))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the address-space cap is Linux's")
def test_a_query_past_its_memory_is_stopped(graph):
    # ORDER BY keeps every one of the |KB|^2 solutions before the first row.
    text = "SELECT ?a ?c ?f WHERE { ?a ?b ?c . ?d ?e ?f } ORDER BY ?a ?c ?f LIMIT 1"
    with pytest.raises(InputError, match="more than 16 MB of memory"):
        query_graph(graph, text, QueryOptions(timeout_s=120.0, max_memory_mb=16))


@pytest.mark.skipif(not hasattr(signal, "setitimer"), reason="the worker's own timer needs setitimer")
def test_a_worker_left_alone_ends_itself(graph, monkeypatch):
    # What happens when the parent cannot stop it (killed itself): the worker's timer ends it.
    # The timer is the query's time plus a grace the worker gives its parent; a shorter grace
    # (the forked worker inherits it) only shortens the wait for the same SIGALRM.
    monkeypatch.setattr(sparql, "_STOP_GRACE_S", 0.5)
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False)
    worker = context.Process(target=sparql._worker, args=(sender, graph, CARTESIAN, None, QueryOptions(timeout_s=0.5)))
    worker.start()
    sender.close()
    worker.join(60.0)
    alive = worker.is_alive()
    if alive:
        worker.kill()
        worker.join()
    receiver.close()
    assert not alive and worker.exitcode == -signal.SIGALRM


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), True, "10"])
def test_options_check_themselves(bad):
    with pytest.raises(InputError, match="timeout"):
        QueryOptions(timeout_s=bad)
    with pytest.raises(InputError, match="max_rows"):
        QueryOptions(max_rows=bad if not isinstance(bad, float) else 0)
    with pytest.raises(InputError, match="max_memory_mb"):
        QueryOptions(max_memory_mb=bad if not isinstance(bad, float) else 1.5)


def test_a_spawned_worker_answers_as_a_forked_one(graph):
    text = "SELECT ?a ?r WHERE { ?a a ag:Attribute ; ag:rank ?r } ORDER BY ?r"
    assert query_graph(graph, text, start_method="spawn") == query_graph(graph, text, start_method="fork")


# -- every literal as JSON -----------------------------------------------------------------------
LITERALS = [
    ("1.5", 1.5),                                       # xsd:decimal
    ("-0.25e0", -0.25),                                 # xsd:double
    ('"1e50"^^xsd:float', 1e50),
    ("42", 42),
    ("123456789012345678901234567890", 123456789012345678901234567890),
    ('"7"^^xsd:unsignedByte', 7),
    ("true", True),
    ('"0"^^xsd:boolean', False),
    ('"NaN"^^xsd:double', "NaN"),
    ('"INF"^^xsd:double', "INF"),
    ('"-INF"^^xsd:float', "-INF"),
    ('"1e400"^^xsd:decimal', "1e400"),  # beyond the float range: its digits
    ('"2020-01-31"^^xsd:date', "2020-01-31"),
    ('"2020-01-31T12:30:00Z"^^xsd:dateTime', "2020-01-31T12:30:00Z"),
    ('"12:30:00"^^xsd:time', "12:30:00"),
    ('"2020"^^xsd:gYear', "2020"),
    ('"P1DT2H"^^xsd:duration', "P1DT2H"),
    ('"P1Y2M"^^xsd:yearMonthDuration', "P1Y2M"),
    ('"AQID"^^xsd:base64Binary', "AQID"),
    ('"0102FF"^^xsd:hexBinary', "0102FF"),
    ('"anything"^^<urn:example:unknownType>', "anything"),
    ('"chat"@fr', "chat"),
    ('"plain"', "plain"),
    ('"http://example.org/x"^^xsd:anyURI', "http://example.org/x"),
    ("<http://example.org/x>", "http://example.org/x"),
    ("ag:shape_box", "ag:shape_box"),
]


@pytest.mark.parametrize(("literal", "expected"), LITERALS)
def test_every_literal_comes_out_as_json(graph, literal, expected):
    (row,) = query_graph(graph, f"SELECT ?x WHERE {{ BIND({literal} AS ?x) }}")
    value = row["x"]
    assert json.loads(json.dumps(value, allow_nan=False)) == expected
    assert type(value) is type(expected)


def test_computed_values_come_out_as_json(graph):
    (row,) = query_graph(graph, """SELECT (NOW() AS ?now) (BNODE() AS ?b) (STRUUID() AS ?u) (SUM(?w) AS ?sum)
                                   (xsd:dateTime("2021-01-01T00:00:00") - xsd:dateTime("2020-01-01T00:00:00") AS ?d)
                                   WHERE { ?r ag:weight ?w }""")
    json.dumps(row, allow_nan=False)
    assert isinstance(row["now"], str) and row["now"][:4].isdigit()
    assert row["b"].startswith("_:") and len(row["u"]) == 36
    assert isinstance(row["sum"], float) and row["sum"] > 0.0
    assert row["d"] == "P366D"


def test_term_to_json_of_nothing():
    assert term_to_json(None) is None


# -- errors while evaluating ---------------------------------------------------------------------
@pytest.mark.parametrize("text", [
    "SELECT (SUM(?l) AS ?s) WHERE { ?x rdfs:label ?l }",             # labels are not numbers
    "SELECT * WHERE { ?x ag:rank ?r } ORDER BY (?r / 0)",            # ordering by errors
    "SELECT (SUBSTR('abc', 1e300) AS ?x) WHERE {}",
])
def test_errors_while_evaluating_are_the_librarys(graph, text):
    with pytest.raises(InputError, match="failed while it was evaluated"):
        query_graph(graph, text)


def test_graph_past_the_checks_is_still_the_librarys_error(graph, monkeypatch):
    monkeypatch.setattr(sparql, "check_query", lambda query: None)
    with pytest.raises(InputError, match="failed while it was evaluated"):
        query_graph(graph, "SELECT * WHERE { GRAPH ?g { ?s ?p ?o } }", start_method="fork")


@pytest.mark.parametrize("text", ["SELEC nothing", "", "SELECT ?x WHERE { ?x nope:p ?y }", "SELECT (1 AS ?x ?y) {}",
                                  "SELECT * WHERE " + "{" * 3000 + "}" * 3000])
def test_what_is_not_a_query(graph, text):
    with pytest.raises(InputError, match="SPARQL"):
        query_graph(graph, text)


# -- through the command line --------------------------------------------------------------------
def _cli(kb_path, *args):
    return runner.invoke(app, ["kb", "query", "--kb", str(kb_path), *args])


def test_cli_gives_every_literal_type_in_json(kb_path):
    text = "SELECT " + " ".join(f"({lit} AS ?v{i})" for i, (lit, _) in enumerate(LITERALS)) + " WHERE {}"
    result = _cli(kb_path, "--json", text)
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == [{f"v{i}": expected for i, (_, expected) in enumerate(LITERALS)}]


def test_cli_decimal_of_the_report(kb_path):
    result = _cli(kb_path, "--json", "SELECT (1.5 AS ?x) WHERE {}")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == [{"x": 1.5}]


@pytest.mark.parametrize(("text", "code", "match"), [
    ("SELECT * WHERE { SERVICE <http://127.0.0.1:9/sparql> { ?s ?p ?o } }", 3, "SERVICE"),
    ("SELECT * WHERE { GRAPH ?g { ?s ?p ?o } }", 3, "GRAPH"),
    ('SELECT * WHERE { ?s ?p "abc"^^xsd:integer }', 3, "xsd:integer"),
    ("SELECT (SUM(?l) AS ?s) WHERE { ?x rdfs:label ?l }", 3, "evaluated"),
    ("LOAD <file:///etc/hostname>", 3, "LOAD"),
    (CARTESIAN, 4, "within 1 s"),
])
def test_cli_errors_are_one_line(kb_path, text, code, match):
    result = _cli(kb_path, "--timeout", "1", text)
    assert result.exit_code == code, result.output
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and match in lines[0], result.stderr


@pytest.mark.parametrize("timeout", ["0", "-3", "nan", "inf"])
def test_cli_refuses_a_bad_timeout(kb_path, timeout):
    result = _cli(kb_path, "--timeout", timeout, "ASK {}")
    assert result.exit_code == 3 and "timeout" in result.stderr


def test_cli_describe_as_a_table(kb_path):
    result = _cli(kb_path, "DESCRIBE ag:attr_shape")
    assert result.exit_code == 0, result.output
    assert "ag:attr_shape" in result.stdout and "ag:rank" in result.stdout


def test_the_store_query_keeps_its_signature(kb_path):
    assert query(kb_path, "ASK { ag:kb a ag:KnowledgeBase }", timeout_s=5.0) == [{"ask": True}]


# -- mutated queries -----------------------------------------------------------------------------
SEED_QUERIES = [
    "SELECT ?name ?w WHERE { ?o a ag:Object ; rdfs:label ?name . ?r ag:from ?e ; ag:weight ?w } LIMIT 5",
    "ASK { ag:shape_box a ag:Entity }",
    "CONSTRUCT { ?a ag:named ?l } WHERE { ?a a ag:Attribute ; rdfs:label ?l }",
    "SELECT (AVG(?w) AS ?m) (COUNT(?r) AS ?n) WHERE { ?r ag:weight ?w } GROUP BY ?r LIMIT 3",
]
SPLICES = [" SERVICE <http://127.0.0.1:9/> { ?s ?p ?o } ", " GRAPH ?g { ?s ?p ?o } ", " FROM <file:///etc/hostname> ",
           "LOAD <http://127.0.0.1:9/x> ; ", " BIND('1e400'^^xsd:decimal AS ?big) ", ' "abc"^^xsd:integer ',
           " BIND(STRDT('x', <urn:t>) AS ?t) ", " BIND('NaN'^^xsd:double AS ?nan) ", " FILTER(?w > 'a') ",
           " { ", " } ", " ?o ", " ORDER BY ?w ", " DESCRIBE ", " BIND(?w / 0 AS ?z) ", "(", ")", "\\", '"', "é"]


@settings(max_examples=15, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(base=st.sampled_from(SEED_QUERIES), cuts=st.lists(st.tuples(st.floats(0.0, 1.0), st.sampled_from(SPLICES)),
                                                        min_size=1, max_size=3))
def test_mutated_queries_answer_or_are_refused(graph, base, cuts):
    text = base
    for where, piece in cuts:
        i = int(where * len(text))
        text = text[:i] + piece + text[i:]
    try:
        rows = query_graph(graph, text, QueryOptions(timeout_s=5.0))
    except (InputError, QueryTimeoutError) as exc:
        assert "\n" not in str(exc)
        return
    json.dumps(rows, allow_nan=False)  # plain JSON values only
    for row in rows:
        assert all(v is None or isinstance(v, (str, int, float, bool)) for v in row.values())
