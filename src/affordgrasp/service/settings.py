"""The service's settings, checked once, and its bearer token."""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from pathlib import Path

from affordgrasp.errors import InputError

__all__ = ["POOLS", "MODELS", "ServiceSettings", "read_token"]

POOLS = ("process", "thread")
"""Where the CPU work runs: worker processes with the models loaded in each (the default: the
pipeline holds the GIL for much of a request, so threads do not run two at once), or threads."""

MODELS = ("shipped", "none")
"""The attribute heads served: the shipped model, or none (the label-free sources alone)."""


@dataclass(frozen=True)
class ServiceSettings:
    """How the service runs.

    Attributes
    ----------
    host, port
        Where it listens; the loopback interface unless told otherwise.
    workers
        Requests computed at once (one pool worker each).
    queue
        Requests admitted to wait for a worker beyond those; one more is answered 503 with
        ``Retry-After``.
    max_body_bytes
        Largest request body, counted while it streams in (413 beyond).
    deadline_s
        Per-request deadline, seconds, from admission to answer: reading the body (408
        beyond), waiting and computing (504 beyond).
    token
        The bearer token every ``/v1`` and ``/metrics`` request must carry, or None for none.
    pool
        ``"process"`` or ``"thread"`` (:data:`POOLS`).
    model
        ``"shipped"`` or ``"none"`` (:data:`MODELS`).
    hand
        The default hand profile (a shipped name, or a JSON file of the operator's).
    reasoner
        The knowledge base's reasoner, ``"bayes"`` or ``"tree"``.
    retry_after_s
        The ``Retry-After`` of a 503.
    shutdown_grace_s
        How long in-flight requests may take to finish after SIGTERM.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    workers: int = 2
    queue: int = 16
    max_body_bytes: int = 64 * 2**20
    deadline_s: float = 30.0
    token: str | None = field(default=None, repr=False)
    pool: str = "process"
    model: str = "shipped"
    hand: str = "icub"
    reasoner: str = "bayes"
    retry_after_s: int = 1
    shutdown_grace_s: float = 60.0

    def __post_init__(self) -> None:
        for name, low in (("workers", 1), ("queue", 0), ("max_body_bytes", 1), ("retry_after_s", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InputError(f"expected {name} as an integer >= {low}, got {value!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise InputError(f"expected port as an integer 0-65535, got {self.port!r}")
        for name in ("deadline_s", "shutdown_grace_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < float("inf"):
                raise InputError(f"expected {name} as a positive number of seconds, got {value!r}")
        if self.pool not in POOLS:
            raise InputError(f"expected pool in {POOLS}, got {self.pool!r}")
        if self.model not in MODELS:
            raise InputError(f"expected model in {MODELS}, got {self.model!r}")
        if self.reasoner not in ("bayes", "tree"):
            raise InputError(f"expected reasoner 'bayes' or 'tree', got {self.reasoner!r}")
        if self.token is not None and (not self.token or any(c.isspace() for c in self.token)):
            raise InputError("expected a token of printable characters without blanks, got an empty or blank one")

    @property
    def capacity(self) -> int:
        """Requests admitted at once: computing plus waiting."""
        return self.workers + self.queue


def read_token(path: str | os.PathLike[str]) -> str:
    """The bearer token in the file ``path`` (surrounding blanks dropped).

    Raises
    ------
    InputError
        The file cannot be read, is empty, or can be read by other users (a warning is not
        enough for a secret: such a file is refused).
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the token file ({getattr(exc, 'strerror', None) or exc})") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise InputError(f"{path}: expected a token file only its owner can read (chmod 600), got mode "
                         f"{stat.S_IMODE(mode):o}")
    if not text or any(c.isspace() for c in text):
        raise InputError(f"{path}: expected one token of printable characters, got "
                         + ("an empty file" if not text else "blanks inside it"))
    return text
