"""The service's Prometheus metrics, in a registry of its own (one per app)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["CONTENT_TYPE", "ROUTES", "Metrics"]

CONTENT_TYPE = CONTENT_TYPE_LATEST

ROUTES = ("/v1/predict", "/v1/fit", "/healthz", "/readyz", "/metrics", "/docs", "/openapi.json")
"""The route labels; any other path is counted as ``other`` (a label per path would let
clients grow the metrics without bound)."""

# Seconds: from a fast error to a large cloud on a busy machine.
_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.5, 5.0, 10.0, 30.0, 60.0)


class Metrics:
    """Requests by route and status, latency, errors by code, queue depth, work in flight."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter("affordgrasp_requests", "Requests answered, by route and HTTP status.",
                                ["route", "status"], registry=r)
        self.latency = Histogram("affordgrasp_request_duration_seconds", "Time from request to answer, by route.",
                                 ["route"], buckets=_BUCKETS, registry=r)
        self.errors = Counter("affordgrasp_errors", "Error answers, by route and error code.", ["route", "code"],
                              registry=r)
        self.queue_depth = Gauge("affordgrasp_queue_depth", "Admitted requests waiting for a worker.", registry=r)
        self.in_flight = Gauge("affordgrasp_jobs_running", "Jobs computing on a worker.", registry=r)
        self.disconnects = Counter("affordgrasp_client_disconnects", "Clients that left before their answer.",
                                   registry=r)
        self.ready = Gauge("affordgrasp_ready", "1 once every worker has its models loaded.", registry=r)

    @staticmethod
    def route(path: str) -> str:
        return path if path in ROUTES else "other"

    def queue(self, waiting: int, running: int) -> None:
        self.queue_depth.set(waiting)
        self.in_flight.set(running)

    def text(self) -> bytes:
        return generate_latest(self.registry)
