"""SIGINT/SIGTERM during a mission: stop at once, cleanly.

`interrupt_on_signals()` makes either signal raise `MissionInterrupted` in the main
thread (where `visnav run` drives the mission): the exception is a `BaseException`
so no handler of `Exception` in the mission swallows it, and the `finally` blocks on
its way out close the nodes and finish the MCAP log (summary and index). While
nodes are being started or closed or a map is being saved (a function named in
`DEFER_IN` is on the stack) the signal is only recorded: raising there would leave a
half-started node, a half-written log or a map between its two renames. A recorded signal is raised
at the next `Interrupts.check()` (the CLI calls it from the mission's progress
callback) or reported when the run returns. A second signal is ignored. The exit
code is the shell's 128 + signal number (130 for SIGINT, 143 for SIGTERM).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

DEFER_IN = frozenset({"start_nodes", "close", "save_map"})


class MissionInterrupted(BaseException):
    """The process got SIGINT or SIGTERM; unwinding closes the nodes and the log."""

    def __init__(self, signum: int):
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {self.signal_name}")


class Interrupts:
    """The signal state of one `interrupt_on_signals` block."""

    def __init__(self) -> None:
        self.pending: int | None = None
        self.raised = False

    def check(self) -> None:
        """Raise a recorded signal now (call where unwinding is safe)."""
        if self.pending is not None and not self.raised:
            self.raised = True
            raise MissionInterrupted(self.pending)

    def handler(self, signum: int, frame) -> None:
        if self.pending is not None:
            return  # already stopping: let the cleanup finish
        self.pending = signum
        f = frame
        while f is not None:
            if f.f_code.co_name in DEFER_IN:
                return
            f = f.f_back
        self.check()


@contextlib.contextmanager
def interrupt_on_signals(signums: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[Interrupts]:
    """Inside the block the signals stop the mission (see the module doc); the previous handlers come back
    after. A signal recorded but never raised is raised on leaving the block."""
    state = Interrupts()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return
    previous = {s: signal.signal(s, state.handler) for s in signums}
    try:
        yield state
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    state.check()
