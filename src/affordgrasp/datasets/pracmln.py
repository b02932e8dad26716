"""Evidence databases in pracmln's ``.db`` text format, read as per-entity records.

What pracmln's documentation (its "Database/Evidence files" section) and its parser allow,
and what this reader does with it:

* ``//`` line comments and ``/* ... */`` block comments; blank lines: ignored.
* ``---`` alone on a line separates independent databases (a separator before any
  evidence is ignored, as pracmln does).
* Ground literals, one per line: ``hasShape(cup1,cylinder)`` (true) and
  ``!hasShape(cup1,box)`` (false).
* Soft evidence: a truth value in [0, 1] before the atom, ``0.7 hasShape(cup1,box)``
  (before a negated atom it is the truth of the negation: ``0.7 !p(a,b)`` gives 0.3).
* Domain declarations ``shape = {box, cylinder}``: kept in ``domains``.

Rejected, with the line number: ``#include`` (needs a pracmln project to resolve),
Alchemy's unknown literals ``?p(a,b)``, variables (arguments starting with ``?``),
unbalanced parentheses, truth values outside [0, 1], a repeated atom with another truth,
and predicates whose arity is not 2 -- a record is ``predicate(entity,value)``. A
rejected line drops the database (``---`` block) it is in; the rest of the file is kept.

Each database yields one :class:`EvidenceRecord` per entity (first argument), in order
of first appearance; :func:`observations_from_evidence` turns records into the knowledge
base's labelled observations. Any predicate over an entity and a value is read: the schema
(:meth:`~affordgrasp.knowledge.schema.Schema.from_evidence`) says what it means. Line endings
may be LF or CRLF.

Bounded resources: files larger than :data:`MAX_EVIDENCE_BYTES` together are refused before
they are read, and more than :data:`MAX_EVIDENCE_RECORDS` records (counted by their ``---``
separators before parsing, and as entities are found) are refused too. A record of the RA-L
2019 release's form takes about 3.5 KB parsed (100,000 of them: 330 MB above the interpreter's
own), so the defaults keep a read under about 0.5 GB; a million-record file is refused up front.
"""

from __future__ import annotations

import hashlib
import logging
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from affordgrasp.datasets._inspect import InspectReport, Skipped
from affordgrasp._checks import check_count
from affordgrasp.errors import DatasetError, UnknownLabelError
from affordgrasp.knowledge.evidence import AttributePosterior, LabelledObservation, Observation
from affordgrasp.knowledge.schema import Attribute, Schema

__all__ = ["MAX_EVIDENCE_BYTES", "MAX_EVIDENCE_RECORDS", "EvidenceDatabase", "EvidenceRecord", "inspect_pracmln",
           "observations_from_evidence", "parse_evidence", "read_evidence", "source_digest", "unlabelled_records"]

logger = logging.getLogger(__name__)

