"""Sessions bench: maps over several sessions, and graph building with all pairs against the sparse graph.

The all-pairs vs sparse comparison (`edge_comparison`): per seed, one
`visnav run --edges all` and one `visnav run --edges sparse` mission (each its own process, through
`bench.missions.run_one`, one at a time), each followed by `--nav-trials` navigation trials from random
unknown poses. Keys:

    sparse_graph_travel_m, all_pairs_graph_travel_m   mean travel of the graph-building phase
                                                     (`graph_travel_m` of result.json: the edge drives and
                                                     their return to the reference) over the missions
    sparse_nav_success_rate, all_pairs_nav_success_rate   navigation successes / trials requested
    sparse_edges_driven, all_pairs_edges_driven      mean edges driven per mission
    sparse_over_all_graph_travel                      the travel ratio (target <= 0.4)

and a synthetic figure needing no mission (`truth_edge_figures`): the plan on the world's TRUE target
poses, travel = approach legs + 2 x each edge + the return to the reference, geodesic over the true
walls (`bench.roommap.truth_room_map`) and as straight lines: `<world>_truth_targets`,
`<world>_truth_{all_pairs,sparse}_edges`, `<world>_truth_{all_pairs,sparse}_travel_m`,
`<world>_truth_sparse_over_all_travel` (geodesic) and `..._straight` (straight lines).

The session part (`session_part`, `bench.map_sessions`), on `--world` (default small): per seed a mission
(`visnav run --nav-trials 0`, session 1's map), then four sessions on its stored map, each the service
started afresh on the map (as `visnav serve --map`, in this process) in a world with one more change kind
applied than the one before: session 1 none, 2 lighting, 3 + a retextured wall, 4 + a moved box (the
world files are built from the shipped world's `[[changes]]`; a kind it lacks is written, see
`bench.map_sessions`). Each session: `--nav-trials` gotos to random targets from random unknown poses,
judged on the simulator's truth (the runner's navigation trials). Keys:

    sessions                                   sessions per seed (4)
    nav_success_rate_session1 .. _session4     truth successes / trials asked (target >= 0.95 each)
    relocalise_s_median                        goto call -> the relocalisation's homing done (the planner's
                                               `nav-path` progress), median over every trial that relocalised
    goto_s_median                              the whole goto (relocalisation, path, homings)
    map_load_s                                 `load_map` time, median over sessions (target <= 2)
    edges_remeasured                           stale edges the service re-measured (driven forth and back,
                                               the map written back, `service.map_refresh`), summed over
                                               sessions; each session loads the map the one before wrote
    edges_stale_detected                       stored edges a goto found no longer holding (a failed homing
                                               onto a path target, or a goal reached over 3 sigma off its
                                               stored pose; `service.map_refresh.stale_edges`), distinct per
                                               session, summed
    keyframes_retaken                          stored keyframes the service took again (a relocalisation onto
                                               one, then a jump over 3 sigma at the first target's homing;
                                               `service.map_refresh.stale_keyframe`), summed over sessions

`--sessions-only` runs the session part alone and `--edges-only` the edge comparison alone;
`bench/results/sessions.json` then keeps the other part's figures (and the headline, when it has no new
one) from its last run, the two commands joined with ` ; `. `--map PATH`: sessions on an existing stored
map instead of a new mission.

    python -m bench.sessions --json OUT [--world W] [--seeds 1] [--nav-trials 10] [--quick]
                             [--truth-only | --sessions-only | --edges-only] [--map PATH] [--timeout-s 3600]
                             [--work-dir DIR]

`--quick`: one seed, 3 navigation trials (per mission and per session). A corridor mission takes about
20 min (and its search finds 5 of 11 targets today), so `--truth-only` gives the corridor's synthetic figure alone.

Measured (`--quick`, one mission at a time on the shared 2-core machine): room (4 targets) sparse 5 edges,
49.4 m against all pairs 6 edges, 57.7 m (0.857), navigation 3/3 each, about 5 min per mission;
cluttered (7 targets) sparse 12 edges driven (2 failed, one replacement), 131.7 m against all pairs
21 edges, 304.7 m (0.432), navigation 3/3 each, about 24 min per mission. On the true poses: corridor
0.189, cluttered 0.34 (`docs/decisions/0029-two-connected-edge-rule.md`).

Sessions on small (one mission, 3 targets, then four sessions): `--sessions-only --quick` navigation 3/3
in every session, relocalisation 5.1 s median (goto 8.4 s), map load 0.08 s; `--sessions-only` (10
trials each) 10/10 in every session, relocalisation 8.0 s median (goto 12.9 s), map load 0.11 s. No
stale edge was detected in either: with small's changes (gain 0.85 and offset 8, one wall of five
retextured, the box moved 0.22 m and turned 15 deg) every `--quick` goto ended within 0.6 sigma of its
stored goal. `--sessions-only --quick` with the service re-measuring stale edges: 3/3 in every session,
relocalisation 3.45 s median (goto 5.4 s), no stale edge, `edges_remeasured` 0. On a copy of a small
(seed 0) mission's map with target 3 stored 0.4 m behind its true pose (`--map`): in the lighting-changed
session the goto to 3 ended 5.1 sigma off it, the service re-measured edge 2-3 (target 3 back within 5 mm
of the truth, keyframe r13 added, the map written back), `edges_remeasured` 1, 3/3 in every session.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from bench import map_sessions as ms
from bench.missions import RunResult, RunSpec, run_one
from bench.results import Headline, command_line, headline, write_result
from service.mission.edge_selection import EdgePolicy, drives_travel_m, plan_edges
from service.mission.report import pose_to_frame
from service.mission.stages.graph_building import target_distances
from service.sim.world import SHIPPED_WORLDS, load_world, shipped_world_path

TRAVEL_RATIO_TARGET = 0.4
"""the target: sparse graph travel <= 0.4 x all pairs."""
NAV_RATE_SLACK = 0.02
"""... with a navigation success rate at most this far below all pairs'."""
POLICIES = {"sparse": EdgePolicy.SPARSE, "all_pairs": EdgePolicy.ALL}


