"""Argument checks shared across the library, so each is worded the same everywhere."""

from __future__ import annotations

from typing import Any

from affordgrasp.errors import InputError

__all__ = ["check_count"]


def check_count(value: Any, name: str, *, allow_none: bool = False) -> None:
    """Raise :class:`InputError` unless ``value`` is an integer >= 1 (or None, if allowed);
    ``bool`` is refused although it is an ``int``."""
    if allow_none and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"expected {name} as an integer >= 1{' or None' if allow_none else ''}, got {value!r}")
