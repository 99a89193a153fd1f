"""The room scan's heading links (slide 24) give honest heading uncertainties, against simulator truth.

Consecutive heading images of the scan are 1-3 cm apart (the stereo step's return error): their planar
relative pose claims far tighter sigmas than its real spread and its bearing is meaningless
(`docs/decisions/0012-heading-link-sigma-floor.md`). With the floor (`HEADING_LINK_SIGMA_FLOOR_RAD`) and no
bearing, every scan pose's estimated heading must lie within 3 of its own sigmas of the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from factors.measurements import RelativePose
from service.mission.local_context import LocalMissionContext
from service.mission.mission import MissionConfig, _Mission
from service.mission.room_estimation import HEADING_LINK_SIGMA_FLOOR_RAD, estimate_room
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path
from visnav.se2 import wrap_angle

Z_MAX = 3.0
ABS_TOL_DEG = 0.05


@pytest.mark.slow
@pytest.mark.parametrize("world_name,seed", [("small", 0), ("room", 1)])
def test_scan_headings_are_within_their_sigmas_of_the_truth(world_name, seed):
    world = load_world(shipped_world_path(world_name))
    ctx = LocalMissionContext(SimRobot(world, "ideal", seed=seed))
    _Mission(ctx, MissionConfig(seed=seed)).anchor()
    est = estimate_room(ctx, MissionConfig().room)
    keys_a = {pr.key_a for pr in est.pairs}
    links = [m for m in ctx.measurements if isinstance(m, RelativePose) and m.from_key in keys_a
             and m.to_key in keys_a]
    assert len(links) >= 8, "the scan links its heading images"
    assert all(not m.bearing_valid and m.sigma_dtheta_rad >= HEADING_LINK_SIGMA_FLOOR_RAD - 1e-12 for m in links)
    t0 = ctx.trajectory_true[0]
    z = []
    for pr in est.pairs:
        mean, cov = ctx.estimate(pr.key_a)
        true_dth = wrap_angle(ctx.trajectory_true[pr.key_a.index][2] - t0[2])
        err = abs(wrap_angle(float(mean[2]) - true_dth))
        sig = math.sqrt(float(cov[2, 2]))
        z.append(err / sig)
        assert err <= Z_MAX * sig + math.radians(ABS_TOL_DEG), (pr.key_a, math.degrees(err), math.degrees(sig))
    assert np.median(z) < 1.5
