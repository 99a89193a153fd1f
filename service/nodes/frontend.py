"""Front-end node: camera images -> target recognition (seed slides 21, 26-28) -> `frontend/match`.

Every image on `camera/image` (streamed) and `camera/capture` (answers to the
planner) is matched against the registered target images
(`frontend.target_match.TargetMatcher` on SIFT features); a Yes or Maybe is
published as a `TargetMatch`. The mission's own homing and relative-pose
measurements run in the planner (it owns the closed loops); this node is the
place where streaming recognition grows.

GOTCHAS: a busy Python thread in the receiving process slows Zenoh's callback
thread (the GIL: 0.1 -> 5 ms). With `compute="process"` the matching runs in a
spawned child process and this process only receives, decodes and forwards
(images go through a bounded queue; when the child is behind, the oldest
waiting image is dropped and counted in `counters.dropped`). The child runs at
lower priority (`COMPUTE_NICE`): its answers are advisory, the planner's own
vision is on the mission's critical path.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import threading
from typing import Any

from service.bus import NodeBus
from service.messages import (CameraImage, CameraInfo, MatchVerdict, NodeState, NodeStatus, TargetMatch,
                              TargetRegistration, decode_image)

log = logging.getLogger(__name__)

HEARTBEAT_S = 2.0
COMPUTE_NICE = 10
"""Niceness of the spawned matching process. Small-world mission, busy 2-core machine: 128 s with an un-niced
matching child vs 78 s without a front end; niced, 53 s vs 44 s (local, no bus: 50 s)."""
_VERDICT = {"YES": MatchVerdict.YES, "MAYBE": MatchVerdict.MAYBE, "NO": MatchVerdict.NO}


class _Matcher:
    """Targets + camera -> per-image matches; rebuilt when a target or the camera changes."""

    def __init__(self) -> None:
        self.camera = None
        self.targets: dict[int, Any] = {}
        self._matcher = None

    def set_camera(self, camera) -> None:
        self.camera, self._matcher = camera, None

    def add_target(self, tid: int, gray) -> None:
        from frontend.features import extract

        self.targets[int(tid)] = extract(gray)
        self._matcher = None

    def match(self, gray) -> list[tuple[int, str, int, float]]:
        from frontend.features import extract
        from frontend.target_match import TargetMatcher

        feats = extract(gray)
        if not self.targets or self.camera is None:
            return []
        if self._matcher is None:
            self._matcher = TargetMatcher(self.targets, self.camera)
        return [(r.target_id, r.level.name, int(r.num_inliers), float(r.score)) for r in self._matcher.match(feats)]


def _compute_main(inq: "mp.Queue", outq: "mp.Queue") -> None:
    """Child process: ('camera', CameraInfo fields) / ('target', id, bytes) / ('image', tag, bytes) / None."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent node ends us
    parent = os.getppid()
    try:  # recognition here is advisory: never take CPU from the mission's own vision on a 2-core machine
        os.nice(COMPUTE_NICE)
    except OSError:
        pass
    m = _Matcher()
    while True:
        try:
            item = inq.get(timeout=1.0)
        except queue.Empty:
            if os.getppid() != parent:  # the node was killed: do not linger as an orphan
                return
            continue
        if item is None:
            return
        try:
            if item[0] == "camera":
                m.set_camera(CameraInfo(**item[1]).to_camera())
            elif item[0] == "target":
                m.add_target(item[1], decode_image(item[2]))
            elif item[0] == "image":
                outq.put((item[1], m.match(decode_image(item[2]))))
        except Exception as e:  # one bad image must not end the worker
            outq.put((item[1] if item[0] == "image" else None, f"error: {type(e).__name__}: {e}"))


