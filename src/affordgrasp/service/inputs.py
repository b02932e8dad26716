"""What a request carries, checked: its parameters, and its cloud and images decoded.

A request gives the cloud in one of three ways: as the body itself (a PCD, PLY or NPY file; the
content type or the ``cloud_format`` parameter says which), as a ``multipart/form-data`` part
named ``cloud`` (with optional ``image`` and ``scene`` parts, PNG or JPEG), or as a JSON object
with ``points`` (and optional ``colors``, and ``image`` / ``scene`` as base64 PNG or JPEG). The
parameters come from the query string, and also from the form fields or the JSON object's other
keys; one named twice is an error. Nothing a request gives is used as a server-side path: files
are decoded from the bytes sent, and hands are chosen by name.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import AffordGraspError
from affordgrasp.service.errors import ServiceError, library_error

__all__ = ["CLOUD_FORMATS", "CLOUD_TYPES", "Job", "Options", "Inputs", "parse_job"]

CLOUD_FORMATS = ("pcd", "ply", "npy")
"""Cloud file formats a body or ``cloud`` part may be in."""

CLOUD_TYPES: Mapping[str, str | None] = {
    "application/x-pcd": "pcd",
    "application/x-ply": "ply",
    "application/x-npy": "npy",
    "application/octet-stream": None,  # then ``cloud_format`` says which
}
"""Content types of a cloud body and the format each means."""

JSON_TYPE, FORM_TYPE = "application/json", "multipart/form-data"
_IMAGE_MAGIC = {b"\x89PNG\r\n\x1a\n": "png", b"\xff\xd8\xff": "jpeg"}
_UNITS = ("auto", "m", "cm", "mm")
_MAX_TEXT = 256


@dataclass(frozen=True)
class Job:
    """One request as the pool worker gets it: nothing but bytes and strings.

    ``route`` is ``"predict"`` or ``"fit"``; ``params`` the query string's pairs; ``body`` the
    raw body (a cloud file or JSON; empty for a form); ``fields`` and ``files`` a form's text
    fields and file parts (name, content type, the client's file name, bytes).
    """

    route: str
    content_type: str
    params: tuple[tuple[str, str], ...] = ()
    body: bytes = b""
    fields: tuple[tuple[str, str], ...] = ()
    files: tuple[tuple[str, str, str, bytes], ...] = ()


@dataclass(frozen=True)
class Options:
    """A request's parameters, checked (see :data:`PARAMETERS` for each one's meaning)."""

    room: str | None = None
    frame: str = "camera"
    name: str = "cloud"
    viewpoint: NDArray[np.float64] | None = None
    plane: tuple[float, float, float, float] | None = None
    no_plane: bool = False
    up: NDArray[np.float64] | None = None
    units: str = "auto"
    hand: str | None = None
    seed: int = 0
    complete: bool = False
    raw: bool = False
    cloud_format: str | None = None
    format: str | None = None


@dataclass(frozen=True, eq=False)
class Inputs:
    """A decoded request: the cloud (file units), its colors and viewpoint, images, options."""

    points: NDArray[np.float64]
    colors_rgb: NDArray[np.uint8] | None
    sensor_viewpoint: NDArray[np.float64] | None
    image: NDArray[np.uint8] | None
    scene: NDArray[np.uint8] | None
    options: Options = field(default_factory=Options)


# -- parameters -----------------------------------------------------------------------------------
def _bad(name: str, expected: str, value: Any) -> ServiceError:
    shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:77] + "..."
    return ServiceError(422, "invalid_parameter", f"expected {name} as {expected}, got {shown}")


def _text(name: str, value: Any) -> str:
    if not isinstance(value, str) or not value or len(value) > _MAX_TEXT or not value.isprintable():
        raise _bad(name, f"a non-empty printable string of at most {_MAX_TEXT} characters", value)
    return value


def _numbers(count: int) -> Callable[[str, Any], tuple[float, ...]]:
    def parse(name: str, value: Any) -> tuple[float, ...]:
        items = value.split(",") if isinstance(value, str) else value
        try:
            numbers = tuple(float(v) for v in items) if isinstance(items, (list, tuple)) else ()
        except (TypeError, ValueError):
            numbers = ()
        if isinstance(value, (list, tuple)) and any(isinstance(v, (bool, str)) for v in value):
            numbers = ()
        if len(numbers) != count or not all(math.isfinite(v) for v in numbers):
            raise _bad(name, f"{count} finite numbers (comma-separated, or a JSON array)", value)
        return numbers
    return parse


def _point(name: str, value: Any) -> NDArray[np.float64]:
    return np.array(_numbers(3)(name, value))


def _flag(name: str, value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.lower() in ("true", "1", "yes", "false", "0", "no"):
        return value.lower() in ("true", "1", "yes")
    raise _bad(name, "true or false", value)


def _seed(name: str, value: Any) -> int:
    try:
        seed = int(value) if isinstance(value, (str, int)) and not isinstance(value, bool) else -1
    except ValueError:
        seed = -1
    if not 0 <= seed < 2**32:
        raise _bad(name, "an integer 0 to 2**32 - 1", value)
    return seed


def _choice(choices: tuple[str, ...]) -> Callable[[str, Any], str]:
    def parse(name: str, value: Any) -> str:
        if value not in choices:
            raise _bad(name, f"one of {', '.join(choices)}", value)
        return value
    return parse


def _grasp_format(name: str, value: Any) -> str:
    from affordgrasp.service.formats import grasp_format_names

    return _choice(grasp_format_names())(name, value)


_BOTH, _PREDICT, _FIT = ("predict", "fit"), ("predict",), ("fit",)
# name -> (parser, routes, meaning); the meanings are the OpenAPI descriptions.
PARAMETERS: dict[str, tuple[Callable[[str, Any], Any], tuple[str, ...], str]] = {
    "room": (_text, _PREDICT, "The room the robot is in (kitchen, office, ...)."),
    "frame": (_text, _PREDICT, "Name of the cloud's frame, reported with every pose (default camera)."),
    "name": (_text, _BOTH, "The object's name, reported back (default cloud)."),
    "viewpoint": (_point, _BOTH, "Camera centre X,Y,Z in the cloud's frame and unit (default: the PCD "
                                 "VIEWPOINT, else the origin)."),
    "plane": (_numbers(4), _PREDICT, "The support plane NX,NY,NZ,D (n . p + d = 0, metres, n towards the "
                                     "object), when known."),
    "no_plane": (_flag, _PREDICT, "The cloud holds no support surface: do not look for one."),
    "up": (_point, _PREDICT, "Which way is up X,Y,Z in the cloud's frame, when no plane is known."),
    "units": (_choice(_UNITS), _BOTH, "Unit of the cloud's coordinates; auto tells m, cm and mm apart."),
    "hand": (_text, _PREDICT, "Hand profile, by shipped name (icub, franka_hand); default the server's."),
    "seed": (_seed, _BOTH, "Seed of every random choice (default 0)."),
    "complete": (_flag, _FIT, "The cloud covers the whole object: no unseen side."),
    "raw": (_flag, _FIT, "Skip pre-processing; units must then be given, not auto."),
    "cloud_format": (_choice(CLOUD_FORMATS), _BOTH, "Format of a cloud body sent as application/octet-stream "
                                                   "(or of a cloud part): pcd, ply or npy."),
    "format": (_grasp_format, _PREDICT, "Grasps in another format too (see the service's formats)."),
}
_PARTS = ("cloud", "image", "scene")


def _options(route: str, given: list[tuple[str, Any, str]]) -> Options:
    """``given`` as (name, value, where) from every source; each name at most once."""
    values: dict[str, Any] = {}
    seen: dict[str, str] = {}
    for name, value, where in given:
        spec = PARAMETERS.get(name)
        if spec is None or route not in spec[1]:
            known = sorted(n for n, s in PARAMETERS.items() if route in s[1])
            raise ServiceError(422, "unknown_parameter",
                               f"expected parameters of /v1/{route} among {', '.join(known)}, got {name!r} ({where})")
        if name in seen:
            raise ServiceError(422, "duplicate_parameter", f"expected {name} once, got it in {seen[name]} and {where}")
        seen[name] = where
        values[name] = spec[0](name, value)
    options = Options(**values)
    if options.plane is not None and options.no_plane:
        raise ServiceError(422, "invalid_parameter", "expected plane or no_plane, got both")
    return options


# -- bodies ---------------------------------------------------------------------------------------
def _media_type(content_type: str) -> str:
    return content_type.split(";", 1)[0].strip().lower()


def _reject_constant(token: str) -> Any:
    raise ValueError(f"{token} is not a JSON number")


def _json_object(body: bytes) -> dict[str, Any]:
    if not body:
        raise ServiceError(400, "empty_body", "expected a JSON object, got an empty body")
    try:
        value = json.loads(body, parse_constant=_reject_constant)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise ServiceError(400, "bad_json", f"expected a JSON object, got invalid JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ServiceError(400, "bad_json", f"expected a JSON object, got a JSON {type(value).__name__}")
    return value


def _array(name: str, value: Any, dtype: type, columns: int) -> NDArray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ServiceError(422, "invalid_input", f"expected {name} as an (n, {columns}) array of numbers, got ragged "
                                                 "or non-numeric data") from None
    if array.ndim != 2 or array.shape[1] != columns:
        raise ServiceError(422, "invalid_input", f"expected {name} as an (n, {columns}) array, got shape {array.shape}")
    if dtype is np.uint8:
        if not np.all((array == np.round(array)) & (array >= 0) & (array <= 255)):
            raise ServiceError(422, "invalid_input", f"expected {name} as integers 0-255")
        return array.astype(np.uint8)
    return array


def _base64(name: str, value: Any) -> bytes:
    if not isinstance(value, str):
        raise ServiceError(422, "invalid_input", f"expected {name} as a base64 string of a PNG or JPEG file, "
                                                 f"got a JSON {type(value).__name__}")
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError):
        raise ServiceError(400, "bad_base64", f"expected {name} as base64, got characters outside it") from None


class _Scratch:
    """A private folder for decoding sent files with the library's path-based readers; the
    folder's path never reaches a client (messages name the part instead)."""

    def __init__(self) -> None:
        self._folder: Path | None = None

    def file(self, data: bytes, suffix: str) -> tuple[Path, Callable[[], None]]:
        if self._folder is None or not self._folder.is_dir():
            self._folder = Path(tempfile.mkdtemp(prefix="affordgrasp-service-"))  # mode 0700
        handle, name = tempfile.mkstemp(suffix=suffix, dir=self._folder)
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        path = Path(name)
        return path, lambda: path.unlink(missing_ok=True)


