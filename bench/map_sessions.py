"""Later sessions on a stored map: changed-world files, one served session's navigation trials, the keys.

A session is the service on a stored map (`start_nodes(..., stored_map=...)`, as `visnav serve --map` does,
here in the bench's process so the robot can be relocated) in a world whose `[[changes]]` were applied
(`SimRobot.apply_changes()`) before its navigation trials. Session k (1..4) keeps the changes of the first
k - 1 kinds of `CHANGE_KINDS` from the shipped world file; a kind the world lacks is written from
`fallback_change` (a lighting drop, a wall retextured with another of the world's textures, the first box
moved 0.2 m), so every session-k world has exactly k - 1 change kinds. The world files go in a directory
of their own, with a link to the shipped `textures/` (texture files are relative to the world file).

Each trial is the runner's (`service.nodes.runner._nav_trials`): the robot relocated to a random free
pose, `goto` a random graph target; success is the simulator's truth within the report's tolerances
(`NAV_POS_TOL_M`, `NAV_YAW_TOL_DEG`) of the target's true pose. `relocalise_s`: from the goto call to
the planner's `nav-path` progress (sent once the rotate-and-match homed onto a target or keyframe).

Stale edges are the service's (`service.map_refresh`, as `visnav serve --map` runs it after each goto):
a goto whose homing onto a target of its path failed marks the path's edge into that target; a goto that
reached its goal more than `STALE_SIGMAS` off the goal's stored pose marks the path's last edge. The
service re-measures each (driven forth and back, the target's node, the edge and a fresh keyframe from
this run's measurements) and writes the map back, so the next session loads the refreshed map. After
each trial's truth is taken the bench hands the goto's result to the service's `MapRefresher`:
`edges_stale_detected` counts the distinct stale edges per session, `edges_remeasured` the edges the
service re-measured (`MapRefresher.edges_remeasured`), `keyframes_retaken` the stale keyframes it took
again (`MapRefresher.keyframes_retaken`), all summed over sessions.
"""

from __future__ import annotations

import logging
import math
import os
import re
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

from service.map_refresh import HOMING_SIGMA_DEG, HOMING_SIGMA_M, STALE_SIGMAS, StaleEdge, stale_edges

CHANGE_KINDS = ("lighting", "retexture", "move_obstacle")
"""The order change kinds are added in: session 2 has the first, session 3 the first two, session 4 all."""
SESSIONS = 4
NAV_RATE_TARGET = 0.95
MAP_LOAD_TARGET_S = 2.0

log = logging.getLogger(__name__)

_KIND_RE = re.compile(r'^\s*kind\s*=\s*"([a-z_]+)"', re.M)


@dataclass(frozen=True)
class ChangeBlock:
    kind: str
    text: str


def split_changes(text: str) -> tuple[str, list[ChangeBlock]]:
    """A world file's text without its `[[changes]]` tables, and those tables (kind, text) in order."""
    base: list[str] = []
    blocks: list[list[str]] = []
    in_change = False
    for line in text.splitlines(keepends=True):
        s = line.strip()
        if s.startswith("["):
            in_change = s == "[[changes]]"
            if in_change:
                blocks.append([])
        (blocks[-1] if in_change else base).append(line)
    out = []
    for b in blocks:
        body = "".join(b)
        m = _KIND_RE.search(body)
        out.append(ChangeBlock(m.group(1) if m else "", body))
    return "".join(base), out


def fallback_change(kind: str, world) -> str:
    """A `[[changes]]` table of `kind` for a world that has none of that kind (see the module docstring)."""
    if kind == "lighting":
        return '[[changes]]\nkind = "lighting"\ngain = 0.85\noffset = 8.0\n'
    if kind == "retexture":
        room = world.rooms[0]
        other = next(t for t in sorted(world.textures) if t != room.wall_textures[0])
        return f'[[changes]]\nkind = "retexture"\nroom = "{room.name}"\nsegment = 0\ntexture = "{other}"\n'
    if kind == "move_obstacle":
        if not world.obstacles:
            raise ValueError(f"world {world.name} has no obstacle to move")
        ob = world.obstacles[0]
        return (f'[[changes]]\nkind = "move_obstacle"\nobstacle = "{ob.name}"\n'
                f"center = [{ob.center[0] + 0.2:.3f}, {ob.center[1]:.3f}]\n")
    raise ValueError(f"unknown change kind {kind!r}; known: {', '.join(CHANGE_KINDS)}")


