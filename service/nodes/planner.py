"""Planner node: the mission over the bus, then navigation requests (seed slides 9, 35-36).

`BusMissionContext` is the bus-backed `service.mission.context.MissionContext`:
`capture`/`move` publish a `Command` with a fresh id and wait for the driver's
reply carrying that id (`CameraImage` on `camera/capture`, `Odometry` on
`odometry`); `add` publishes the measurement on `meas/mission`; `estimate`,
`relative` and `target_graph` ask the estimator node's queryables with a
barrier (this publisher's last measurement seq) so the answer includes what
was just added. The mission logic itself (`service.mission.mission`) is the
same code that runs in-process on `LocalMissionContext`.

A restarted planner (`--resume LOG`, `service.nodes.planner_resume`) takes up the logged mission state:
command ids, pose index, images and travel go on from the log; the scripted excursion skips what is
done (anchor, moves, declared targets, the return), the full mission goes on from its last checkpoint
(`service.mission.checkpoint`: the search for the targets not found yet, or the edges not done yet).

After the mission the node keeps serving `visnav/<robot>/goto?target=ID`
(slide 36, `navigate_to`): the answer is a `GotoResult` (success, target path,
final estimated pose), also published on `goto/result` so the log has it.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from factors.measurements import REFERENCE, Measurement, NodeKey, PoseCoincidence, robot, target
from frontend.driver import MotionReport
from service.bus import KEEP_QUERY, BusError, NodeBus, finish_query, query_params, reply_error
from service.messages import (
    ESTIMATE_QUERYABLE,
    GOTO_QUERYABLE,
    GRAPH_QUERYABLE,
    SETUP_QUERYABLE,
    CameraImage,
    CameraInfo,
    Command,
    CommandKind,
    GotoResult,
    MeasurementMsg,
    NodeState,
    NodeStatus,
    Odometry,
    TargetRegistration,
    decode,
)
from service.nodes.estimator import EDGES_PHASE, format_pairs

log = logging.getLogger(__name__)

WAIT_TOTAL_S = 60.0
ASK_BACKOFF_S = 0.2
ASK_BACKOFF_MAX_S = 2.0
"""An unanswered estimator query is retried for up to WAIT_TOTAL_S, waiting 0.2, 0.4, ... at most 2 s between
tries; an unanswered driver command is sent again (same id) every reply timeout for up to WAIT_TOTAL_S (time
for a crashed node to be restarted)."""


def _jsonable(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float):
        return v if math.isfinite(v) else str(v)
    if isinstance(v, (str, int, bool)) or v is None:
        return v
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in list(v)]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    return str(v)


class BusMissionContext:
    """MissionContext whose robot is the driver node and whose back end is the estimator node."""

    def __init__(self, node: NodeBus, timeout_s: float = 10.0,
                 on_progress: Callable[[str, dict], None] | None = None):
        self.node = node
        self.timeout_s = timeout_s
        self.on_progress = on_progress
        self.on_map: Callable[[object, object], None] | None = None  # set by the runner (live map, log)
        self._ids = itertools.count(1)
        self._waiters: dict[int, list] = {}
        self._wlock = threading.Lock()
        self._cmd = node.publisher("cmd")
        self._meas = node.publisher("meas/mission")
        self._status = node.publisher(f"status/{node.name}")
        node.subscribe("odometry", self._on_reply, Odometry)
        node.subscribe("camera/capture", self._on_reply, CameraImage)
        self._k = 0
        self._edges_seq = -1
        self._edges_stated: tuple[Any, Any] | None = None
        self.images_taken = 0
        self.travel_m = 0.0
        self.camera, self.target_images = self._setup()

    # ------------------------------------------------------------- plumbing
    def _setup(self):
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                replies = self.node.bus.query(SETUP_QUERYABLE, timeout_s=self.timeout_s)
            except BusError:
                replies = []
            camera, targets = None, {}
            for payload in replies:
                msg = decode(payload, None, self.node.bus.robot_id)
                if isinstance(msg, CameraInfo):
                    camera = msg.to_camera()
                    self.camera_id = msg.camera_id
                elif isinstance(msg, TargetRegistration):
                    targets[msg.target_id] = msg.to_array()
            if camera is not None:
                log.info("driver setup: camera %dx%d, %d targets", camera.width_px, camera.height_px, len(targets))
                return camera, targets
            if time.monotonic() > deadline:
                raise BusError(f"no driver answered {SETUP_QUERYABLE} within {self.timeout_s} s")
            time.sleep(0.1)

    def resume(self, st) -> None:
        """Go on from an earlier planner's state (`PlannerResume`): ids after its last, its pose and counts."""
        self._ids = itertools.count(st.last_command_id + 1)
        self._k = st.pose_index
        self._edges_seq = st.edges_seq
        self.images_taken = st.images_taken
        self.travel_m = st.travel_m

    def _on_reply(self, key: str, msg) -> None:
        with self._wlock:
            w = self._waiters.get(msg.command_id)
        if w is not None:
            w[1] = msg
            w[0].set()

    def _command(self, kind: CommandKind, beta_rad: float = 0.0, dist_m: float = 0.0, **pose: float):
        """Send a command and wait for the driver's reply with its id. Unanswered, the same command (same id:
        the driver answers a repeated id from its record instead of moving again) is sent again every
        reply timeout, each wait logged, for up to `WAIT_TOTAL_S`; then `BusError`."""
        cid = next(self._ids)
        w = [threading.Event(), None]
        with self._wlock:
            self._waiters[cid] = w
        meas_seq = self._meas.last_seq
        deadline = time.monotonic() + max(WAIT_TOTAL_S, self.timeout_s)
        try:
            while True:
                self._cmd.send(Command, command_id=cid, kind=kind, beta_rad=float(beta_rad), dist_m=float(dist_m),
                               meas_seq=meas_seq, **pose)
                if w[0].wait(min(self.timeout_s, max(0.0, deadline - time.monotonic()))):
                    return w[1]
                if time.monotonic() >= deadline:
                    raise BusError(f"driver did not answer {kind.value} command {cid} within "
                                   f"{max(WAIT_TOTAL_S, self.timeout_s):.0f} s")
                log.warning("waiting for the driver (%s command %d): sending it again", kind.value, cid)
        finally:
            with self._wlock:
                self._waiters.pop(cid, None)

    # ------------------------------------------------------------- protocol
    @property
    def pose_key(self) -> NodeKey:
        return robot(self._k)

    def capture(self) -> np.ndarray:
        img: CameraImage = self._command(CommandKind.CAPTURE)
        self.images_taken += 1
        return img.to_array()

    def move(self, beta_rad: float, dist_m: float) -> MotionReport:
        odo: Odometry = self._command(CommandKind.MOVE, beta_rad, dist_m)
        self._k = odo.from_index + 1
        self.travel_m += abs(odo.dist_m)
        return MotionReport(odo.beta_rad, odo.dist_m, odo.sigma_beta_rad, odo.sigma_dist_m, odo.blocked)

    def relocate(self, x_m: float, y_m: float, theta_rad: float) -> None:
        """Evaluation only (simulator): kidnap the robot to a pose; the next node is unconnected (slide 36)."""
        odo: Odometry = self._command(CommandKind.RELOCATE, x_m=x_m, y_m=y_m, theta_rad=theta_rad)
        self._k = odo.from_index + 1

    def add(self, measurement: Measurement) -> None:
        self._meas.send(MeasurementMsg, pose_index=self._k, measurement=measurement)

    def _barrier(self) -> dict[str, Any]:
        # everything this planner caused so far: its measurements and the odometry of its last command
        return {"publisher": self.node.publisher_id, "seq": self._meas.last_seq, "pose": self._k}

    def _ask(self, suffix: str, params: dict[str, Any]) -> dict:
        """One estimator query with this publisher's barrier. No answer (the estimator restarting, a link
        coming back) and an answer given before the barrier was met (`barrier_met` false: the estimator had
        not applied this planner's last measurement, odometry or edge statement within its wait) are asked
        again with a bounded backoff, each wait logged with what it waits for; an edge statement is made
        again first (a statement is idempotent, a lost one would otherwise leave the graph without its
        edges). After `WAIT_TOTAL_S` the mission stops with `BusError`. An error reply is not retried."""
        deadline = time.monotonic() + WAIT_TOTAL_S
        attempt = 0
        stale = ""  # the barrier of the last answer given before it was met
        while True:
            attempt += 1
            what = ";".join(f"{k}={v}" for k, v in params.items()) or "all"
            barrier = self._barrier()
            replies = self.node.bus.query(suffix, {**params, **barrier}, timeout_s=self.timeout_s)
            answer = json.loads(replies[0]) if replies else None
            if answer is not None and answer.get("barrier_met", True) is not False:
                return answer
            left_s = deadline - time.monotonic()
            if left_s <= 0:
                break
            delay_s = min(ASK_BACKOFF_MAX_S, ASK_BACKOFF_S * 2 ** min(attempt - 1, 8), left_s)
            if answer is None:
                log.warning("waiting for the estimator (%s %s), try %d, %.0f s left", suffix, what, attempt, left_s)
            else:
                stale = ";".join(f"{k}={v}" for k, v in barrier.items())
                log.warning("the estimator answered %s (%s) before applying %s: asking again, try %d, %.0f s left",
                            suffix, what, stale, attempt, left_s)
                if "edges_seq" in params and self._edges_stated is not None:
                    params = {**params, "edges_seq": self.state_edges(*self._edges_stated)}
            time.sleep(delay_s)
        if stale:
            raise BusError(f"the estimator answered {suffix} ({what}) without applying {stale} within "
                           f"{WAIT_TOTAL_S:.0f} s ({attempt} tries)")
        raise BusError(f"no estimator answered {suffix} ({what}) within {WAIT_TOTAL_S:.0f} s ({attempt} tries)")

    def estimate(self, key: NodeKey):
        r = self._ask(ESTIMATE_QUERYABLE, {"key": str(key)})
        if not r.get("found"):
            return None
        return np.asarray(r["pose"], float), np.asarray(r["covariance"], float)

    def relative(self, a: NodeKey, b: NodeKey):
        r = self._ask(ESTIMATE_QUERYABLE, {"relative": f"{a},{b}"})
        if not r.get("found"):
            return None
        return np.asarray(r["pose"], float), np.asarray(r["covariance"], float)

    def target_graph(self, connected_pairs=None, failed_pairs=None):
        from factors.graph import TargetGraph

        params: dict[str, Any] = {}
        if connected_pairs is not None or failed_pairs is not None:
            params["edges_seq"] = self.state_edges(connected_pairs, failed_pairs)
        return TargetGraph.from_dict(self._ask(GRAPH_QUERYABLE, params)["graph"])

    def map_changed(self, room, coverage_xy_fraction) -> None:
        if self.on_map is not None:
            self.on_map(room, coverage_xy_fraction)

    def state_edges(self, connected_pairs=None, failed_pairs=None) -> int:
        """Tell the estimator the mission's edge sets (a publication on this node's status topic, not a
        query: reads never change the graph). Returns the statement's number for the query barrier."""
        self._edges_seq += 1
        self._edges_stated = (connected_pairs, failed_pairs)
        info: dict[str, Any] = {"edges_seq": self._edges_seq}
        if connected_pairs is not None:
            info["connected"] = format_pairs(connected_pairs)
        if failed_pairs is not None:
            info["failed"] = format_pairs(failed_pairs)
        self._status.send(NodeStatus, node=self.node.name, state=NodeState.RUNNING, phase=EDGES_PHASE, info=info,
                          counters=self.node.counters.as_dict())
        return self._edges_seq

    def mission_checkpoint(self, info: dict) -> None:
        """Publish the full mission's checkpoint (`service.mission.checkpoint`) on this node's status topic:
        the log keeps it for a restarted planner; it is no progress report (no `on_progress`)."""
        from service.mission.checkpoint import CHECKPOINT_PHASE

        self._status.send(NodeStatus, node=self.node.name, state=NodeState.RUNNING, phase=CHECKPOINT_PHASE,
                          info=info, counters=self.node.counters.as_dict())

    def progress(self, phase: str, **info: object) -> None:
        info = _jsonable(dict(info))
        self._status.send(NodeStatus, node=self.node.name, state=NodeState.RUNNING, phase=phase[:200],
                          info=info, counters=self.node.counters.as_dict())
        if self.on_progress is not None:
            self.on_progress(phase, info)


