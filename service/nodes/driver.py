"""Driver node: executes commands on a robot and reports images, odometry and (sim only) truth.

Commands (`visnav/<robot>/cmd`, accepted only from the planner that claimed the robot id, see
`NodeBus.claim`; others are counted as `unknown_commander`): MOVE/ROTATE/TRAVEL -> `robot.move` (the
thesis' rotate-then-travel step, seed slide 32) -> `Odometry` with the same
command id on `odometry`, and the simulator's true pose on `truth/pose`
(evaluation only: no node but the recorder and the evaluation reads it);
CAPTURE -> `robot.capture()` -> `CameraImage` on `camera/capture` (reliable:
the planner waits for it); `stream()` publishes unsolicited images on
`camera/image` (best effort, may drop under load, drops counted).
The queryable `driver/setup` answers the calibrated camera (`CameraInfo`) and
the target registrations (the mission's input, slide 9), and publishes them
too so the log has them.

A command id is executed once: a repeated id (the planner sends an unanswered command again) gets the
odometry it got the first time, not a second motion. `--resume LOG` (`resume`): a restarted simulator
driver takes its last logged true pose and pose index and the odometry it answered (its own `truth/pose`
and `odometry` in the run's log), so the robot is where it was and the numbering goes on.

Any object with `camera`, `capture()`, `move(beta, d) -> MotionReport` and
`target_images()` is a robot here (`service.sim.robot.SimRobot` by default).
"""

from __future__ import annotations

import logging
import math
import threading
import time

from service.bus import NodeBus, reply_error
from service.messages import (
    SETUP_QUERYABLE,
    CameraImage,
    CameraInfo,
    Command,
    CommandKind,
    ImageFormat,
    NodeState,
    NodeStatus,
    Odometry,
    TargetRegistration,
    TruthPose,
    encode,
    encode_image,
)
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)

HEARTBEAT_S = 2.0
MIN_SIGMA = 1e-5
"""Odometry sigmas below this (a zero motion reports 0) are raised to it: the wire refuses sigma <= 0."""


def make_sim_robot(world: str = "small", camera: str = "ideal", seed: int = 0):
    """The default robot: `service.sim.robot.SimRobot` on a shipped world name or a world file path."""
    from pathlib import Path

    from service.sim.robot import SimRobot
    from service.sim.world import load_world, shipped_world_path

    path = Path(world) if (world.endswith(".toml") or Path(world).exists()) else shipped_world_path(world)
    return SimRobot(load_world(path), camera, seed)


