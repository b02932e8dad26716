"""RDF terms as the knowledge base reads and reports them: the ``ag:`` namespace, XSD number
types, literals that are not valid for their datatype, terms as messages show them, and rdflib
parsing without rdflib's own log lines (the callers raise the library's errors instead)."""

from __future__ import annotations

import contextlib
import json
import logging
import warnings
from collections.abc import Iterator
from typing import Any

__all__ = ["NAMESPACE", "XSD", "INTEGER_TYPES", "NUMBER_TYPES", "ill_typed", "not_turtle", "parse_error",
           "quiet_rdflib", "short", "show"]

NAMESPACE = "urn:affordgrasp:"
XSD = "http://www.w3.org/2001/XMLSchema#"
INTEGER_TYPES = frozenset(XSD + name for name in (
    "integer", "int", "long", "short", "byte", "nonNegativeInteger", "positiveInteger", "negativeInteger",
    "nonPositiveInteger", "unsignedLong", "unsignedInt", "unsignedShort", "unsignedByte"))
NUMBER_TYPES = INTEGER_TYPES | {XSD + "double", XSD + "float", XSD + "decimal"}


@contextlib.contextmanager
def quiet_rdflib() -> Iterator[None]:
    """Silence rdflib's own warnings (a traceback per ill-typed literal, "does not look like a
    valid URI" ...) while it parses: the callers report what matters as the library's errors."""
    logger = logging.getLogger("rdflib")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def ill_typed(literal: Any) -> bool:
    """Whether an ``rdflib.Literal``'s lexical form is not one of its XSD datatype
    (``"abc"^^xsd:integer``). rdflib's SPARQL parser leaves ``Literal.ill_typed`` unset (None):
    the literal is then rebuilt to have it computed."""
    from rdflib import Literal

    if literal.datatype is None:
        return False
    if literal.ill_typed is None:
        with quiet_rdflib():
            return bool(Literal(str(literal), datatype=literal.datatype).ill_typed)
    return bool(literal.ill_typed)


def not_turtle(head: bytes) -> str | None:
    """The kind of file its first bytes show, when it is plainly not Turtle; else None."""
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if text.startswith((b"<?xml", b"<rdf:RDF", b"<RDF")):
        return "RDF/XML"
    if text.startswith((b"{", b"[")):
        return "JSON (JSON-LD?)"
    if b"\x00" in head:
        return "binary data"
    return None


def parse_error(exc: Exception) -> str:
    """One line for an rdflib parse error: its line and reason when the parser gives them."""
    why, line = getattr(exc, "_why", None), getattr(exc, "lines", None)
    if isinstance(why, str) and isinstance(line, int):
        return f"a syntax error at line {line + 1}: {why}"
    text = str(exc).strip()
    return f"a parse error: {text.splitlines()[0] if text else type(exc).__name__}"


def short(term: Any) -> str:
    """An IRI as messages name it: ``ag:name``, ``xsd:name`` or ``<iri>``."""
    text = str(term)
    if text.startswith(NAMESPACE):
        return "ag:" + text[len(NAMESPACE):]
    return "xsd:" + text[len(XSD):] if text.startswith(XSD) else f"<{text}>"


def show(term: Any) -> str:
    """A term as messages show it: ``"abc"^^xsd:double``, ``"x"``, ``ag:name``."""
    from rdflib import Literal

    if isinstance(term, Literal):
        text = json.dumps(str(term), ensure_ascii=False)
        return f"{text}^^{short(term.datatype)}" if term.datatype is not None else text
    return short(term)
