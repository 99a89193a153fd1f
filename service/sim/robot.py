"""The simulated robot: a `frontend.driver.Driver` over a world file.

It executes the thesis' motion command (seed slide 32: rotate beta, then
travel d) with noise that grows with |beta| and d, stops short of walls and
obstacles by the world's clearance (reporting what it actually did), and
takes pictures with the ray-cast camera at its true pose.
The camera's calibration it ships with has intrinsics and distortion but no
tilt: the front end must calibrate that.

Ground truth (`true_pose`, `teleport`, `true_camera`) exists for evaluation,
tests and benchmarks only; frontend/, factors/ and the planner never read it.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from frontend.camera import PinholeCamera
from frontend.driver import MotionReport
from service.sim.render import Renderer
from service.sim.world import World, WorldError
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)

COLLISION_STEP_M = 0.01
COLLISION_REFINE_ITERS = 12
FLOOR_WAVELENGTH_M = (0.7, 1.3)
FLOOR_WAVES = 6


class FloorUnevenness:
    """A smooth seeded floor slope field: the camera's extra (pitch, roll) at a pose, sigma each axis.

    The slope at (x, y) is a sum of random plane waves (wavelengths about 1 m); the
    robot's heading turns it into pitch (along the body x) and roll (along body y).
    Deterministic: the same pose always gives the same tilt.
    """

    def __init__(self, sigma_rad: float, seed: int):
        rng = np.random.default_rng([seed, 7919])
        self.sigma_rad = sigma_rad
        ang = rng.uniform(0, 2 * math.pi, (2, FLOOR_WAVES))
        lam = rng.uniform(*FLOOR_WAVELENGTH_M, (2, FLOOR_WAVES))
        self._k = np.stack([np.cos(ang), np.sin(ang)], -1) * (2 * math.pi / lam)[..., None]  # (2, n, 2)
        self._ph = rng.uniform(0, 2 * math.pi, (2, FLOOR_WAVES))
        # sum of n unit-amplitude cosines has variance n/2
        self._amp = sigma_rad / math.sqrt(FLOOR_WAVES / 2.0)

    def tilt(self, x: float, y: float, theta: float) -> tuple[float, float]:
        """(pitch_rad, roll_rad) added to the mount tilt at pose (x, y, theta)."""
        if self.sigma_rad == 0.0:
            return 0.0, 0.0
        p = np.array([x, y])
        gx, gy = (self._amp * np.cos(self._k @ p + self._ph)).sum(axis=1)  # floor slope along world x, y
        c, s = math.cos(theta), math.sin(theta)
        along, across = c * gx + s * gy, -s * gx + c * gy
        # floor rising ahead pitches the camera up (negative pitch = towards the ceiling)
        return float(-along), float(across)


class SimRobot:
    """The simulated robot (implements `frontend.driver.Driver`).

    Args:
        world: the loaded world.
        camera_profile: a key of `world.cameras` ("ideal" or "realistic").
        seed: seeds odometry noise, sensor noise and exposure (the floor field uses the world's seed).
    """

    def __init__(self, world: World, camera_profile: str = "ideal", seed: int = 0):
        if camera_profile not in world.cameras:
            raise WorldError(world.path, f"camera.{camera_profile}",
                             f"no such camera profile; defined: {', '.join(world.cameras)}")
        self.world_initial = world
        self.world = world
        self.profile = world.cameras[camera_profile]
        self.camera: PinholeCamera = self.profile.calibrated
        self._rng_motion = np.random.default_rng([seed, 1])
        self._rng_image = np.random.default_rng([seed, 2])
        self._seed = int(seed)
        self._renderer = Renderer(world, self.profile, noise_seed=seed)
        self._floor = FloorUnevenness(self.profile.jitter_sigma_rad, world.seed)
        self._pose = tuple(float(v) for v in world.start_pose)
        self.images_taken = 0
        self.travel_m = 0.0
        self.rotation_rad = 0.0
        self.moves = 0
        self.changes_applied = False
        self._target_images: dict[int, np.ndarray] | None = None

    # ------------------------------------------------------------- truth
    @property
    def true_pose(self) -> tuple[float, float, float]:
        """Ground truth (x, y, theta): evaluation only."""
        return self._pose

    def teleport(self, wTb: tuple[float, float, float]) -> None:
        """Put the robot at a pose (truth; tests and benchmarks only)."""
        x, y, th = (float(v) for v in wTb)
        self._pose = (x, y, wrap_angle(th))

    def true_camera(self, wTb: tuple[float, float, float] | None = None) -> PinholeCamera:
        """The physical camera at a pose including mount tilt and floor jitter (truth, for evaluation)."""
        x, y, th = self._pose if wTb is None else wTb
        return self._renderer.true_camera(self._floor.tilt(x, y, th))

    # ------------------------------------------------------------- camera
    def render_at(self, wTb: tuple[float, float, float], noisy: bool = True) -> np.ndarray:
        """Grayscale image at any pose (truth; does not count as taken by the robot)."""
        tilt = self._floor.tilt(*wTb)
        return self._renderer.render(wTb, self._rng_image if noisy else None, tilt)

    def capture(self) -> np.ndarray:
        """Grayscale uint8 (H, W) image at the true pose, with tilt jitter, sensor noise and exposure."""
        self.images_taken += 1
        return self.render_at(self._pose)

    def capture_color(self) -> np.ndarray:
        self.images_taken += 1
        tilt = self._floor.tilt(*self._pose)
        return self._renderer.render_color(self._pose, self._rng_image, tilt)

    def target_images(self) -> dict[int, np.ndarray]:
        """Target id -> image taken at each target pose, always of the world BEFORE its changes."""
        if self._target_images is None:
            r = self._renderer if not self.changes_applied else Renderer(
                self.world_initial, self.profile, atlas=self._renderer.atlas, noise_seed=self._seed)
            rng = np.random.default_rng([self.world.seed, 4242])
            self._target_images = {
                t.target_id: r.render((t.x, t.y, t.theta), rng, self._floor.tilt(t.x, t.y, t.theta))
                for t in self.world_initial.targets}
        return dict(self._target_images)

    def apply_changes(self) -> None:
        """Apply the world's [[changes]] (moved obstacle, new poster, lighting); target images stay as before."""
        if self.changes_applied:
            return
        self.target_images()
        self.world = self.world_initial.with_changes()
        self._renderer = Renderer(self.world, self.profile, atlas=self._renderer.atlas, noise_seed=self._seed)
        self.changes_applied = True
        log.info("applied %d world changes", len(self.world_initial.changes))

    # ------------------------------------------------------------- motion
    def free_travel_m(self, x: float, y: float, heading: float, dist_m: float) -> float:
        """How far (<= dist_m, >= 0) the robot can travel straight from (x, y) before breaking the clearance.

        A robot already closer than the clearance may move as long as it does not get closer still.
        """
        if dist_m <= 0.0:
            return 0.0
        w = self.world
        d0 = float(w.distance_to_nearest(np.array([[x, y]]))[0])
        limit = min(w.clearance_m, d0 - 1e-9)
        c, s = math.cos(heading), math.sin(heading)
        n = int(math.ceil(dist_m / COLLISION_STEP_M)) + 1
        ss = np.linspace(0.0, dist_m, n)
        pts = np.stack([x + ss * c, y + ss * s], axis=1)
        ok = (w.distance_to_nearest(pts) >= limit) & w.inside_rooms(pts)
        ok[0] = True
        if ok.all():
            return dist_m
        first_bad = int(np.argmin(ok))
        lo, hi = ss[first_bad - 1], ss[first_bad]
        for _ in range(COLLISION_REFINE_ITERS):
            mid = 0.5 * (lo + hi)
            p = np.array([[x + mid * c, y + mid * s]])
            if w.distance_to_nearest(p)[0] >= limit and w.inside_rooms(p)[0]:
                lo = mid
            else:
                hi = mid
        return float(lo)

    def move(self, beta_rad: float, dist_m: float) -> MotionReport:
        """Rotate by beta (CCW), then travel d forward; returns the odometry reading.

        The executed motion is the reading plus N(0, sigma) noise with the
        sigmas of the world's odometry model (so true - reported has exactly
        the reported statistics). A blocked travel stops at the clearance and
        reports the (noisy) distance actually travelled.
        """
        beta_rad, dist_m = float(beta_rad), float(dist_m)
        if not (math.isfinite(beta_rad) and math.isfinite(dist_m)):
            raise ValueError(f"motion command must be finite, got beta={beta_rad}, d={dist_m}")
        if dist_m < 0:
            raise ValueError(f"travel must be forward (d >= 0), got {dist_m}")
        odo = self.world.odometry
        x, y, th = self._pose
        sb, sd = odo.sigmas(beta_rad, dist_m)
        e_beta = float(self._rng_motion.normal(0.0, sb)) if sb > 0 else 0.0
        e_dist = float(self._rng_motion.normal(0.0, 1.0))
        heading = th + beta_rad + e_beta
        d_true_cmd = max(0.0, dist_m + e_dist * sd)
        d_true = self.free_travel_m(x, y, heading, d_true_cmd)
        blocked = d_true < d_true_cmd - 1e-9
        if blocked:
            # the heading error was drawn with the commanded motion's sigma (before the travel): report that
            # one, even when the robot did not move at all (a reading of 0 with sigma 0 there claimed an
            # exact heading the bump had changed by e_beta); the travel sigma is that of the distance covered
            _, sd = odo.sigmas(beta_rad, d_true)
            d_rep = max(0.0, d_true - e_dist * sd)
            log.debug("blocked after %.3f of %.3f m", d_true, d_true_cmd)
        else:
            d_rep = dist_m
        self._pose = (x + d_true * math.cos(heading), y + d_true * math.sin(heading), wrap_angle(heading))
        self.travel_m += d_true
        self.rotation_rad += abs(beta_rad + e_beta)
        self.moves += 1
        return MotionReport(beta_rad=beta_rad, dist_m=d_rep, sigma_beta_rad=sb, sigma_dist_m=sd, blocked=blocked)
