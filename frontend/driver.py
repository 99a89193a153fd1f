"""The small robot interface the closed loops (homing, calibration) drive.

Seed slide 10: homing alternates "find the direction" and "find the distance",
each needing an image and a motion. Anything that can take a picture and
execute the thesis' motion (rotate beta, then travel d; slide 32) is a
`Driver`: the simulator directly, or a proxy that speaks over the bus.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class MotionReport:
    """What the robot reports after a motion command: its odometry reading.

    `beta_rad`/`dist_m` are the odometry's measured rotation and travel (noisy,
    and `dist_m` may be shorter than commanded when `blocked` by an obstacle);
    the sigmas are the odometry model's standard deviations for that motion.
    """

    beta_rad: float
    dist_m: float
    sigma_beta_rad: float
    sigma_dist_m: float
    blocked: bool = False


class Driver(Protocol):
    def capture(self) -> np.ndarray:
        """One grayscale uint8 image (H, W) from the robot's camera, as the sensor delivers it."""
        ...

    def move(self, beta_rad: float, dist_m: float) -> MotionReport:
        """Rotate by `beta_rad` (CCW), then travel `dist_m` forward; return the odometry reading."""
        ...
