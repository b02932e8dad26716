"""What the data-set readers share: inspection reports, unreadable files, splits, folder listings.

A reader never stops at a file it cannot read: it records the file as :class:`Skipped`
and goes on. :class:`InspectReport` is the summary every ``inspect_*`` function returns,
:class:`Split` is what every split function returns.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Generic, TypeVar

from affordgrasp.errors import DatasetError

__all__ = ["InspectReport", "Skipped", "Split"]

T = TypeVar("T")


@dataclass(frozen=True)
class Skipped:
    """A file a reader could not use, and why.

    Attributes
    ----------
    path : str
        The file's path as found on disk.
    reason : str
        What was wrong with it ("expected X, got Y" where that fits; line numbers for text).
    """

    path: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        """``{"path": ..., "reason": ...}``."""
        return {"path": self.path, "reason": self.reason}


def _frozen(mapping: Mapping[str, int]) -> Mapping[str, int]:
    return MappingProxyType({str(k): int(v) for k, v in mapping.items()})


@dataclass(frozen=True)
class InspectReport:
    """Counts, labels and unreadable files of one data set.

    Attributes
    ----------
    format : str
        The data-set format name (``"washington"``, ``"mit67"``, ...).
    counts : Mapping[str, int]
        Named counts as they apply to the format (``images``, ``objects``, ``classes``,
        ``views``, ``rectangles_pos``, ``rectangles_neg``, ``records``...).
    labels : Mapping[str, int]
        Each label found and how many items carry it.
    skipped : tuple of Skipped
        Every file that could not be read, with the reason.
    """

    format: str
    counts: Mapping[str, int] = field(default_factory=dict)
    labels: Mapping[str, int] = field(default_factory=dict)
    skipped: tuple[Skipped, ...] = ()

    def __post_init__(self) -> None:
        # Read-only views so a frozen report cannot be changed through its mappings.
        object.__setattr__(self, "counts", _frozen(self.counts))
        object.__setattr__(self, "labels", _frozen(self.labels))
        object.__setattr__(self, "skipped", tuple(self.skipped))

    def to_dict(self) -> dict[str, Any]:
        """The JSON shape: ``{format, counts, labels, skipped: [{path, reason}, ...]}``."""
        return {
            "format": self.format,
            "counts": dict(self.counts),
            "labels": dict(self.labels),
            "skipped": [s.to_dict() for s in self.skipped],
        }


@dataclass(frozen=True)
class Split(Generic[T]):
    """A train/test partition of a data set's records (each record in exactly one part)."""

    train: tuple[T, ...]
    test: tuple[T, ...]


def list_folder(path: str | os.PathLike[str], skipped: list[Skipped] | None) -> list[os.DirEntry[str]]:
    """The folder's entries sorted by name, so reports read the same on every machine.

    A folder that cannot be listed (permissions, a vanished mount) is recorded in ``skipped``
    and reads as empty; with ``skipped=None`` (a data set's root) it is a :class:`DatasetError`.
    """
    try:
        with os.scandir(path) as entries:
            return sorted(entries, key=lambda e: e.name)
    except OSError as exc:
        reason = f"cannot list the folder: {exc.strerror or exc}"
        if skipped is None:
            raise DatasetError(f"{os.fspath(path)}: {reason}") from None
        skipped.append(Skipped(os.fspath(path), reason))
        return []
