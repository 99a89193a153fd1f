"""Synthetic missions as measurement streams, straight from ground truth (no rendering).

For tests and bench/backend.py: a robot in a square room with a reference pose
R at the origin and a few targets runs the thesis' mission (seed slide 35):
exploration excursions from R, homing onto a target when its image is
matched, "target reached" and "back at the reference" coincidences, then
drives between pairs of targets to build the graph (some pairs fail, N/A).

Noise: odometry as the simulator's `OdometryNoise` defaults (service/sim/
world.py: sigma_beta = 0.002 + 0.02 |beta| + 0.01 d, sigma_d = 0.002 + 0.02 d),
applied to the executed motion while the odometry reports the commanded one;
vision measurements are the true relative geometry plus Gaussian noise with
the sigmas they report. An image i "matches" at a pose if it is within
`view_range_m`, within the field of view and seen from a heading close to
the one it was taken from (a crude single image cover, slides 20-21).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from factors.measurements import (
    REFERENCE,
    Measurement,
    NodeKey,
    OdometryStep,
    PoseCoincidence,
    Range,
    RelativePose,
    robot,
    target,
)
from visnav.se2 import wrap_angle


@dataclass(frozen=True)
class MissionSimConfig:
    n_targets: int = 4
    room_half_m: float = 3.0
    n_excursions: int = 4
    excursion_steps: int = 12
    step_min_m: float = 0.3
    step_max_m: float = 0.8
    # odometry noise, service/sim/world.py OdometryNoise defaults
    rot_per_rad: float = 0.02
    rot_per_m: float = 0.01
    rot_floor_rad: float = 0.002
    dist_per_m: float = 0.02
    dist_floor_m: float = 0.002
    # vision
    view_range_m: float = 4.0
    view_min_m: float = 0.3
    fov_half_rad: float = math.radians(30.0)
    heading_match_rad: float = math.radians(35.0)
    sigma_bearing_rad: float = 0.015
    sigma_dtheta_rad: float = 0.01
    correlation: float = 0.3
    range_probability: float = 0.5
    range_sigma_frac: float = 0.05
    coincidence_sigmas: tuple[float, float, float] = (0.02, 0.02, 0.01)
    arrive_tolerance_m: float = 0.05
    approach_m: float = 1.2
    homing_step_m: float = 0.3
    fail_pair_probability: float = 0.15
    outlier_probability: float = 0.0


@dataclass(frozen=True)
class SimMission:
    measurements: tuple[Measurement, ...]
    truth: dict  # NodeKey -> (3,) true pose (x_m, y_m, theta_rad) in the reference frame
    connected_pairs: frozenset = field(default_factory=frozenset)
    failed_pairs: frozenset = field(default_factory=frozenset)

    def target_truth(self, target_id: int) -> np.ndarray:
        return self.truth[target(target_id)]


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2])])


class _Run:
    def __init__(self, cfg: MissionSimConfig, rng: np.random.Generator) -> None:
        self.cfg, self.rng = cfg, rng
        self.ms: list[Measurement] = []
        self.k = 0
        self.pose = np.zeros(3)  # the robot starts on the reference pose
        self.truth: dict[NodeKey, np.ndarray] = {REFERENCE: np.zeros(3), robot(0): self.pose.copy()}
        self.images: dict[NodeKey, np.ndarray] = {REFERENCE: np.zeros(3)}
        self.found: set[int] = set()
        cov = np.diag(np.square(cfg.coincidence_sigmas))
        self.ms.append(PoseCoincidence(robot(0), REFERENCE, 0.0, 0.0, 0.0, cov))

    # ------------------------------------------------------------ motion
    def move(self, beta: float, d: float) -> None:
        c = self.cfg
        sb = c.rot_floor_rad + c.rot_per_rad * abs(beta) + c.rot_per_m * abs(d)
        sd = max(c.dist_floor_m + c.dist_per_m * abs(d), 1e-3) if d else 1e-3
        tb = beta + self.rng.normal(0.0, sb)
        td = d + self.rng.normal(0.0, sd) if d else 0.0
        a = self.pose[2] + tb
        self.pose = np.array([self.pose[0] + td * math.cos(a), self.pose[1] + td * math.sin(a), wrap_angle(a)])
        self.ms.append(OdometryStep(robot(self.k), robot(self.k + 1), beta, d, sb, sd))
        self.k += 1
        self.truth[robot(self.k)] = self.pose.copy()
        self.observe()

    def observe(self) -> None:
        """Vision measurements from the current pose to every image that matches here."""
        c = self.cfg
        for key, p in self.images.items():
            rel = _between(self.pose, p)
            dist = math.hypot(rel[0], rel[1])
            bearing = math.atan2(rel[1], rel[0])
            if not (c.view_min_m <= dist <= c.view_range_m and abs(bearing) <= c.fov_half_rad
                    and abs(rel[2]) <= c.heading_match_rad):
                continue
            cov = np.array([[c.sigma_bearing_rad**2, c.correlation * c.sigma_bearing_rad * c.sigma_dtheta_rad],
                            [c.correlation * c.sigma_bearing_rad * c.sigma_dtheta_rad, c.sigma_dtheta_rad**2]])
            nb, nt = self.rng.multivariate_normal(np.zeros(2), cov)
            if self.rng.random() < c.outlier_probability:
                nb, nt = self.rng.uniform(-0.5, 0.5, 2)
            self.ms.append(RelativePose(robot(self.k), key, bearing + nb, rel[2] + nt,
                                        c.sigma_bearing_rad, c.sigma_dtheta_rad, c.correlation))
            if self.rng.random() < c.range_probability:
                s = c.range_sigma_frac * dist
                self.ms.append(Range(robot(self.k), key, max(dist + self.rng.normal(0.0, s), 0.0), s))

    def visible_new_target(self, targets: dict[int, np.ndarray]) -> int | None:
        c = self.cfg
        for tid, p in targets.items():
            if tid in self.found:
                continue
            rel = _between(self.pose, p)
            dist, bearing = math.hypot(rel[0], rel[1]), math.atan2(rel[1], rel[0])
            if (c.view_min_m <= dist <= c.view_range_m and abs(bearing) <= c.fov_half_rad
                    and abs(rel[2]) <= c.heading_match_rad):
                return tid
        return None

    def drive_to(self, goal: np.ndarray, step_m: float) -> None:
        """Drive (from truth, as the planner/homing would) to the goal position, then turn to its heading."""
        c = self.cfg
        for _ in range(80):
            rel = _between(self.pose, goal)
            dist = math.hypot(rel[0], rel[1])
            if dist < c.arrive_tolerance_m:
                break
            self.move(math.atan2(rel[1], rel[0]), min(dist, step_m))
        rel = _between(self.pose, goal)
        if abs(rel[2]) > 1e-3:
            self.move(rel[2], 0.0)

    def go_to(self, goal: np.ndarray) -> None:
        """Plan to a pose in the goal image's cover (behind it, same heading), then home in short steps.

        Homing (slides 10-18) only starts where the goal image matches, i.e. looking the way it was
        taken; the approach is along its viewing direction, so the image is matched at every step.
        """
        c = self.cfg
        back = c.approach_m
        while back > 0.4:
            pre = goal[:2] - back * np.array([math.cos(goal[2]), math.sin(goal[2])])
            if np.all(np.abs(pre) < c.room_half_m - 0.3):
                break
            back -= 0.2
        pre = goal[:2] - back * np.array([math.cos(goal[2]), math.sin(goal[2])])
        self.drive_to(np.array([pre[0], pre[1], goal[2]]), c.step_max_m)
        self.drive_to(goal, c.homing_step_m)

    def arrive(self, key: NodeKey, goal: np.ndarray) -> None:
        """'target reached' / 'back at the reference': the residual measured between the images."""
        c = self.cfg
        rel = _between(self.pose, goal)
        cov = np.diag(np.square(c.coincidence_sigmas))
        n = self.rng.multivariate_normal(np.zeros(3), cov)
        self.ms.append(PoseCoincidence(robot(self.k), key, rel[0] + n[0], rel[1] + n[1], rel[2] + n[2], cov))

    def explore_step(self) -> None:
        c = self.cfg
        beta = self.rng.uniform(-1.2, 1.2)
        d = self.rng.uniform(c.step_min_m, c.step_max_m)
        a = self.pose[2] + beta
        nxt = self.pose[:2] + d * np.array([math.cos(a), math.sin(a)])
        if np.any(np.abs(nxt) > c.room_half_m - 0.3):  # turn back towards the middle of the room
            beta = wrap_angle(math.atan2(-self.pose[1], -self.pose[0]) - self.pose[2] + self.rng.uniform(-0.5, 0.5))
        self.move(beta, d)


def simulate_mission(seed: int, config: MissionSimConfig | None = None) -> SimMission:
    """One mission's measurement stream and ground truth (deterministic in `seed`)."""
    cfg = config or MissionSimConfig()
    rng = np.random.default_rng(seed)
    run = _Run(cfg, rng)
    targets: dict[int, np.ndarray] = {}
    for tid in range(cfg.n_targets):
        while True:
            xy = rng.uniform(-cfg.room_half_m + 0.5, cfg.room_half_m - 0.5, 2)
            if np.hypot(*xy) > 1.5 and all(np.hypot(*(xy - p[:2])) > 1.0 for p in targets.values()):
                break
        targets[tid] = np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
        run.truth[target(tid)] = targets[tid]
        # every target image is the mission's input: the front end matches it wherever it can
        # (measurements to a target not reached yet wait in the estimator until it exists)
        run.images[target(tid)] = targets[tid]

    def reach(tid: int) -> None:
        run.go_to(targets[tid])
        run.arrive(target(tid), targets[tid])
        run.found.add(tid)

    def back_home() -> None:
        run.go_to(np.zeros(3))
        run.arrive(REFERENCE, np.zeros(3))

    # stage 1: locate the targets, one excursion at a time
    for _ in range(cfg.n_excursions):
        for _step in range(cfg.excursion_steps):
            run.explore_step()
            tid = run.visible_new_target(targets)
            if tid is not None:
                reach(tid)
                break
        back_home()
        if len(run.found) == len(targets):
            break
    for tid in sorted(set(targets) - run.found):  # the rest found on direct excursions
        reach(tid)
        back_home()

    # stage 2: connect every pair of targets (slide 35)
    connected, failed = set(), set()
    ids = sorted(targets)
    for ii, i in enumerate(ids):
        for j in ids[ii + 1:]:
            reach(i)
            if rng.random() < cfg.fail_pair_probability:
                failed.add((i, j))
            else:
                reach(j)
                connected.add((i, j))
            back_home()
    return SimMission(tuple(run.ms), dict(run.truth), frozenset(connected), frozenset(failed))