def session_world_text(text: str, kinds: tuple[str, ...], world) -> str:
    """The world file's text with only the `[[changes]]` of `kinds` (written when the world lacks one)."""
    base, blocks = split_changes(text)
    parts = [base.rstrip("\n") + "\n"]
    for kind in kinds:
        have = [b.text for b in blocks if b.kind == kind]
        parts.extend(have or ["# written by bench.map_sessions: the shipped world has no such change\n"
                              + fallback_change(kind, world)])
    return "\n".join(parts)


def session_kinds(session: int) -> tuple[str, ...]:
    """The change kinds of session `session` (1: none)."""
    if not 1 <= session <= len(CHANGE_KINDS) + 1:
        raise ValueError(f"session must be 1..{len(CHANGE_KINDS) + 1}, got {session}")
    return CHANGE_KINDS[:session - 1]


def write_session_worlds(world_name: str, out_dir: Path, sessions: int = SESSIONS) -> list[Path]:
    """World files for sessions 1..`sessions` in `out_dir` (with a `textures` link): `<world>-session<k>.toml`."""
    from service.sim.world import load_world, shipped_world_path

    src = shipped_world_path(world_name)
    world = load_world(src)
    out_dir.mkdir(parents=True, exist_ok=True)
    tex = out_dir / "textures"
    if not tex.exists() and (src.parent / "textures").is_dir():
        os.symlink((src.parent / "textures").resolve(), tex)
    text = src.read_text()
    paths = []
    for k in range(1, sessions + 1):
        p = out_dir / f"{world_name}-session{k}.toml"
        p.write_text(session_world_text(text, session_kinds(k), world))
        paths.append(p)
    return paths


@dataclass
class Trial:
    target_id: int
    success: bool  # simulator truth within the tolerances
    reported_success: bool  # what goto answered
    reason: str
    pos_err_m: float
    yaw_err_deg: float
    goto_s: float
    relocalise_s: float | None  # None: no relocalisation
    path: tuple[int, ...] = ()
    final_xyt: tuple[float, float, float] | None = None  # the estimate goto ended on (reference frame)
    stale: list[StaleEdge] = field(default_factory=list)
    remeasured: list[str] = field(default_factory=list)  # per stale edge: the service's outcome


@dataclass
class SessionResult:
    session: int
    kinds: tuple[str, ...]
    world_file: str
    map_load_s: float
    changes_applied: int = 0  # the simulator's world changes applied before the trials
    edges_remeasured: int = 0  # the service's count (`MapRefresher.edges_remeasured`)
    keyframes_retaken: int = 0  # the service's count (`MapRefresher.keyframes_retaken`)
    trials: list[Trial] = field(default_factory=list)
    error: str = ""

    @property
    def successes(self) -> int:
        return sum(t.success for t in self.trials)

    @property
    def stale_edges(self) -> set[tuple[int, int]]:
        return {e.pair for t in self.trials for e in t.stale}


