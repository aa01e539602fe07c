"""Ctrl-C and SIGTERM during a run: the round loop stops at a round boundary, resumable.

Why a module: the driver (pipeline.cli), the coordinator and the sweep share the same notion of
an interrupted run and of the guard that makes sure no library call swallows Ctrl-C.
"""

from __future__ import annotations

import contextlib
import signal
import threading

from pipeline.resume import resume_command


@contextlib.contextmanager
def interrupt_guard():
    """Ctrl-C during the round loop: the usual KeyboardInterrupt at once, and the event set so
    the loop raises again at its next round boundary, in case a library call swallowed the first
    one (a run must never ignore Ctrl-C). A no-op off the main thread or under a custom handler."""
    event = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or previous is not signal.default_int_handler:
        yield event
        return

    def handler(signum, frame):
        event.set()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield event
    finally:
        signal.signal(signal.SIGINT, previous)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run: the actors are stopped and the last completed round is checkpointed."""

    def __init__(self, run_id: str, task: str, round_index: int):
        super().__init__(f"run {run_id} interrupted after round {round_index}; continue it with "
                         f"`{resume_command('run', run_id, task)}`")
        self.run_id, self.task, self.round_index = run_id, task, round_index
