"""What the service tests share: the token, the schema, and real servers in subprocesses."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

TOKEN = "s3cret-token-for-tests"
SCHEMA = json.loads(resources.files("affordgrasp").joinpath("data", "prediction.schema.json").read_text())
MAX_BODY = 2 * 2**20


def wait_ready(get, timeout_s: float = 300.0) -> None:
    """Poll ``get("/readyz")`` until 200."""
    stop = time.monotonic() + timeout_s
    while time.monotonic() < stop:
        try:
            if get("/readyz").status_code == 200:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise AssertionError("the service did not become ready")


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


# The server's first lines: on Linux, have the kernel send it SIGTERM should the test process
# die without stopping it (prctl PR_SET_PDEATHSIG), as it may be started before its tests.
_PRELUDE = """import sys
if sys.platform.startswith("linux"):
    import ctypes, signal
    ctypes.CDLL(None).prctl(1, int(signal.SIGTERM), 0, 0, 0)
from affordgrasp.cli import main
main()
"""


class Server:
    """``affordgrasp serve`` in a subprocess on 127.0.0.1."""

    def __init__(self, *args: str, log: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with open(log, "wb") as stream:
            self.process = subprocess.Popen(
                [sys.executable, "-c", _PRELUDE, "serve", "--port", str(self.port), *args,
                 "--log-level", "warning"], stdout=stream, stderr=subprocess.STDOUT, env=env)

    def wait_ready(self) -> None:
        import httpx

        def get(path: str):
            if self.process.poll() is not None:
                raise AssertionError(f"the server exited with {self.process.returncode}: {self.log.read_text()}")
            try:
                return httpx.get(self.url + path, timeout=5.0)
            except httpx.TransportError as exc:  # not listening yet
                raise OSError(str(exc)) from None

        wait_ready(get)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