_SCRATCH = _Scratch()


def _decoded(data: bytes, suffix: str, label: str, read: Callable[[Path], Any]) -> Any:
    path, remove = _SCRATCH.file(data, suffix)
    try:
        return read(path)
    except AffordGraspError as exc:
        raise library_error(exc, names={str(path): label}) from None
    finally:
        remove()


def _image(data: bytes, label: str) -> NDArray[np.uint8]:
    from affordgrasp.io.images import load_image_array

    kind = next((k for magic, k in _IMAGE_MAGIC.items() if data.startswith(magic)), None)
    if kind is None:
        raise ServiceError(415, "unsupported_image", f"expected {label} as a PNG or JPEG file, got "
                                                     + ("nothing" if not data else f"bytes starting {data[:8]!r}"))
    return _decoded(data, f".{kind}", label, lambda path: load_image_array(path, mode="RGB"))


def _cloud(data: bytes, fmt: str, label: str, units: str) -> Any:
    from affordgrasp.io.clouds import read_cloud

    if not data:
        raise ServiceError(400, "empty_body", f"expected {label} as a {fmt.upper()} file, got no bytes")
    return _decoded(data, f".{fmt}", label, lambda path: read_cloud(path, units=units))


def _file_format(content_type: str, given: str | None, label: str) -> str:
    media = _media_type(content_type)
    if media not in CLOUD_TYPES:
        types = ", ".join([*CLOUD_TYPES, JSON_TYPE, FORM_TYPE])
        raise ServiceError(415, "unsupported_media_type", f"expected {label} as one of {types}, got {media or 'none'!r}")
    implied = CLOUD_TYPES[media]
    if implied is None and given is None:
        raise ServiceError(415, "unsupported_media_type", f"expected cloud_format (pcd, ply or npy) with {label} "
                                                          "sent as application/octet-stream, got none")
    if implied is not None and given is not None and implied != given:
        raise ServiceError(415, "unsupported_media_type", f"expected {label} of content type {media} to be "
                                                          f"{implied}, got cloud_format={given}")
    return given or implied  # type: ignore[return-value]


