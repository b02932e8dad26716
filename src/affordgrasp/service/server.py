"""Running the app under uvicorn, with a graceful stop on SIGTERM or Ctrl-C.

On the signal the service first refuses new ``/v1`` requests (503 ``shutting_down``, and
``/readyz`` turns 503 so a load balancer stops sending), uvicorn stops accepting connections
and waits up to ``shutdown_grace_s`` for the requests in flight, then the pool lets its running
jobs end and the workers exit.
"""

from __future__ import annotations

import contextlib
import logging
from typing import Any

import uvicorn

from affordgrasp._signals import STOP_SIGNALS, handling
from affordgrasp.service.app import create_app
from affordgrasp.service.settings import ServiceSettings

__all__ = ["serve", "uvicorn_config"]

logger = logging.getLogger(__name__)


class _Server(uvicorn.Server):
    """uvicorn's server, telling the service to drain before it starts its own shutdown."""

    def __init__(self, config: uvicorn.Config, service: Any) -> None:
        super().__init__(config)
        self._service = service

    def handle_exit(self, sig: int, frame: Any) -> None:
        self._service.begin_drain()
        super().handle_exit(sig, frame)


def uvicorn_config(settings: ServiceSettings, app: Any, *, log_level: str = "info") -> uvicorn.Config:
    """The uvicorn settings the service runs with."""
    return uvicorn.Config(
        app, host=settings.host, port=settings.port, log_level=log_level, lifespan="on",
        timeout_graceful_shutdown=int(settings.shutdown_grace_s + 0.999),
        # Keep-alive connections idle this long are closed; a slow client is bounded by the deadline.
        timeout_keep_alive=5, server_header=False,
    )


def _stopped_already(signum: int, frame: Any) -> None:
    """The signal uvicorn raises again once it has stopped on it: nothing more to do."""


def _stopping_is_the_servers() -> contextlib.AbstractContextManager[bool]:
    """While the server runs, SIGTERM and SIGINT are its to handle: uvicorn stops gracefully and
    then raises the signal again for the handlers it found, which this makes no-ops (a graceful
    stop is the normal end of a service, not an interruption of it). Outside the main thread
    nothing changes; uvicorn does not install handlers there either."""
    return handling(_stopped_already, STOP_SIGNALS)


def serve(settings: ServiceSettings, *, log_level: str = "info") -> None:
    """Serve until SIGTERM or SIGINT; returns after the graceful stop."""
    app = create_app(settings)
    if settings.host not in ("127.0.0.1", "::1", "localhost") and settings.token is None:
        logger.warning("listening on %s without a token: anyone who can reach the port can use the service",
                       settings.host)
    with _stopping_is_the_servers():
        _Server(uvicorn_config(settings, app, log_level=log_level), app.state.service).run()