# ------------------------------------------------------------------ missions
SCRIPTED_LEGS = ((0.0, 0.5), (math.pi / 2, 0.5), (math.pi / 2, 0.5), (math.pi / 2, 0.5))
"""The excursion's square loop (beta rad, distance m); leg i ends at X(i+1)."""
SCRIPTED_DECLARE = {0: 1, 2: 2}
"""After leg i the robot declares target SCRIPTED_DECLARE[i] where it stands."""


def scripted_excursion(ctx, resume=None) -> dict:
    """A thin stand-in mission that exercises every path of the pipeline in a few seconds: anchor X0 = R,
    drive a square loop taking images, state two synthetic 'target reached' coincidences (targets 1 and 2
    at the poses where they are declared) and the back-at-reference coincidence, ask for the graph.
    The coincidences are synthetic (no vision): this checks the plumbing, not the estimates.
    `resume` (a `PlannerResume`): what an earlier planner did is not done again (the legs up to its pose
    index, its declarations, its anchor and return); the mission goes on from there."""
    cov = np.diag([1e-6, 1e-6, 1e-7])
    done_k = resume.pose_index if resume is not None else 0
    declared = {tid: robot(k) for tid, k in resume.targets_declared.items()} if resume is not None else {}
    ctx.progress("start", mission="scripted", **({"resumed_at": done_k} if resume is not None else {}))
    if resume is None or not resume.anchored:
        ctx.add(PoseCoincidence(ctx.pose_key, REFERENCE, 0.0, 0.0, 0.0, cov))
    if done_k == 0:
        ctx.capture()
    tcov = np.diag([4e-4, 4e-4, 1e-4])
    for i, (beta, d) in enumerate(SCRIPTED_LEGS):
        if done_k < i + 1:
            ctx.move(beta, d)
        if done_k <= i + 1:
            ctx.capture()
        tid = SCRIPTED_DECLARE.get(i)
        if tid is not None and tid not in declared:
            ctx.add(PoseCoincidence(ctx.pose_key, target(tid), 0.0, 0.0, 0.0, tcov))
            declared[tid] = ctx.pose_key
        ctx.progress("excursion", step=i, images_taken=ctx.images_taken)
    if done_k < len(SCRIPTED_LEGS) + 1:
        ctx.move(math.pi / 2, 0.0)
    if resume is None or not resume.returned_to_reference:
        ctx.add(PoseCoincidence(ctx.pose_key, REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-3, 1e-3, 1e-3])))
    graph = ctx.target_graph({(1, 2)}, set())
    ctx.progress("done", targets_found=len(declared), images_taken=ctx.images_taken)
    return {"graph": graph, "targets": sorted(declared), "images_taken": ctx.images_taken,
            "travel_m": ctx.travel_m}


