"""``affordgrasp._signals``: the one way the command line and the service swap stop handlers."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading

import pytest

from affordgrasp._signals import STOP_SIGNALS, handling, stop_line
from tests.terminal import default_stop_signals


def _mine(signum, frame):
    raise AssertionError("not to be called")


def _theirs(signum, frame):
    raise AssertionError("not to be called")


@pytest.fixture
def restored():
    """Whatever the test does to the stop handlers is undone after it."""
    found = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    yield
    for signum, handler in found.items():
        signal.signal(signum, handler)


def test_the_handler_holds_inside_and_the_found_ones_come_back(restored):
    signal.signal(signal.SIGINT, _theirs)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with handling(_mine) as installed:
        assert installed
        assert [signal.getsignal(s) for s in STOP_SIGNALS] == [_mine, _mine]
    assert [signal.getsignal(s) for s in STOP_SIGNALS] == [_theirs, signal.SIG_DFL]


def test_the_found_handlers_come_back_after_an_error(restored):
    signal.signal(signal.SIGTERM, _theirs)
    with pytest.raises(KeyError), handling(_mine, [signal.SIGTERM]):
        assert signal.getsignal(signal.SIGTERM) is _mine
        raise KeyError("inside")
    assert signal.getsignal(signal.SIGTERM) is _theirs


def test_an_ignored_signal_stays_ignored(restored):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _theirs)
    with handling(_mine) as installed:
        assert installed
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN and signal.getsignal(signal.SIGTERM) is _mine
    with handling(_mine, [signal.SIGINT]) as installed:
        assert not installed and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN and signal.getsignal(signal.SIGTERM) is _theirs


def test_outside_the_main_thread_nothing_changes(restored):
    signal.signal(signal.SIGTERM, _theirs)
    seen = []

    def run():
        with handling(_mine) as installed:
            seen.append((installed, signal.getsignal(signal.SIGTERM)))

    thread = threading.Thread(target=run)
    thread.start()
    thread.join()
    assert seen == [(False, _theirs)]
    assert signal.getsignal(signal.SIGTERM) is _theirs


def test_the_stop_lines():
    assert stop_line(signal.SIGINT) == "error: interrupted (SIGINT)"
    assert stop_line(signal.SIGTERM) == "error: terminated (SIGTERM)"
    assert stop_line(signal.SIGHUP) == "error: stopped (SIGHUP)"


@pytest.mark.parametrize("signum", STOP_SIGNALS)
def test_exit_now_ends_with_one_line_after_what_was_printed(signum):
    program = ("import os, signal, sys, time\n"
               "from affordgrasp._signals import exit_now, handling\n"
               "with handling(exit_now):\n"
               "    sys.stdout.write('printed before')\n"  # buffered: no newline, stdout a pipe
               f"    signal.raise_signal({int(signum)})\n"
               "    time.sleep(60)\n")
    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=120, check=False,
                          preexec_fn=default_stop_signals)
    assert done.returncode == 128 + signum, done.stderr
    assert done.stdout == "printed before"
    assert done.stderr == stop_line(signum) + "\n"


def test_the_command_line_raises_stopped_and_reports_it(restored):
    from affordgrasp.cli._app import Stopped, _signals_raise, stop_received

    signal.signal(signal.SIGTERM, _theirs)
    with pytest.raises(Stopped) as stopped, _signals_raise():
        signal.raise_signal(signal.SIGTERM)
    assert stopped.value.signum == signal.SIGTERM
    assert stop_received() is not None and stop_received().signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is _theirs
    with _signals_raise():  # a new command starts with no stop received
        assert stop_received() is None


def test_the_service_leaves_a_repeated_stop_to_the_server(restored):
    """uvicorn raises the signal it stopped on again for the handlers it found: a no-op here."""
    from affordgrasp.service.server import _stopping_is_the_servers

    signal.signal(signal.SIGINT, _theirs)
    with _stopping_is_the_servers() as installed:
        assert installed
        for signum in STOP_SIGNALS:
            signal.raise_signal(signum)  # returns: neither the process ends nor anything raises
    assert signal.getsignal(signal.SIGINT) is _theirs



def test_a_stop_inside_a_weakref_callback_is_delivered_again(restored, capsys):
    """A signal whose handler raises inside a finalizer cannot propagate from there (Python
    prints "Exception ignored" and goes on): the command line sends it again."""
    import time
    import weakref

    from affordgrasp.cli._app import Stopped, _signals_raise

    class Thing:
        pass

    signal.signal(signal.SIGTERM, _theirs)
    in_callback: list[bool] = []

    def callback(_ref: object) -> None:
        in_callback.append(True)
        signal.raise_signal(signal.SIGTERM)  # the handler runs here, in the callback
        in_callback.append(False)  # never reached: Stopped was raised on the line before

    with pytest.raises(Stopped) as stopped, _signals_raise():
        thing = Thing()
        ref = weakref.ref(thing, callback)
        del thing  # the callback runs now (CPython: reference counting)
        assert ref() is None and in_callback == [True]
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            time.sleep(0.001)
    assert stopped.value.signum == signal.SIGTERM
    assert "Exception ignored" not in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is _theirs