def truth_edge_figures(world_name: str) -> dict:
    """The all-pairs and sparse plans on the world's true target poses (reference frame at the start pose)."""
    from bench.roommap import truth_room_map

    world = load_world(shipped_world_path(world_name))
    xyt = {int(t.target_id): pose_to_frame(world.start_pose, (t.x, t.y, t.theta)) for t in world.targets}
    out: dict = {f"{world_name}_truth_targets": len(xyt)}
    ratios = {}
    for kind, room in (("geodesic", truth_room_map(world, world.start_pose)), ("straight", None)):
        d = target_distances(xyt, room)
        plans = {name: plan_edges(d, policy) for name, policy in POLICIES.items()}
        travel = {name: drives_travel_m(p.drives, d) for name, p in plans.items()}
        ratios[kind] = travel["sparse"] / travel["all_pairs"]
        if kind == "geodesic":
            for name, p in plans.items():
                out[f"{world_name}_truth_{name}_edges"] = len(p.drives)
                out[f"{world_name}_truth_{name}_travel_m"] = round(travel[name], 1)
    out[f"{world_name}_truth_sparse_over_all_travel"] = round(ratios["geodesic"], 3)
    out[f"{world_name}_truth_sparse_over_all_travel_straight"] = round(ratios["straight"], 3)
    return out


def _mean(v) -> float | None:
    v = [float(x) for x in v if x is not None]
    return round(statistics.mean(v), 3) if v else None


def summarize_edges(results: dict[str, list[RunResult]]) -> dict:
    """The comparison keys from the runs of each policy (`POLICIES` names -> runs)."""
    out: dict = {}
    for name, runs in results.items():
        trials = sum(r.nav_trials_requested for r in runs)
        out[f"{name}_graph_travel_m"] = _mean(r.graph_travel_m for r in runs)
        out[f"{name}_nav_success_rate"] = round(sum(r.nav_successes for r in runs) / trials, 3) if trials else None
        out[f"{name}_edges_driven"] = _mean(r.edges_total for r in runs)
        out[f"{name}_targets_found"] = _mean(r.targets_found for r in runs)
    s, a = out.get("sparse_graph_travel_m"), out.get("all_pairs_graph_travel_m")
    out["sparse_over_all_graph_travel"] = round(s / a, 3) if s is not None and a else None
    return out


