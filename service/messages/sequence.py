"""Per-publisher sequence numbers on the receiving side (the bus applies the check)."""

from __future__ import annotations


class SequenceTracker:
    """Per-(key, publisher) forward-moving sequence numbers: duplicates and stale messages dropped, gaps
    counted. A restarted node uses a new publisher name, so its seq restarting at 0 is not stale."""

    def __init__(self) -> None:
        self._last: dict[tuple[str, str], int] = {}
        self.duplicates = 0
        self.gaps = 0
        self.missing = 0

    def accept(self, key: str, publisher: str, seq: int) -> bool:
        k = (key, publisher)
        last = self._last.get(k)
        if last is not None and seq <= last:
            self.duplicates += 1
            return False
        if last is not None and seq > last + 1:
            self.gaps += 1
            self.missing += seq - last - 1
        self._last[k] = seq
        return True
