"""What every cloud format reader returns, and the checks the readers share."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import CloudFormatError

__all__ = ["RawCloud", "XYZ", "FIRST_CONTENT_LINE", "as_colors_rgb", "check_not_text"]

XYZ = ("x", "y", "z")
"""The coordinate fields, in order."""

FIRST_CONTENT_LINE = re.compile(rb"^[ \t]*([^#\s][^\r\n]*)", re.MULTILINE)
"""First line of a text file that is neither blank nor a comment (group 1: its content)."""


@dataclass(frozen=True)
class RawCloud:
    """What a format reader returns, in file units.

    ``points`` (n, 3) and ``colors`` (n, 3) uint8 or None; ``fields`` every other per-point
    field; ``width`` x ``height`` the organised layout (height 1 when unorganised).
    """

    points: NDArray[np.float64]
    colors: NDArray[np.uint8] | None
    fields: dict[str, NDArray]
    width: int
    height: int
    viewpoint: NDArray[np.float64] | None = None  # tx ty tz qw qx qy qz


def as_colors_rgb(values: NDArray, path: Path, what: str) -> NDArray[np.uint8]:
    """``values`` as uint8 colors if every one is an integer 0-255, else a
    :class:`~affordgrasp.errors.CloudFormatError` naming ``path`` and ``what`` was read."""
    if values.dtype == np.uint8:
        return values
    with np.errstate(invalid="ignore"):  # NaN and inf are invalid colors, refused below
        valid = (values == np.round(values)) & (values >= 0) & (values <= 255)
    if not np.all(valid):
        bad = values[~valid].ravel()[0]
        raise CloudFormatError(f"{path}: malformed: expected {what} as integers 0-255, got {bad}")
    return values.astype(np.uint8)


_NUMBER_TEXT = b"0123456789.+-eE \t\r\nnaifNAIF"


def check_not_text(body: bytes, path: Path, encoding: str) -> None:
    """Refuse a binary payload made only of the characters of numbers in text: such a file is an
    ASCII one labelled binary, whose bytes would decode to confident nonsense."""
    if len(body) >= 16 and not body.translate(None, _NUMBER_TEXT):
        raise CloudFormatError(
            f"{path}: malformed: the {encoding} data is text (numbers and blanks); "
            "an ASCII file labelled binary?"
        )
