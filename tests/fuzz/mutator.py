"""A seeded mutator of valid files: the damage real files suffer and hostile ones carry.

Every mutation is a pure function of the input bytes and a :class:`numpy.random.Generator`, so a
case is reproduced from its seed alone. The operations:

* ``truncate`` - cut the file at a random point (often inside the header or a number);
* ``flip`` - xor a few random bytes;
* ``splice`` - delete, duplicate or insert a run of bytes;
* ``number`` - replace a number written in the text (a header count, a size, a JSON value) by
  a hostile one: 0, negative, 2^31, 2^64, 10^12, 1e300, NaN, inf, a 400-digit integer, a word;
* ``binary_value`` - overwrite 4 or 8 bytes with a float32 / float64 NaN, inf or 1e300, or a huge
  integer;
* ``word`` - replace a name by a non-ASCII one, an empty one or a wrong type (``true``, ``[]``);
* ``line`` - duplicate (duplicated fields), drop or swap text lines.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable

import numpy as np

__all__ = ["HOSTILE_NUMBERS", "HOSTILE_WORDS", "MUTATIONS", "mutate"]

HOSTILE_NUMBERS: tuple[bytes, ...] = (
    b"0", b"1", b"-1", b"-400", b"2", b"3", b"255", b"256", b"65536", b"2147483648", b"4294967296",
    b"18446744073709551616", b"1000000000", b"1000000000000", b"1" + b"0" * 400, b"1e300", b"-1e300",
    b"1e-300", b"1e308", b"1e400", b"nan", b"NaN", b"inf", b"-inf", b"Infinity", b"1.5", b"-0.0",
    b"0x10", b"abc", b"", b"true", b"null", b"[]", b"1e20", b"5e22",
)
"""What a number in a text file may be replaced by."""

HOSTILE_WORDS: tuple[bytes, ...] = (
    "énergie".encode(), "名前".encode(), "\u202eevil".encode(), b"", b"x", b"y y", b"\x00", b"\xff\xfe",
    b"true", b"null", b"[]", b"{}", b'"', b"\\", b"#", b"---", b"?x", b"a b c d e f g h",
)
"""What a name in a text file may be replaced by."""

_NUMBER = re.compile(rb"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")
_WORD = re.compile(rb"[A-Za-z_][A-Za-z0-9_]*")
_BINARY_VALUES: tuple[bytes, ...] = tuple(
    [struct.pack(fmt, v) for fmt in ("<f", ">f", "<d", ">d")
     for v in (np.nan, np.inf, -np.inf, 1e300 if "d" in fmt else 3e38)]
    + [struct.pack("<Q", 2**64 - 1), struct.pack("<I", 2**32 - 1), struct.pack("<i", -400), struct.pack("<I", 2**31)]
)


def _truncate(data: bytes, rng: np.random.Generator) -> bytes:
    return data[: int(rng.integers(0, max(1, len(data))))]


def _flip(data: bytes, rng: np.random.Generator) -> bytes:
    if not data:
        return data
    out = bytearray(data)
    for _ in range(int(rng.integers(1, 9))):
        out[int(rng.integers(len(out)))] ^= int(rng.integers(1, 256))
    return bytes(out)


def _splice(data: bytes, rng: np.random.Generator) -> bytes:
    at = int(rng.integers(0, len(data) + 1))
    length = int(rng.integers(1, 65))
    kind = rng.integers(3)
    if kind == 0:
        return data[:at] + data[at + length:]
    if kind == 1:
        return data[:at] + data[at:at + length] * int(rng.integers(2, 4)) + data[at + length:]
    return data[:at] + rng.integers(0, 256, size=length, dtype=np.uint8).tobytes() + data[at:]


def _replace_match(data: bytes, pattern: re.Pattern[bytes], choices: tuple[bytes, ...],
                   rng: np.random.Generator) -> bytes:
    # Prefer the start of the file: headers and keys decide how the rest is read.
    window = data[: 4096] if rng.random() < 0.7 else data
    matches = list(pattern.finditer(window))
    if not matches:
        return _flip(data, rng)
    match = matches[int(rng.integers(len(matches)))]
    return data[: match.start()] + choices[int(rng.integers(len(choices)))] + data[match.end():]


def _number(data: bytes, rng: np.random.Generator) -> bytes:
    return _replace_match(data, _NUMBER, HOSTILE_NUMBERS, rng)


def _word(data: bytes, rng: np.random.Generator) -> bytes:
    return _replace_match(data, _WORD, HOSTILE_WORDS, rng)


def _binary_value(data: bytes, rng: np.random.Generator) -> bytes:
    value = _BINARY_VALUES[int(rng.integers(len(_BINARY_VALUES)))]
    if len(data) < len(value):
        return data + value
    # Binary payloads sit after the header: aim at the back half more often.
    high = len(data) - len(value) + 1
    low = min(len(data) // 2, high - 1) if rng.random() < 0.7 else 0
    at = int(rng.integers(low, high))
    return data[:at] + value + data[at + len(value):]


def _line(data: bytes, rng: np.random.Generator) -> bytes:
    lines = data.split(b"\n")
    if len(lines) < 2:
        return _splice(data, rng)
    # Header lines come first; pick among the first 40 most of the time.
    span = min(len(lines), 40) if rng.random() < 0.7 else len(lines)
    i, j = (int(k) for k in rng.integers(0, span, size=2))
    kind = rng.integers(3)
    if kind == 0:
        lines.insert(i, lines[i])
    elif kind == 1:
        del lines[i]
    else:
        lines[i], lines[j] = lines[j], lines[i]
    return b"\n".join(lines)


MUTATIONS: dict[str, Callable[[bytes, np.random.Generator], bytes]] = {
    "truncate": _truncate, "flip": _flip, "splice": _splice, "number": _number,
    "binary_value": _binary_value, "word": _word, "line": _line,
}
"""The operations by name."""

_WEIGHTS = np.array([1.0, 1.5, 1.0, 2.5, 1.5, 1.0, 1.5])


def mutate(data: bytes, rng: np.random.Generator, *, max_steps: int = 3) -> tuple[bytes, tuple[str, ...]]:
    """``data`` after 1 to ``max_steps`` random mutations, and their names in order."""
    names = list(MUTATIONS)
    steps = []
    for _ in range(int(rng.integers(1, max_steps + 1))):
        name = names[int(rng.choice(len(names), p=_WEIGHTS / _WEIGHTS.sum()))]
        data = MUTATIONS[name](data, rng)
        steps.append(name)
    return data, tuple(steps)
