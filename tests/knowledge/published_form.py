"""Evidence written in the form of the RA-L 2019 release's ``data.txt``, with made-up objects.

That form: one fact a line, every record about the constant ``x``, the seven predicates
``hasShape``, ``hasMaterial``, ``hasTexture``, ``isA``, ``hasAffordance``, ``graspRegion``,
``canBeFound``, records separated by ``---``; here also blank lines, ``//`` comments, CRLF
line ends and a trailing separator, which the format allows. The objects and their values are
invented: a few kinds, each with a usual affordance and region, and noise, so that the
attributes tell the affordance apart only in part (as in the real data).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

PREDICATES = ("hasShape", "hasMaterial", "hasTexture", "isA", "hasAffordance", "graspRegion", "canBeFound")

# kind -> (shape, material, texture, category, environment, affordances (first most usual), regions per affordance)
KINDS = {
    "jug": ("cylinder", "glass", "smooth", "vessel", "kitchen", ("to_pour", "to_contain"), {"to_pour": "2",
                                                                                             "to_contain": "1"}),
    "knife": ("long", "steel", "smooth", "blade", "kitchen", ("to_cut", "to_hand_over"), {"to_cut": "1",
                                                                                                "to_hand_over": "3"}),
    "pen": ("long", "plastic", "bumpy", "stationery", "office", ("to_write", "to_hand_over"), {"to_write": "3-2",
                                                                                             "to_hand_over": "2"}),
    "ball": ("sphere", "rubber", "bumpy", "toy", "bedroom", ("to_squeeze", "to_stack"), {"to_squeeze": "-1",
                                                                                        "to_stack": "2"}),
}


def published_records(n: int, *, seed: int = 0, noise: float = 0.15) -> list[dict[str, str]]:
    """``n`` records (predicate -> value), drawn with a seeded generator: a kind, its first
    affordance with probability 0.7 else its second, the region that goes with it, and each
    attribute swapped for another kind's with probability ``noise``."""
    rng = np.random.default_rng(seed)
    kinds = list(KINDS)
    out = []
    for _ in range(n):
        kind = KINDS[kinds[rng.integers(len(kinds))]]
        shape, material, texture, category, environment, affordances, regions = kind
        affordance = affordances[0] if rng.random() < 0.7 else affordances[1]
        values = [shape, material, texture, category, environment]
        for k in range(len(values)):
            if rng.random() < noise:
                values[k] = KINDS[kinds[rng.integers(len(kinds))]][k]
        out.append({"hasShape": values[0], "hasMaterial": values[1], "hasTexture": values[2], "isA": values[3],
                    "hasAffordance": affordance, "graspRegion": regions[affordance], "canBeFound": values[4]})
    return out


def published_text(records: list[dict[str, str]], *, crlf: bool = True, blank_lines: bool = True,
                   trailing_separator: bool = True, comment: bool = True) -> str:
    """The records in the release's form (see the module docstring)."""
    lines = ["// made-up objects in the published form"] if comment else []
    for k, record in enumerate(records):
        if k:
            lines.append("---")
            if blank_lines and k % 3 == 0:
                lines.append("")
        lines += [f"{p}(x,{record[p]})" for p in PREDICATES if p in record]
    if trailing_separator:
        lines.append("---")
    end = "\r\n" if crlf else "\n"
    return end.join(lines) + end


def write_published(path: Path, n: int = 120, *, seed: int = 0, **options) -> Path:
    path.write_bytes(published_text(published_records(n, seed=seed), **options).encode("ascii"))
    return path


def mln_text(records: list[dict[str, str]]) -> str:
    """A network in the form of a learnt pracmln file for the records: the declarations, then
    one formula per (shape, material, texture, affordance, region) and per (category,
    environment, affordance, region) combination seen, weighted by log-count (a stand-in for
    learnt weights, not pracmln's learning)."""
    from collections import Counter

    first = Counter((r["hasShape"], r["hasMaterial"], r["hasTexture"], r["hasAffordance"], r["graspRegion"])
                    for r in records)
    second = Counter((r["isA"], r["canBeFound"], r["hasAffordance"], r["graspRegion"]) for r in records)
    lines = ["", "// predicate declarations", "canBeFound(cluster,environment)", "graspRegion(cluster,region)",
             "hasAffordance(cluster,affordance)", "hasMaterial(cluster,material)", "hasShape(cluster,shape)",
             "hasTexture(cluster,texture)", "isA(cluster,category)", "", "// formulas"]
    for (s, m, t, a, g), n in first.items():
        lines.append(f"{np.log(n):.6f}    hasShape(?c,{s}) ^ hasMaterial(?c,{m}) ^ hasTexture(?c,{t}) ^ "
                     f"hasAffordance(?c,{a}) ^ graspRegion(?c,{g})")
    for (c, e, a, g), n in second.items():
        lines.append(f"{np.log(n):.6f}    isA(?c,{c}) ^ canBeFound(?c,{e}) ^ hasAffordance(?c,{a}) ^ "
                     f"graspRegion(?c,{g})")
    return "\n".join(lines) + "\n"