class FrontendNode:
    def __init__(self, node: NodeBus, compute: str = "thread", max_backlog: int = 2):
        if compute not in ("thread", "process", "none"):
            raise ValueError(f"compute must be 'thread', 'process' or 'none', got {compute!r}")
        self.node = node
        self.compute = compute
        self.matches_published = 0
        self.images_processed = 0
        self._matcher = _Matcher()
        self._pub = node.publisher("frontend/match")
        self._status = node.publisher(f"status/{node.name}")
        self._pending: dict[int, tuple[int, int]] = {}
        self._backlog = 0
        self._max_backlog = max_backlog
        self._lock = threading.Lock()
        self._levelled = False  # a planner's levelled camera (camera/levelled) has arrived
        if compute == "process":
            ctx = mp.get_context("spawn")  # GOTCHAS: a forked child of a Zenoh process hangs
            self._inq, self._outq = ctx.Queue(), ctx.Queue()
            # work still queued for the child is advisory: it must never hold the process's exit (the
            # queue's feeder thread would block on a full pipe once the child is gone)
            self._inq.cancel_join_thread()
            self._proc = ctx.Process(target=_compute_main, args=(self._inq, self._outq), daemon=True,
                                     name="visnav-frontend-compute")
            self._proc.start()
            self._reader = threading.Thread(target=self._read_results, daemon=True, name="frontend-results")
            self._reader.start()
        node.subscribe("camera/info", self._on_camera, CameraInfo)
        node.subscribe("camera/levelled", self._on_levelled, CameraInfo)
        node.subscribe("targets/image", self._on_target, TargetRegistration)
        node.subscribe("camera/image", self._on_image, CameraImage, track_latency=True)
        node.subscribe("camera/capture", self._on_image, CameraImage, track_latency=True)
        self.status()
        node.heartbeat(HEARTBEAT_S, self.status)

    def status(self) -> None:
        self._status.send(NodeStatus, node=self.node.name, state=NodeState.RUNNING,
                          info={"images_processed": self.images_processed, "matches": self.matches_published},
                          counters=self.node.counters.as_dict())

    def _on_levelled(self, key: str, info: CameraInfo) -> None:
        """The planner's tilt-calibrated camera (issue 7): it replaces the driver's from now on."""
        self._levelled = True
        self._set_camera(info)

    def _on_camera(self, key: str, info: CameraInfo) -> None:
        if not self._levelled:  # a driver re-announcing its camera must not undo the levelling
            self._set_camera(info)

    def _set_camera(self, info: CameraInfo) -> None:
        if self.compute == "process":
            fields = {f: getattr(info, f) for f in info.__dataclass_fields__}
            self._inq.put(("camera", fields))
        elif self.compute == "thread":
            self._matcher.set_camera(info.to_camera())

    def _on_target(self, key: str, reg: TargetRegistration) -> None:
        if self.compute == "process":
            self._inq.put(("target", reg.target_id, reg.data))
        elif self.compute == "thread":
            self._matcher.add_target(reg.target_id, reg.to_array())

    def _on_image(self, key: str, img: CameraImage) -> None:
        if self.compute == "none":
            self.images_processed += 1
            return
        if self.compute == "process":
            with self._lock:
                if self._backlog >= self._max_backlog:
                    self.node.counters.dropped += 1
                    return
                self._backlog += 1
                self._pending[img.seq] = (img.pose_index, img.seq)
            self._inq.put(("image", img.seq, img.data))
            return
        self._publish(img.pose_index, img.seq, self._matcher.match(img.to_array()))

    def _publish(self, pose_index: int, image_seq: int, results: Any) -> None:
        self.images_processed += 1
        if isinstance(results, str):
            log.warning("front end failed on image %d: %s", image_seq, results)
            return
        for tid, level, n_inl, score in results:
            verdict = _VERDICT.get(level, MatchVerdict.NO)
            if verdict is MatchVerdict.NO:
                continue
            self._pub.send(TargetMatch, pose_index=pose_index, image_seq=image_seq, target_id=int(tid),
                           verdict=verdict, n_inliers=n_inl, score=score)
            self.matches_published += 1

    def _read_results(self) -> None:
        while True:
            try:
                item = self._outq.get(timeout=0.5)
            except queue.Empty:
                if not self._proc.is_alive():
                    return
                continue
            except (EOFError, OSError):
                return
            tag, results = item
            if tag is None:
                continue
            with self._lock:
                self._backlog = max(0, self._backlog - 1)
                pose_index, seq = self._pending.pop(tag, (0, tag))
            self._publish(pose_index, seq, results)

    def close(self) -> None:
        if self.compute == "process":
            try:
                if self._proc.is_alive():
                    self._inq.put(None)
                    self._proc.join(timeout=3)
            finally:
                if self._proc.is_alive():
                    self._proc.terminate()
                    self._proc.join(timeout=2)
                # the child is gone: queued images must not hold the exit (the queue's feeder thread
                # would wait for a reader that no longer exists)
                self._inq.cancel_join_thread()
                self._inq.close()
