"""What the mission logic needs from the world around it, and nothing more.

The mission (seed slide 35) is written once against `MissionContext`: in a
unit test or a benchmark the context wraps the simulator and an in-process
estimator; in the service, the planner node provides a context whose
`capture`/`move` travel over the Zenoh bus to the driver node and whose `add`
publishes measurements to the estimator node. A context is also a
`frontend.driver.Driver`, so the homing loop runs on it unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from factors.measurements import Measurement, NodeKey
from frontend.camera import PinholeCamera
from frontend.driver import MotionReport


class MissionContext(Protocol):
    camera: PinholeCamera
    """The camera as calibrated (intrinsics, distortion, calibrated tilt); never the simulator's truth."""

    target_images: Mapping[int, np.ndarray]
    """The mission's input: target id -> grayscale image taken from that target pose."""

    @property
    def pose_key(self) -> NodeKey:
        """The graph node X(k) of the robot's current pose (advances with every `move`)."""
        ...

    def capture(self) -> np.ndarray:
        """A grayscale uint8 image taken at `pose_key`."""
        ...

    def move(self, beta_rad: float, dist_m: float) -> MotionReport:
        """Rotate, then travel; records the odometry step X(k) -> X(k+1) with the estimator."""
        ...

    def add(self, measurement: Measurement) -> None:
        """Hand a vision measurement (relative pose, range, coincidence, prior) to the estimator."""
        ...

    def estimate(self, key: NodeKey) -> tuple[np.ndarray, np.ndarray] | None:
        """Current estimate of a node: ((3,) pose x, y, theta in the reference frame, (3, 3) covariance), or None."""
        ...

    def progress(self, phase: str, **info: object) -> None:
        """Report mission progress (phase name, targets found, images taken, ...) to the operator."""
        ...

    def map_changed(self, room: Any, coverage_xy_fraction: np.ndarray | None) -> None:
        """The room map (a `RoomMap`) or the coverage (per free cell, fraction of headings seen) changed."""
        ...


def target_features(ctx: MissionContext) -> dict[int, Any]:
    """SIFT features of the context's target images, extracted once per image and kept on the context: a
    mission and every navigation after it (a served goto) start from the same targets."""
    from frontend.features import extract

    cache: dict[int, tuple[np.ndarray, Any]] = ctx.__dict__.setdefault("_target_features", {})
    out = {}
    for k, img in ctx.target_images.items():
        hit = cache.get(int(k))
        if hit is None or hit[0] is not img:
            hit = cache[int(k)] = (img, extract(img))
        out[int(k)] = hit[1]
    return out
