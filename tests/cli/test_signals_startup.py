"""Ctrl-C and SIGTERM while ``affordgrasp`` is still starting: one line and 130 / 143, never a traceback.

Loading the commands takes seconds (NumPy, SciPy, typer, Pillow...). The entry point makes both
signals end the process with the line a stop gets later before it loads anything heavy. To hit
given moments of the start-up, a small launcher holds the process inside the first import of a
given module (or inside typer's building of the command) and says so on stdout; the test then
sends the signal. The installed console script is checked too, at seeded moments after it is
found to handle SIGTERM (which Python leaves to the default action until the entry point runs).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.terminal import default_stop_signals

_SETTLE_S = 120.0  # the most a start-up on a busy machine may take to reach a point and exit

# Runs the console script's ``from affordgrasp.cli import main; main()`` with the process held at
# ``HOLD``: the first import of that module, or ``get_command`` for typer's building of the command.
_LAUNCHER = r"""
import sys, time
HOLD = sys.argv.pop(1)

def _hold():
    sys.stdout.write("holding at " + HOLD + "\n")
    sys.stdout.flush()
    while True:
        time.sleep(0.01)

class _Holder:
    @staticmethod
    def find_spec(name, path=None, target=None):
        if name == HOLD:
            _hold()
        return None

if HOLD == "get_command":
    import typer.main
    typer.main.get_command = lambda app: _hold()
else:
    sys.meta_path.insert(0, _Holder)
from affordgrasp.cli import main
main()
"""


def _read_line(stream, timeout_s: float) -> str:
    """The next line of ``stream``, or "" when the process ends (or nothing comes) first."""
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return line[0] if line else ""


def _one_stop_line(code: int, stderr: str, signum: int) -> None:
    assert "Traceback" not in stderr, stderr
    assert code == 128 + signum, stderr
    what = "interrupted" if signum == signal.SIGINT else "terminated"
    assert stderr.splitlines() == [f"error: {what} ({signal.Signals(signum).name})"], stderr


def _run_held(hold: str, signum: int, args: list[str]) -> tuple[int, str]:
    proc = subprocess.Popen([sys.executable, "-c", _LAUNCHER, hold, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=default_stop_signals)
    try:
        line = _read_line(proc.stdout, _SETTLE_S)
        ended = proc.poll() is not None
        assert line == f"holding at {hold}\n", (line, proc.stderr.read() if ended else "still running")
        os.killpg(proc.pid, signum)  # as a terminal's Ctrl-C: to the whole group
        _, stderr = proc.communicate(timeout=_SETTLE_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, stderr


@pytest.mark.parametrize("hold, signum", [
    ("typer", signal.SIGINT),  # the command line's first heavy import
    ("numpy", signal.SIGINT),
    ("scipy.spatial", signal.SIGINT),  # inside a package's import of its C extensions
    ("PIL", signal.SIGTERM),
    ("affordgrasp.cli.serve", signal.SIGINT),  # the last command group
    ("get_command", signal.SIGINT),  # everything loaded, the command not yet handling signals itself
    ("get_command", signal.SIGTERM),
])
def test_a_stop_during_start_up_is_one_line(hold, signum):
    code, stderr = _run_held(hold, signum, ["predict", "--help"])
    _one_stop_line(code, stderr, signum)


def test_importing_the_command_line_loads_nothing_heavy():
    """The console script imports ``affordgrasp.cli`` before ``main`` can handle a signal: that
    import must stay free of the libraries that take the start-up's seconds."""
    heavy = ("numpy", "scipy", "typer", "click", "rich", "torch", "PIL", "onnxruntime")
    probe = f"import sys, affordgrasp.cli; print(sorted(m for m in {heavy!r} if m in sys.modules))"
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert loaded.stdout.strip() == "[]", loaded.stdout + loaded.stderr


def _handles(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler of its own for ``signum`` (Linux /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next((line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:")), "0")
    return bool(int(mask, 16) >> (signum - 1) & 1)


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads signal masks from Linux /proc")
@pytest.mark.parametrize("seed", range(4))
def test_the_console_script_stopped_early(seed):
    script = Path(sys.executable).with_name("affordgrasp")
    if not script.is_file():
        pytest.skip("no installed console script beside the interpreter")
    proc = subprocess.Popen([str(script), "--version"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=default_stop_signals)
    try:
        deadline = time.monotonic() + _SETTLE_S
        while not _handles(proc.pid, signal.SIGTERM) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)
        time.sleep(np.random.default_rng(seed).uniform(0.0, 1.0) if seed else 0.0)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=_SETTLE_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if proc.returncode == 0:  # it finished before the signal
        assert stdout.strip() and not stderr.strip(), stderr
    else:
        _one_stop_line(proc.returncode, stderr, signal.SIGINT)