class PlannerNode:
    """Runs a mission on a `BusMissionContext` and then answers navigation requests."""

    def __init__(self, node: NodeBus, timeout_s: float = 10.0, on_progress: Callable[[str, dict], None] | None = None,
                 wait_for: tuple[str, ...] = ("driver", "estimator"), calibrate_tilt: bool = False,
                 camera_calibration: str = "", resume_log: str | None = None, stored_map: Any = None):
        self.node = node
        self.calibrate_tilt = calibrate_tilt
        self.camera_calibration = camera_calibration
        self.tilt_calibration = None
        node.claim()
        if wait_for and not node.bus.wait_alive(set(wait_for), timeout_s):
            raise BusError(f"nodes {sorted(set(wait_for) - node.bus.alive())} are not up after {timeout_s} s")
        self.ctx = BusMissionContext(node, timeout_s, on_progress)
        self.resumed = None
        self.resume_log = resume_log
        if resume_log:
            from service.nodes.planner_resume import planner_state_from_log

            self.resumed = planner_state_from_log(resume_log)
            self.ctx.resume(self.resumed)
            log.info("planner resumed from %s: %s", resume_log, self.resumed.summary())
        self.mission_result = None
        self.mission_config = None
        self.room = None
        self.landmarks: dict = {}
        """id < 0 -> (node, features): more known poses `goto` relocalises on (a stored map's keyframes)."""
        self.target_nodes: dict[int, NodeKey] = {}
        """target id -> the node `goto` homes onto instead of T(id) (measured afresh: `service.map_refresh`)."""
        self.after_goto: Callable[[GotoResult, Any], Any] | None = None
        """called with each `goto` query's result and its `NavResult` once it is answered (`visnav serve
        --map`: the map refresh)."""
        self._nav_lock = threading.Lock()
        self._goto_pub = node.publisher("goto/result")
        self._levelled_pub = node.publisher("camera/levelled")
        if stored_map is not None:  # (StoredMap, landmarks): in place before the first goto can arrive
            self.use_map(*stored_map)
        node.queryable(GOTO_QUERYABLE, self._on_goto)

    def run(self, mission: str = "full", mission_config: Any = None) -> Any:
        """mission: "full" (`service.mission.mission.run_mission`) or "scripted" (`scripted_excursion`)."""
        with self._nav_lock:
            if self.levels_camera and self.tilt_calibration is None:
                self.calibrate()
            if mission == "scripted":
                self.mission_result = scripted_excursion(self.ctx, self.resumed)
                return self.mission_result
            from service.mission.mission import MissionConfig, run_mission

            resume = self.resumed.full_mission(self.resume_log) if self.resumed is not None else None
            if resume is not None:
                log.info("full mission resumed at stage %s: targets found %s, edges done %d",
                         resume.checkpoint.stage.value, resume.found(),
                         len(resume.checkpoint.connected) + len(resume.checkpoint.failed))
            self.mission_config = mission_config or MissionConfig()
            self.mission_result = run_mission(self.ctx, self.mission_config, resume=resume)
            self.room = getattr(self.mission_result, "room", None)
            return self.mission_result

    @property
    def levels_camera(self) -> bool:
        """The camera is levelled before the mission: from in-place turns or a stored calibration."""
        return bool(self.calibrate_tilt or self.camera_calibration)

    def calibrate(self) -> None:
        """Level the camera before the mission: the planar model needs the true vertical.

        With `camera_calibration` (a file from `visnav calibrate-camera --out`) the stored tilt is
        used (a bad file raises `CalibrationFileError` before the robot moves); otherwise the tilt is
        estimated from in-place turns. The levelled camera goes to `camera/levelled` (the log, the live
        view and later tools see the camera the mission used).
        """
        from frontend.calibration import calibrate_tilt
        from service.calibration_store import load_tilt_calibration

        if self.camera_calibration:
            cal = load_tilt_calibration(self.camera_calibration)
            source = self.camera_calibration
        else:
            self.ctx.progress("calibrate-tilt")
            cal = calibrate_tilt(self.ctx, self.ctx.camera)
            source = "in-place turns"
        self.tilt_calibration = cal
        if cal.valid:
            self.ctx.camera = cal.apply(self.ctx.camera)
            self._levelled_pub.send(CameraInfo, camera_id=getattr(self.ctx, "camera_id", "camera"),
                                    **CameraInfo.camera_fields(self.ctx.camera))
            log.info("camera levelled (%s): pitch %.3f deg, roll %.3f deg; floor tilt over straight moves %.3f deg: "
                     "%s", source, math.degrees(cal.pitch_rad), math.degrees(cal.roll_rad),
                     math.degrees(cal.floor_tilt_rad),
                     "planar model" if cal.planar_motion else "the planar model does not hold, general estimates")
        else:
            log.warning("tilt calibration failed (%s); keeping the camera as delivered", cal.reason)

    def use_map(self, stored, landmarks: dict) -> None:
        """Navigate on a stored map (`service.map_store.StoredMap`): its camera, target images and room,
        and `landmarks` (its keyframes as the estimator holds them, `service.map_service.map_landmarks`)."""
        with self._nav_lock:
            self.ctx.camera = stored.camera
            self.ctx.target_images = dict(stored.target_images)
            self.room = stored.room
            self.tilt_calibration = stored.tilt
            self.landmarks = dict(landmarks)

    @property
    def nav_lock(self) -> threading.Lock:
        """Held while the robot is driven for a request (a `goto`, placing targets, a map refresh)."""
        return self._nav_lock

    def place_targets(self, stored, mission_config: Any = None):
        """Search for the stored map's unplaced targets and connect them (`service.map_targets`); `goto`
        requests wait meanwhile. Returns the `Placement`."""
        from service.map_targets import place_new_targets
        from service.mission.mission import MissionConfig

        with self._nav_lock:
            self.mission_config = mission_config or MissionConfig()
            return place_new_targets(self.ctx, stored, self.landmarks, self.mission_config)

    def goto(self, target_id: int, seed: int = 0) -> GotoResult:
        """Navigate to a target of the current graph (slide 36) and publish the result."""
        return self.navigate(target_id, seed)[0]

    def navigate(self, target_id: int, seed: int = 0) -> tuple[GotoResult, Any]:
        """`goto` with the navigation's own `NavResult` too (None when it raised): what `after_goto` reads."""
        from service.mission.mission import navigate_to

        nav = None
        with self._nav_lock:
            try:
                graph = self.ctx.target_graph()
                homing = getattr(self.mission_config, "homing", None)  # the run's [frontend.homing]
                nav = navigate_to(self.ctx, graph, int(target_id), room=self.room, homing_config=homing, seed=seed,
                                  landmarks=self.landmarks, target_nodes=self.target_nodes)
                pose = nav.final_pose or (0.0, 0.0, 0.0)
                fields = dict(target_id=int(target_id), success=bool(nav.success), path=tuple(nav.path),
                              x_m=float(pose[0]), y_m=float(pose[1]), theta_rad=float(pose[2]), reason=nav.reason)
            except Exception as e:  # boundary: a goto request always gets its GotoResult, failed or not
                log.exception("navigation to %s failed", target_id)
                nav = None
                fields = dict(target_id=int(target_id), success=False, reason=f"{type(e).__name__}: {e}"[:500])
        return self._goto_pub.send(GotoResult, **fields), nav

    def _on_goto(self, query) -> None:
        params = query_params(query)
        try:
            tid = int(params["target"])
            seed = int(params.get("seed", "0"))
        except (KeyError, ValueError):
            reply_error(query, f"goto needs target=<id> and an integer seed=<n> if any, got {params}")
            return

        def work() -> None:  # navigation waits for bus replies: never on the node's worker
            from service.messages import encode

            try:
                res, nav = self.navigate(tid, seed)
                query.reply(query.key_expr, encode(res))
            finally:
                finish_query(query)
            if self.after_goto is not None:
                try:
                    self.after_goto(res, nav)
                except Exception:  # boundary: a failed refresh is logged, the service goes on serving
                    log.exception("after goto %s", tid)

        threading.Thread(target=work, name=f"goto-{tid}", daemon=True).start()
        return KEEP_QUERY
