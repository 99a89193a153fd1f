"""Audit of simulator missions against their truth: every logged measurement's chi-square, every arrival's view.

A run's MCAP holds the true pose of every robot node (`truth/pose`, by pose index), the measurements the planner
sent (`meas/mission`) and the driver's odometry. Each measurement is evaluated at the truth: chi-square per
degree of freedom, by kind (an honest measurement has a median near 0.45 and a small share over 9, three
sigmas). Each arrival at a target (a coincidence) is paired with its log line ("homed onto tN: J sigma from the
estimate, P% of its view in place", or "no estimate to compare" at a first find) and called true (chi-square at
most 25) or false (over 0.1 m off): the shares of the view in place that tell the two apart
(`MissionConfig.min_arrival_overlap`, `docs/decisions/0052-every-arrival-shows-its-view.md`).

    python -m bench.truth_audit RUN_DIR [RUN_DIR ...] [--world W] [--json OUT]

A RUN_DIR is a `visnav run --run-dir` (run.mcap and visnav.log; its world given by `--world`), or a
`bench.missions --work-dir` whose runs are `WORLD-sSEED-CAMERA/run`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from factors.measurements import REFERENCE, NodeKey, NodeKind, OdometryStep, PoseCoincidence, Range, RelativePose, robot
from service.mcap_log import read_log
from service.messages.measurement_wire import measurement_from_dict
from service.sim.world import load_world, shipped_world_path
from visnav import se2

TRUE_CHI2 = 25.0
"""an arrival within 5 sigmas (3 dof) of the truth is true..."""
FALSE_M = 0.1
"""... one more than this from the target is false (elsewhere: a look-alike); the rest are true but overconfident."""
ARRIVAL_LINE = re.compile(r"homed onto t(\d+): (?:([\d.]+) sigma from the estimate|no estimate to compare), "
                          r"(\d+)% of its view in place")
MATCH_S = 1.0
"""a log line and its coincidence message are this close in time (the line is logged as the message is sent)."""


def run_dirs(paths: list[str]) -> list[Path]:
    out = []
    for p in map(Path, paths):
        if (p / "run.mcap").exists():
            out.append(p)
        out.extend(sorted(q.parent for q in p.glob("*/run/run.mcap")))
    return out


def _read(mcap: Path):
    """(true pose per pose index, [(log time s, measurement)]): the planner's measurements as the wire decodes
    them, the driver's odometry as `OdometryStep`s (a kidnapping's step left out)."""
    truth, meas = {}, []
    for rec in read_log(mcap).records:  # a truncated log (a run killed or still going) gives its complete chunks
        topic, t_s = rec.topic, rec.log_time_ns / 1e9
        if topic.endswith("truth/pose"):
            d = json.loads(rec.payload)
            truth[d["pose_index"]] = (d["x_m"], d["y_m"], d["theta_rad"])
        elif topic.endswith("meas/mission"):
            meas.append((t_s, measurement_from_dict(json.loads(rec.payload)["measurement"])))
        elif topic.endswith("/odometry"):
            d = json.loads(rec.payload)
            if not d.get("kidnapped"):
                k = int(d["from_index"])
                meas.append((t_s, OdometryStep(robot(k), robot(k + 1), d["beta_rad"], d["dist_m"],
                                               d["sigma_beta_rad"], d["sigma_dist_m"])))
    return truth, meas


def _error(mm, a, b) -> tuple[str, np.ndarray, np.ndarray] | None:
    """(kind, error, covariance) of one measurement at the true poses `a` (its from_key) and `b` (its to_key),
    or None for a kind not audited."""
    r = se2.between(a, b)
    to = mm.to_key.kind.value
    if isinstance(mm, PoseCoincidence):
        e = r - np.array([mm.dx_m, mm.dy_m, mm.dtheta_rad])
        e[2] = se2.wrap_angle(e[2])
        return f"coincidence->{to}", e, mm.covariance_matrix
    if isinstance(mm, OdometryStep):
        e = np.array([se2.wrap_angle(r[2] - mm.beta_rad), math.hypot(r[0], r[1]) - mm.dist_m])
        return "odometry", e, np.diag([mm.sigma_beta_rad ** 2, mm.sigma_dist_m ** 2])
    if isinstance(mm, RelativePose):
        if mm.bearing_valid and math.hypot(r[0], r[1]) > 1e-6:
            e = np.array([se2.wrap_angle(math.atan2(r[1], r[0]) - mm.bearing_rad),
                          se2.wrap_angle(r[2] - mm.dtheta_rad)])
            return f"relpose->{to}", e, mm.covariance
        return f"relpose-rotation->{to}", np.array([se2.wrap_angle(r[2] - mm.dtheta_rad)]), \
            np.array([[mm.sigma_dtheta_rad ** 2]])
    if isinstance(mm, Range):
        return f"range->{to}", np.array([math.hypot(r[0], r[1]) - mm.dist_m]), np.array([[mm.sigma_m ** 2]])
    return None


def world_of(run: Path, world: str | None) -> str:
    """The shipped world a run was made in: `world`, else the name its `bench.missions` directory gives."""
    if world:
        return world
    name = run.parent.name
    if re.fullmatch(r"[a-z_]+-s\d+-[a-z]+", name):
        return name.split("-")[0]
    raise ValueError(f"{run}: no --world given and {name!r} is not a bench.missions run (WORLD-sSEED-CAMERA)")


def audit_run(run: Path, world_name: str) -> dict:
    """{"kinds": {kind: [chi2 per dof]}, "arrivals": [{target, jump_sigmas, overlap, chi2, err_m}]} of one run."""
    world = load_world(shipped_world_path(world_name))
    truth, meas = _read(run / "run.mcap")
    targets = {t.target_id: (t.x, t.y, t.theta) for t in world.targets}
    # the reference node is the robot pose its first coincidence ties it to
    ref = next((mm.from_key.index for _, mm in meas if mm.to_key == REFERENCE), 0)

    def pose(key: NodeKey):
        if key.kind is NodeKind.TARGET:
            return targets.get(key.index)
        return truth.get(key.index if key.kind is NodeKind.ROBOT else ref)

    kinds: dict[str, list[float]] = defaultdict(list)
    coincidences = []
    for t_s, mm in meas:
        if not hasattr(mm, "from_key"):  # a prior
            continue
        a, b = pose(mm.from_key), pose(mm.to_key)
        ev = None if a is None or b is None else _error(mm, a, b)
        if ev is None:
            continue
        kind, e, cov = ev
        chi2 = float(e @ np.linalg.solve(cov, e))
        kinds[kind].append(chi2 / e.size)
        if kind == "coincidence->t":
            coincidences.append((t_s, str(mm.to_key), chi2, float(math.hypot(e[0], e[1]))))
    arrivals = []
    for line in (run / "visnav.log").read_text(errors="replace").splitlines():
        m = ARRIVAL_LINE.search(line)
        if not m:
            continue
        # the log's local time, as logging writes it
        t_s = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
        near = [c for c in coincidences if c[1] == f"t{m.group(1)}" and abs(c[0] - t_s) <= MATCH_S]
        if near:
            c = min(near, key=lambda c: abs(c[0] - t_s))
            jump = float(m.group(2)) if m.group(2) else math.nan
            arrivals.append({"run": str(run), "target": int(m.group(1)), "jump_sigmas": jump,
                             "overlap": int(m.group(3)) / 100.0, "chi2": c[2], "err_m": c[3]})
    return {"kinds": kinds, "arrivals": arrivals}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="RUN_DIR")
    ap.add_argument("--world", help="the shipped world of every RUN_DIR (default: from bench.missions' names)")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    runs = run_dirs(args.runs)
    if not runs:
        print(f"no run.mcap under {' '.join(args.runs)}", file=sys.stderr)
        return 2
    kinds: dict[str, list[float]] = defaultdict(list)
    arrivals = []
    for run in runs:
        try:
            r = audit_run(run, world_of(run, args.world))
        except (OSError, ValueError, KeyError) as e:  # a run still being written, a truncated log
            print(f"{run}: skipped ({type(e).__name__}: {e})", file=sys.stderr)
            continue
        for k, v in r["kinds"].items():
            kinds[k].extend(v)
        arrivals.extend(r["arrivals"])
    figures: dict = {"runs": len(runs)}
    print(f"{len(runs)} runs")
    for k, v in sorted(kinds.items()):
        a = np.asarray(v)
        print(f"{k:26s} n {a.size:6d}  chi2/dof median {np.median(a):8.2f}  p90 {np.percentile(a, 90):8.2f}  "
              f"over 9: {np.mean(a > 9.0):.3f}")
        figures[f"{k}_chi2_median"] = float(np.median(a))
        figures[f"{k}_over_9_rate"] = float(np.mean(a > 9.0))
    true = [a for a in arrivals if a["chi2"] <= TRUE_CHI2]
    false = [a for a in arrivals if a["err_m"] > FALSE_M]
    figures.update(arrivals=len(arrivals), true_arrivals=len(true), false_arrivals=len(false),
                   overconfident_arrivals=len(arrivals) - len(true) - len(false))
    print(f"arrivals at a target {len(arrivals)}: true {len(true)}, false {len(false)}, the rest within "
          f"{FALSE_M} m but over {TRUE_CHI2:.0f} in chi-square {figures['overconfident_arrivals']}")
    if true:
        ov = np.array([a["overlap"] for a in true])
        figures.update(true_overlap_min=float(ov.min()), true_overlap_p1=float(np.percentile(ov, 1)),
                       true_jump_sigmas_max=float(np.nanmax([a["jump_sigmas"] for a in true] + [0.0])))
        print(f"true arrivals {len(true)}: view in place min {ov.min():.2f}, p1 {np.percentile(ov, 1):.2f}; "
              f"jump max {figures['true_jump_sigmas_max']:.1f} sigma")
    if false:
        figures["false_overlap_max"] = max(a["overlap"] for a in false)
    for a in sorted(false, key=lambda a: -a["chi2"]):
        print(f"false arrival: {a['run']} t{a['target']}: {a['err_m']:.2f} m off, view in place {a['overlap']:.2f}, "
              f"jump {a['jump_sigmas']:.1f} sigma")
    if args.json:
        Path(args.json).write_text(json.dumps({"figures": figures, "arrivals": arrivals}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
