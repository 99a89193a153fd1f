"""SIGINT/SIGTERM during a mission: stop at once, cleanly.

`interrupt_on_signals()` makes either signal raise `MissionInterrupted` in the main
thread (where `visnav run` drives the mission): the exception is a `BaseException`
so no `except Exception` in the mission swallows it, and the `finally` blocks on
its way out close the nodes, end the front end's child process and finish the
MCAP log (summary and index). A second signal while that cleanup runs is ignored,
so the log is never left half-written. The exit code is the shell's 128 + signal
number (130 for SIGINT, 143 for SIGTERM).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator


class MissionInterrupted(BaseException):
    """The process got SIGINT or SIGTERM; unwinding closes the nodes and the log."""

    def __init__(self, signum: int):
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {self.signal_name}")


@contextlib.contextmanager
def interrupt_on_signals(signums: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """Inside the block the signals raise `MissionInterrupted` once; the previous handlers come back after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = []

    def handler(signum: int, frame: object) -> None:
        if fired:
            return  # cleanup in progress: finish it
        fired.append(signum)
        raise MissionInterrupted(signum)

    previous = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