def edge_comparison(world: str, seeds: list[int], nav_trials: int, timeout_s: float, work: Path,
                    camera: str = "ideal") -> tuple[dict, list[RunResult]]:
    """One mission per (seed, policy), one at a time; the comparison keys and every run."""
    results: dict[str, list[RunResult]] = {name: [] for name in POLICIES}
    for seed in seeds:
        for name, policy in POLICIES.items():
            spec = RunSpec(world, seed, camera, nav_trials, extra_args=("--edges", policy.value), tag=name)
            r = run_one(spec, work, timeout_s)
            print(f"{spec.label}: targets {r.targets_found}/{r.targets_total}, {r.edge_policy or '?'} edges "
                  f"{r.edges_ok}/{r.edges_total}, graph travel {r.graph_travel_m} m, nav "
                  f"{r.nav_successes}/{r.nav_trials_requested}, {r.wall_s:.0f} s"
                  + ("" if r.ok else f" ({r.phase}: {r.reason})"), flush=True)
            results[name].append(r)
    return summarize_edges(results), [r for runs in results.values() for r in runs]


SESSION_KEYS_PREFIXES = ("sessions", "nav_success_rate_session", "relocalise_s", "goto_s", "edges_remeasured",
                         "edges_stale", "keyframes_retaken", "map_load_s", "session_world")


def _is_session_key(k: str) -> bool:
    return k.startswith(SESSION_KEYS_PREFIXES)


def session_part(world: str, seeds: list[int], nav_trials: int, timeout_s: float, work: Path,
                 map_path: Path | None = None) -> tuple[dict, list[dict]]:
    """Per seed: a mission (`--nav-trials 0`; or the given `map_path`), then sessions 1..4 on its stored
    map (`bench.map_sessions`), one at a time; the session keys and every session's record."""
    worlds = ms.write_session_worlds(world, work / "worlds")
    results: list[ms.SessionResult] = []
    records: list[dict] = []
    for seed in seeds:
        mp = map_path
        if mp is None:
            r = run_one(RunSpec(world, seed, "ideal", 0, tag="session1"), work, timeout_s)
            print(f"{world} seed {seed} mission: targets {r.targets_found}/{r.targets_total}, edges "
                  f"{r.edges_ok}/{r.edges_total}, {r.wall_s:.0f} s" + ("" if r.ok else f" ({r.phase}: {r.reason})"),
                  flush=True)
            records.append({"mission": asdict(r)})
            mp = Path(r.run_dir) / "run" / "map"
        for k, wf in enumerate(worlds, start=1):
            if not mp.is_dir():
                res = ms.SessionResult(k, ms.session_kinds(k), str(wf), math.nan, error=f"no map at {mp}")
            else:
                res = ms.run_session(k, mp, wf, nav_trials, seed, work / f"s{seed}-session{k}")
            print(f"session {k} ({'+'.join(res.kinds) or 'no change'}): nav {res.successes}/{nav_trials}, map load "
                  f"{res.map_load_s} s" + (f" ({res.error})" if res.error else ""), flush=True)
            results.append(res)
            records.append({"seed": seed, **asdict(res)})
    return ms.summarize_sessions(results, nav_trials), records


