"""The HTTP API (FastAPI): routes, limits, the bearer token and one-line JSON errors.

Routes: ``POST /v1/predict`` and ``POST /v1/fit`` (see :mod:`~affordgrasp.service.inputs` for
what they take; they answer the JSON of ``affordgrasp predict --json`` and ``fit --json``),
``GET /healthz`` (alive), ``GET /readyz`` (models loaded), ``GET /metrics`` (Prometheus text),
and the OpenAPI description at ``/docs`` (Swagger UI), ``/redoc`` and ``/openapi.json``, whose
pages need no network. Every answer of the ``/v1``
routes carries the API version in the ``AffordGrasp-API-Version`` header.

Limits, checked in this order before any work: the token (401), the declared body size
(413, before the body is read), admission (503 with ``Retry-After`` beyond the cap); then the
body as it streams in (413 the moment it passes the limit), and the deadline (408 while the
body arrives, 504 after). A refused body is read and dropped (up to four times the limit)
before the answer, so that the client, still sending, receives the answer instead of a reset
connection.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import time
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from fastapi_offline import FastAPIOffline
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from affordgrasp import __version__
from affordgrasp.service.errors import ServiceError, error_body
from affordgrasp.service.inputs import CLOUD_TYPES, FORM_TYPE, JSON_TYPE, PARAMETERS, Job
from affordgrasp.service.metrics import CONTENT_TYPE, Metrics
from affordgrasp.service.pool import Admission, ClientGone, WorkerPool
from affordgrasp.service.settings import ServiceSettings

__all__ = ["API_HEADER", "API_VERSION", "Service", "create_app"]

logger = logging.getLogger(__name__)

API_VERSION = 1
"""Version of the HTTP API (the ``/v1`` of the paths)."""
API_HEADER = "AffordGrasp-API-Version"
_PROTECTED = ("/v1/", "/metrics")
_DRAIN_FACTOR = 4
_HTTP_CODES = {400: "bad_request", 401: "unauthorized", 404: "not_found", 405: "method_not_allowed",
               413: "body_too_large", 415: "unsupported_media_type", 422: "invalid_request"}


class Service:
    """What the app's requests share: settings, the pool, admission, metrics, and whether it drains."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.metrics = Metrics()
        self.pool = WorkerPool(settings)
        self.admission = Admission(self.pool, on_change=self.metrics.queue)
        self.draining = False

    def begin_drain(self) -> None:
        """Refuse new ``/v1`` requests (503) from now on; those in flight finish."""
        self.draining = True

    def error(self, path: str, exc: ServiceError) -> Response:
        self.metrics.errors.labels(Metrics.route(path), exc.code).inc()
        headers = dict(exc.headers)
        if path.startswith("/v1/"):
            headers.setdefault(API_HEADER, str(API_VERSION))
        return Response(error_body(exc.code, exc.message), status_code=exc.status, media_type="application/json",
                        headers=headers)


class _Body:
    """The request's ``receive``, counting body bytes and refusing them past ``limit``."""

    def __init__(self, receive: Any, limit: int) -> None:
        self._receive = receive
        self.limit = limit
        self.received = 0
        self.complete = False
        self.gone = False

    def _count(self, message: dict[str, Any]) -> None:
        if message["type"] == "http.request":
            self.received += len(message.get("body", b""))
            self.complete = not message.get("more_body", False)
        elif message["type"] == "http.disconnect":
            self.complete = self.gone = True

    async def receive(self) -> dict[str, Any]:
        message = await self._receive()
        self._count(message)
        if self.received > self.limit:
            await self.drain(timeout=None)
            raise ServiceError(413, "body_too_large", f"expected a body of at most {self.limit} bytes, got more")
        return message

    async def drain(self, *, timeout: float | None) -> None:
        """Read and drop the rest of the body (up to :data:`_DRAIN_FACTOR` times the limit)."""
        async def drop() -> None:
            while not self.complete and self.received <= _DRAIN_FACTOR * self.limit:
                self._count(await self._receive())
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(drop(), timeout)


