"""``affordgrasp serve``: the pipeline as a warm HTTP service (see :mod:`affordgrasp.service`)."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from affordgrasp.cli._app import app
from affordgrasp.cli._common import err_console, reported_errors
from affordgrasp.cli._options import HAND, REASONER, ReasonerName, input_file_option


@app.command("serve")
def serve_command(
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to listen on (default: this machine only)."),
    port: int = typer.Option(8080, "--port", min=0, max=65535, help="TCP port."),
    workers: int = typer.Option(max(1, min(os.cpu_count() or 1, 8)), "--workers", min=1,
                                help="Requests computed at once, one worker each (default: one per CPU, at most 8)."),
    queue: int = typer.Option(16, "--queue", min=0, help="Requests that may wait for a worker; more get 503."),
    max_body_mb: float = typer.Option(64.0, "--max-body-mb", min=0.001, help="Largest request body, MB (2**20 bytes)."),
    deadline: float = typer.Option(30.0, "--deadline", min=0.001, help="Per-request deadline, seconds."),
    token_file: Path = input_file_option(None, "--token-file",
                                         help="A file (mode 600) holding the bearer token every /v1 and /metrics "
                                              "request must carry."),
    pool: str = typer.Option("process", "--pool", help="process (default: one process per worker, each with the "
                                                        "models) or thread."),
    model: str = typer.Option("shipped", "--model", metavar="shipped|none",
                              help="Attribute heads: the shipped ones, or none (the label-free sources alone)."),
    hand: str = HAND,
    reasoner: ReasonerName = REASONER,
    grace: float = typer.Option(60.0, "--grace", min=0.001,
                                help="After SIGTERM, how long requests in flight may take to finish, seconds."),
    log_level: str = typer.Option("info", "--log-level", help="uvicorn's log level."),
) -> None:
    """Serve predictions and fits over HTTP: POST /v1/predict, /v1/fit; GET /healthz, /readyz, /metrics, /docs."""
    with reported_errors():
        from affordgrasp.geometry.hand import load_hand
        from affordgrasp.service.server import serve
        from affordgrasp.service.settings import ServiceSettings, read_token

        load_hand(hand)  # a bad profile fails here, not in every worker
        settings = ServiceSettings(
            host=host, port=port, workers=workers, queue=queue, max_body_bytes=int(max_body_mb * 2**20),
            deadline_s=deadline, token=None if token_file is None else read_token(token_file), pool=pool,
            model=model, hand=hand, reasoner=reasoner.value, shutdown_grace_s=grace)
        err_console.print(f"serving on http://{host}:{port} ({workers} {pool} workers, queue {queue}"
                          f"{', token required' if settings.token else ''}); SIGTERM or Ctrl-C stops",
                          markup=False, soft_wrap=True)
        serve(settings, log_level=log_level)
