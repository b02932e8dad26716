"""A small client of ``affordgrasp serve`` (standard library only).

>>> client = ServiceClient("http://127.0.0.1:8080", token=None)
>>> result = client.predict("mug.pcd", image="mug.png", room="kitchen", frame="head_camera")
>>> result["grasps"]["after"][0]["pose"]["position_m"]

A cloud is a file (a path on the client's machine, or its bytes with ``cloud_format``) or an
(n, 3) array of points; parameters are those of the service (``room``, ``frame``,
``viewpoint``, ``plane``, ``hand``, ``units``, ...), sequences of numbers given as such. An
error answer raises :class:`ServiceRequestError` with the service's status, code and message.
"""

from __future__ import annotations

import json
import os
import urllib.error
import urllib.parse
import urllib.request
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from affordgrasp.errors import AffordGraspError, InputError

__all__ = ["ServiceClient", "ServiceRequestError"]

_CLOUD_TYPES = {"pcd": "application/x-pcd", "ply": "application/x-ply", "npy": "application/x-npy"}
_IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


class ServiceRequestError(AffordGraspError):
    """The service answered with an error (or could not be reached: status 0, code ``unreachable``).

    ``status`` the HTTP status, ``code`` the service's stable error code, ``retry_after_s``
    the ``Retry-After`` of a 503 (None without).
    """

    def __init__(self, status: int, code: str, message: str, *, retry_after_s: float | None = None) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status, self.code, self.message, self.retry_after_s = status, code, message, retry_after_s


def _file(value: str | os.PathLike[str] | bytes) -> tuple[bytes, str]:
    """The bytes and lower-case extension (no dot) of a file given by path or as bytes."""
    if isinstance(value, bytes):
        return value, ""
    path = Path(value)
    return path.read_bytes(), path.suffix.lower().lstrip(".")


def _param(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        values = value.tolist() if hasattr(value, "tolist") else value
        return ",".join(repr(float(v)) for v in values)
    return str(value)


class ServiceClient:
    """Calls one service at ``url``, with ``token`` as bearer token if given; ``timeout_s``
    bounds each call."""

    def __init__(self, url: str = "http://127.0.0.1:8080", *, token: str | None = None, timeout_s: float = 60.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s

    # -- the routes ---------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """``GET /healthz``."""
        return self._call("GET", "/healthz")

    def ready(self) -> bool:
        """Whether ``GET /readyz`` says the models are loaded."""
        try:
            self._call("GET", "/readyz")
        except ServiceRequestError as exc:
            if exc.status == 503:
                return False
            raise
        return True

    def metrics(self) -> str:
        """``GET /metrics``: the Prometheus text."""
        return self._call("GET", "/metrics", raw=True).decode("utf-8")

    def predict(self, cloud: str | os.PathLike[str] | bytes | None = None, *, points: Any = None, colors: Any = None,
                image: str | os.PathLike[str] | bytes | None = None, scene: str | os.PathLike[str] | bytes | None = None,
                cloud_format: str | None = None, **params: Any) -> dict[str, Any]:
        """``POST /v1/predict``: the JSON of ``affordgrasp predict --json`` (or, with
        ``format=...``, the grasps in that format)."""
        return self._compute("predict", cloud, points, colors, {"image": image, "scene": scene}, cloud_format, params)

    def fit(self, cloud: str | os.PathLike[str] | bytes | None = None, *, points: Any = None, colors: Any = None,
            cloud_format: str | None = None, **params: Any) -> dict[str, Any]:
        """``POST /v1/fit``: the JSON of ``affordgrasp fit --json``."""
        return self._compute("fit", cloud, points, colors, {}, cloud_format, params)

    # -- requests -----------------------------------------------------------------------------------
    def _compute(self, route: str, cloud: Any, points: Any, colors: Any, images: dict[str, Any],
                 cloud_format: str | None, params: dict[str, Any]) -> dict[str, Any]:
        if (cloud is None) == (points is None):
            raise InputError("expected a cloud file or points, got " + ("both" if cloud is not None else "neither"))
        query = {k: _param(v) for k, v in params.items() if v is not None}
        images = {k: _file(v) for k, v in images.items() if v is not None}
        if points is not None:
            document: dict[str, Any] = {"points": points.tolist() if hasattr(points, "tolist") else points}
            if colors is not None:
                document["colors"] = colors.tolist() if hasattr(colors, "tolist") else colors
            import base64

            document |= {k: base64.b64encode(data).decode("ascii") for k, (data, _) in images.items()}
            return self._call("POST", f"/v1/{route}", query, json.dumps(document).encode(), "application/json")
        data, extension = _file(cloud)
        fmt = cloud_format or extension
        if fmt not in _CLOUD_TYPES:
            raise InputError(f"expected a .pcd, .ply or .npy cloud (or cloud_format), got {fmt or 'bytes'!r}")
        if not images:
            return self._call("POST", f"/v1/{route}", query, data, _CLOUD_TYPES[fmt])
        parts = [("cloud", f"cloud.{fmt}", _CLOUD_TYPES[fmt], data)]
        parts += [(name, name, _IMAGE_TYPES.get(f".{ext}", "application/octet-stream"), blob)
                  for name, (blob, ext) in images.items()]
        body, content_type = _multipart(parts)
        return self._call("POST", f"/v1/{route}", query, body, content_type)

    def _call(self, method: str, path: str, query: dict[str, str] | None = None, body: bytes | None = None,
              content_type: str | None = None, *, raw: bool = False) -> Any:
        url = self.url + path + (f"?{urllib.parse.urlencode(query)}" if query else "")
        request = urllib.request.Request(url, data=body, method=method)
        if content_type is not None:
            request.add_header("Content-Type", content_type)
        if self.token is not None:
            request.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                payload = response.read()
        except urllib.error.HTTPError as exc:
            raise _error(exc.code, exc.read(), exc.headers.get("Retry-After")) from None
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ServiceRequestError(0, "unreachable", f"cannot reach {self.url}: {reason}") from None
        return payload if raw else json.loads(payload)


def _error(status: int, body: bytes, retry_after: str | None) -> ServiceRequestError:
    try:
        error = json.loads(body)["error"]
        code, message = str(error["code"]), str(error["message"])
    except (ValueError, KeyError, TypeError):
        code, message = "http_error", body[:200].decode("utf-8", errors="replace")
    try:
        wait = None if retry_after is None else float(retry_after)
    except ValueError:
        wait = None
    return ServiceRequestError(status, code, message, retry_after_s=wait)


def _multipart(parts: Sequence[tuple[str, str, str, bytes]]) -> tuple[bytes, str]:
    """A multipart/form-data body of (field, file name, content type, bytes) parts."""
    boundary = uuid.uuid4().hex
    chunks = []
    for field, filename, content_type, data in parts:
        chunks.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{field}"; filename="{filename}"\r\n'
                      f"Content-Type: {content_type}\r\n\r\n".encode() + data + b"\r\n")
    chunks.append(f"--{boundary}--\r\n".encode())
    return b"".join(chunks), f"multipart/form-data; boundary={boundary}"
