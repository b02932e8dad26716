"""``affordgrasp serve``: the pipeline as a warm, bounded HTTP service.

:func:`~affordgrasp.service.app.create_app` builds the ASGI app (FastAPI) for
:class:`~affordgrasp.service.settings.ServiceSettings`; :func:`~affordgrasp.service.server.serve`
runs it under uvicorn. Models load once per pool worker at start-up
(:mod:`~affordgrasp.service.worker`) and requests are admitted up to a cap
(:mod:`~affordgrasp.service.pool`); errors are one-line JSON with a stable code
(:mod:`~affordgrasp.service.errors`).
"""

from affordgrasp.service.app import API_VERSION, create_app
from affordgrasp.service.settings import ServiceSettings, read_token

__all__ = ["API_VERSION", "ServiceSettings", "create_app", "read_token"]
