"""The drives measured by vision (`service.mission.visual_odometry`) against simulator truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from factors.measurements import REFERENCE, PoseCoincidence, PosePrior, RelativePose
from service.mission.local_context import LocalMissionContext
from service.mission.visual_odometry import VisualOdometer
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

SEEDS = (0, 1, 2)
LEG_SEEDS = (1, 2)
GATED_LEG_SEED = 0
TURN_DEG, LEG_M = 120.0, 2.0
"""two_rooms' start (4.5, 2.2) facing +x: turn to 120 deg and drive 2 m, clear of box A."""
TURN_HEADING_TOL_DEG = 0.2
"""measured turn: the heading after it within this of the truth (odometry alone: 1 sigma 2.5 deg here)."""
HEADING_TOL_DEG = 0.5
"""measured turn and leg: the heading after both within this (odometry alone: 1 sigma 3.6 deg here)."""
POSITION_TOL_M = 0.08
"""measured drive: 2 % of the leg (odometry's distance sigma, vision has no scale) plus the heading's share."""
ODOMETRY_SHOWS_DRIFT_DEG = 1.0
"""at least one seed's plain odometry is this far off after the turn, so the comparison is not vacuous."""


def _drive(seed: int, measured: bool, leg_m: float = LEG_M):
    world = load_world(shipped_world_path("two_rooms"))
    sim = SimRobot(world, "ideal", seed=seed)
    ctx = LocalMissionContext(sim)
    ctx.add(PosePrior(REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-6, 1e-6, 1e-8])))
    ctx.add(PoseCoincidence(ctx.pose_key, REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-8, 1e-8, 1e-10])))
    start = sim.true_pose
    vo = VisualOdometer(ctx, ctx)
    (vo if measured else ctx).move(math.radians(TURN_DEG), leg_m)
    est = np.asarray(ctx.estimate(ctx.pose_key)[0], float)
    x, y, th = sim.true_pose
    c, s = math.cos(start[2]), math.sin(start[2])
    dx, dy = x - start[0], y - start[1]
    truth = np.array([c * dx + s * dy, -s * dx + c * dy, th - start[2]])
    dth = math.degrees(math.remainder(est[2] - truth[2], 2 * math.pi))
    return abs(dth), float(np.hypot(*(est[:2] - truth[:2]))), vo.counts, ctx


@pytest.mark.parametrize("seed", SEEDS)
def test_measured_turn_keeps_the_heading_odometry_loses(seed):
    dth_deg, _, counts, ctx = _drive(seed, measured=True, leg_m=0.0)
    assert counts.turn_steps == 4 and counts.turns_added == 4, counts
    assert sum(isinstance(m, RelativePose) for m in ctx.measurements) == 4
    assert dth_deg < TURN_HEADING_TOL_DEG, dth_deg


def test_plain_odometry_drifts_on_the_same_turn():
    drifts = [_drive(s, measured=False, leg_m=0.0)[0] for s in SEEDS]
    assert max(drifts) > ODOMETRY_SHOWS_DRIFT_DEG, drifts


@pytest.mark.parametrize("seed", LEG_SEEDS)
def test_measured_leg_keeps_heading_and_position(seed):
    dth_deg, dpos_m, counts, _ = _drive(seed, measured=True)
    assert counts.legs == 1 and counts.legs_added == 1, counts
    assert dth_deg < HEADING_TOL_DEG, dth_deg
    assert dpos_m < POSITION_TOL_M, dpos_m


def test_a_leg_answer_far_from_the_odometry_is_not_used():
    """Seed 0's leg faces one wall: the relative pose picks the wrong one of two planar motions (20 deg off,
    measured); the gate drops it and the odometry stands for the leg (the turn is still measured)."""
    dth_deg, _, counts, ctx = _drive(GATED_LEG_SEED, measured=True)
    assert counts.legs == 1 and counts.legs_added == 0 and counts.rejected == 1, counts
    assert counts.turns_added == 4
    assert sum(isinstance(m, RelativePose) for m in ctx.measurements) == 4


class _BlindCamera:
    """Every image the same noise-free grey: no features, so vision has nothing to say."""

    def __init__(self, ctx):
        self._ctx = ctx

    def __getattr__(self, name):
        return getattr(self._ctx, name)

    def capture(self):
        return np.full((480, 640), 128, np.uint8)


def test_no_features_leaves_the_odometry_alone():
    world = load_world(shipped_world_path("two_rooms"))
    ctx = LocalMissionContext(SimRobot(world, "ideal", seed=0))
    ctx.add(PosePrior(REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-6, 1e-6, 1e-8])))
    ctx.add(PoseCoincidence(ctx.pose_key, REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-8, 1e-8, 1e-10])))
    blind = _BlindCamera(ctx)
    vo = VisualOdometer(ctx, blind)
    rep = vo.move(math.radians(-50.0), 0.5)
    assert rep.dist_m == pytest.approx(0.5)
    assert vo.counts.turn_steps == 2 and vo.counts.turns_added == 0 and vo.counts.legs_added == 0
    assert not any(isinstance(m, RelativePose) for m in ctx.measurements)
    assert ctx.pose_key.index == 3  # two turn steps and the leg, each an odometry step


RECOVER_POS_TOL_M = 0.05
"""homing onto the reference image ends within this of the reference (the homing bench: p95 1.8 cm)."""


@pytest.mark.slow
def test_a_lost_robot_relocalises_on_the_reference_image():
    """Slide 36 inside the mission: kidnapped 0.8 m away facing elsewhere (no odometry link), the robot
    turns around, recognises the reference image and homes onto it; truth says it is back."""
    from frontend.features import extract
    from service.mission.mission import HomingKind, MissionConfig, _Mission, known_matcher

    world = load_world(shipped_world_path("small"))
    sim = SimRobot(world, "ideal", seed=3)
    ctx = LocalMissionContext(sim)
    m = _Mission(ctx, MissionConfig())
    m.anchor()
    ref = sim.true_pose
    ref_feats = extract(sim.capture())
    x, y, th = ref
    ctx.relocate(x - 0.8 * math.cos(th), y - 0.8 * math.sin(th), th + math.radians(150.0))
    known = {-1: (REFERENCE, ref_feats)}
    got = m.scan_and_home(known, known_matcher(known, ctx.camera), HomingKind.RECOVER)
    assert got == -1
    tx, ty, tth = sim.true_pose
    assert math.hypot(tx - x, ty - y) < RECOVER_POS_TOL_M
    assert abs(math.degrees(math.remainder(tth - th, 2 * math.pi))) < 1.0
    assert m.homings[-1].kind is HomingKind.RECOVER and m.homings[-1].success