class _Guard:
    """ASGI middleware: metrics of every request, the token, draining, and the body limit."""

    def __init__(self, app: Any, service: Service) -> None:
        self.app = app
        self.service = service

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        service, path = self.service, scope["path"]
        route = Metrics.route(path)
        start = time.perf_counter()
        status = 500

        async def sending(message: dict[str, Any]) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        body = _Body(receive, service.settings.max_body_bytes)
        try:
            refusal = self._refusal(scope, path)
            if refusal is not None:
                declared = next((v for k, v in scope["headers"] if k.lower() == b"content-length"), b"0")
                if not declared.isdigit() or int(declared) <= _DRAIN_FACTOR * body.limit:
                    await body.drain(timeout=service.settings.deadline_s)
                await service.error(path, refusal)(scope, body.receive, sending)
                return
            await self.app(scope, body.receive, sending)
        finally:
            service.metrics.requests.labels(route, str(status)).inc()
            service.metrics.latency.labels(route).observe(time.perf_counter() - start)

    def _refusal(self, scope: dict[str, Any], path: str) -> ServiceError | None:
        settings = self.service.settings
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        if settings.token is not None and path.startswith(_PROTECTED):
            given = headers.get("authorization", "")
            scheme, _, token = given.partition(" ")
            if scheme.lower() != "bearer" or not hmac.compare_digest(token.strip().encode(), settings.token.encode()):
                return ServiceError(401, "unauthorized", "expected the header Authorization: Bearer <token>, got "
                                    + ("a wrong token" if given else "none"), headers={"WWW-Authenticate": "Bearer"})
        if self.service.draining and path.startswith("/v1/"):
            return ServiceError(503, "shutting_down", "the service is shutting down",
                                headers={"Retry-After": str(settings.retry_after_s), "Connection": "close"})
        declared = headers.get("content-length")
        if declared is not None:
            if not declared.isdigit():
                return ServiceError(400, "bad_request", f"expected Content-Length as a number, got {declared!r}")
            if int(declared) > settings.max_body_bytes:
                return ServiceError(413, "body_too_large", f"expected a body of at most {settings.max_body_bytes} "
                                                           f"bytes, got Content-Length {declared}")
        return None


# -- the two computing routes ---------------------------------------------------------------------
async def _read_job(request: Request, route: str) -> Job:
    content_type = request.headers.get("content-type", "")
    params = tuple(request.query_params.multi_items())
    if content_type.split(";", 1)[0].strip().lower() != FORM_TYPE:
        chunks = [chunk async for chunk in request.stream()]
        return Job(route, content_type, params, body=b"".join(chunks))
    limit = request.app.state.service.settings.max_body_bytes
    try:
        form = await request.form(max_files=3, max_fields=len(PARAMETERS), max_part_size=limit)
    except StarletteHTTPException as exc:
        raise ServiceError(400, "bad_form", f"expected a multipart/form-data body, got {exc.detail}") from None
    try:
        fields, files = [], []
        for name, value in form.multi_items():
            if isinstance(value, str):
                fields.append((name, value))
            else:
                files.append((name, value.content_type or "", value.filename or "", await value.read()))
    finally:
        await form.close()
    return Job(route, content_type, params, fields=tuple(fields), files=tuple(files))


async def _disconnected(request: Request) -> None:
    """Returns once the client has closed the connection (the body has been read by then)."""
    while (await request.receive())["type"] != "http.disconnect":
        pass


async def _drain(request: Request) -> None:
    with contextlib.suppress(ClientDisconnect, ServiceError):
        async for _ in request.stream():
            pass


async def _answer(request: Request, route: str) -> Response:
    service: Service = request.app.state.service
    settings = service.settings
    try:
        if not service.pool.ready:
            raise ServiceError(503, "not_ready", service.pool.failure or "the models are still loading",
                               headers={"Retry-After": str(settings.retry_after_s)})
        ticket = service.admission.admit()
    except ServiceError:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(_drain(request), settings.deadline_s)
        raise
    loop = asyncio.get_running_loop()
    deadline = loop.time() + settings.deadline_s
    gone: asyncio.Future[None] | None = None
    try:
        try:
            job = await asyncio.wait_for(_read_job(request, route), settings.deadline_s)
        except TimeoutError:
            raise ServiceError(408, "request_timeout",
                               f"expected the whole body within the deadline of {settings.deadline_s:g} s") from None
        except ClientDisconnect:
            raise ClientGone() from None
        gone = asyncio.ensure_future(_disconnected(request))
        answer = await ticket.run(job, deadline=deadline, gone=gone)
    except ClientGone:
        service.metrics.disconnects.inc()
        return Response(status_code=499)  # nobody is left to read it; counted as such
    finally:
        ticket.close()
        if gone is not None:
            gone.cancel()
    return Response(answer, media_type="application/json", headers={API_HEADER: str(API_VERSION)})


