"""Read-only, local, time-limited SPARQL over a knowledge base's graph.

A query is parsed with rdflib's SPARQL parser and its algebra inspected before anything is
evaluated. Refused, each with an :class:`~affordgrasp.errors.InputError` that names why:

* updates (``INSERT``, ``DELETE``, ``LOAD``, ``CLEAR``, ``DROP``, ``CREATE``, ``ADD``, ``MOVE``,
  ``COPY``): the knowledge base is only changed by fitting it or recording predictions;
* ``SERVICE``: rdflib would send the query to that endpoint over HTTP;
* ``FROM`` / ``FROM NAMED``: each names a graph that would have to be read from a file or the
  network, and the knowledge base is one graph;
* ``GRAPH``: the knowledge base has no named graphs;
* literals whose lexical form is not one of their XSD datatype (``"abc"^^xsd:integer``): they
  can match nothing in a knowledge base, which holds none (:func:`~affordgrasp.knowledge.store.load_graph`
  refuses them).

Evaluation runs in a child process (rdflib is pure Python: a thread could not be stopped) that
is killed when the time limit passes (:class:`~affordgrasp.errors.QueryTimeoutError`). As a
second line behind the checks above, the child is denied sockets, subprocesses and opening
files other than Python's own modules (an audit hook) and rdflib's loading of graphs; its
memory is capped (Linux), and it ends itself shortly after the time limit, or at once when
its parent dies (Linux), should the parent be unable to stop it. Errors raised while the query
is evaluated become :class:`~affordgrasp.errors.InputError`.

Results are plain JSON values (:func:`term_to_json`): IRIs in the ``ag:`` namespace as
``ag:name``, other IRIs in full, blank nodes as ``_:id``; integers as ``int``, ``xsd:double``,
``xsd:float`` and ``xsd:decimal`` as ``float`` (non-finite doubles as their XSD lexical form
``"NaN"``, ``"INF"``, ``"-INF"``, which JSON cannot hold as numbers), booleans as ``bool``; every
other literal (strings with or without a language tag, dates, times, durations, binary data,
unknown datatypes) as its lexical form.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
import math
import multiprocessing
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from affordgrasp.errors import InputError, QueryTimeoutError
from affordgrasp.knowledge.terms import INTEGER_TYPES, NAMESPACE, XSD, ill_typed, quiet_rdflib, show

__all__ = ["QueryOptions", "READ_ONLY_FORMS", "check_query", "parse_query", "query_graph", "term_to_json"]

# The query forms that only read, by the name of their algebra node, and how the user writes them.
READ_ONLY_FORMS: Mapping[str, str] = {"SelectQuery": "SELECT", "AskQuery": "ASK", "ConstructQuery": "CONSTRUCT",
                                      "DescribeQuery": "DESCRIBE"}
_UPDATE_KEYWORDS = {"Load": "LOAD", "Clear": "CLEAR", "Drop": "DROP", "Create": "CREATE", "Add": "ADD",
                    "Move": "MOVE", "Copy": "COPY", "InsertData": "INSERT DATA", "DeleteData": "DELETE DATA",
                    "DeleteWhere": "DELETE WHERE", "Modify": "DELETE/INSERT ... WHERE"}
# Algebra nodes a read-only query over one local graph cannot contain, and why. The patterns of
# EXISTS and NOT EXISTS stay as parsed until evaluation: GraphGraphPattern is GRAPH there.
_SERVICE = "SERVICE (it would send the query to another endpoint over the network)"
_GRAPH = "GRAPH (the knowledge base is one graph, with no named graphs)"
_REFUSED_PATTERNS = {"ServiceGraphPattern": _SERVICE, "Graph": _GRAPH, "GraphGraphPattern": _GRAPH}
_FLOAT_TYPES = frozenset(XSD + name for name in ("double", "float", "decimal"))
_BOOLEAN = XSD + "boolean"
# Rows travel from the worker in chunks of this many, so the parent can stop it between chunks.
_CHUNK_ROWS = 500
# How long a worker may take to start (spawned, it imports rdflib and unpickles the graph first).
_STARTUP_S = 120.0
# How long past its time limit a worker ends itself if its parent did not stop it.
_STOP_GRACE_S = 5.0


@dataclass(frozen=True)
class QueryOptions:
    """Limits of one query.

    Attributes
    ----------
    timeout_s : float
        Wall-clock seconds (> 0, finite) from the start of parsing to the last row; the query
        is stopped and :class:`~affordgrasp.errors.QueryTimeoutError` raised past it. 10 s
        stops runaway joins and leaves room for the largest honest query: every one of the
        shipped knowledge base's 23,578 triples (``SELECT * {?s ?p ?o}``) took 4.9 s on two
        shared, heavily loaded cores; a selective query takes well under a second.
    max_rows : int
        Most rows (>= 1) a query may return; more is refused with a hint to add ``LIMIT``,
        so a cartesian product cannot fill the memory of the process that asked for it.
    max_memory_mb : int
        Memory (MiB, >= 1) the evaluating process may add to what it starts with (where the
        platform can cap it: Linux); past it the query fails with an error. ``DISTINCT``,
        ``ORDER BY`` and grouping keep every solution in memory.
    """

    timeout_s: float = 10.0
    max_rows: int = 200_000
    max_memory_mb: int = 2048

    def __post_init__(self) -> None:
        t = self.timeout_s
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0.0 < float(t) < math.inf:
            raise InputError(f"expected a timeout as a finite number of seconds > 0, got {t!r}")
        for name in ("max_rows", "max_memory_mb"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"expected {name} as an integer >= 1, got {value!r}")
        object.__setattr__(self, "timeout_s", float(t))


def _default_namespaces() -> dict[str, str]:
    return {"ag": NAMESPACE, "rdfs": "http://www.w3.org/2000/01/rdf-schema#",
            "rdf": "http://www.w3.org/1999/02/22-rdf-syntax-ns#", "xsd": XSD}


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _update_keywords(text: str) -> list[str] | None:
    """The operations of ``text`` if it parses as a SPARQL update, else None."""
    from rdflib.plugins.sparql.parser import parseUpdate

    try:
        update = parseUpdate(text)
    except Exception:  # not an update either: the query's own parse error is the one to report
        return None
    return [_UPDATE_KEYWORDS.get(op.name, op.name) for op in update.request]


def _walk(node: Any) -> Iterator[Any]:
    """Every algebra node and term under ``node`` (iteratively: nesting depth is the user's)."""
    from rdflib.plugins.sparql.parserutils import CompValue

    stack, seen = [node], set()
    while stack:
        item = stack.pop()
        if isinstance(item, (CompValue, dict, list, tuple, set, frozenset)):
            if id(item) in seen:
                continue
            seen.add(id(item))
        yield item
        if isinstance(item, dict):  # CompValue is an OrderedDict
            stack.extend(item.values())
        elif isinstance(item, (list, tuple, set, frozenset)):
            stack.extend(item)


def check_query(query: Any) -> None:
    """Refuse a translated query (``rdflib.plugins.sparql.sparql.Query``) that is not read-only
    and local: :class:`InputError` naming the first offending part."""
    from rdflib import Literal
    from rdflib.plugins.sparql.parserutils import CompValue

    algebra = query.algebra
    if algebra.name not in READ_ONLY_FORMS:
        raise InputError(f"expected a {', '.join(READ_ONLY_FORMS.values())} query, got {algebra.name}")
    for clause in algebra.get("datasetClause") or ():
        keyword, iri = ("FROM NAMED", clause["named"]) if "named" in clause else ("FROM", clause["default"])
        raise InputError(f"expected a query of the knowledge base's own graph, got {keyword} <{iri}> "
                         "(another graph, which would be read from a file or the network)")
    for item in _walk(algebra):
        if isinstance(item, CompValue) and item.name in _REFUSED_PATTERNS:
            raise InputError(f"expected a query of the local knowledge base, got {_REFUSED_PATTERNS[item.name]}")
        if isinstance(item, Literal) and ill_typed(item):
            raise InputError(f"expected literals valid for their datatype, got {show(item)}")


def parse_query(text: str, namespaces: Mapping[str, str] | None = None) -> Any:
    """Parse and check a read-only SPARQL query; the translated rdflib ``Query``.

    Parameters
    ----------
    text : str
        The query. Prefixes ``ag:``, ``rdfs:``, ``rdf:`` and ``xsd:`` are predefined (its own
        ``PREFIX`` declarations win).
    namespaces : mapping of str to str, optional
        Prefixes to predefine instead.

    Raises
    ------
    InputError
        Not a query, an update, or a query that :func:`check_query` refuses.
    """
    from rdflib.plugins.sparql.algebra import translateQuery
    from rdflib.plugins.sparql.parser import parseQuery

    if not isinstance(text, str):
        raise InputError(f"expected a SPARQL query as text, got {type(text).__name__}")
    if not text.strip():
        raise InputError("expected a SPARQL query, got an empty text")
    with quiet_rdflib():
        try:
            parsed = parseQuery(text)
        except Exception as exc:  # pyparsing and rdflib errors share no base class
            operations = _update_keywords(text)
            if operations:
                raise InputError(f"expected a read-only query ({', '.join(READ_ONLY_FORMS.values())}), got an update "
                                 f"({', '.join(operations)})") from None
            raise InputError(f"expected a SPARQL query, got an error: {_first_line(exc)}") from None
        try:
            query = translateQuery(parsed, initNs=dict(namespaces or _default_namespaces()))
        except Exception as exc:  # unknown prefixes, bad aggregates ... surface from the translation
            raise InputError(f"expected a SPARQL query, got an error: {_first_line(exc)}") from None
    check_query(query)
    return query


def term_to_json(term: Any) -> str | int | float | bool | None:
    """An rdflib term of a result as a plain JSON value (the rules in the module's docstring)."""
    from rdflib import BNode, Literal, URIRef

    if term is None:
        return None
    if isinstance(term, URIRef):
        text = str(term)
        return "ag:" + text[len(NAMESPACE):] if text.startswith(NAMESPACE) else text
    if isinstance(term, BNode):
        return f"_:{term}"
    if isinstance(term, Literal) and term.datatype is not None and not ill_typed(term):
        datatype, value = str(term.datatype), term.value
        if datatype in INTEGER_TYPES and isinstance(value, int) and not isinstance(value, bool):
            return int(value)
        if datatype == _BOOLEAN and isinstance(value, bool):
            return value
        if datatype in _FLOAT_TYPES and value is not None:
            number = float(value)
            if math.isfinite(number):
                return number
            if datatype != XSD + "decimal":  # a decimal beyond the float range keeps its digits
                return "NaN" if math.isnan(number) else ("INF" if number > 0 else "-INF")
    return str(term)


def _rows(graph: Any, query: Any) -> Iterator[dict[str, Any]]:
    """Evaluate; the rows as JSON values. rdflib's ``Graph.query`` drops a solution that binds
    nothing (``SELECT ?x { OPTIONAL { ... } }`` with no match is one row, ?x unbound) and keeps
    every row in memory: its evaluator is used directly for neither."""
    from rdflib.plugins.sparql.evaluate import evalQuery

    result = evalQuery(graph, query, {})
    kind = result["type_"]
    if kind == "ASK":
        yield {"ask": bool(result["askAnswer"])}
        return
    if kind in ("CONSTRUCT", "DESCRIBE"):
        triples = sorted((tuple(term_to_json(t) for t in triple) for triple in result["graph"]),
                         key=lambda triple: tuple(str(t) for t in triple))
        for s, p, o in triples:
            yield {"subject": s, "predicate": p, "object": o}
        return
    variables = result["vars_"]
    for solution in result["bindings"]:
        yield {str(v): term_to_json(solution.get(v)) for v in variables}


def _audit(event: str, args: tuple[Any, ...]) -> None:
    """The worker's guard: no sockets, processes, or files other than Python modules."""
    if event.startswith(("socket.", "subprocess.", "os.exec", "os.spawn", "os.posix_spawn", "os.system",
                         "urllib.", "http.", "ftplib.", "smtplib.", "webbrowser.")):
        raise PermissionError(f"a knowledge-base query may not use the network or other programs ({event})")
    if event == "open":
        path, mode = args[0], args[1] if len(args) > 1 else "r"
        readable_code = isinstance(path, (str, bytes)) and str(path).endswith((".py", ".pyc", ".so")) \
            and mode in (None, "r", "rb")
        if not readable_code and not isinstance(path, int):
            raise PermissionError(f"a knowledge-base query may not open files ({path!r})")


@functools.cache
def _import_evaluator() -> None:
    """Import what parsing and evaluation import lazily, and parse once: in the parent, so each
    forked worker starts with rdflib's SPARQL grammar built and warm (half a second otherwise),
    and in a spawned one before the guard."""
    for module in ("rdflib.plugins.sparql.parser", "rdflib.plugins.sparql.algebra",
                   "rdflib.plugins.sparql.aggregates", "rdflib.plugins.sparql.evaluate",
                   "rdflib.plugins.sparql.operators"):
        importlib.import_module(module)
    parse_query("ASK { ?s ?p ?o FILTER(?o > 1) }")


def _die_with_parent() -> None:
    """Linux: the kernel kills the worker if the process that started it dies (SIGKILL, SIGTERM)."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)


def _limit_memory(budget_mb: int) -> None:
    """Cap the worker's address space at what it has now plus ``budget_mb`` (where the platform
    allows), so a runaway query ends in MemoryError rather than in the machine's OOM killer."""
    with contextlib.suppress(Exception):
        import resource

        with open("/proc/self/statm") as stream:
            in_use = int(stream.read().split()[0]) * resource.getpagesize()
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = in_use + budget_mb * 2**20
        if hard == resource.RLIM_INFINITY or limit <= hard:
            resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _worker(connection: Any, graph: Any, text: str, namespaces: Mapping[str, str] | None,
            options: QueryOptions) -> None:
    """Parse, check and evaluate in the child; send ("ready",), ("rows", [...])*, then ("done",),
    ("refused", message) or ("error", message)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the worker; Ctrl-C is its to handle
    # What the worker would print (tracebacks of generators closed by a MemoryError ...) is not
    # the user's to see: its outcome goes to the parent, which raises the library's error.
    sys.stderr = io.StringIO()
    _die_with_parent()
    if isinstance(graph, bytes):  # spawned: the graph comes pickled
        import pickle

        graph = pickle.loads(graph)
    _import_evaluator()
    import rdflib.plugins.sparql

    rdflib.plugins.sparql.SPARQL_LOAD_GRAPHS = False  # in this disposable process only: never fetch a graph
    _limit_memory(options.max_memory_mb)
    sys.addaudithook(_audit)
    if hasattr(signal, "setitimer"):
        # The worker's own end, should its parent be unable to stop it: SIGALRM's default action
        # ends the process, a little after the parent would have.
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_REAL, options.timeout_s + _STOP_GRACE_S)
    try:
        connection.send(("ready",))
        query = parse_query(text, namespaces)
        with quiet_rdflib():
            chunk = []
            for row in _rows(graph, query):
                chunk.append(row)
                if len(chunk) == _CHUNK_ROWS:
                    connection.send(("rows", chunk))
                    chunk = []
            connection.send(("rows", chunk))
        connection.send(("done",))
    except InputError as exc:
        connection.send(("refused", str(exc)))
    except MemoryError:
        connection.send(("error", f"it needed more than {options.max_memory_mb} MB of memory"))
    except BaseException as exc:  # whatever rdflib raises while evaluating becomes the library's error
        connection.send(("error", _first_line(exc)))
    finally:
        connection.close()


def _start_method() -> str:
    # fork starts at once with the graph already in memory; it is unsafe once the process has
    # threads (a lock held by one is copied held), and absent on some platforms: spawn then.
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def query_graph(graph: Any, text: str, options: QueryOptions = QueryOptions(), *,
                namespaces: Mapping[str, str] | None = None, start_method: str | None = None) -> list[dict[str, Any]]:
    """Run a read-only SPARQL query on an ``rdflib.Graph``, within ``options``' limits.

    Returns
    -------
    list of dict
        SELECT: one ``{variable: value}`` per row (unbound as None); ASK: ``[{"ask": bool}]``;
        CONSTRUCT and DESCRIBE: one ``{"subject", "predicate", "object"}`` per triple, sorted.
        Values as :func:`term_to_json` gives them.

    Raises
    ------
    InputError
        The query is not one (:func:`parse_query`), failed while it was evaluated, or has more
        than ``options.max_rows`` rows.
    QueryTimeoutError
        It ran past ``options.timeout_s``.
    """
    if not isinstance(options, QueryOptions):
        raise InputError(f"expected options as QueryOptions, got {type(options).__name__}")
    method = start_method or _start_method()
    _import_evaluator()
    context = multiprocessing.get_context(method)
    payload = graph
    if method != "fork":
        import pickle

        payload = pickle.dumps(graph)
    receiver, sender = context.Pipe(duplex=False)
    worker = context.Process(target=_worker, args=(sender, payload, text, namespaces, options), daemon=True,
                             name="affordgrasp-sparql")
    rows: list[dict[str, Any]] = []
    try:
        with warnings.catch_warnings():
            # Python >= 3.12 warns on fork beside threads; _start_method only forks without any.
            warnings.simplefilter("ignore", DeprecationWarning)
            worker.start()
        sender.close()
        # A spawned worker first imports the library and unpickles the graph: not the query's time,
        # which starts when it says it is ready.
        deadline = time.monotonic() + _STARTUP_S
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or not receiver.poll(remaining):
                raise QueryTimeoutError(f"expected a query that ends within {options.timeout_s:g} s, got one still "
                                        "running: bind more of its variables, add LIMIT, or allow it more time")
            try:
                message = receiver.recv()
            except EOFError:
                worker.join(1.0)
                raise InputError(f"expected the query to be evaluated, got its worker ended "
                                 f"(exit code {worker.exitcode}): it may have run out of memory") from None
            kind = message[0]
            if kind == "ready":
                deadline = time.monotonic() + options.timeout_s
                continue
            if kind == "done":
                return rows
            if kind == "refused":
                raise InputError(message[1])
            if kind == "error":
                raise InputError(f"the query failed while it was evaluated: {message[1]}")
            rows.extend(message[1])
            if len(rows) > options.max_rows:
                raise InputError(f"expected a query of at most {options.max_rows} rows, got more: add LIMIT "
                                 "or bind more of its variables")
    finally:
        if worker.is_alive():
            worker.kill()
        if worker.pid is not None:
            worker.join()
        receiver.close()
        with contextlib.suppress(Exception):
            worker.close()
