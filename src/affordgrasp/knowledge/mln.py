"""A Markov logic network in pracmln's ``.mln`` format, as a reasoner with exact inference.

What is read
------------
``//`` and ``/* */`` comments; predicate declarations ``hasShape(cluster,shape)`` (a ``!``
after a domain, pracmln's functional mark, is accepted); domain declarations
``affordance = {to_cut, to_pour}``; weighted formulas ``-1.25  hasShape(?c,box) ^
hasAffordance(?c,to_stack)``: conjunctions of literals (``!`` negates), each over one variable
and one constant, every literal over the same variable -- the form a pracmln-learnt file has,
with ``+`` expansions already expanded.

Everything else is refused with its line: hard formulas (a trailing ``.``, an infinite weight),
disjunctions, implications, quantifiers, ``+?`` expansions, ``#`` directives, formulas over
several variables (they tie objects together, and exact inference would no longer be a sum per
object), undeclared predicates.

Inference
---------
Formulas over one constant make the network a product of independent per-object networks, so
exact inference for one object is a sum over the joint values of its query atoms: those of the
affordance predicate and (if the network has it) the region predicate. The evidence atoms are
closed-world (an atom the record does not state is false), as in pracmln's databases. Two
readings:

``"functional"``
    One affordance and one region per object (the reading the evidence's ``#unique`` and the
    data imply): the joint is over the (affordance, region) pairs, P(z, g) proportional to
    exp(sum of the weights of the formulas true at z, g). This is the informative one.
``"declared"``
    The atoms as declared: each ground query atom is a yes/no variable of its own. The sum is
    over the 2^n region atoms (n at most :data:`MAX_ENUMERATED_ATOMS`); given them, each
    affordance atom is independent (no formula has two affordance literals, which is checked)
    and is summed out in closed form. A learnt network whose unseen combinations have weight 0
    puts most affordance marginals near 0.5 in this reading.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DatasetError, InputError
from affordgrasp.knowledge.prediction import Contribution, Prediction, UncertaintyOptions, margin_and_entropy
from affordgrasp.knowledge.regions import RegionRanking

__all__ = ["MAX_ENUMERATED_ATOMS", "READINGS", "MLNAnswer", "MLNReasoner", "MarkovLogicNetwork", "mln_prediction",
           "parse_mln", "read_mln"]

READINGS = ("functional", "declared")
#: Most region atoms the declared reading sums over (2^16 joint values).
MAX_ENUMERATED_ATOMS = 16
_NAME = r"[A-Za-z0-9_'\-]+"
_DECLARATION_RE = re.compile(rf"({_NAME})\(\s*({_NAME}!?)\s*,\s*({_NAME}!?)\s*\)")
_DOMAIN_RE = re.compile(rf"({_NAME})\s*=\s*\{{(.*)\}}")
_LITERAL_RE = re.compile(rf"(!?)\s*({_NAME})\(\s*(\+?\??{_NAME})\s*,\s*(\+?\??{_NAME})\s*\)")
_WEIGHT_RE = re.compile(r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf)\s+(.*)")
_COMMENT_RE = re.compile(r"/\*.*?\*/|//[^\n]*", re.DOTALL)
_REFUSED = (("=>", "implications"), ("<=>", "equivalences"), (" v ", "disjunctions"), ("EXIST", "quantifiers"),
            ("FORALL", "quantifiers"))


@dataclass(frozen=True)
class Formula:
    """One weighted conjunction: literals ``(predicate, value, positive)`` and its text."""

    weight: float
    literals: tuple[tuple[str, str, bool], ...]
    text: str
    line: int


@dataclass(frozen=True)
class MLNAnswer:
    """The reasoner's answer for one object.

    ``affordances`` and ``regions`` are (value, probability) best first (regions: for the best
    affordance; empty without a region predicate); ``formula`` is the formula that added most
    to the best answer's score (None when no formula was true there), ``weight`` its weight.
    """

    affordances: tuple[tuple[str, float], ...]
    regions: tuple[tuple[str, float], ...]
    formula: str | None
    weight: float
    evidence_predicates: tuple[str, ...]


@dataclass(frozen=True)
class MarkovLogicNetwork:
    """A parsed network (build with :func:`parse_mln` or :func:`read_mln`).

    Attributes
    ----------
    predicates : Mapping[str, tuple of str]
        Declared predicate -> its two domains.
    domains : Mapping[str, tuple of str]
        Domain -> its constants: declared ones, then those the formulas use, in order.
    formulas : tuple of Formula
    source : str
    """

    predicates: Mapping[str, tuple[str, str]]
    domains: Mapping[str, tuple[str, ...]]
    formulas: tuple[Formula, ...]
    source: str = "<text>"

    def values(self, predicate: str) -> tuple[str, ...]:
        """The constants of ``predicate``'s value domain (empty if it is not declared)."""
        if predicate not in self.predicates:
            return ()
        return self.domains.get(self.predicates[predicate][1], ())

    def reasoner(self, *, affordance_predicate: str = "hasAffordance", region_predicate: str | None = "graspRegion",
                 reading: str = "functional", affordances: Sequence[str] = (),
                 regions: Sequence[str] = ()) -> MLNReasoner:
        """The compiled reasoner; ``affordances`` and ``regions`` add candidate values the network
        never names (they score as a value no formula favours)."""
        return MLNReasoner(self, affordance_predicate, region_predicate, reading, tuple(affordances), tuple(regions))