def _previous_envelope() -> dict:
    from bench.results import RESULTS_DIR, ResultError, read_result

    path = RESULTS_DIR / "sessions.json"
    try:
        return read_result(path) if path.exists() else {}
    except ResultError as e:
        print(f"sessions: {e}: the edge-comparison keys are not kept", file=sys.stderr)
        return {}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="OUT", help="every run and the keys")
    ap.add_argument("--world", choices=SHIPPED_WORLDS,
                    help="mission world (default: corridor for the edge comparison, small for the sessions)")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 (default 1)")
    ap.add_argument("--nav-trials", type=int, default=10,
                    help="navigation trials per mission and per session (default 10)")
    ap.add_argument("--quick", action="store_true", help="one seed, 3 navigation trials")
    ap.add_argument("--truth-only", action="store_true", help="the synthetic figure on true poses, no mission")
    ap.add_argument("--sessions-only", action="store_true",
                    help="only the session part; the envelope keeps the edge-comparison keys it has")
    ap.add_argument("--edges-only", action="store_true",
                    help="only the edge comparison; the envelope keeps the session keys it has")
    ap.add_argument("--map", metavar="PATH", help="sessions on this stored map instead of a new mission (one seed)")
    ap.add_argument("--timeout-s", type=float, default=3600.0, help="per-mission time limit (default 3600)")
    ap.add_argument("--work-dir", help="keep every run's output here (default: a temporary directory)")
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.nav_trials < 0:
        print("sessions: --seeds must be >= 1 and --nav-trials >= 0", file=sys.stderr)
        return 2
    if sum((args.truth_only, args.sessions_only, args.edges_only)) > 1:
        print("sessions: --truth-only, --sessions-only and --edges-only exclude each other", file=sys.stderr)
        return 2
    if args.map and not Path(args.map).is_dir():
        print(f"sessions: --map {args.map}: no such map directory", file=sys.stderr)
        return 2
    seeds = [0] if args.quick or args.map else list(range(args.seeds))
    nav_trials = 3 if args.quick else args.nav_trials
    edge_world = args.world or "corridor"
    session_world = args.world or "small"
    t0 = time.perf_counter()
    keys: dict = {}
    runs: list[RunResult] = []
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="visnav-sessions-"))
    if not args.sessions_only:
        keys["world"] = edge_world
        keys.update(truth_edge_figures("corridor"))
        if edge_world != "corridor":
            keys.update(truth_edge_figures(edge_world))
        if not args.truth_only:
            print(f"{2 * len(seeds)} missions on {edge_world}, one at a time, outputs in {work}", flush=True)
            cmp, runs = edge_comparison(edge_world, seeds, nav_trials, args.timeout_s, work / "edges")
            keys.update(cmp)
    records: list[dict] = []
    if not (args.truth_only or args.edges_only):
        print(f"sessions on {session_world}: {len(seeds)} mission(s), then {ms.SESSIONS} sessions of {nav_trials} "
              f"trials each, outputs in {work / 'sessions'}", flush=True)
        skeys, records = session_part(session_world, seeds, nav_trials, args.timeout_s, work / "sessions",
                                      Path(args.map) if args.map else None)
        keys["session_world"] = session_world
        keys.update(skeys)
    for k, v in keys.items():
        print(f"{k}: {v}{_target_note(k)}")
    out = {"bench": "sessions", "wall_s": round(time.perf_counter() - t0, 1), "seeds": seeds,
           "nav_trials": nav_trials, **keys, "results": [asdict(r) for r in runs], "sessions_runs": records}
    Path(args.json).write_text(json.dumps(out, indent=2, default=str))
    figures = {k: v for k, v in keys.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    command = command_line("sessions", argv)
    prev = _previous_envelope() if args.sessions_only or args.edges_only else {}
    if prev and args.sessions_only:  # the edge-comparison keys of the last run stay, with their command
        figures = {**{k: v for k, v in prev["figures"].items() if not _is_session_key(k)}, **figures}
        command = f"{prev['command'].split(' ; ')[0]} ; {command}"
    elif prev:  # --edges-only: the session keys stay, with the command that measured them
        figures = {**{k: v for k, v in prev["figures"].items() if _is_session_key(k)}, **figures}
        command = f"{command} ; {prev['command'].split(' ; ')[-1]}"
    if keys.get("sparse_graph_travel_m") is not None and keys.get("all_pairs_graph_travel_m"):
        hl = headline(figure=f"graph-building travel, sparse graph ({edge_world})", unit="m",
                      ours=keys["sparse_graph_travel_m"], peer_name="all pairs", peer=keys["all_pairs_graph_travel_m"],
                      target=f"<= {TRAVEL_RATIO_TARGET}, nav success >= all pairs - {NAV_RATE_SLACK}")
    elif prev:
        hl = Headline(**prev["headline"])
    elif "corridor_truth_sparse_travel_m" in keys:
        hl = headline(figure="graph-building travel on the corridor's true target poses, sparse graph", unit="m",
                      ours=keys["corridor_truth_sparse_travel_m"], peer_name="all pairs",
                      peer=keys["corridor_truth_all_pairs_travel_m"], target=f"<= {TRAVEL_RATIO_TARGET}")
    else:
        last = keys.get(f"nav_success_rate_session{ms.SESSIONS}")
        hl = headline(figure=f"navigation success after {ms.SESSIONS - 1} change kinds ({session_world})", unit="",
                      ours=last if last is not None else math.nan, peer_name="session 1",
                      peer=keys.get("nav_success_rate_session1") or math.nan, target=f">= {ms.NAV_RATE_TARGET}")
    write_result("sessions", command, figures, hl)
    return 0


def _target_note(key: str) -> str:
    if key.startswith("nav_success_rate_session"):
        return f"  (target >= {ms.NAV_RATE_TARGET})"
    if key == "map_load_s":
        return f"  (target <= {ms.MAP_LOAD_TARGET_S})"
    if key == "edges_remeasured":
        return "  (by the service, the map written back)"
    if key == "sparse_over_all_graph_travel":
        return f"  (target <= {TRAVEL_RATIO_TARGET})"
    return ""


if __name__ == "__main__":
    sys.exit(main())
