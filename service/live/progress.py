"""The terminal progress display of `visnav run`: one live status line and a summary line per phase.

Fed by the mission's progress events (`ctx.progress(phase, **info)`, the runner's `on_progress`) and
by the planner context's counters (images taken, travel), polled. On a terminal (`stream.isatty()`)
a `rich` live line shows phase, targets found of total, images, travel, graph edges done of total,
elapsed and a rough remaining time, and every finished phase leaves one summary line above it.
Without a terminal (CI, pipes) the same facts go out as plain lines, one per progress event, with no
control characters.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

PHASE_OF_EVENT = {
    "calibrate-tilt": "calibration", "start": "start", "room-estimation": "room estimation",
    "explore": "search", "coverage": "search", "target-found": "search", "target-approach": "search",
    "recover": None, "return-to-reference": None, "graph": "graph", "done": "done", "excursion": "excursion",
    "nav-trial": "navigation", "nav-scan": "navigation", "nav-path": "navigation", "plan": None,
}
QUIET_EVENTS = ("plan",)
"""Events that update the display but print no plain line (a planned path per drive would flood a log)."""
"""Mission progress event -> the phase it belongs to (None: stays in the current phase)."""

_SHARE = {"room estimation": (0.0, 0.15), "search": (0.15, 0.55), "graph": (0.70, 0.30)}
"""Rough share of a full mission's wall time per phase (start, width), for the remaining-time guess."""


@dataclass
class ProgressState:
    """What the display shows; updated from progress events and polled counters."""

    phase: str = "starting"
    event: str = ""
    targets_found: int = 0
    targets_total: int = 0
    images: int = 0
    travel_m: float = 0.0
    edges_done: int = 0
    edges_total: int = 0
    covered: float = 0.0
    room_pairs: tuple[int, int] = (0, 0)
    t0: float = field(default_factory=time.monotonic)
    phase_t0: float = field(default_factory=time.monotonic)
    phase_images0: int = 0
    phase_travel0: float = 0.0

    def elapsed_s(self) -> float:
        return time.monotonic() - self.t0

    def fraction_done(self) -> float | None:
        """Rough fraction of the mission done (None when there is no basis for a guess yet)."""
        if self.phase == "done":
            return 1.0
        if self.phase not in _SHARE:
            return None
        start, width = _SHARE[self.phase]
        if self.phase == "room estimation":
            k, n = self.room_pairs
            inner = k / n if n else 0.0
        elif self.phase == "search":
            inner = max(self.covered, self.targets_found / self.targets_total if self.targets_total else 0.0)
        else:
            inner = self.edges_done / self.edges_total if self.edges_total else 0.0
        return start + width * min(max(inner, 0.0), 1.0)

    def remaining_s(self) -> float | None:
        f = self.fraction_done()
        if f is None or f < 0.05 or f >= 1.0:
            return None
        return self.elapsed_s() * (1.0 - f) / f

    def line(self) -> str:
        """`phase | targets found/total | images N | travel m | edges done/total | elapsed | ~remaining left`."""
        rem = self.remaining_s()
        total = str(self.targets_total) if self.targets_total else "?"
        return (f"{self.phase} | targets {self.targets_found}/{total} | images {self.images} | {self.travel_m:.1f} m"
                f" | edges {self.edges_done}/{self.edges_total} | {_dur(self.elapsed_s())}"
                f" | {'~' + _dur(rem) + ' left' if rem is not None else '? left'}")

    def phase_summary(self) -> str:
        dt = time.monotonic() - self.phase_t0
        s = (f"{self.phase} done in {_dur(dt)}: {self.images - self.phase_images0} images, "
             f"{self.travel_m - self.phase_travel0:.1f} m")
        if self.phase == "search":
            s += f", {self.targets_found}/{self.targets_total} targets"
        elif self.phase == "graph":  # driven, the failed ones too: the graph's ok count follows as "edges"
            s += f", {self.edges_done}/{self.edges_total} edges driven"
        return s


