"""Starting a command as a terminal would: with SIGINT and SIGTERM at their default actions.

A test run started in the background of a non-interactive shell (or under ``nohup`` and the
like) ignores SIGINT, and its children inherit that; the command line rightly keeps a signal it
was started ignoring ignored. Tests of what Ctrl-C does start their command with this as
``preexec_fn``, so that it sees what a user's terminal gives it.
"""

from __future__ import annotations

import signal


def default_stop_signals() -> None:
    """In the child, before it runs the command: SIGINT and SIGTERM back to their defaults."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_DFL)
