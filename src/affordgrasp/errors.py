"""One error hierarchy for the whole library.

Every error a caller can provoke with bad input derives from :class:`AffordGraspError`,
so ``except AffordGraspError`` is enough for a robot's supervisor loop. The subclasses
also derive from the built-in type a Python user would expect (``ValueError`` for bad
values; a file that cannot be read is a :class:`CloudFormatError`, one that cannot be
written an :class:`OutputError`, which is also an ``OSError``).
"""

from __future__ import annotations

__all__ = [
    "AffordGraspError",
    "InputError",
    "UnitsError",
    "DegenerateCloudError",
    "CloudFormatError",
    "DatasetError",
    "ModelError",
    "ModelMismatchError",
    "FitError",
    "UnknownLabelError",
    "OutputError",
    "QueryTimeoutError",
]


class AffordGraspError(Exception):
    """Base class of every error raised on purpose by affordgrasp."""


class InputError(AffordGraspError, ValueError):
    """An argument has the wrong shape, type, or value ("expected X, got Y")."""


class UnitsError(InputError):
    """Coordinates look like they are in the wrong unit (e.g. millimetres given as metres)."""


class DegenerateCloudError(InputError):
    """A point cloud cannot support the requested operation (empty, one point, coplanar...)."""


class CloudFormatError(AffordGraspError, ValueError):
    """A point-cloud or image file is missing, truncated, or malformed."""


class DatasetError(AffordGraspError, ValueError):
    """A data set on disk does not follow its published layout."""


class ModelError(DatasetError):
    """A model file (attribute heads, the shipped model's files) is missing, corrupt, or not one."""


class ModelMismatchError(ModelError):
    """A model was made for another backbone or schema than the one it is used with."""


class FitError(AffordGraspError, RuntimeError):
    """A model could not be fitted to otherwise valid data."""


class UnknownLabelError(InputError):
    """A label is not part of the schema in use."""


class OutputError(AffordGraspError, OSError):
    """A file or folder could not be written (missing or read-only folder, full disk, ...).

    Also an :class:`OSError` (``errno``, ``strerror`` and ``filename`` as the system gave them),
    so code that catches write failures as such still does; ``str()`` is the message.
    """

    def __init__(self, message: str, *, errno: int | None = None, strerror: str | None = None,
                 filename: str | None = None) -> None:
        super().__init__(message)
        self.errno, self.strerror, self.filename = errno, strerror, filename

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class QueryTimeoutError(AffordGraspError, TimeoutError):
    """A knowledge-base query was stopped at its time limit (the query itself was valid)."""