def run_session(session: int, map_path: Path, world_file: Path, n_trials: int, seed: int,
                run_dir: Path) -> SessionResult:
    """Serve the map in `world_file` (its changes applied), `n_trials` navigation trials; see the docstring."""
    import numpy as np

    from service.bus import Bus
    from service.config import ServiceConfig
    from service.map_refresh import MapRefresher
    from service.map_store import load_map
    from service.mission.report import NAV_POS_TOL_M, NAV_YAW_TOL_DEG
    from service.nodes.runner import NODE_NAMES, Nodes, _free_pose, _mission_config, start_nodes
    from visnav.se2 import wrap_angle

    t0 = time.perf_counter()
    stored = load_map(map_path)
    out = SessionResult(session, session_kinds(session), str(world_file), round(time.perf_counter() - t0, 3))
    cfg = ServiceConfig().with_overrides(**{
        "robot_id": f"bench_session{session}_{os.getpid()}", "sim.world": str(world_file), "sim.seed": seed,
        "sim.camera": stored.source.camera_profile or "ideal", "bus.listen": ("tcp/127.0.0.1:0",)})
    run_dir.mkdir(parents=True, exist_ok=True)
    events: list[tuple[float, str]] = []
    nodes = Nodes(Bus(cfg.robot_id, cfg.bus))
    try:
        start_nodes(nodes.bus, cfg, NODE_NAMES, run_dir / "run.mcap", into=nodes, stored_map=stored,
                    on_progress=lambda phase, info: events.append((time.perf_counter(), phase)))
        refresher = MapRefresher(nodes, stored, _mission_config(cfg), run_dir / "run.mcap")
        nodes.robot.apply_changes()
        out.changes_applied = len(nodes.robot.world_initial.changes) if nodes.robot.changes_applied else 0
        truth = {int(t.target_id): (t.x, t.y, t.theta) for t in nodes.robot.world.targets}
        ids = sorted(n.target_id for n in stored.graph.nodes)
        rng = np.random.default_rng([seed, 36, session])
        for i in range(n_trials):
            tid = int(rng.choice(ids))
            nodes.planner.ctx.relocate(*_free_pose(nodes.robot, rng))
            events.clear()
            t = time.perf_counter()
            res, nav = nodes.planner.navigate(tid, seed=seed * 1000 + 100 * session + i)
            goto_s = time.perf_counter() - t
            reloc = next((at - t for at, phase in events if phase == "nav-path"), None)
            got, want = tuple(nodes.robot.true_pose), truth[tid]
            e = math.hypot(got[0] - want[0], got[1] - want[1])
            y = abs(math.degrees(wrap_angle(got[2] - want[2])))
            final = (res.x_m, res.y_m, res.theta_rad) if res.path else None
            done = refresher.after_goto(res, nav)  # the service: stale parts measured again, the map written
            out.edges_remeasured = refresher.edges_remeasured
            out.keyframes_retaken = len(refresher.keyframes_retaken)
            stale = [r.stale for r in done]
            out.trials.append(Trial(tid, bool(e <= NAV_POS_TOL_M and y <= NAV_YAW_TOL_DEG), bool(res.success),
                                    res.reason, round(e, 3), round(y, 2), round(goto_s, 1),
                                    round(reloc, 1) if reloc is not None else None, tuple(res.path), final, stale,
                                    [f"{r.outcome.value}: {r.reason}" for r in done]))
            print(f"session {session} ({'+'.join(out.kinds) or 'no change'}) trial {i}: goto {tid} "
                  f"{'ok' if out.trials[-1].success else 'FAILED'} ({res.reason}; {e:.3f} m, {y:.1f} deg; "
                  f"relocalised {out.trials[-1].relocalise_s} s, goto {goto_s:.0f} s)"
                  + "".join(f"; edge {r.stale.from_id}-{r.stale.to_id} stale: {r.stale.why}, {r.outcome.value}"
                            for r in done), flush=True)
    except Exception as e:  # boundary: a session that broke counts its missing trials as failed
        out.error = f"{type(e).__name__}: {e}"[:500]
    finally:
        nodes.close()
    return out


def _median(v) -> float | None:
    v = [float(x) for x in v if x is not None]
    return round(statistics.median(v), 3) if v else None


def summarize_sessions(sessions: list[SessionResult], n_trials: int) -> dict:
    """The session keys: success per session number over the trials asked for (pooled over seeds; a broken
    session's missing trials count as failed), medians over every trial and every session's map load."""
    numbers = sorted({s.session for s in sessions})
    out: dict = {"sessions": len(numbers)}
    for k in numbers:
        runs = [s for s in sessions if s.session == k]
        asked = n_trials * len(runs)
        out[f"nav_success_rate_session{k}"] = round(sum(s.successes for s in runs) / asked, 3) if asked else None
    trials = [t for s in sessions for t in s.trials]
    out["relocalise_s_median"] = _median(t.relocalise_s for t in trials)
    out["goto_s_median"] = _median(t.goto_s for t in trials)
    out["edges_remeasured"] = sum(s.edges_remeasured for s in sessions)
    out["edges_stale_detected"] = sum(len(s.stale_edges) for s in sessions)
    out["keyframes_retaken"] = sum(s.keyframes_retaken for s in sessions)
    out["map_load_s"] = _median(s.map_load_s for s in sessions if math.isfinite(s.map_load_s))
    return out


__all__ = ["CHANGE_KINDS", "HOMING_SIGMA_DEG", "HOMING_SIGMA_M", "MAP_LOAD_TARGET_S", "NAV_RATE_TARGET", "SESSIONS",
           "STALE_SIGMAS", "ChangeBlock", "SessionResult", "StaleEdge", "Trial", "fallback_change", "run_session",
           "session_kinds", "session_world_text", "split_changes", "stale_edges", "summarize_sessions",
           "write_session_worlds"]
