"""Coverage oracle: from which positions a 12-image stop recognises which targets, and the fewest stops
any planner needs.

Every free position of a grid (`--step` metres, at least 0.3 m from walls and obstacles) of a shipped world
gets a stop as the mission takes it (12 images every 30 degrees, angle offset 0 and 15 degrees; slides 26-29),
rendered at the true pose (no odometry) and tried on every target image with the product's target matcher
(`frontend.target_match`, Yes only). Printed: how many targets the best single stop recognises, the fewest
stops that recognise all targets together (exhaustive set cover over the distinct target sets, up to 3 stops),
and what a stop at the start pose (where room estimation images) recognises. The lower bound on the coverage
bench's images: a planner without the room-estimation images needs at least that many stops of 12 images.

    python -m bench.coverage_oracle --world two_rooms [--step 0.5] [--json OUT]

Measured (two_rooms, 0.5 m, seed 0: 336 stops, 803 s): at most 5 of the 6 targets from one stop (6 stops, near
the doorway on room A's side), so at least 2 stops (24 images) without the room images; the start pose's stop
recognises targets 1-3, and one stop at (5.75, 2.75), by the doorway, the other three.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result
from frontend.features import extract
from frontend.target_match import MatchLevel, TargetMatcher
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

WALL_CLEARANCE_M = 0.3
OFFSETS_DEG = (0.0, 15.0)
MAX_COVER = 3


def _matcher(sim):
    feats = {i: extract(im) for i, im in sim.target_images().items()}
    return feats, TargetMatcher(feats, sim.camera)


def _stop(sim, feats, matcher, x: float, y: float, th0_rad: float) -> dict[int, list[int]]:
    """{target id: indices of the 12 images (every 30 deg from th0) that recognise it (Yes)}."""
    seen: dict[int, list[int]] = {}
    for k in range(12):
        f = extract(sim.render_at((x, y, th0_rad + math.radians(30.0 * k))))
        for tid in feats:
            if matcher.score_one(f, tid).level is MatchLevel.YES:
                seen.setdefault(tid, []).append(k)
    return seen


def stop_sets(world, step_m: float, seed: int = 0) -> list[dict]:
    """[{x, y, offset_deg, seen: {target id: [image indices]}}] over the world's free grid positions."""
    sim = SimRobot(world, "ideal", seed=seed)
    feats, matcher = _matcher(sim)
    x0, y0, x1, y1 = world.bounds
    out = []
    for x in np.arange(x0 + 0.5 * step_m, x1, step_m):
        for y in np.arange(y0 + 0.5 * step_m, y1, step_m):
            p = np.array([[x, y]])
            if not world.inside_rooms(p)[0] or world.distance_to_nearest(p)[0] < WALL_CLEARANCE_M:
                continue
            for off in OFFSETS_DEG:
                out.append({"x": float(x), "y": float(y), "offset_deg": off,
                            "seen": _stop(sim, feats, matcher, float(x), float(y), math.radians(off))})
    return out


def start_stop(world, seed: int = 0) -> dict:
    """The stop at the start pose, where room estimation images (headings from the start heading)."""
    sim = SimRobot(world, "ideal", seed=seed)
    feats, matcher = _matcher(sim)
    sx, sy, sth = world.start_pose
    return {"x": sx, "y": sy, "offset_deg": 0.0, "seen": _stop(sim, feats, matcher, sx, sy, sth)}


def min_cover(stops: list[dict], targets: set[int], given: frozenset = frozenset()) -> tuple[int | None, list]:
    """Fewest stops (<= MAX_COVER) whose recognised targets, with `given`, are all targets; an example cover."""
    distinct: dict[frozenset, dict] = {}
    for s in stops:
        distinct.setdefault(frozenset(s["seen"]), s)
    if given >= targets:
        return 0, []
    for k in range(1, MAX_COVER + 1):
        for combo in itertools.combinations(distinct.items(), k):
            if given.union(*(c[0] for c in combo)) >= targets:
                return k, [c[1] for c in combo]
    return None, []


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="two_rooms")
    ap.add_argument("--step", type=float, default=0.5, help="grid step, metres")
    ap.add_argument("--json", default=None, metavar="OUT")
    args = ap.parse_args(argv)
    world = load_world(shipped_world_path(args.world))
    t0 = time.perf_counter()
    stops = stop_sets(world, args.step)
    start = start_stop(world)
    targets = {t.target_id for t in world.targets}
    best = max(stops, key=lambda s: len(s["seen"]))
    k, cover = min_cover(stops, targets)
    k_start, cover_start = min_cover(stops, targets, frozenset(start["seen"]))
    hist = sorted(Counter(len(s["seen"]) for s in stops).items())
    out = {"world": args.world, "step_m": args.step, "stops": len(stops), "targets": sorted(targets),
           "max_targets_one_stop": len(best["seen"]), "best_stop": best, "targets_per_stop_histogram": hist,
           "min_stops": k, "min_cover": cover, "start_stop": start, "min_stops_after_start": k_start,
           "min_cover_after_start": cover_start, "wall_s": round(time.perf_counter() - t0, 1)}
    print(f"{args.world}: {len(stops)} stops on a {args.step} m grid; the best stop recognises "
          f"{len(best['seen'])} of {len(targets)} targets at ({best['x']:.2f}, {best['y']:.2f}); "
          f"fewest stops for all: {k if k is not None else f'> {MAX_COVER}'}; the start pose's stop recognises "
          f"{sorted(start['seen'])}, then fewest stops: {k_start if k_start is not None else f'> {MAX_COVER}'} "
          f"({out['wall_s']} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
        figures = {k: out[k] for k in ("step_m", "stops", "max_targets_one_stop", "min_stops", "min_stops_after_start")}
        write_result("coverage_oracle", command_line("coverage_oracle", argv), figures, headline(
            figure=f"fewest stops recognising every target ({args.world}), after the start pose's stop", unit="",
            ours=out["min_stops_after_start"] if out["min_stops_after_start"] is not None else math.nan,
            peer_name="from no stop", peer=out["min_stops"] if out["min_stops"] is not None else math.nan))
    return 0


if __name__ == "__main__":
    sys.exit(main())
