"""Single image cover (seed slides 20-22): the shipped table and the experiment that makes it."""

import math

import numpy as np
import pytest

from service.mission.sic import NO, YES, SicError, SingleImageCover, analytic_sic, load_sic
from service.sim.sic_calibration import sample_views

SYMMETRY_MIN_AGREEMENT = 0.8


def test_shipped_table_loads_with_its_command():
    sic = load_sic()
    assert "calibrate-sic" in sic.provenance["command"]
    assert sic.provenance["views"] > 100
    # the reference pose itself is a Yes; far away in heading it is not
    assert sic.level(0.0, 0.0, 0.0, 2.0) == YES
    assert sic.level(0.0, 0.0, math.radians(170.0), 2.0) == NO


def test_cover_grows_linearly_with_distance():
    sic = load_sic()
    # slide 21: the shape is resized with the distance; an offset covered at 1 m becomes covered at 2 m
    # only when doubled
    ux, vx, _ = sic.extent(YES)
    assert ux > 0 and vx > 0
    assert sic.volume(2.0) == pytest.approx(4.0 * sic.volume(1.0))
    off = 0.8 * vx
    assert sic.level(0.0, off * 2.0, 0.0, 2.0) == sic.level(0.0, off, 0.0, 1.0)
    # and the experiment's own check of the claim: Yes extent rises with distance
    sc = sic.scaling
    assert sc and sc["slope"] > 0, sc


def test_cover_is_symmetric_left_right_in_its_well_sampled_core():
    """Mirroring (dy, dtheta) -> (-dy, -dtheta): the pooled scenes are left-right symmetric on average,
    so covered (>= Maybe) or not agrees between a cell and its mirror in the densely sampled core."""
    sic = load_sic()
    U, V, T = np.meshgrid(np.abs(sic.u_axis) <= 0.5, np.abs(sic.v_axis) <= 0.4,
                          np.abs(np.degrees(sic.dtheta_axis_rad)) <= 30.0, indexing="ij")
    core = U & V & T
    lv = sic.levels
    mirrored = lv[:, ::-1, ::-1]
    informative = core & ((lv != NO) | (mirrored != NO))
    agree = np.mean((lv[informative] != NO) == (mirrored[informative] != NO))
    assert agree >= SYMMETRY_MIN_AGREEMENT, agree


def test_mirrored_views_of_a_frontal_wall_match_alike():
    """The experiment itself on a frontal wall: views at (dx, dy, dth) and (dx, -dy, -dth) score alike."""
    from frontend.features import extract
    from frontend.target_match import TargetMatcher
    from service.sim.robot import SimRobot
    from service.sim.world import load_world, shipped_world_path

    world = load_world(shipped_world_path("small"))
    sim = SimRobot(world, "ideal", seed=0)
    ref_pose = (2.0, 2.5, math.pi / 2)  # facing the north wall from 2 m
    sim.teleport(ref_pose)
    matcher = TargetMatcher({0: extract(sim.capture())}, sim.camera)
    same = 0
    offsets = [(-0.3, 0.3, 0.1), (0.2, 0.4, -0.2), (-0.6, 0.5, 0.35), (0.0, 0.7, 0.5), (0.4, 0.2, 0.6)]
    for dx, dy, dth in offsets:
        lv = []
        for sgn in (1, -1):
            # body frame of the reference: x towards the wall (world +y), y left (world -x)
            sim.teleport((ref_pose[0] - sgn * dy, ref_pose[1] + dx, ref_pose[2] + sgn * dth))
            lv.append(matcher.score_one(extract(sim.capture()), 0).level)
        same += lv[0] == lv[1]
    assert same >= len(offsets) - 1, same


def test_json_round_trip_and_errors(tmp_path):
    sic = analytic_sic()
    p = tmp_path / "sic.json"
    import json

    p.write_text(json.dumps(sic.to_json()))
    back = load_sic(p)
    np.testing.assert_array_equal(back.levels, sic.levels)
    with pytest.raises(SicError, match="does not exist"):
        load_sic(tmp_path / "missing.json")
    p.write_text('{"format": "other"}')
    with pytest.raises(SicError, match="unknown SIC format"):
        load_sic(p)