_SEPARATOR = "---"
#: Largest evidence file read, bytes (the RA-L 2019 release is 111 KB for 703 records).
MAX_EVIDENCE_BYTES = 64 * 2**20
#: Most records read from one call (see the module docstring for the memory this takes).
MAX_EVIDENCE_RECORDS = 100_000
_NAME = r"[A-Za-z0-9_'\-]+"
_ATOM_RE = re.compile(rf"(!?)({_NAME})\((.*)\)")
_DOMAIN_RE = re.compile(rf"({_NAME})\s*=\s*\{{(.*)\}}")
_CONSTANT_RE = re.compile(_NAME)
_PLAIN_ATOM_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_'\-]*)\(([A-Za-z0-9_'\-]+),([A-Za-z0-9_'\-]+)\)")
_ARITY = 2
# Block comments first, so a "//" inside one does not end it early.
_COMMENT_RE = re.compile(r"/\*.*?\*/|//[^\n]*", re.DOTALL)


@dataclass(frozen=True)
class EvidenceRecord:
    """The evidence about one entity in one database.

    Attributes
    ----------
    entity : str
        The first argument of the atoms (``cup1`` in ``hasShape(cup1,cylinder)``).
    facts : Mapping[str, tuple of str]
        Predicate -> values with a truth above 0, in file order.
    truth : Mapping[(str, str), float]
        (predicate, value) -> truth in [0, 1] of every atom given, negated ones (0.0)
        included; plain literals are 1.0.
    source : str
        The file (or text label) the record was read from.
    database : int
        Index (from 0) of the ``---``-separated database in ``source``.
    """

    entity: str
    facts: Mapping[str, tuple[str, ...]]
    truth: Mapping[tuple[str, str], float]
    source: str
    database: int


@dataclass(frozen=True)
class EvidenceDatabase:
    """Records, declared domains and rejected lines of one or more ``.db`` files."""

    paths: tuple[Path, ...]
    records: tuple[EvidenceRecord, ...]
    domains: Mapping[str, tuple[str, ...]]
    skipped: tuple[Skipped, ...]


class _LineError(ValueError):
    pass


def _strip_comments(text: str) -> tuple[str, int | None]:
    """Text without comments (line numbers kept) and the line of an unclosed ``/*``."""
    clean = _COMMENT_RE.sub(lambda m: "\n" * m.group().count("\n"), text)
    unclosed = clean.find("/*")
    if unclosed < 0:
        return clean, None
    return clean[:unclosed], clean.count("\n", 0, unclosed) + 1


def _parse_atom(text: str) -> tuple[bool, str, tuple[str, ...]]:
    if text.count("(") != 1 or text.count(")") != 1 or not text.endswith(")"):
        raise _LineError(f"expected one balanced 'predicate(entity,value)', got {text!r}")
    m = _ATOM_RE.fullmatch(text)
    if m is None:
        raise _LineError(f"expected 'predicate(entity,value)', got {text!r}")
    args = tuple(a.strip() for a in m.group(3).split(","))
    if any(a.startswith("?") for a in args):
        raise _LineError(f"expected ground atoms (no ?variables) in a database, got {text!r}")
    if any(_CONSTANT_RE.fullmatch(a) is None for a in args):
        raise _LineError(f"expected constants of letters, digits, _ - ' in {text!r}")
    if len(args) != _ARITY:
        raise _LineError(f"expected predicate(entity,value) with 2 arguments, got {len(args)} "
                         f"in {text!r}")
    return m.group(1) == "", m.group(2), args


def _parse_line(line: str) -> tuple:
    """("atom", predicate, entity, value, truth) or ("domain", name, constants)."""
    plain = _PLAIN_ATOM_RE.fullmatch(line)
    if plain is not None:  # most lines: a true atom without blanks, read in one match
        return ("atom", plain.group(1), plain.group(2), plain.group(3), 1.0)
    if line.startswith("#include"):
        raise _LineError("expected evidence, got #include (not supported here)")
    if line.startswith("?"):
        raise _LineError(f"expected a known literal, got the unknown literal {line!r}")
    if "{" in line or "}" in line:
        m = _DOMAIN_RE.fullmatch(line)
        values = tuple(v.strip() for v in m.group(2).split(",")) if m else ()
        if m is None or any(_CONSTANT_RE.fullmatch(v) is None for v in values):
            raise _LineError(f"expected a domain declaration 'name = {{A, B}}', got {line!r}")
        return ("domain", m.group(1), values)
    truth, atom = 1.0, line
    if line[0].isdigit():
        number, _, atom = line.partition(" ")
        try:
            truth = float(number)
        except ValueError:
            raise _LineError(f"expected a truth value before the atom, got {number!r}") from None
        if not 0.0 <= truth <= 1.0:
            raise _LineError(f"expected a truth value in [0, 1], got {truth}")
    # Like pracmln, blanks inside an atom carry no meaning.
    atom = atom.replace(" ", "").replace("\t", "")
    positive, predicate, (entity, value) = _parse_atom(atom)
    # A negated atom gets the complement, as in pracmln ("0.7 !p(a,b)" is p(a,b) at 0.3).
    return ("atom", predicate, entity, value, truth if positive else 1.0 - truth)


def _check_record_count(count: int, max_records: int, source: str) -> None:
    if count > max_records:
        raise DatasetError(f"{source}: expected at most {max_records} evidence records, got {count} or more "
                           "(split the file, or raise max_records knowing each takes about 3.5 KB)")


def parse_evidence(text: str, *, source: str = "<text>", max_records: int = MAX_EVIDENCE_RECORDS) -> EvidenceDatabase:
    """Parse the text of one ``.db`` file (see the module docstring for the syntax).

    Raises
    ------
    DatasetError
        More than ``max_records`` records (refused from the count of ``---`` separators
        before parsing, and while parsing for databases of several entities).
    """
    check_count(max_records, "max_records")
    _check_record_count(text.count(f"\n{_SEPARATOR}"), max_records, source)
    skipped: list[Skipped] = []
    clean, unclosed = _strip_comments(text)
    if unclosed is not None:
        skipped.append(Skipped(source, f"line {unclosed}: expected '*/' closing this comment, "
                                       "got the end of the file; the rest was ignored"))
    domains: dict[str, list[str]] = {}
    records: list[EvidenceRecord] = []
    block: list[tuple[int, tuple]] = []
    block_index = 0
    bad_block = False

    def close_block() -> None:
        nonlocal block, block_index, bad_block
        if not bad_block:
            for _, (kind, *rest) in block:
                if kind == "domain":
                    merged = domains.setdefault(rest[0], [])
                    merged.extend(v for v in rest[1] if v not in merged)
            atoms = [p for _, p in block if p[0] == "atom"]
            records.extend(_records(atoms, source, block_index))
            _check_record_count(len(records), max_records, source)
        if block or bad_block:
            block_index += 1
        block, bad_block = [], False

    seen: dict[tuple[str, str, str], float] = {}
    for number, raw in enumerate(clean.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line == _SEPARATOR:
            close_block()
            seen = {}
            continue
        try:
            parsed = _parse_line(line)
            if parsed[0] == "atom":
                key = parsed[1:4]
                if key in seen and seen[key] != parsed[4]:
                    raise _LineError(f"expected one truth per atom, got {parsed[4]} after "
                                     f"{seen[key]} for {parsed[1]}({parsed[2]},{parsed[3]})")
                seen[key] = parsed[4]
        except _LineError as exc:
            skipped.append(Skipped(source, f"line {number}: {exc}; its database was dropped"))
            bad_block = True
            continue
        block.append((number, parsed))
    close_block()
    return EvidenceDatabase((), tuple(records),
                            MappingProxyType({k: tuple(v) for k, v in domains.items()}),
                            tuple(skipped))


def _records(atoms: list[tuple], source: str, database: int) -> list[EvidenceRecord]:
    facts: dict[str, dict[str, list[str]]] = {}
    truths: dict[str, dict[tuple[str, str], float]] = {}
    for _, predicate, entity, value, truth in atoms:
        truths.setdefault(entity, {})[(predicate, value)] = truth
        entity_facts = facts.setdefault(entity, {})
        if truth > 0.0 and value not in entity_facts.get(predicate, []):
            entity_facts.setdefault(predicate, []).append(value)
    return [EvidenceRecord(entity,
                           MappingProxyType({p: tuple(v) for p, v in facts[entity].items()}),
                           MappingProxyType(truths[entity]), source, database)
            for entity in truths]


def source_digest(paths: Iterable[Path]) -> str:
    """SHA-256 (hex) of the files' bytes, in order (one file: the usual ``sha256sum``)."""
    digest = hashlib.sha256()
    paths = list(paths)
    for path in paths:
        data = Path(path).read_bytes()
        if len(paths) == 1:
            return hashlib.sha256(data).hexdigest()
        digest.update(hashlib.sha256(data).digest())
    return digest.hexdigest()


def read_evidence(path: Path, *, max_bytes: int = MAX_EVIDENCE_BYTES,
                  max_records: int = MAX_EVIDENCE_RECORDS) -> EvidenceDatabase:
    """Read a ``.db`` file, or every ``*.db`` file under a directory (sorted by path).

    Any file name is read when ``path`` names a file (the RA-L 2019 release calls its evidence
    ``data.txt``).

    Raises
    ------
    DatasetError
        ``path`` is missing, or is a directory without ``.db`` files; the files hold more than
        ``max_bytes`` bytes or ``max_records`` records (refused before parsing).
    """
    check_count(max_bytes, "max_bytes")
    check_count(max_records, "max_records")
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.rglob("*.db") if p.is_file())
        if not files:
            raise DatasetError(f"{path}: expected pracmln evidence files *.db, got none")
    elif path.is_file():
        files = [path]
    else:
        raise DatasetError(f"{path}: expected a pracmln .db file or a directory of them, "
                           "got nothing (no such path)")
    total = sum(f.stat().st_size for f in files)
    if total > max_bytes:
        raise DatasetError(f"{path}: expected at most {max_bytes} bytes of evidence, got {total} "
                           "(split the file, or raise max_bytes)")
    records: list[EvidenceRecord] = []
    domains: dict[str, list[str]] = {}
    skipped: list[Skipped] = []
    for file in files:
        try:
            text = file.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            skipped.append(Skipped(str(file), f"expected a UTF-8 text file, got {exc}"))
            continue
        _check_record_count(len(records) + 1, max_records, str(file))
        parsed = parse_evidence(text, source=str(file), max_records=max_records - len(records))
        records.extend(parsed.records)
        skipped.extend(parsed.skipped)
        for name, values in parsed.domains.items():
            merged = domains.setdefault(name, [])
            merged.extend(v for v in values if v not in merged)
    logger.info("read %d evidence records from %d file(s) (%d problems)", len(records), len(files),
                len(skipped))
    return EvidenceDatabase(tuple(files), tuple(records),
                            MappingProxyType({k: tuple(v) for k, v in domains.items()}),
                            tuple(skipped))


def inspect_pracmln(path: Path, *, verify: bool = False) -> InspectReport:
    """Count records, facts and predicates; labels are ``predicate=value`` with counts.

    Every file is always parsed in full, so ``verify`` (taken for the same call as the
    image data sets) changes nothing.
    """
    database = read_evidence(path)
    labels = Counter(f"{predicate}={value}" for record in database.records
                     for predicate, values in record.facts.items() for value in values)
    counts = {
        "files": len(database.paths),
        "databases": len({(r.source, r.database) for r in database.records}),
        "records": len(database.records),
        "facts": sum(len(r.truth) for r in database.records),
        "predicates": len({p for r in database.records for p, _ in r.truth}),
        "entities": len({r.entity for r in database.records}),
    }
    return InspectReport("pracmln", counts, dict(sorted(labels.items())), database.skipped)


def _posterior_from_truths(attribute: Attribute, truths: Mapping[str, float], where: str,
                           index: Mapping[str, int]) -> AttributePosterior | None:
    """Soft evidence -> distribution: the given truths, with what is left of 1 shared among the
    entities not mentioned (explicitly false ones get 0). ``index``: entity -> position."""
    if all(t == 1.0 for t in truths.values()):
        # Hard facts (the usual case): equal mass on the stated values, built without the checks
        # a posterior from elsewhere needs.
        p = np.zeros(len(attribute.entities))
        p[[index[e] for e in truths]] = 1.0 / len(truths)
        return AttributePosterior.trusted(attribute.name, attribute.entities, p, "evidence",
                                          f"{where}: " + ", ".join(f"{e}=1" for e in truths))
    p = np.array([truths.get(e, np.nan) for e in attribute.entities])
    given = ~np.isnan(p)
    total = float(np.nansum(p))
    if total <= 0.0 and not np.any(~given):
        return None  # every entity is said to be false: no usable evidence
    if total < 1.0 and np.any(~given):
        p[~given] = (1.0 - total) / np.count_nonzero(~given)
    else:
        p[~given] = 0.0
    p = p / p.sum()
    facts = ", ".join(f"{e}={truths[e]:g}" for e in attribute.entities if e in truths)
    return AttributePosterior(attribute.name, attribute.entities, p, "evidence", f"{where}: {facts}")


def observations_from_evidence(schema: Schema, records: Iterable[EvidenceRecord]) -> list[LabelledObservation]:
    """One labelled observation per evidence record, in order.

    Attributes a record does not mention are missing; a value outside the schema raises
    :class:`UnknownLabelError` naming it; the schema's region predicate gives the record's grasp
    regions (``LabelledObservation.regions``); predicates the schema does not know are ignored
    with one warning listing them.
    """
    ignored: set[str] = set()
    out = []
    region = schema.region
    indexes: dict[str, dict[str, int]] = {}
    for record in records:
        where = f"{record.source} database {record.database} entity {record.entity!r}"
        by_predicate: dict[str, dict[str, float]] = {}
        for (predicate, value), truth in record.truth.items():
            by_predicate.setdefault(predicate, {})[value] = truth
        posteriors = {}
        affordances: dict[str, float] = {}
        regions: dict[str, float] = {}
        for predicate, truths in by_predicate.items():
            if predicate == schema.affordance_predicate or (region is not None and predicate == region.predicate):
                allowed = schema.affordances if predicate == schema.affordance_predicate else region.entities
                kind = "affordances" if predicate == schema.affordance_predicate else "grasp regions"
                unknown = sorted(set(truths) - set(allowed))
                if unknown:
                    raise UnknownLabelError(f"{where}: expected {kind} in {', '.join(allowed)}, "
                                            f"got unknown {', '.join(map(repr, unknown))}")
                (affordances if predicate == schema.affordance_predicate else regions).update(truths)
                continue
            attribute = schema.attribute_of_predicate(predicate)
            if attribute is None:
                ignored.add(predicate)
                continue
            unknown = sorted(set(truths) - set(attribute.entities))
            if unknown:
                raise UnknownLabelError(f"{where}: expected {attribute.name} in {', '.join(attribute.entities)}, "
                                        f"got unknown {', '.join(map(repr, unknown))}")
            if attribute.name not in indexes:
                indexes[attribute.name] = {e: i for i, e in enumerate(attribute.entities)}
            posterior = _posterior_from_truths(attribute, truths, where, indexes[attribute.name])
            if posterior is not None:
                posteriors[attribute.name] = posterior
        out.append(LabelledObservation(Observation(posteriors, record.entity), affordances, regions))
    if ignored:
        logger.warning("ignored predicates the schema %r does not know: %s", schema.name, ", ".join(sorted(ignored)))
    return out


def unlabelled_records(schema: Schema, records: Sequence[EvidenceRecord]) -> list[str]:
    """Where each record that states no affordance (none with a truth above 0) is, in order:
    ``"FILE database N entity 'x'"``. Such records cannot be learnt from."""
    return [f"{r.source} database {r.database} entity {r.entity!r}" for r in records
            if not r.facts.get(schema.affordance_predicate)]
