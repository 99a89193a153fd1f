"""Coverage bench: images and metres until every target is found, ours vs lawnmower vs random.

For every shipped world and seed, the room is estimated once (12 stereo
pairs, `room_estimation.py`) and the same map is handed to the three stop
planners, each on a fresh simulated robot with the same seed: ours (greedy
SIC coverage, slides 26-29), boustrophedon (lawnmower) and a random walk,
all taking 12 images per stop and trying every not-yet-found target with the
real target matcher. Counted: search images and metres from the end of room
estimation until the last target is recognised (no homing: detection only;
the room-estimation images are the same for all planners and left out; the
reference returns and their homing images are counted). Each search resumes
from the room estimation (its measurements replayed, the robot at the scan's
true end pose), so every planner has the scan images as keyframes.
A world where both planners recognise every target at their first stop in every seed is
flagged `search_trivial` (its ratios then say nothing about the planners: they differ only by
the order of one stop's headings) and listed in `trivial_worlds`. The top-level
`images_ratio_ours_over_lawnmower` / `travel_ratio_ours_over_lawnmower` are the worst non-trivial
world's (the targets hold on every world), named by `*_worst_world`.

The lawnmower's spacing is the largest of `SPACINGS_M` that finds every target
in every seed on that world (tried from the largest down; a failing seed
moves to the next spacing; every spacing tried is kept in `lawnmower_spacings`).
`SPACINGS_M` starts at 12.0 m, wider than any shipped world: one stop at the centre of
the map's bounding box (with the room-estimation images, on two_rooms near the doorway: all
targets in seeds 0, 2, 5, not in 3 and 4); at 6.0 m, wider than a shipped room, a sweep whose
rows and stops are a room apart is one stop near each room's centre. On two_rooms
6.0 m found every target in 10 of 10 seeds in one run (median 22
images, on room estimates cached from another run) and missed one in seed 3
in the run of record, where 3.0 m was the widest to find all (34 images;
2.4 m, the widest tried before, 72). Success is neither monotonic in the
spacing (4.8 and 4.2 m miss where 3.6 m found all in the first run) nor
repeatable at the wide end: the baseline is the best lawnmower in hindsight
over all seeds of that world and run. Ours is also run with the world's post-capture
changes switched on (`found_rate_changes`; the room is then estimated again
with the changes on). Every planner first tries the targets on the room-estimation
images (`MissionConfig.use_room_images`, the default; no new images counted;
`--set use_room_images=0` without).

    python -m bench.coverage --json OUT [--quick] [--worlds small,room] [--seeds N]
    python -m bench.coverage --merge A.json,B.json --json OUT   (pool per-world runs)
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result
from service.mission.local_context import LocalMissionContext
from service.mission.mission import MissionConfig, _Mission
from service.mission.room_estimation import estimate_room
from service.mission.sic import load_sic_or_default
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

log = logging.getLogger("bench.coverage")

SPACINGS_M = (12.0, 9.0, 7.5, 6.0, 4.8, 4.2, 3.6, 3.0, 2.7, 2.4, 2.0, 1.6, 1.2, 0.9, 0.7)
RANDOM_MAX_STOPS = 30
OVERRIDES: dict = {}
MAX_STOPS = 40


def _fresh(world, seed: int, changes: bool):
    sim = SimRobot(world, "ideal", seed=seed)
    imgs = sim.target_images()
    if changes:
        sim.apply_changes()
    return LocalMissionContext(sim, target_images=imgs)


@dataclass(frozen=True)
class RoomRun:
    """A room estimate and how to resume right after it: the measurements made and the true end pose."""

    est: object
    measurements: tuple
    pose_index: int
    true_pose: tuple


def estimate_room_once(world, seed: int, changes: bool = False) -> RoomRun:
    ctx = _fresh(world, seed, changes)
    m = _Mission(ctx, MissionConfig(seed=seed))
    m.anchor()
    est = estimate_room(ctx, MissionConfig().room)
    return RoomRun(est, tuple(ctx.measurements), ctx.pose_key.index, tuple(ctx.truth_pose()))


def search(world, seed: int, run: RoomRun, planner: str, spacing_m: float = 1.0, changes: bool = False) -> dict:
    """One search-only run on a fresh robot, resumed where the room estimation ended.

    The room estimation's measurements are replayed into the fresh estimator and the robot is put at the
    scan's true end pose, so the search starts exactly as in the mission (its scan images are keyframes
    with their pose nodes in the estimator).
    """
    est = run.est
    room = est.room
    ctx = _fresh(world, seed, changes)
    for meas in run.measurements:
        ctx.add(meas)
    ctx._k = run.pose_index
    ctx.sim.teleport(run.true_pose)
    cfg = MissionConfig(seed=seed, planner=planner, lawnmower_spacing_m=spacing_m, home_on_targets=False,
                        **OVERRIDES,
                        build_graph=False, max_stops=RANDOM_MAX_STOPS if planner == "random" else MAX_STOPS)
    m = _Mission(ctx, cfg)
    m.adopt_room(replace(est, room=replace(room, free=room.free.copy(), occupied=room.occupied.copy())))
    m.drv.images = 0
    t0 = time.perf_counter()
    found, state, (imgs, travel) = m.search(load_sic_or_default())
    total = len(m.target_features)
    if len(found) < total:
        imgs, travel = m.drv.images, m.drv.travel_m
    return {"planner": planner, "seed": seed, "found": len(found), "total": total, "images": int(imgs),
            "travel_m": round(float(travel), 3), "stops": len(m.stops), "wall_s": round(time.perf_counter() - t0, 1),
            "spacing_m": spacing_m if planner == "lawnmower" else None, "changes": changes}


def bench_world(name: str, seeds: list[int], do_random: bool, only_ours: bool = False) -> dict:
    world = load_world(shipped_world_path(name))
    rooms, rooms_ch = {}, {}
    for s in seeds:
        t0 = time.perf_counter()
        rooms[s] = estimate_room_once(world, s)
        rooms_ch[s] = estimate_room_once(world, s, changes=True)
        log.info("%s seed %d: room estimated (without and with changes) in %.1f s", name, s, time.perf_counter() - t0)
    ours = [search(world, s, rooms[s], "ours") for s in seeds]
    ours_ch = [search(world, s, rooms_ch[s], "ours", changes=True) for s in seeds]
    for r in ours:
        log.info("%s ours seed %d: %d/%d found, %d images, %.1f m", name, r["seed"], r["found"], r["total"],
                 r["images"], r["travel_m"])
    lawn, spacing, tried = [], None, []
    for sp in (() if only_ours else SPACINGS_M):
        runs = []
        for s in seeds:
            r = search(world, s, rooms[s], "lawnmower", spacing_m=sp)
            runs.append(r)
            log.info("%s lawnmower %.2f m seed %d: %d/%d found, %d images", name, sp, s, r["found"], r["total"],
                     r["images"])
            if r["found"] < r["total"]:
                break
        ok = len(runs) == len(seeds) and all(r["found"] == r["total"] for r in runs)
        tried.append({"spacing_m": sp, "all_found": ok, "seeds_run": len(runs),
                      "first_failing_seed": None if ok else runs[-1]["seed"],
                      "images_median": float(np.median([r["images"] for r in runs]))})
        lawn, spacing = runs, sp
        if ok:
            break
    rnd = [search(world, s, rooms[s], "random") for s in seeds] if do_random and not only_ours else []
    return world_summary(name, seeds, ours, ours_ch, lawn, rnd, spacing, tried)


def _p90_runs(per: list[dict], planner: str, key: str) -> float | None:
    """90th percentile of `key` over every seed of every world for `planner` (None without runs)."""
    vals = [r[key] for w in per for r in w["runs"][planner]]
    return float(np.percentile(vals, 90)) if vals else None


def world_summary(name, seeds, ours, ours_ch, lawn, rnd, spacing, tried) -> dict:
    """Per-world figures from the runs: medians over seeds, and ours / lawnmower ratios.

    The ratios are of medians; where the lawnmower's median is 0 (most seeds found every target on the
    room-estimation images, no search image at all) they are of means (`ratio_of`), which still count
    the seeds that needed a search.
    """
    med = lambda rs, k: float(np.median([r[k] for r in rs])) if rs else None  # noqa: E731
    p90 = lambda rs, k: float(np.percentile([r[k] for r in rs], 90)) if rs else None  # noqa: E731
    mean = lambda rs, k: float(np.mean([r[k] for r in rs])) if rs else None  # noqa: E731
    rate = lambda rs: float(np.mean([r["found"] == r["total"] for r in rs])) if rs else None  # noqa: E731
    ratio = lambda a, b: round(a / b, 3) if a is not None and b else None  # noqa: E731
    # every target recognised at the first stop by both planners in every seed: no search to compare (their
    # images differ only by the order of that stop's headings and the drive to it, whose turn and leg images
    # count; an image count of at most 12 stood for this until those drive images were counted)
    trivial = bool(ours and lawn and max(r["stops"] for r in ours) <= 1 and max(r["stops"] for r in lawn) <= 1)
    stat = med if not lawn or med(lawn, "images") else mean
    return {"world": name, "seeds": seeds, "lawnmower_spacing_m": spacing, "lawnmower_spacings": tried,
            "search_trivial": trivial, "ratio_of": "median" if stat is med else "mean",
            "images_ratio_ours_over_lawnmower": ratio(stat(ours, "images"), stat(lawn, "images")),
            "travel_ratio_ours_over_lawnmower": ratio(stat(ours, "travel_m"), stat(lawn, "travel_m")),
            "ours_images": med(ours, "images"), "lawnmower_images": med(lawn, "images"),
            "random_images": med(rnd, "images"), "ours_travel_m": med(ours, "travel_m"),
            "lawnmower_travel_m": med(lawn, "travel_m"), "random_travel_m": med(rnd, "travel_m"),
            "ours_images_p90": p90(ours, "images"), "lawnmower_images_p90": p90(lawn, "images"),
            "ours_travel_m_p90": p90(ours, "travel_m"), "lawnmower_travel_m_p90": p90(lawn, "travel_m"),
            "ours_images_mean": mean(ours, "images"), "lawnmower_images_mean": mean(lawn, "images"),
            "random_images_mean": mean(rnd, "images"), "ours_travel_m_mean": mean(ours, "travel_m"),
            "lawnmower_travel_m_mean": mean(lawn, "travel_m"),
            "found_rate": rate(ours), "found_rate_changes": rate(ours_ch), "lawnmower_found_rate": rate(lawn),
            "random_found_rate": rate(rnd), "runs": {"ours": ours, "ours_changes": ours_ch, "lawnmower": lawn,
                                                      "random": rnd}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="OUT")
    ap.add_argument("--quick", action="store_true", help="3 seeds, no random walk on room/two_rooms")
    ap.add_argument("--worlds", default="small,room,two_rooms")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--only-ours", action="store_true", help="skip the baselines (tuning runs)")
    ap.add_argument("--merge", default=None, metavar="JSON,JSON",
                    help="no runs: pool the per-world results of earlier --json outputs (one world per run)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="MissionConfig override (float), e.g. --set explore_at_coverage=1.1; "
                         "--set measured_drives=graph,nav (comma-separated phases; empty: none)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    for n in ("frontend", "factors", "service"):
        logging.getLogger(n).setLevel(logging.WARNING)
    for kv in args.set:
        k, v = kv.split("=", 1)
        OVERRIDES[k] = (int(v) if k in ("max_scans", "max_stops_per_excursion")
                        else tuple(p for p in v.split(",") if p) if k == "measured_drives"
                        else v.lower() in ("1", "true") if k in ("use_room_images", "relocalise", "search_unknown")
                        else float(v))
    n_seeds = args.seeds or (3 if args.quick else 10)
    seeds = list(range(n_seeds))
    t0 = time.perf_counter()
    per = []
    if args.merge:
        for fn in args.merge.split(","):
            d = json.loads(Path(fn).read_text())
            # recomputed from the runs, so a merge of older outputs has this version's keys
            per.extend(world_summary(w["world"], w["seeds"], w["runs"]["ours"], w["runs"]["ours_changes"],
                                     w["runs"]["lawnmower"], w["runs"]["random"], w["lawnmower_spacing_m"],
                                     w["lawnmower_spacings"]) for w in d["worlds"])
            n_seeds = min(len(w["seeds"]) for w in per)
    else:
        for w in args.worlds.split(","):
            per.append(bench_world(w, seeds, do_random=not args.quick or w == "small", only_ours=args.only_ours))
    pool = lambda k: [r[k] for r in per if r[k] is not None]  # noqa: E731
    out = {
        "ours_images": float(np.median(pool("ours_images"))),
        "lawnmower_images": float(np.median(pool("lawnmower_images"))) if pool("lawnmower_images") else None,
        "random_images": float(np.median(pool("random_images"))) if pool("random_images") else None,
        "ours_travel_m": float(np.median(pool("ours_travel_m"))),
        "lawnmower_travel_m": float(np.median(pool("lawnmower_travel_m"))) if pool("lawnmower_travel_m") else None,
        # the tail: the 90th percentile over every (world, seed) run, not the median only
        "ours_images_p90": _p90_runs(per, "ours", "images"),
        "lawnmower_images_p90": _p90_runs(per, "lawnmower", "images"),
        "ours_travel_m_p90": _p90_runs(per, "ours", "travel_m"),
        "lawnmower_travel_m_p90": _p90_runs(per, "lawnmower", "travel_m"),
        "found_rate": float(np.mean(pool("found_rate"))),
        "found_rate_changes": float(np.mean(pool("found_rate_changes"))),
        "images_ratio_ours_over_lawnmower": None, "travel_ratio_ours_over_lawnmower": None,
        "seeds_per_world": n_seeds, "worlds": per, "wall_s": round(time.perf_counter() - t0, 1),
        "note": "search only (detection, no homing), from the end of room estimation; medians over seeds",
    }
    # the targets hold on every world: the headline ratio is the worst world's (per-world medians' ratio),
    # over the worlds with a search to compare (a trivial world's ratio is reported per world)
    for k in ("images_ratio_ours_over_lawnmower", "travel_ratio_ours_over_lawnmower"):
        cand = [r for r in per if r.get(k) is not None and not r.get("search_trivial")]
        vals = [r[k] for r in cand]
        out[k] = max(vals) if vals else None
        out[k + "_worst_world"] = cand[int(np.argmax(vals))]["world"] if vals else None
    out["trivial_worlds"] = [r["world"] for r in per if r.get("search_trivial")]
    Path(args.json).write_text(json.dumps(out, indent=2))
    worst = next((r for r in per if r["world"] == out["images_ratio_ours_over_lawnmower_worst_world"]), None)
    figures = {k: out[k] for k in ("ours_images", "lawnmower_images", "random_images", "ours_travel_m",
                                   "lawnmower_travel_m", "found_rate", "found_rate_changes",
                                   "images_ratio_ours_over_lawnmower", "travel_ratio_ours_over_lawnmower",
                                   "ours_images_p90", "lawnmower_images_p90", "ours_travel_m_p90",
                                   "lawnmower_travel_m_p90", "seeds_per_world")}
    if worst is not None:
        # the headline's figures are what its ratio is of: seed means where the medians are 0 (`ratio_of`)
        stat = "mean" if worst.get("ratio_of") == "mean" else "median"
        sfx = "_mean" if stat == "mean" else ""
        hl = headline(figure=f"search images until every target is found ({worst['world']}, the worst world; "
                             f"{stat} over seeds)",
                      unit="", ours=worst["ours_images" + sfx], peer_name="lawnmower",
                      peer=worst["lawnmower_images" + sfx], ratio=worst["images_ratio_ours_over_lawnmower"],
                      target="<= 0.6")
    else:
        hl = headline(figure="search images until every target is found (median over worlds)", unit="",
                      ours=out["ours_images"], peer_name="lawnmower", peer=out["lawnmower_images"] or math.nan,
                      target="<= 0.6")
    write_result("coverage", command_line("coverage", argv), figures, hl)
    print(f"{'world':>10} {'spacing':>8} {'ours img':>9} {'lawn img':>9} {'rand img':>9} {'ours m':>7} "
          f"{'lawn m':>7} {'found':>6} {'changes':>8}")
    for r in per:
        f = lambda v, p=0: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
        print(f"{r['world']:>10} {f(r['lawnmower_spacing_m'], 2):>8} {f(r['ours_images']):>9} "
              f"{f(r['lawnmower_images']):>9} {f(r['random_images']):>9} {f(r['ours_travel_m'], 1):>7} "
              f"{f(r['lawnmower_travel_m'], 1):>7} {f(r['found_rate'], 2):>6} {f(r['found_rate_changes'], 2):>8}"
              f"  ratios img {f(r['images_ratio_ours_over_lawnmower'], 2)} travel "
              f"{f(r['travel_ratio_ours_over_lawnmower'], 2)}" + (" (of means)" if r.get("ratio_of") == "mean" else "")
              + ("  (trivial: every target recognised at the first stop)" if r.get("search_trivial") else ""))
    print(f"worst world: ours/lawnmower images {out['images_ratio_ours_over_lawnmower']} "
          f"({out['images_ratio_ours_over_lawnmower_worst_world']}, target <= 0.6), "
          f"travel {out['travel_ratio_ours_over_lawnmower']} ({out['travel_ratio_ours_over_lawnmower_worst_world']}, "
          f"target <= 0.8); found rate {out['found_rate']:.2f}, "
          f"with changes {out['found_rate_changes']:.2f}; {out['wall_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
