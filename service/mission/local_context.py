"""An in-process `MissionContext`: the simulated robot and an in-process iSAM2 estimator (no bus).

Tests and benches run the mission through it; the service runs the same
mission through the planner node's bus-backed context. The robot's truth
(`robot.true_pose`) is never read by the mission: only `truth_pose()` here
exposes it, for evaluation.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping

import numpy as np

from factors.measurements import REFERENCE, Measurement, NodeKey, OdometryStep, robot
from frontend.driver import MotionReport
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


class LocalMissionContext:
    """MissionContext over a `SimRobot`-like driver and a `factors.estimator.Estimator`.

    Args:
        sim: object with `.camera`, `.capture()`, `.move(beta, d) -> MotionReport`, `.target_images()`.
        estimator: a `factors.estimator.Estimator` (made here when None).
        on_progress: called as on_progress(phase, info) for every progress report.
    """

    def __init__(self, sim, estimator=None, on_progress: Callable[[str, dict], None] | None = None,
                 target_images: Mapping[int, np.ndarray] | None = None) -> None:
        from factors.estimator import Estimator

        self.sim = sim
        self.camera = sim.camera
        self.target_images = dict(target_images if target_images is not None else sim.target_images())
        self.estimator = estimator if estimator is not None else Estimator()
        self._k = 0
        self.images_taken = 0
        self.travel_m = 0.0
        self.moves = 0
        self.on_progress = on_progress
        self.on_map: Callable[[object, object], None] | None = None  # set by a viewer (live map)
        self.measurements: list[Measurement] = []
        self.rejected: list[tuple[Measurement, str]] = []
        self.trajectory_est: list[tuple[int, np.ndarray]] = []
        self.trajectory_true: list[np.ndarray] = [np.asarray(self.truth_pose(), float)]

    # -------------------------------------------------------------- protocol
    @property
    def pose_key(self) -> NodeKey:
        return robot(self._k)

    def capture(self) -> np.ndarray:
        self.images_taken += 1
        return self.sim.capture()

    def move(self, beta_rad: float, dist_m: float) -> MotionReport:
        rep = self.sim.move(float(beta_rad), float(dist_m))
        self.moves += 1
        self.travel_m += abs(rep.dist_m)
        a, b = robot(self._k), robot(self._k + 1)
        self._k += 1
        self.add(OdometryStep(a, b, float(rep.beta_rad), float(rep.dist_m),
                              max(float(rep.sigma_beta_rad), 1e-5), max(float(rep.sigma_dist_m), 1e-5)))
        self.trajectory_true.append(np.asarray(self.truth_pose(), float))
        return rep

    def add(self, measurement: Measurement) -> None:
        self.measurements.append(measurement)
        res = self.estimator.add(measurement)
        if not res.ok:
            status = getattr(res.status, "name", str(res.status))
            if status != "DEFERRED":
                self.rejected.append((measurement, res.reason))
                log.warning("estimator %s %s: %s", status, type(measurement).__name__, res.reason)

    def estimate(self, key: NodeKey):
        try:
            if not self.estimator.has(key):
                return None
            return self.estimator.pose(key)
        except (KeyError, RuntimeError) as e:
            log.debug("no estimate for %s: %s", key, e)
            return None

    def progress(self, phase: str, **info: object) -> None:
        log.debug("progress %s %s", phase, info)
        if self.on_progress is not None:
            self.on_progress(phase, dict(info))

    def map_changed(self, room, coverage_xy_fraction) -> None:
        if self.on_map is not None:
            self.on_map(room, coverage_xy_fraction)

    # ------------------------------------------------------- optional extras
    def target_graph(self, connected_pairs=None, failed_pairs=None):
        return self.estimator.target_graph(connected_pairs, failed_pairs)

    def relative(self, a: NodeKey, b: NodeKey):
        try:
            r = self.estimator.relative(a, b)
            return r.pose_xyt, r.covariance
        except (KeyError, RuntimeError):
            return None

    def relocate(self, x_m: float, y_m: float, theta_rad: float) -> None:
        """Evaluation only: kidnap the robot to a true pose; the next node has no odometry link (slide 36)."""
        self.sim.teleport((float(x_m), float(y_m), float(theta_rad)))
        self._k += 1
        self.trajectory_true.append(np.asarray(self.truth_pose(), float))

    # ---------------------------------------------------------- evaluation
    def truth_pose(self) -> tuple[float, float, float]:
        """The simulator's true pose (evaluation only; the mission never calls this)."""
        p = self.sim.true_pose
        if hasattr(p, "x") and callable(p.x):
            return (p.x(), p.y(), p.theta())
        return tuple(float(v) for v in p)  # type: ignore[return-value]


def relative_pose_of(a: tuple[float, float, float], b: tuple[float, float, float]) -> np.ndarray:
    """(3,) pose of b in a's frame, theta wrapped."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2])])


__all__ = ["LocalMissionContext", "relative_pose_of", "REFERENCE"]
