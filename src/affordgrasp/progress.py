"""The progress callback that long-running functions of the package accept.

A function taking ``progress: Progress | None`` calls ``progress(stage, done, total)`` in the
calling process each time a unit of work finishes:

* ``stage`` names the work in a few words (``"extracting features"``, ``"predicting"``), so
  one callback can draw one bar per stage of a job that has several;
* ``done`` is the number of units of that stage finished so far, from 1, and never decreases
  within a stage;
* ``total`` is the number of units the stage has (``done == total`` once it is complete).

The callback's return value is ignored; an exception it raises propagates to the caller, which
stops the work (a way to interrupt it).
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["Progress"]

Progress = Callable[[str, int, int], None]
"""Called as ``progress(stage, done, total)``: ``done`` of ``total`` units of ``stage`` finished."""