class _LineError(ValueError):
    pass


def _strip_weight_text(line: str) -> tuple[float | None, str]:
    m = _WEIGHT_RE.fullmatch(line)
    if m is None:
        return None, line
    return float(m.group(1)), m.group(2).strip()


def _parse_formula(body: str, weight: float, number: int, predicates: Mapping[str, tuple[str, str]]) -> Formula:
    if body.endswith("."):
        raise _LineError("expected weighted formulas, got a hard formula (trailing '.'): out of the exact class "
                         "read here")
    if not math.isfinite(weight):
        raise _LineError(f"expected a finite weight, got {weight} (a hard constraint)")
    padded = f" {body} "
    for token, what in _REFUSED:
        if token in padded:
            raise _LineError(f"expected conjunctions of literals, got {what} ({token.strip()!r})")
    if body.startswith("#"):
        raise _LineError(f"expected a formula, got the directive {body.split()[0]!r}")
    variables: set[str] = set()
    literals = []
    for part in body.split("^"):
        m = _LITERAL_RE.fullmatch(part.strip())
        if m is None:
            raise _LineError(f"expected literals 'pred(?c,value)' joined by '^', got {part.strip()!r}")
        negated, predicate, subject, value = m.groups()
        if "+" in subject or "+" in value:
            raise _LineError("expected '+' expansions already expanded (as in a learnt .mln), got "
                             f"{part.strip()!r}")
        if not subject.startswith("?") or value.startswith("?"):
            raise _LineError(f"expected a variable then a constant, 'pred(?c,value)', got {part.strip()!r}")
        if predicate not in predicates:
            raise _LineError(f"expected declared predicates, got {predicate!r}")
        variables.add(subject)
        literals.append((predicate, value, negated == ""))
    if len(variables) != 1:
        raise _LineError(f"expected formulas over one variable, got {', '.join(sorted(variables))}: they tie "
                         "objects together, out of the exact class read here")
    return Formula(weight, tuple(literals), body, number)