class DriverNode:
    def __init__(self, node: NodeBus, robot, camera_id: str = "cam0", image_format: ImageFormat = ImageFormat.PNG,
                 jpeg_quality: int = 90, publish_truth: bool = True, resume_log: str | None = None):
        self.node = node
        self.robot = robot
        self.camera_id = camera_id
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality
        self.publish_truth = publish_truth
        self.pose_index = 0
        self.stopped = False
        self._planners: set[str] = set()
        self._refused: set[str] = set()
        self._lock = threading.Lock()
        self._answered: dict[int, dict] = {}
        self._img = node.publisher("camera/image")  # streamed, may drop
        self._cap = node.publisher("camera/capture")  # answers to CAPTURE commands, reliable
        self._odo = node.publisher("odometry")
        self._truth = node.publisher("truth/pose")
        self._info = node.publisher("camera/info")
        self._targets = node.publisher("targets/image")
        self._status = node.publisher(f"status/{node.name}")
        node.claim()
        if resume_log:
            self.resume(resume_log)
        node.subscribe("cmd", self._on_command, Command)
        node.queryable(SETUP_QUERYABLE, self._on_setup)
        self._send_truth()
        self.status(NodeState.RUNNING)
        node.heartbeat(HEARTBEAT_S, lambda: self.status(NodeState.IDLE if self.stopped else NodeState.RUNNING))

    def resume(self, path: str) -> None:
        """Take the last logged true pose and its index (simulator) and the odometry already answered from
        the run's log: the driver's own messages (the publishers of `truth/pose`, which only a driver sends)."""
        from service.log_segments import read_run

        logged = read_run(path)
        truths = [lm.msg for lm in logged if lm.suffix == "truth/pose"]
        drivers = {t.publisher for t in truths}
        for lm in logged:
            if lm.suffix == "odometry" and lm.msg.publisher in drivers:
                self._answered[lm.msg.command_id] = self._odometry_fields(lm.msg)
        if not truths:
            log.warning("no true pose in %s: the driver starts where the robot is", path)
            return
        last = max(truths, key=lambda t: t.pose_index)
        pose, k = (last.x_m, last.y_m, last.theta_rad), int(last.pose_index)
        after = sorted((o for o in self._answered.values() if o["from_index"] >= k), key=lambda o: o["from_index"])
        for o in after:  # killed between an odometry and its true pose: dead-reckon the reported motion
            log.warning("no true pose logged after X(%d)'s odometry: X(%d) from the odometry", o["from_index"],
                        o["from_index"] + 1)
            if o["kidnapped"]:
                break
            th = wrap_angle(pose[2] + o["beta_rad"])
            pose = (pose[0] + o["dist_m"] * math.cos(th), pose[1] + o["dist_m"] * math.sin(th), th)
            k = o["from_index"] + 1
        if hasattr(self.robot, "teleport"):
            self.robot.teleport(pose)
        self.pose_index = k
        last = TruthPose(robot_id=self.node.bus.robot_id, publisher=self.node.publisher_id, seq=0, stamp_ns=0,
                         pose_index=k, x_m=pose[0], y_m=pose[1], theta_rad=pose[2])
        log.info("driver resumed from %s at X(%d) = (%.3f, %.3f, %.3f); %d commands answered before", path,
                 self.pose_index, last.x_m, last.y_m, last.theta_rad, len(self._answered))

    @staticmethod
    def _odometry_fields(o: Odometry) -> dict:
        return dict(command_id=o.command_id, from_index=o.from_index, beta_rad=o.beta_rad, dist_m=o.dist_m,
                    sigma_beta_rad=o.sigma_beta_rad, sigma_dist_m=o.sigma_dist_m, blocked=o.blocked,
                    kidnapped=o.kidnapped)

    def _send_odometry(self, **fields) -> None:
        self._answered[int(fields["command_id"])] = dict(fields)
        self._odo.send(Odometry, **fields)

    def status(self, state: NodeState, phase: str = "") -> None:
        self._status.send(NodeStatus, node=self.node.name, state=state, phase=phase,
                          info={"pose_index": self.pose_index}, counters=self.node.counters.as_dict())

    def _send_truth(self) -> None:
        if self.publish_truth and hasattr(self.robot, "true_pose"):
            x, y, th = (float(v) for v in self.robot.true_pose)
            self._truth.send(TruthPose, pose_index=self.pose_index, x_m=x, y_m=y, theta_rad=th)

    def _on_setup(self, query) -> None:
        try:
            info = self._info.send(CameraInfo, camera_id=self.camera_id, **CameraInfo.camera_fields(self.robot.camera))
            query.reply(query.key_expr, encode(info))
            for tid, img in sorted(self.robot.target_images().items()):
                reg = self._targets.send(TargetRegistration, target_id=int(tid), format=ImageFormat.PNG,
                                         width_px=int(img.shape[1]), height_px=int(img.shape[0]),
                                         data=encode_image(img, ImageFormat.PNG))
                query.reply(query.key_expr, encode(reg))
        except Exception as e:  # boundary: a query callback; the asking planner gets an error reply
            log.exception("driver setup failed")
            reply_error(query, f"driver setup failed: {e}")

    def capture_and_publish(self, command_id: int = 0, fmt: ImageFormat | None = None) -> CameraImage:
        img = self.robot.capture()
        fmt = fmt or self.image_format
        pub = self._cap if command_id else self._img
        return pub.send(CameraImage, camera_id=self.camera_id, pose_index=self.pose_index,
                              command_id=command_id, format=fmt, width_px=int(img.shape[1]),
                              height_px=int(img.shape[0]), data=encode_image(img, fmt, self.jpeg_quality))

    def _commander_ok(self, publisher: str) -> bool:
        """Commands come from the planner that claimed this robot id (its liveliness token names its
        publisher id); anything else (a stray peer, a replayed log) is refused and counted."""
        if publisher in self._planners:
            return True
        if publisher not in self._refused:
            self._planners |= self.node.bus.claimants("planner", timeout_s=0.5)
            if publisher in self._planners:
                return True
            self._refused.add(publisher)
            log.warning("driver refuses commands from %s: not the planner of robot %s", publisher,
                        self.node.bus.robot_id)
        c = self.node.counters
        c.rejected["unknown_commander"] = c.rejected.get("unknown_commander", 0) + 1
        return False

    def _on_command(self, key: str, cmd: Command) -> None:
        if not self._commander_ok(cmd.publisher):
            return
        if cmd.kind is CommandKind.STOP:
            self.stopped = True
            self.status(NodeState.IDLE, "stopped")
            return
        if cmd.kind is CommandKind.CAPTURE:
            self.capture_and_publish(cmd.command_id)
            return
        if cmd.command_id in self._answered:
            log.info("command %d again: answering its odometry again, not moving", cmd.command_id)
            self._odo.send(Odometry, **self._answered[cmd.command_id])
            return
        if cmd.kind is CommandKind.RELOCATE:
            if not hasattr(self.robot, "teleport"):
                log.warning("relocate refused: this robot cannot be relocated")
                return
            self.robot.teleport((cmd.x_m, cmd.y_m, cmd.theta_rad))
            k = self.pose_index
            self.pose_index += 1
            self._send_odometry(command_id=cmd.command_id, from_index=k, beta_rad=0.0, dist_m=0.0,
                                sigma_beta_rad=MIN_SIGMA, sigma_dist_m=MIN_SIGMA, blocked=False, kidnapped=True)
            self._send_truth()
            return
        beta = cmd.beta_rad if cmd.kind in (CommandKind.MOVE, CommandKind.ROTATE) else 0.0
        dist = cmd.dist_m if cmd.kind in (CommandKind.MOVE, CommandKind.TRAVEL) else 0.0
        self.stopped = False
        rep = self.robot.move(float(beta), float(dist))
        k = self.pose_index
        self.pose_index += 1
        self._send_odometry(command_id=cmd.command_id, from_index=k, beta_rad=float(rep.beta_rad),
                            dist_m=float(rep.dist_m), sigma_beta_rad=max(float(rep.sigma_beta_rad), MIN_SIGMA),
                            sigma_dist_m=max(float(rep.sigma_dist_m), MIN_SIGMA), blocked=bool(rep.blocked),
                            kidnapped=False)
        self._send_truth()

    def stream(self, rate_hz: float, duration_s: float, fmt: ImageFormat = ImageFormat.JPEG) -> int:
        """Publish unsolicited images at `rate_hz` for `duration_s` (benchmarks); returns how many."""
        n, t0 = 0, time.perf_counter()
        period = 1.0 / rate_hz
        while time.perf_counter() - t0 < duration_s:
            self.capture_and_publish(0, fmt)
            n += 1
            time.sleep(max(0.0, n * period - (time.perf_counter() - t0)))
        return n