def _openapi(route: str) -> dict[str, Any]:
    binary = {"schema": {"type": "string", "format": "binary"}}
    parameters = [{"name": name, "in": "query", "required": False, "description": meaning,
                   "schema": {"type": "string"}}
                  for name, (_, routes, meaning) in PARAMETERS.items() if route in routes]
    parts = {"cloud": {"type": "string", "format": "binary", "description": "PCD, PLY or NPY file"}}
    if route == "predict":
        parts |= {"image": {"type": "string", "format": "binary", "description": "RGB crop, PNG or JPEG"},
                  "scene": {"type": "string", "format": "binary", "description": "scene image, PNG or JPEG"}}
    points = {"type": "object", "required": ["points"], "properties": {
        "points": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}, "description": "(n, 3)"},
        "colors": {"type": "array", "items": {"type": "array", "items": {"type": "integer"}},
                   "description": "(n, 3), 0-255"},
        **({"image": {"type": "string", "description": "base64 PNG or JPEG"},
            "scene": {"type": "string", "description": "base64 PNG or JPEG"}} if route == "predict" else {})},
        "description": "and any of the query parameters as keys"}
    return {
        "parameters": parameters,
        "requestBody": {"required": True, "content": {
            **{media: binary for media in CLOUD_TYPES},
            JSON_TYPE: {"schema": points},
            FORM_TYPE: {"schema": {"type": "object", "required": ["cloud"], "properties": parts}},
        }},
        "responses": {"200": {"description": "the JSON of `affordgrasp " + route + " --json`"},
                      "4XX": {"description": '{"error": {"code": ..., "message": ...}}'},
                      "503": {"description": "at capacity, loading, or shutting down; see Retry-After"}},
    }


def create_app(settings: ServiceSettings = ServiceSettings()) -> FastAPI:
    """The service's ASGI app; its worker pool starts and stops with the app's lifespan."""
    service = Service(settings)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        service.pool.start()
        warming = asyncio.create_task(service.pool.warm())
        try:
            yield
        finally:
            service.begin_drain()
            warming.cancel()
            await asyncio.to_thread(service.pool.shutdown)

    # The documentation pages load Swagger UI and ReDoc from the installed package, not a CDN.
    app = FastAPIOffline(title="affordgrasp", version=__version__, lifespan=lifespan,
                         description="Grasp affordances from point clouds: what an object is for, where and how to "
                                     "grasp it.")
    app.state.service = service

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError) -> Response:
        return service.error(request.url.path, exc)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
        code = _HTTP_CODES.get(exc.status_code, "http_error")
        return service.error(request.url.path, ServiceError(exc.status_code, code, str(exc.detail),
                                                            headers=exc.headers))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> Response:
        first = exc.errors()[0] if exc.errors() else {}
        return service.error(request.url.path, ServiceError(422, "invalid_request", str(first.get("msg", exc))))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> Response:
        logger.error("unexpected error on %s", request.url.path, exc_info=exc)
        return service.error(request.url.path, ServiceError(500, "internal", "internal error (logged by the server)"))

    @app.get("/healthz", summary="The service is alive")
    async def healthz() -> dict[str, Any]:
        return {"status": "alive", "version": __version__, "api_version": API_VERSION}

    @app.get("/readyz", summary="The models are loaded", responses={503: {"description": "not yet, or failed"}})
    async def readyz() -> Any:
        if service.draining:
            raise ServiceError(503, "shutting_down", "the service is shutting down")
        if not service.pool.ready:
            raise ServiceError(503, "not_ready", service.pool.failure or "the models are still loading",
                               headers={"Retry-After": str(settings.retry_after_s)})
        return {"status": "ready", "workers": settings.workers, "pool": settings.pool, "model": settings.model}

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def metrics() -> Response:
        service.metrics.ready.set(1 if service.pool.ready else 0)
        return Response(service.metrics.text(), media_type=CONTENT_TYPE)

    @app.post("/v1/predict", summary="Attributes, affordances and affordance-constrained grasp poses",
              openapi_extra=_openapi("predict"), response_class=Response)
    async def predict(request: Request) -> Response:
        return await _answer(request, "predict")

    @app.post("/v1/fit", summary="A superquadric fitted to one object's cloud", openapi_extra=_openapi("fit"),
              response_class=Response)
    async def fit(request: Request) -> Response:
        return await _answer(request, "fit")

    app.add_middleware(_Guard, service=service)
    return app
