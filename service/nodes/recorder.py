"""Recorder node: every valid message on `visnav/**` into the run's MCAP log (see `service.recorder`).

Payloads are validated like any node would (so a fuzzed payload is counted,
not logged) and written byte-for-byte. Images arrive through the bounded lossy
queue (drops counted in `counters.dropped`); every other topic is reliable.
"""

from __future__ import annotations

import logging
from pathlib import Path

from service.bus import NodeBus
from service.messages import Message
from service.recorder import McapRecorder

log = logging.getLogger(__name__)


class RecorderNode:
    def __init__(self, node: NodeBus, path: str | Path, flush_period_s: float = 0.5,
                 chunk_size_bytes: int = 1 << 20, metadata: dict[str, str] | None = None):
        self.node = node
        self.recorder = McapRecorder(path, flush_period_s, chunk_size_bytes, metadata)
        self.path = self.recorder.path
        self._written_seq: dict[tuple[str, str], int] = {}  # (key, publisher id) -> last seq logged
        node.subscribe("**", self._on_message, with_payload=True)
        self._status = node.publisher(f"status/{node.name}")
        node.heartbeat(2.0, self.status)

    def status(self) -> None:
        from service.messages import NodeState, NodeStatus

        self._status.send(NodeStatus, node=self.node.name, state=NodeState.RUNNING,
                          info={"logged": sum(self.recorder.logged.values())}, counters=self.node.counters.as_dict())

    def _on_message(self, key: str, msg: Message, payload: bytes) -> None:
        self.recorder.write_message(key, msg, payload)
        self._written_seq[(key, msg.publisher)] = msg.seq

    def not_logged(self, sent: dict[tuple[str, str], int]) -> list[tuple[str, str]]:
        """The (key, publisher id) entries of `sent` (-> last seq sent, `Bus.sent_reliable`) whose last
        message is not in the log yet."""
        return sorted({k for k, seq in sent.items() if self._written_seq.get(k, -1) < seq})

    @property
    def logged(self) -> dict[str, int]:
        return dict(self.recorder.logged)

    def close(self) -> None:
        self.node.drain(2.0)
        self.recorder.close()
