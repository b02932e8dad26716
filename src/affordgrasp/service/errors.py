"""The service's errors: one-line JSON bodies with a stable code, and the one table from the
library's errors to HTTP statuses.

Every error response is ``{"error": {"code": "...", "message": "..."}}`` on one line; the
code is part of the API (clients branch on it), the message is for people.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

from affordgrasp.errors import (
    AffordGraspError,
    CloudFormatError,
    DatasetError,
    DegenerateCloudError,
    FitError,
    InputError,
    ModelError,
    OutputError,
    UnitsError,
    UnknownLabelError,
)

__all__ = ["ERROR_STATUS", "ServiceError", "error_body", "library_error"]

# The one map from library errors to (HTTP status, code): the first class the error is an
# instance of. What a request can provoke is a 4xx; what only the server's own files can
# (its model, its disk) is a 500.
ERROR_STATUS: tuple[tuple[type[AffordGraspError], int, str], ...] = (
    (UnknownLabelError, 422, "unknown_label"),
    (UnitsError, 422, "wrong_units"),
    (DegenerateCloudError, 422, "degenerate_cloud"),
    (InputError, 422, "invalid_input"),
    (CloudFormatError, 400, "malformed_file"),
    (FitError, 422, "fit_failed"),
    (ModelError, 500, "model_error"),
    (DatasetError, 500, "dataset_error"),
    (OutputError, 500, "output_error"),
    (AffordGraspError, 500, "failed"),
)


class ServiceError(Exception):
    """An error answered as ``status`` with ``{"error": {"code", "message"}}`` (and ``headers``)."""

    def __init__(self, status: int, code: str, message: str, *, headers: Mapping[str, str] | None = None) -> None:
        super().__init__(message)
        self.status, self.code, self.message = status, code, message
        self.headers = dict(headers or {})

    def __reduce__(self):  # noqa: ANN204  the keyword-only headers survive a process pool
        return _rebuild, (self.status, self.code, self.message, self.headers)


def _rebuild(status: int, code: str, message: str, headers: dict[str, str]) -> ServiceError:
    return ServiceError(status, code, message, headers=headers)


def library_error(exc: AffordGraspError, *, names: Mapping[str, str] | None = None) -> ServiceError:
    """The service error of a library error; each ``names`` key (a server-side path) in the
    message is replaced by its value (what the client called that input)."""
    status, code = next((status, code) for kind, status, code in ERROR_STATUS if isinstance(exc, kind))
    message = str(exc)
    for private, public in (names or {}).items():
        message = message.replace(private, public)
    return ServiceError(status, code, message)


def error_body(code: str, message: str) -> bytes:
    """The one-line JSON body of an error (newlines in the message become spaces)."""
    text = " ".join(str(message).split()) or code
    return json.dumps({"error": {"code": code, "message": text}}, separators=(",", ":")).encode("utf-8") + b"\n"
