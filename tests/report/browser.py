"""Does the report page render? A headless Chromium opens it and says.

Chromium (Debian's ``chromium`` package) is driven over the DevTools protocol on its
remote-debugging pipe: file descriptors 3 (commands in) and 4 (replies and events out),
each message one JSON object followed by a NUL byte. No port is opened and no client
library is needed. The console's messages carry their level only there: Chromium's own
log (``--enable-logging=stderr``) prints every console message as ``INFO:CONSOLE``.

3-D views need WebGL. Headless on a machine without a GPU, WebGL runs on SwiftShader,
Chromium's CPU renderer, through ANGLE (``--use-angle=swiftshader``);
``--enable-unsafe-swiftshader`` opts in to it, which Chromium otherwise only does with a
deprecation message on the console.

The page (see :mod:`affordgrasp.report.html`) sets ``document.body.dataset.rendered`` to
the number of 3-D views it has drawn; the check waits for it.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from affordgrasp.errors import AffordGraspError, InputError

__all__ = ["BrowserCheck", "CheckOptions", "check_report", "find_chromium"]

logger = logging.getLogger(__name__)

_DEFAULT_CHROMIUM = Path("/usr/bin/chromium")
_FLAGS = (
    "--headless",
    "--no-sandbox",  # root in a container: no user namespaces for Chromium's sandbox
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    # The machine has no network: nothing may try to reach one.
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
    "--remote-debugging-pipe",
)
# Runs in the child: puts the pipe ends on the descriptors Chromium expects, then becomes Chromium.
# The ends arrive on descriptors >= 10, so the two dup2 calls cannot overwrite each other.
_TRAMPOLINE = ("import os, sys\n"
               "commands, replies = int(sys.argv[1]), int(sys.argv[2])\n"
               "os.dup2(commands, 3); os.dup2(replies, 4); os.close(commands); os.close(replies)\n"
               "os.execv(sys.argv[3], sys.argv[3:])\n")
_FIRST_FREE_FD = 10
_RENDERED = ("document.readyState === 'complete' && document.body && document.body.dataset.rendered !== undefined"
             " ? document.body.dataset.rendered : null")


@dataclass(frozen=True)
class BrowserCheck:
    """What Chromium saw.

    Attributes
    ----------
    rendered_views
        Number of 3-D views the page reported as drawn (0 if it never reported).
    console_errors
        Console errors, uncaught exceptions and browser errors (e.g. a file that failed to
        load), each as ``"message (url:line)"``, in order.
    """

    rendered_views: int
    console_errors: tuple[str, ...]


@dataclass(frozen=True)
class CheckOptions:
    """Timing of :func:`check_report`.

    Attributes
    ----------
    poll_s
        Interval between two looks at the page's ``data-rendered``, seconds.
    settle_s
        After the page has reported, how long console messages are still collected, seconds.
    close_s
        How long Chromium may take to exit once asked to, seconds; then it is killed.
    log_tail_chars
        How much of Chromium's log an error message quotes.
    """

    poll_s: float = 0.1
    settle_s: float = 0.5
    close_s: float = 10.0
    log_tail_chars: int = 2000


def find_chromium() -> Path | None:
    """``/usr/bin/chromium`` if present, else ``chromium`` on ``PATH``, else None."""
    if _DEFAULT_CHROMIUM.is_file():
        return _DEFAULT_CHROMIUM
    found = shutil.which("chromium")
    return None if found is None else Path(found)


def check_report(index_html: Path, *, chromium: str | Path | None = None, timeout_s: float = 60.0,
                 options: CheckOptions = CheckOptions()) -> BrowserCheck:
    """Open ``index_html`` in a fresh headless Chromium and collect what it rendered and logged.

    Parameters
    ----------
    index_html
        The report page.
    chromium
        The Chromium executable; by default :func:`find_chromium`.
    timeout_s
        Longest wait for the page to report its rendered views, Chromium's start included.

    Raises
    ------
    InputError
        The page does not exist, or Chromium is not installed.
    AffordGraspError
        Chromium exited or stopped answering before the page was checked.
    """
    index_html = Path(index_html).resolve()
    if not index_html.is_file():
        raise InputError(f"expected an existing report page, got {index_html}")
    binary = find_chromium() if chromium is None else Path(chromium)
    if binary is None or not binary.is_file():
        where = binary or f"{_DEFAULT_CHROMIUM} or on PATH"
        raise InputError(f"expected Chromium at {where}, got none; install Debian's chromium package")
    deadline = time.monotonic() + timeout_s
    with (tempfile.TemporaryDirectory(prefix="affordgrasp-chromium-") as scratch,
          _Chromium(binary, Path(scratch), options) as browser):
        rendered = browser.open(index_html.as_uri(), deadline)
        errors = tuple(_console_errors(browser.events))
    if rendered is None:
        logger.warning("%s did not report its rendered views within %.0f s", index_html, timeout_s)
    return BrowserCheck(rendered_views=int(rendered or 0), console_errors=errors)


class _Chromium:
    """One headless Chromium with a fresh profile, spoken to over the DevTools pipe."""

    def __init__(self, binary: Path, scratch: Path, options: CheckOptions) -> None:
        self._options = options
        self._log_path = scratch / "chromium.log"
        profile = scratch / "profile"
        commands_r, self._commands = os.pipe()
        self._replies, replies_w = os.pipe()
        child_ends = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, _FIRST_FREE_FD) for fd in (commands_r, replies_w)]
        os.close(commands_r)
        os.close(replies_w)
        try:
            with open(self._log_path, "wb") as log:
                self._process = subprocess.Popen(
                    [sys.executable, "-c", _TRAMPOLINE, *map(str, child_ends), str(binary), *_FLAGS,
                     f"--user-data-dir={profile}", "about:blank"],
                    stdin=subprocess.DEVNULL, stdout=log, stderr=log, pass_fds=child_ends,
                    start_new_session=True)
        except BaseException:
            os.close(self._commands)
            os.close(self._replies)
            raise
        finally:
            for fd in child_ends:
                os.close(fd)
        self._buffer = bytearray()
        self._next_id = 0
        self.events: list[dict[str, Any]] = []

    def __enter__(self) -> _Chromium:
        return self

    def __exit__(self, *exc_info: object) -> None:
        try:
            if self._process.poll() is None:
                self._send("Browser.close")
                self._process.wait(self._options.close_s)
        except (OSError, subprocess.TimeoutExpired):
            # Its own session holds Chromium and its helper processes, and nothing else.
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._process.pid, signal.SIGKILL)
            self._process.wait()
        finally:
            os.close(self._commands)
            os.close(self._replies)

    def open(self, url: str, deadline: float) -> str | None:
        """Load ``url`` in a new tab; the page's ``data-rendered``, or None if not set by ``deadline``."""
        target = self._call("Target.createTarget", {"url": "about:blank"}, deadline=deadline)["targetId"]
        session = self._call("Target.attachToTarget", {"targetId": target, "flatten": True},
                             deadline=deadline)["sessionId"]
        for domain in ("Runtime", "Log"):
            self._call(f"{domain}.enable", session=session, deadline=deadline)
        navigation = self._call("Page.navigate", {"url": url}, session=session, deadline=deadline)
        if "errorText" in navigation:
            self.events.append({"method": "Log.entryAdded", "params": {"entry": {
                "level": "error", "text": f"navigation failed: {navigation['errorText']}", "url": url}}})
            return None
        while time.monotonic() < deadline:
            # An evaluation that meets the page between two documents fails; the next one will not.
            reply = self._call("Runtime.evaluate", {"expression": _RENDERED, "returnByValue": True},
                               session=session, deadline=deadline, may_fail=True)
            rendered = reply.get("result", {}).get("value")
            if rendered is not None:
                self._drain(min(deadline, time.monotonic() + self._options.settle_s))
                return str(rendered)
            self._drain(min(deadline, time.monotonic() + self._options.poll_s))
        return None

    # ------------------------------------------------------------------ protocol
    def _send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> int:
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        data = memoryview(json.dumps(message).encode("utf-8") + b"\0")
        while data:
            data = data[os.write(self._commands, data):]
        return self._next_id

    def _call(self, method: str, params: dict[str, Any] | None = None, *, session: str | None = None,
              deadline: float, may_fail: bool = False) -> dict[str, Any]:
        """The result of ``method``; with ``may_fail``, an empty result when Chromium reports an error."""
        sent = self._send(method, params, session)
        while True:
            message = self._receive(deadline)
            if message is None:
                raise AffordGraspError(f"expected Chromium to answer {method} in time, got no answer; "
                                       f"its log ends: {self._log_tail()}")
            if message.get("id") == sent:
                if "error" in message and not may_fail:
                    raise AffordGraspError(f"expected Chromium to carry out {method}, got {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def _drain(self, until: float) -> None:
        while (message := self._receive(until)) is not None:
            self.events.append(message)

    def _receive(self, deadline: float) -> dict[str, Any] | None:
        """The next message, or None once ``deadline`` has passed."""
        while (end := self._buffer.find(b"\0")) < 0:
            ready, _, _ = select.select([self._replies], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                return None
            chunk = os.read(self._replies, 1 << 16)
            if not chunk:
                raise AffordGraspError(f"expected Chromium to keep running, got exit code {self._process.wait()}; "
                                       f"its log ends: {self._log_tail()}")
            self._buffer += chunk
        message = json.loads(self._buffer[:end])
        del self._buffer[:end + 1]
        return message

    def _log_tail(self) -> str:
        try:
            return self._log_path.read_text(errors="replace")[-self._options.log_tail_chars:]
        except OSError:
            return "(no log)"


# ---------------------------------------------------------------------------- events
def _console_errors(events: list[dict[str, Any]]) -> list[str]:
    """The error-level messages among the DevTools events, as text."""
    errors = []
    for event in events:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            text = " ".join(_remote_text(arg) for arg in params.get("args", ()))
            frames = params.get("stackTrace", {}).get("callFrames") or [{}]
            errors.append(_located(text, frames[0].get("url"), frames[0].get("lineNumber")))
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            description = details.get("exception", {}).get("description", "")
            text = f"{details.get('text', 'exception')} {description.splitlines()[0] if description else ''}"
            errors.append(_located(text.strip(), details.get("url"), details.get("lineNumber")))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            entry = params["entry"]
            errors.append(_located(entry.get("text", ""), entry.get("url"), entry.get("lineNumber")))
    return errors


def _remote_text(arg: dict[str, Any]) -> str:
    if "value" in arg:
        return str(arg["value"])
    return str(arg.get("description", arg.get("type", "")))


def _located(text: str, url: str | None, line: int | None) -> str:
    # DevTools line numbers start at 0.
    if not url:
        return text
    return f"{text} ({url}:{line + 1})" if line is not None else f"{text} ({url})"