def parse_job(job: Job) -> Inputs:
    """Check a request's parameters and decode its cloud and images (in the cloud file's units
    as read: metres unless ``raw``; see :mod:`affordgrasp.io.clouds`)."""
    given = [(k, v, "the query") for k, v in job.params]
    media = _media_type(job.content_type)
    colors = sensor = image = scene = None
    if media == JSON_TYPE:
        document = _json_object(job.body)
        if "points" not in document:
            raise ServiceError(422, "invalid_input", "expected key 'points' in the JSON object, got "
                                                     f"{', '.join(sorted(document)) or 'none'}")
        carried = ("points", "colors", "image", "scene") if job.route == "predict" else ("points", "colors")
        arrays = {k: document.pop(k) for k in carried if k in document}
        options = _options(job.route, given + [(k, v, "the JSON body") for k, v in document.items()])
        if options.cloud_format is not None:
            raise ServiceError(422, "invalid_parameter", "expected cloud_format only with a cloud file, got it "
                                                         "with JSON points")
        points = _array("points", arrays["points"], np.float64, 3)
        if options.raw and options.units != "auto":  # as a file is read for a raw fit: in metres
            from affordgrasp.io.clouds import UNIT_TO_METRES

            points = points * UNIT_TO_METRES[options.units]
        if "colors" in arrays:
            colors = _array("colors", arrays["colors"], np.uint8, 3)
            if colors.shape != points.shape:
                raise ServiceError(422, "invalid_input", f"expected colors of shape {points.shape}, got {colors.shape}")
        image = _image(_base64("image", arrays["image"]), "image") if "image" in arrays else None
        scene = _image(_base64("scene", arrays["scene"]), "scene") if "scene" in arrays else None
        return Inputs(points, colors, None, image, scene, options)
    if media == FORM_TYPE:
        options = _options(job.route, given + [(k, v, "the form") for k, v in job.fields])
        parts: dict[str, tuple[str, bytes]] = {}
        for name, content_type, filename, data in job.files:
            if name not in _PARTS or (name != "cloud" and job.route == "fit"):
                raise ServiceError(422, "unknown_parameter", f"expected file parts among "
                                                             f"{', '.join(_PARTS if job.route == 'predict' else _PARTS[:1])}, "
                                                             f"got {name!r}")
            if name in parts:
                raise ServiceError(422, "duplicate_parameter", f"expected one {name} part, got several")
            if (name == "cloud" and options.cloud_format is None
                    and _media_type(content_type) in ("", "application/octet-stream")):
                # curl -F cloud=@mug.pcd sends no type of its own: the file's extension says it
                suffix = filename.rpartition(".")[2].lower() if "." in filename else ""
                implied = {f: t for t, f in CLOUD_TYPES.items() if f is not None}.get(suffix)
                content_type = implied or content_type
            parts[name] = (content_type, data)
        if "cloud" not in parts:
            raise ServiceError(422, "invalid_input", "expected a file part named cloud, got "
                                                     f"{', '.join(parts) or 'none'}")
        fmt = _file_format(parts["cloud"][0] or "application/octet-stream", options.cloud_format, "the cloud part")
        data = _cloud(parts["cloud"][1], fmt, "cloud", _file_units(options))
        image = _image(parts["image"][1], "image") if "image" in parts else None
        scene = _image(parts["scene"][1], "scene") if "scene" in parts else None
    else:
        options = _options(job.route, given)
        fmt = _file_format(job.content_type, options.cloud_format, "the body")
        data = _cloud(job.body, fmt, "cloud", _file_units(options))
    if data.sensor2cloud is not None:
        sensor = np.array(data.sensor2cloud[:3, 3])
    return Inputs(np.array(data.points_m), data.colors_rgb, sensor, image, scene, options)


def _file_units(options: Options) -> str:
    """The unit a file is read in: as given for a raw fit, else metres (pre-processing scales)."""
    if options.raw and options.units != "auto":
        return options.units
    return "m"