def parse_mln(text: str, *, source: str = "<text>") -> MarkovLogicNetwork:
    """Parse the text of a ``.mln`` file (module docstring); :class:`DatasetError` naming the
    line of the first thing out of the class read here."""
    clean = _COMMENT_RE.sub(lambda m: "\n" * m.group().count("\n"), text)
    if "/*" in clean:
        raise DatasetError(f"{source}: line {clean.count(chr(10), 0, clean.find('/*')) + 1}: expected '*/' "
                           "closing this comment, got the end of the file")
    predicates: dict[str, tuple[str, str]] = {}
    domains: dict[str, list[str]] = {}
    formulas: list[Formula] = []
    for number, raw in enumerate(clean.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        try:
            weight, body = _strip_weight_text(line)
            if weight is None:
                declaration = _DECLARATION_RE.fullmatch(line)
                domain = _DOMAIN_RE.fullmatch(line)
                if declaration is not None and "?" not in line:
                    name, first, second = declaration.groups()
                    predicates[name] = (first.rstrip("!"), second.rstrip("!"))
                elif domain is not None:
                    values = [v.strip() for v in domain.group(2).split(",") if v.strip()]
                    merged = domains.setdefault(domain.group(1), [])
                    merged.extend(v for v in values if v not in merged)
                elif line.startswith("#"):
                    raise _LineError(f"expected declarations and weighted formulas, got the directive "
                                     f"{line.split('{')[0].split()[0]!r}")
                elif line.endswith("."):
                    raise _LineError("expected weighted formulas, got a hard formula (trailing '.'): out of the "
                                     "exact class read here")
                elif "?" in line:
                    raise _LineError(f"expected a weight before the formula, got {line[:80]!r}")
                else:
                    raise _LineError(f"expected a declaration 'pred(dom,dom)', a domain 'd = {{a, b}}' or "
                                     f"'weight formula', got {line[:80]!r}")
            else:
                formulas.append(_parse_formula(body, weight, number, predicates))
        except _LineError as exc:
            raise DatasetError(f"{source}: line {number}: {exc}") from None
    for formula in formulas:
        for predicate, value, _ in formula.literals:
            merged = domains.setdefault(predicates[predicate][1], [])
            if value not in merged:
                merged.append(value)
    if not formulas:
        raise DatasetError(f"{source}: expected weighted formulas, got none")
    return MarkovLogicNetwork(predicates, {k: tuple(v) for k, v in domains.items()}, tuple(formulas), source)


def read_mln(path: str | Path) -> MarkovLogicNetwork:
    """Read a ``.mln`` file; :class:`DatasetError` if it is missing, unreadable or out of class."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{path}: expected a pracmln .mln file, got no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: expected a UTF-8 .mln file, got {exc}") from None
    return parse_mln(text, source=str(path))


class MLNReasoner:
    """A network compiled for queries on one affordance (and region) predicate.

    Evidence formulas are indexed by the atoms they test, so a record only looks at the few
    formulas its facts make true.
    """

    def __init__(self, network: MarkovLogicNetwork, affordance_predicate: str, region_predicate: str | None,
                 reading: str, affordances: tuple[str, ...], regions: tuple[str, ...]) -> None:
        from scipy import sparse

        if reading not in READINGS:
            raise InputError(f"expected a reading in {', '.join(READINGS)}, got {reading!r}")
        if affordance_predicate not in network.predicates:
            raise InputError(f"{network.source}: expected the affordance predicate {affordance_predicate!r} "
                             f"declared, got {', '.join(network.predicates)}")
        if region_predicate is not None and region_predicate not in network.predicates:
            region_predicate = None
        self.network, self.reading = network, reading
        self.affordance_predicate, self.region_predicate = affordance_predicate, region_predicate
        self.affordances = tuple(dict.fromkeys([*network.values(affordance_predicate), *affordances]))
        self.regions = (tuple(dict.fromkeys([*network.values(region_predicate), *regions]))
                        if region_predicate is not None else ("",))
        if not self.affordances:
            raise InputError(f"{network.source}: expected {affordance_predicate} values in the formulas, a domain "
                             "declaration or the candidates, got none")
        n_z, n_g = len(self.affordances), len(self.regions)
        if reading == "declared" and region_predicate is not None and n_g > MAX_ENUMERATED_ATOMS:
            raise InputError(f"{network.source}: expected at most {MAX_ENUMERATED_ATOMS} region atoms to sum "
                             f"over in the declared reading, got {n_g}")
        atoms: dict[tuple[str, str], int] = {}
        pos_rows, pos_cols, neg_rows, neg_cols = [], [], [], []
        truth = np.ones((len(network.formulas), n_z, n_g), dtype=bool)
        # Declared reading: per formula, its affordance literal (atom, polarity) and region literals.
        self._z_literal = np.full((len(network.formulas), 2), -1)
        self._g_literals: list[tuple[tuple[int, bool], ...]] = []
        z_index = {z: i for i, z in enumerate(self.affordances)}
        g_index = {g: i for i, g in enumerate(self.regions)}
        for f, formula in enumerate(network.formulas):
            g_literals = []
            for predicate, value, positive in formula.literals:
                if predicate == affordance_predicate:
                    mask = np.array([z == value for z in self.affordances])
                    truth[f] &= (mask if positive else ~mask)[:, None]
                    if self._z_literal[f, 0] >= 0:
                        if reading == "declared":
                            raise InputError(f"{network.source}: line {formula.line}: expected at most one "
                                             f"{affordance_predicate} literal per formula in the declared reading, "
                                             "got two")
                    self._z_literal[f] = (z_index[value], int(positive))
                elif predicate == region_predicate:
                    mask = np.array([g == value for g in self.regions])
                    truth[f] &= (mask if positive else ~mask)[None, :]
                    g_literals.append((g_index[value], positive))
                else:
                    index = atoms.setdefault((predicate, value), len(atoms))
                    (pos_rows if positive else neg_rows).append(f)
                    (pos_cols if positive else neg_cols).append(index)
            self._g_literals.append(tuple(g_literals))
        shape = (len(network.formulas), max(len(atoms), 1))
        self._atoms = atoms
        self._positive = sparse.csr_matrix((np.ones(len(pos_rows)), (pos_rows, pos_cols)), shape=shape)
        self._negative = sparse.csr_matrix((np.ones(len(neg_rows)), (neg_rows, neg_cols)), shape=shape)
        self._n_positive = np.asarray(self._positive.sum(axis=1)).ravel()
        # atom -> the formulas testing it, true (positive) or false (negative).
        by_positive, by_negative = self._positive.tocsc(), self._negative.tocsc()
        self._by_atom_positive = [by_positive.indices[by_positive.indptr[a]:by_positive.indptr[a + 1]]
                                  for a in range(shape[1])]
        self._by_atom_negative = [by_negative.indices[by_negative.indptr[a]:by_negative.indptr[a + 1]]
                                  for a in range(shape[1])]
        self._always = np.flatnonzero(self._n_positive == 0)  # formulas that need no fact to hold
        self._weights = np.array([f.weight for f in network.formulas])
        self._truth = truth.reshape(len(network.formulas), n_z * n_g)
        if reading == "declared":
            # Every joint value of the region atoms (C = 2^n rows), and whether each formula's
            # region literals hold in it, (C, n_formulas).
            n_atoms = n_g if region_predicate is not None else 0
            self._configs = ((np.arange(2 ** n_atoms)[:, None] >> np.arange(n_atoms)[None, :]) & 1).astype(bool)
            self._region_true = np.ones((len(self._configs), len(network.formulas)), dtype=bool)
            for f, literals in enumerate(self._g_literals):
                for g, positive in literals:
                    self._region_true[:, f] &= self._configs[:, g] == positive

    # -- evidence ----------------------------------------------------------------------------
    def active(self, facts: Iterable[tuple[str, str]]) -> NDArray[np.intp]:
        """Indexes of the formulas whose evidence literals the facts (closed world) make true."""
        present = sorted({self._atoms[a] for a in facts if a in self._atoms})
        n = len(self.network.formulas)
        if present:
            hits = np.bincount(np.concatenate([self._by_atom_positive[a] for a in present]), minlength=n)
            candidate = (hits == self._n_positive) & (self._n_positive > 0)
            candidate[self._always] = True
            violated = [self._by_atom_negative[a] for a in present]
            if violated:
                candidate[np.concatenate(violated)] = False
            return np.flatnonzero(candidate)
        return self._always.copy()

    def answer(self, facts: Mapping[tuple[str, str], float]) -> MLNAnswer:
        """Ranked affordances and regions for one record's facts ((predicate, value) -> truth).

        Raises
        ------
        InputError
            A truth strictly between 0 and 1: this reasoner reads hard evidence only.
        """
        soft = [f"{p}({v})={t:g}" for (p, v), t in facts.items() if 0.0 < t < 1.0]
        if soft:
            raise InputError(f"expected hard evidence (truth 0 or 1) for the MLN reasoner, got {', '.join(soft[:3])}")
        query = {self.affordance_predicate, self.region_predicate}
        active = self.active([a for a, t in facts.items() if t >= 1.0 and a[0] not in query])
        if self.reading == "functional":
            return self._functional(active)
        return self._declared(active)

    def _explain(self, active: NDArray[np.intp], cell: int) -> tuple[str | None, float, tuple[str, ...]]:
        true_here = active[self._truth[active, cell]]
        if not len(true_here):
            return None, 0.0, ()
        best = true_here[np.argmax(np.abs(self._weights[true_here]))]
        formula = self.network.formulas[best]
        query = {self.affordance_predicate, self.region_predicate}
        return formula.text, formula.weight, tuple(p for p, _, _ in formula.literals if p not in query)

    def _functional(self, active: NDArray[np.intp]) -> MLNAnswer:
        n_z, n_g = len(self.affordances), len(self.regions)
        score = self._weights[active] @ self._truth[active] if len(active) else np.zeros(n_z * n_g)
        score = score.reshape(n_z, n_g)
        joint = np.exp(score - score.max())
        joint /= joint.sum()
        p_z = joint.sum(axis=1)
        order = np.argsort(-p_z, kind="stable")
        best = order[0]
        p_g = joint[best] / joint[best].sum()
        g_order = np.argsort(-p_g, kind="stable")
        formula, weight, evidence = self._explain(active, best * n_g + g_order[0])
        regions = () if self.region_predicate is None else tuple((self.regions[i], float(p_g[i])) for i in g_order)
        return MLNAnswer(tuple((self.affordances[i], float(p_z[i])) for i in order), regions, formula, weight, evidence)

    def _declared(self, active: NDArray[np.intp]) -> MLNAnswer:
        from scipy.special import expit

        n_z = len(self.affordances)
        n_g = len(self.regions) if self.region_predicate is not None else 0
        configs = self._configs
        weighted = self._region_true[:, active] * self._weights[active]  # (C, n_active)
        atom, polarity = self._z_literal[active, 0], self._z_literal[active, 1]
        on, off = np.zeros((len(active), n_z)), np.zeros((len(active), n_z))
        has = atom >= 0
        on[np.flatnonzero(has & (polarity == 1)), atom[has & (polarity == 1)]] = 1.0
        off[np.flatnonzero(has & (polarity == 0)), atom[has & (polarity == 0)]] = 1.0
        energy_on, energy_off = weighted @ on, weighted @ off  # (C, n_z)
        constant = weighted[:, ~has].sum(axis=1)
        log_z = constant + np.logaddexp(energy_on, energy_off).sum(axis=1)
        posterior = np.exp(log_z - log_z.max())
        posterior /= posterior.sum()
        p_z = posterior @ expit(energy_on - energy_off)
        order = np.argsort(-p_z, kind="stable")
        regions: tuple[tuple[str, float], ...] = ()
        if n_g:
            p_g = posterior @ configs
            g_order = np.argsort(-p_g, kind="stable")
            regions = tuple((self.regions[i], float(p_g[i])) for i in g_order)
        cell = order[0] * len(self.regions) + (self.regions.index(regions[0][0]) if regions else 0)
        formula, weight, evidence = self._explain(active, cell)
        return MLNAnswer(tuple((self.affordances[i], float(p_z[i])) for i in order), regions, formula, weight, evidence)


def mln_prediction(reasoner: MLNReasoner, name: str, facts: Mapping[tuple[str, str], float], *,
                   threshold: float = 0.5, uncertainty: UncertaintyOptions = UncertaintyOptions()) -> Prediction:
    """The reasoner's answer as a :class:`~affordgrasp.knowledge.prediction.Prediction` (no ranked
    path; the contribution is the formula that added most to the best answer, by its weight,
    under the name of its evidence predicates joined by ``+``)."""
    answer = reasoner.answer(facts)
    affordances = answer.affordances
    holds = tuple(a for a, p in affordances if p >= threshold) or (affordances[0][0],)
    contributions = ()
    if answer.formula is not None:
        contributions = (Contribution("+".join(answer.evidence_predicates) or "formula", answer.weight,
                                      answer.formula),)
    margin, entropy = margin_and_entropy([p for _, p in affordances])
    regions = None
    if answer.regions:
        g = answer.regions
        regions = RegionRanking(affordances[0][0], g, (("formula", answer.weight),) if answer.formula else ())
    return Prediction(name, affordances, holds, (), contributions, f"mln-{reasoner.reading}", (), margin=margin,
                      entropy=entropy, unsure=margin < uncertainty.margin, unsure_margin=uncertainty.margin,
                      regions=regions)