def _dur(s: float) -> str:
    s = round(s)
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class ProgressDisplay:
    """Takes `on_progress(event, info)` calls; `counters()` (optional) returns (images, travel_m)."""

    def __init__(self, stream: TextIO | None = None, counters: Callable[[], tuple[int, float]] | None = None,
                 refresh_s: float = 0.5, live: bool | None = None):
        self.stream = stream or sys.stderr
        self.counters = counters
        self.state = ProgressState()
        self.live = self.stream.isatty() if live is None else live
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._rich = None
        self.console = None
        if self.live:
            from rich.console import Console
            from rich.live import Live
            from rich.text import Text

            self._text = lambda s: Text(s, no_wrap=True, overflow="ellipsis")  # one line, also when narrow
            self.console = Console(file=self.stream, force_terminal=True)
            self._rich = Live(self._text(self.state.line()), console=self.console, refresh_per_second=4, transient=True)
            self._rich.start()
            self._ticker = threading.Thread(target=self._tick, args=(refresh_s,), name="progress", daemon=True)
            self._ticker.start()

    # ------------------------------------------------------------ input
    def __call__(self, event: str, info: dict[str, Any]) -> None:
        with self._lock:
            st = self.state
            self._poll()
            phase = PHASE_OF_EVENT.get(event)  # unknown events (the runner's "edges") keep the phase
            if phase is not None and phase != st.phase:
                self._end_phase()
                st.phase, st.phase_t0 = phase, time.monotonic()
                st.phase_images0, st.phase_travel0 = st.images, st.travel_m
            st.event = event
            self._absorb(event, info)
            if not self.live and event not in QUIET_EVENTS:
                extra = " ".join(f"{k}={v}" for k, v in info.items() if not isinstance(v, (list, dict)))
                self._plain(f"[{event}] {st.line()}" + (f" ({extra})" if extra else ""))
            else:
                self._refresh()

    def set_counters(self, counters: Callable[[], tuple[int, float]]) -> None:
        self.counters = counters

    def _absorb(self, event: str, info: dict[str, Any]) -> None:
        st = self.state
        if "targets_total" in info:
            st.targets_total = int(info["targets_total"])
        if "targets_found" in info:
            st.targets_found = int(info["targets_found"])
        if "images_taken" in info:
            st.images = max(st.images, int(info["images_taken"]))
        if "covered" in info:
            st.covered = float(info["covered"])
        if event == "room-estimation" and "pair" in info:
            st.room_pairs = (int(info["pair"]), int(info.get("of", 0)))
        if event == "graph":  # the planned edges (all pairs or the sparse graph's), else all pairs
            n = st.targets_found
            st.edges_total = int(info.get("edges_total", n * (n - 1) // 2))
            st.edges_done = int(info.get("edges_done", st.edges_done))
        if event == "edges":  # the runner's final count from the graph
            st.edges_done, st.edges_total = int(info["edges_ok"]), int(info["edges_total"])

    def _poll(self) -> None:
        if self.counters is not None:
            images, travel = self.counters()
            self.state.images = max(self.state.images, int(images))
            self.state.travel_m = float(travel)

    # ------------------------------------------------------------ output
    def _end_phase(self) -> None:
        st = self.state
        if st.phase in ("starting", "start", "done"):
            return
        self._print(st.phase_summary())

    def _print(self, text: str) -> None:
        if self.live:
            self.console.print(text, markup=False, highlight=False)
        else:
            self._plain(text)

    def _plain(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def _refresh(self) -> None:
        if self._rich is not None:
            self._rich.update(self._text(self.state.line()))

    def _tick(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            with self._lock:
                self._poll()
                self._refresh()

    def close(self) -> None:
        """End the display: the last phase's summary line, and the live line is removed."""
        self._stop.set()
        with self._lock:
            self._poll()
            if self.state.phase not in ("done", "starting"):
                self._end_phase()
            if self.state.phase == "done" or self.state.phase == "navigation":
                total = self.state.targets_total or "?"
                self._print(f"finished in {_dur(self.state.elapsed_s())}: {self.state.targets_found}/"
                            f"{total} targets, {self.state.images} images, "
                            f"{self.state.travel_m:.1f} m, {self.state.edges_done}/{self.state.edges_total} edges")
            if self._rich is not None:
                self._rich.stop()
                self._rich = None


LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def log_to_file(path: Path) -> logging.Handler:
    """Send every log line (INFO and up, DEBUG with -v's root level) to `path`; returns the handler."""
    path.parent.mkdir(parents=True, exist_ok=True)
    h = logging.FileHandler(path, encoding="utf-8")
    h.setFormatter(logging.Formatter(LOG_FORMAT))
    logging.getLogger().addHandler(h)
    return h
