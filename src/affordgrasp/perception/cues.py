"""Posteriors over the geometric attributes from the measures of an object's cloud.

:func:`~affordgrasp.geometry.cues.cloud_cues` measures an open cavity, flatness, elongation and
size; these sources turn each into a posterior over the schema attribute of that name, with
soft memberships (logistic ramps, in log units for ratios and lengths) and a cap on
confidence: one view of one object is never proof, and a wrong cue must cost the knowledge
base little. An unknown measure gives no posterior (None), so the knowledge base treats the
attribute as missing rather than guessing.

==========  =================================  ==========================================
attribute   entities                           measure
==========  =================================  ==========================================
cavity      open, none                         :attr:`CloudCues.cavity` (share seen through
                                               an opening)
proportion  flat, elongated, compact           :attr:`CloudCues.flatness`,
                                               :attr:`CloudCues.elongation`
size        small, hand_sized, large           :attr:`CloudCues.extent_m`
==========  =================================  ==========================================

Entities a source does not know get only the share that the cap leaves to every entity.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from affordgrasp.errors import InputError
from affordgrasp.geometry.cues import CloudCues
from affordgrasp.knowledge.evidence import AttributePosterior
from affordgrasp.knowledge.schema import Attribute
from affordgrasp.perception.sources import capped_posterior

__all__ = ["CueRules", "CUE_ATTRIBUTES", "cavity_from_cues", "proportion_from_cues", "size_from_cues"]

#: The attributes these sources speak of, each with the entities it knows.
CUE_ATTRIBUTES = {"cavity": ("open", "none"), "proportion": ("flat", "elongated", "compact"),
                  "size": ("small", "hand_sized", "large")}
_SOURCE = "cloud"


@dataclass(frozen=True)
class CueRules:
    """Soft rules from the cloud's measures to the geometric attributes.

    Every threshold is set from physical reasoning, never from any data set's results (an
    evaluation protocol may tune these declared settings inside its training folds). A ramp
    ``sigmoid((x - threshold) / scale)`` goes from 12 % to 88 % over two scales either side.

    Attributes
    ----------
    open_share, open_share_scale
        Share of the seen points seen through an opening from which a cavity is open: 6 %,
        scale 1.5 %. A closed object shows none (its line of sight never crosses its own
        outline; see :mod:`affordgrasp.geometry.cues`), and sensor noise or a dent leaves a
        stray point or two at most; an open container's inside fills a large part of a view
        from 30-60 degrees above (a cup's opening seen at 30 degrees is already a fifth of its
        outline), minus the rim's margin and the first 1.5 cm of its wall.
    cavity_cap
        Highest probability the cavity source gives: 0.85. One view can be fooled by what no
        rule sees (a figurine's hollow, a box's open flap, a shadow in the depth image).
    flat_ratio
        Smallest extent over largest below which an object is flat: 0.2, a fifth. A plate
        (2 cm on 25), a tray or a book lying down (3 on 20) are far below; a box of cereal
        (7 on 28) is on the border, which the ramp is for.
    elongated_ratio
        Largest extent over the middle one above which an object is elongated: 2.5. A knife
        or spoon (15-20 on 2-4 cm) or a bottle (30 on 7.5) are far above; a mug (10 on 8) or a
        book (20 on 15) far below. Elongated wins over flat (a knife is both).
    ratio_scale
        Ramp scale of both ratios in natural-log units: 0.15, i.e. ratios within about 15 %
        of a threshold are uncertain, the precision of extents measured from one view.
    small_extent_m
        Largest extent below which an object is small, metres: 0.08, the width of an adult
        palm; a small object is pinched between fingertips or lost in a closed hand.
    large_extent_m
        Largest extent above which an object is large, metres: 0.22, an adult hand's span
        (thumb to little finger); a larger object cannot be enclosed by one hand along its
        length and is held by a part, a handle or with two hands.
    extent_scale
        Ramp scale of the extent in natural-log units: 0.15 (hands differ by as much).
    proportion_cap, size_cap
        Highest probability those sources give: 0.9; extents are measured well, and the
        ramps carry the uncertainty at the borders.
    """

    open_share: float = 0.06
    open_share_scale: float = 0.015
    cavity_cap: float = 0.85
    flat_ratio: float = 0.2
    elongated_ratio: float = 2.5
    ratio_scale: float = 0.15
    small_extent_m: float = 0.08
    large_extent_m: float = 0.22
    extent_scale: float = 0.15
    proportion_cap: float = 0.9
    size_cap: float = 0.9

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
                raise InputError(f"expected {f.name} as a positive number, got {value!r}")
        for name in ("open_share", "cavity_cap", "flat_ratio", "proportion_cap", "size_cap"):
            if getattr(self, name) > 1.0:
                raise InputError(f"expected {name} in (0, 1], got {getattr(self, name)!r}")
        if self.elongated_ratio <= 1.0:
            raise InputError(f"expected elongated_ratio > 1, got {self.elongated_ratio!r}")
        if self.small_extent_m >= self.large_extent_m:
            raise InputError(f"expected small_extent_m < large_extent_m, got {self.small_extent_m!r} and "
                             f"{self.large_extent_m!r}")


def _ramp(x: float, threshold: float, scale: float) -> float:
    """sigmoid((x - threshold) / scale), in (0, 1)."""
    return float(0.5 * (1.0 + np.tanh(0.5 * (x - threshold) / scale)))


def _capped(attribute: Attribute, scores: dict[str, float], cap: float, reason: str) -> AttributePosterior | None:
    best = max(scores, key=scores.get)
    return capped_posterior(attribute, scores, cap, _SOURCE, f"{reason} -> {best}")


def _check(cues: CloudCues) -> None:
    if not isinstance(cues, CloudCues):
        raise InputError(f"expected CloudCues, got {type(cues).__name__}")


def cavity_from_cues(attribute: Attribute, cues: CloudCues, *,
                     rules: CueRules = CueRules()) -> AttributePosterior | None:
    """Posterior over ``open`` / ``none`` from the share of the view seen through an opening;
    None when the cavity is unknown (the view cannot show one) or the attribute has neither."""
    _check(cues)
    if cues.cavity is None:
        return None
    p_open = _ramp(cues.cavity, rules.open_share, rules.open_share_scale)
    depth = "" if cues.cavity_depth_m is None else f", {cues.cavity_depth_m * 100:.1f} cm below the rim"
    return _capped(attribute, {"open": p_open, "none": 1.0 - p_open}, rules.cavity_cap,
                   f"{cues.cavity:.0%} of the view seen through an opening{depth}")


def proportion_from_cues(attribute: Attribute, cues: CloudCues, *,
                         rules: CueRules = CueRules()) -> AttributePosterior | None:
    """Posterior over ``flat`` / ``elongated`` / ``compact`` from flatness and elongation
    (elongated ``e``, flat ``f (1 - e)``, compact ``(1 - f)(1 - e)``)."""
    _check(cues)
    elongated = _ramp(np.log(cues.elongation), np.log(rules.elongated_ratio), rules.ratio_scale)
    flat = 1.0 - _ramp(np.log(cues.flatness), np.log(rules.flat_ratio), rules.ratio_scale)
    extents = ", ".join(f"{e * 100:.1f}" for e in cues.extents_m)
    return _capped(attribute, {"flat": flat * (1.0 - elongated), "elongated": elongated,
                               "compact": (1.0 - flat) * (1.0 - elongated)}, rules.proportion_cap,
                   f"extents {extents} cm: flatness {cues.flatness:.2f}, elongation {cues.elongation:.2f}")


def size_from_cues(attribute: Attribute, cues: CloudCues, *, rules: CueRules = CueRules()) -> AttributePosterior | None:
    """Posterior over ``small`` / ``hand_sized`` / ``large`` from the largest extent."""
    _check(cues)
    log_extent = np.log(max(cues.extent_m, 1e-6))
    above_small = _ramp(log_extent, np.log(rules.small_extent_m), rules.extent_scale)
    large = _ramp(log_extent, np.log(rules.large_extent_m), rules.extent_scale)
    return _capped(attribute, {"small": 1.0 - above_small, "hand_sized": max(above_small - large, 0.0),
                               "large": large}, rules.size_cap, f"largest extent {cues.extent_m * 100:.1f} cm")