def test_experiment_scores_views_with_the_real_matcher():
    from service.sim.world import load_world, shipped_world_path

    world = load_world(shipped_world_path("small"))
    rng = np.random.default_rng(0)
    # facing the north wall (posters) from 2 m
    s = sample_views(world, (2.0, 2.5, math.pi / 2), 2.0, 4, rng, box=(0.05, 0.05, 2.0))
    assert len(s) == 4 and all(x.level == YES for x in s), [(x.score, x.level) for x in s]


CONE_HALF_ANGLE_DEG = 30.0
CONE_DTHETA_DEG = 20.0
CONE_MIN_AGREEMENT = 0.9
"""share of well-sampled table cells whose level is the synthetic truth's (the kernel blurs the boundary)."""


def test_fit_recovers_a_cone_of_views_far_behind_the_reference():
    """Synthetic views: Yes within 30 deg of the reference's axis seen from the scene centre (any distance
    back), |dtheta| < 20 deg. The fit (kernel in viewing angle, log distance, dtheta) recovers the cone also
    2.5 D behind the reference, where the views are sparse; where there are no views the table says No."""
    from service.mission.sic import SicSample, fit_table

    rng = np.random.default_rng(3)
    n = 2500
    D = 1.5
    u = -3.0 * rng.uniform(0, 1, n) ** 1.5 + 0.5 * rng.uniform(0, 1, n)
    v = rng.uniform(-1.5, 1.5, n)
    t = np.radians(rng.uniform(-50, 50, n))
    keep = u < -0.5 * np.abs(v) + 0.8  # nothing sampled in front of the scene corner region
    u, v, t = u[keep], v[keep], t[keep]

    def truth(uu, vv, tt):
        ang = np.degrees(np.arctan2(np.abs(vv), 1.0 - uu))
        return (ang < CONE_HALF_ANGLE_DEG) & (np.abs(np.degrees(tt)) < CONE_DTHETA_DEG)

    lv = np.where(truth(u, v, t), YES, NO)
    samples = [SicSample(a * D, b * D, c, D, 0.0, int(k)) for a, b, c, k in zip(u, v, t, lv)]
    ua, va, ta, levels = fit_table(samples, axes=((-3.0, 1.0, 0.1), (-2.0, 2.0, 0.1), (-60.0, 60.0, 10.0)))
    U, V, T = np.meshgrid(ua, va, ta, indexing="ij")
    far = (U < -2.0) & (U > -2.8) & (np.abs(V) < 1.5) & (np.abs(np.degrees(T)) <= 45)
    agree = np.mean((levels[far] == YES) == truth(U[far], V[far], T[far]))
    assert agree >= CONE_MIN_AGREEMENT, agree
    # on the axis far back it is Yes; beyond the cone (40 deg off) it is not
    assert sic_level(ua, va, ta, levels, -2.5, 0.0, 0.0) == YES
    assert sic_level(ua, va, ta, levels, -2.5, 3.5 * math.tan(math.radians(40.0)) * 0.9, 0.0) != YES
    # no evidence (u = 0.9 is never sampled near |v| = 1.4): No
    assert sic_level(ua, va, ta, levels, 0.9, 1.4, 0.0) == NO


def sic_level(ua, va, ta, levels, u, v, t):
    return SingleImageCover(ua, va, ta, levels).level(u, v, t, 1.0)


def test_shipped_table_covers_views_from_behind_and_widens_with_distance_from_the_scene():
    """The shipped table samples up to 3 D back and 2 D aside (`docs/decisions/0009-sic-table-shape.md`):
    straight behind is Yes up to 2.5 D, and the Yes width grows with the distance from the scene (a cone,
    not a box)."""
    sic = load_sic()
    assert sic.provenance["views"] >= 2000
    assert sic.level(-2.5, 0.0, 0.0, 1.0) == YES
    k = int(np.argmin(np.abs(sic.dtheta_axis_rad)))

    def width(u):
        i = int(np.argmin(np.abs(sic.u_axis - u)))
        return np.count_nonzero(sic.levels[i, :, k] == YES) * sic.dv

    assert width(-2.0) > 1.3 * width(0.0), (width(-2.0), width(0.0))
