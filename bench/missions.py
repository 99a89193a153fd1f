"""Mission matrix bench: every (world, seed, camera) mission as its own `visnav run` process.

Each run is `python -m service.cli run --world W --seed S --camera C [--calibrate-tilt] --nav-trials N
--json RUN/result.json --run-dir RUN/run`, up to `--jobs` at once. Isolation: `visnav run` listens on the
fixed hub endpoint tcp/127.0.0.1:7447 by default (its embedded Zenoh session has multicast scouting off
and no connect endpoints), so two parallel runs would collide on that port, or one would answer the
other's clients. Every run here gets `--listen tcp/127.0.0.1:0` (an ephemeral loopback port nobody
connects to) and its own `--robot` id (its own key space `visnav/<id>/...`).

A run is ok when it exits 0, finds every target, every graph edge is ok, every requested navigation
trial succeeds and the target position error median is at most `MAX_TARGET_ERR_M`. A run that is not ok
names its failing phase (the first in mission order: crash or timeout (with the last progress phase),
search, graph, navigation, estimate) and the reason (the mission's reason, the missing targets, the
failed edges and trials, or the tail of stderr for a crash).

Summary keys: the unprefixed `runs`, `runs_ok`, `mission_success_rate` (= runs_ok / runs),
`edges_ok_rate` (edges ok / edges driven over the runs that wrote result keys, a run killed after its
report included; a pair a sparse graph never planned is not an edge driven), `nav_success_rate`
(successes / requested trials; a run that crashed or never navigated counts its trials as failed),
`target_pos_err_m_median` and `target_nees_median` (medians of the finished runs' medians) are over the
ideal-camera runs; the same keys prefixed `realistic_` over the realistic-camera runs. `runs_all`,
`runs_ok_all`, `wall_s_median` and `cpu_ms_per_image_median` (the child's user + system CPU time from
`os.wait4`, which includes the front end's compute process, over every image the robot's camera took:
tilt calibration, mission and navigation trials) are over all runs.

    python -m bench.missions --json OUT [--jobs N] [--worlds W,..] [--seeds S,..]
                             [--cameras ideal,realistic] [--quick] [--nav-trials 5] [--timeout-s 1800]

Default matrix: every shipped world x seeds 0, 1 x both cameras. `--quick`: seed 0, ideal camera,
worlds `small` and `l_room`.

Measured (ideal camera, seed 0, `--nav-trials 1`, one mission at a time on a busy 2-core machine):
`l_room` 5/5 targets (target 5, facing brick from 0.9 m, only after 16 coverage stops), 10/10 edges,
1/1 navigation, 0.050 m, NEES 12.5, 1082 images, about 900 s; `corridor` 5/11 targets (the search ends at
`max_stops` = 80 with the SW and N1 rooms unmapped and 120 bumps on the corridor cabinet that close no map
cell), 9/10 edges, 1/1, 0.052 m, NEES 6.6, 4102 images, 1132 s; `cluttered` 6/7 targets when the 900 s
limit ended it (the east half behind the divider was reached only through frontier scans).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

from bench.results import command_line, headline, write_result
from service.sim.world import SHIPPED_WORLDS, load_world, shipped_world_path

REPO = Path(__file__).resolve().parents[1]

MAX_TARGET_ERR_M = 0.05
QUICK_WORLDS = ("small", "l_room")
CAMERAS = ("ideal", "realistic")
POLL_S = 0.5
STDERR_TAIL_LINES = 6
PROGRESS_RE = re.compile(r"^\[([a-z0-9-]+)\]")
# progress lines (`visnav run` prints them on stderr): "[phase] summary ... (key=value ...)"
NAV_TRIAL_RE = re.compile(r"^\[nav-trial\].*\btrial=(\d+) target=(\d+) success=(True|False)")
COVERAGE_RE = re.compile(r"^\[coverage\].*\bstop=(\d+)")
TARGETS_RE = re.compile(r"targets_found=(\d+) targets_total=(\d+)")
LOG_PROBLEM_RE = re.compile(r" (WARNING|ERROR|CRITICAL) ")


@dataclass(frozen=True)
class RunSpec:
    world: str
    seed: int
    camera: str
    nav_trials: int
    extra_args: tuple[str, ...] = ()
    """more `visnav run` arguments (e.g. `--edges sparse`), with a `tag` for the run's label."""
    tag: str = ""

    @property
    def label(self) -> str:
        return f"{self.world}-s{self.seed}-{self.camera}" + (f"-{self.tag}" if self.tag else "")


@dataclass
class RunResult:
    """One mission run: what it found, how long it took, and why it is not ok (phase, reason)."""

    world: str
    seed: int
    camera: str
    ok: bool
    exit_code: int | None
    targets_found: int | None = None
    targets_total: int | None = None
    edges_ok: int | None = None
    edges_total: int | None = None
    edge_policy: str = ""
    graph_travel_m: float | None = None
    nav_successes: int = 0
    nav_trials: int = 0
    nav_trials_requested: int = 0
    target_pos_err_m_median: float | None = None
    target_nees_median: float | None = None
    images_taken: int | None = None
    camera_images: int | None = None  # every image the run's camera took (navigation trials included)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    cpu_ms_per_image: float | None = None
    phase: str = ""
    reason: str = ""
    last_progress: str = ""  # the last progress line, and the one before it of another phase
    log_problems: list[str] = field(default_factory=list)
    run_dir: str = ""


def command(spec: RunSpec, out_dir: Path) -> list[str]:
    """The isolated `visnav run` command line of one run (see the module docstring)."""
    cmd = [sys.executable, "-m", "service.cli", "run", "--world", spec.world, "--seed", str(spec.seed),
           "--camera", spec.camera, "--nav-trials", str(spec.nav_trials), "--json", str(out_dir / "result.json"),
           "--run-dir", str(out_dir / "run"), "--listen", "tcp/127.0.0.1:0",
           "--robot", f"bench_{spec.label.replace('-', '_')}_{os.getpid()}"]
    if spec.camera == "realistic":
        cmd.append("--calibrate-tilt")
    return cmd + list(spec.extra_args)


def _wait(proc: subprocess.Popen, timeout_s: float) -> tuple[int | None, float, bool]:
    """(exit code, child CPU seconds, timed out): reaps with os.wait4 for the child's own rusage."""
    deadline = time.monotonic() + timeout_s
    timed_out = False
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            break
        if not timed_out and time.monotonic() > deadline:
            timed_out = True
            os.killpg(proc.pid, signal.SIGKILL)  # the run's own process group (start_new_session)
        time.sleep(POLL_S)
    code = os.waitstatus_to_exitcode(status)
    proc.returncode = code
    return (None if timed_out else code), ru.ru_utime + ru.ru_stime, timed_out


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _progress_lines(stdout: str, stderr: str) -> list[str]:
    """The child's progress lines, in order: on stderr (`visnav run`), or on stdout."""
    err = [ln for ln in stderr.splitlines() if PROGRESS_RE.match(ln)]
    return err or [ln for ln in stdout.splitlines() if PROGRESS_RE.match(ln)]


def _short_progress(phase: str, line: str) -> str:
    """"[phase] key=value ..." of a progress line (its summary of the whole mission left out)."""
    kv = re.search(r"\(([^()]*)\)\s*$", line.strip())
    return f"[{phase}] {kv.group(1)}" if kv else f"[{phase}]"


def _diagnose(res: RunResult, summary: dict | None, stdout: str, stderr: str, timed_out: bool,
              timeout_s: float, missing: list[int], nav_fail: list[str]) -> tuple[str, str]:
    """(failing phase, reason) of a run that is not ok: the first failure in mission order."""
    if timed_out:
        found = [m for ln in _progress_lines(stdout, stderr) if (m := TARGETS_RE.search(ln))]
        seen = f"; {found[-1].group(1)}/{found[-1].group(2)} targets found" if found else ""
        return res.phase or "start", f"timeout after {timeout_s:.0f} s (last progress: {res.last_progress}{seen})"
    if res.exit_code != 0 or res.targets_total is None:
        tail = [ln for ln in stderr.strip().splitlines() if ln.strip()][-STDERR_TAIL_LINES:]
        err = next((ln for ln in reversed(tail) if not ln.startswith(" ")), tail[-1] if tail else "no stderr")
        return res.phase or "start", f"exit code {res.exit_code}: {err.strip()}"
    parts, phase = [], ""
    if res.targets_found < res.targets_total:
        phase = phase or "search"
        why = (summary or {}).get("reason") or f"{res.targets_total - res.targets_found} targets not found"
        stops = [m.group(1) for ln in _progress_lines(stdout, stderr) if (m := COVERAGE_RE.match(ln))]
        parts.append(why + (f" (missing {missing})" if missing else "")
                     + (f" after {stops[-1]} coverage stops" if stops else ""))
    if res.edges_ok < res.edges_total:
        phase = phase or "graph"
        parts.append(f"{res.edges_total - res.edges_ok} of {res.edges_total} edges not ok")
    if res.nav_successes < res.nav_trials_requested:
        phase = phase or "navigation"
        parts.append(f"{res.nav_trials_requested - res.nav_successes} of {res.nav_trials_requested} navigation "
                     f"trials failed" + (f" (targets {', '.join(nav_fail)})" if nav_fail else ""))
    err = res.target_pos_err_m_median
    if err is None or err > MAX_TARGET_ERR_M:
        phase = phase or "estimate"
        parts.append(f"target error median {err} m > {MAX_TARGET_ERR_M}" if err is not None
                     else "no target estimate")
    return phase, "; ".join(parts)


def run_one(spec: RunSpec, work: Path, timeout_s: float) -> RunResult:
    """Run one mission in its own process group; parse its result JSON, summary and output."""
    out_dir = work / spec.label
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(out_dir / "stdout.txt", "w") as so, open(out_dir / "stderr.txt", "w") as se:
        proc = subprocess.Popen(command(spec, out_dir), cwd=REPO, stdout=so, stderr=se, start_new_session=True)
        code, cpu_s, timed_out = _wait(proc, timeout_s)
    wall_s = time.perf_counter() - t0
    stdout = (out_dir / "stdout.txt").read_text(errors="replace")
    stderr = (out_dir / "stderr.txt").read_text(errors="replace")
    # a run killed after its report keeps the report's copy of the result keys
    metrics = _read_json(out_dir / "result.json") or _read_json(out_dir / "run" / "result.json")
    summary = _read_json(out_dir / "run" / "summary.json")
    lines = _progress_lines(stdout, stderr)
    progress = [(m.group(1), _short_progress(m.group(1), ln)) for ln in lines if (m := PROGRESS_RE.match(ln))]
    last_phase, last_line = progress[-1] if progress else ("", "")
    before = next((ln for ph, ln in reversed(progress) if ph != last_phase), "")
    nav_lines = [m for ln in lines if (m := NAV_TRIAL_RE.match(ln))]
    res = RunResult(world=spec.world, seed=spec.seed, camera=spec.camera, ok=False, exit_code=code,
                    nav_trials_requested=spec.nav_trials, wall_s=round(wall_s, 1), cpu_s=round(cpu_s, 3),
                    phase=last_phase, last_progress=f"{last_line} after {before}" if before else last_line,
                    run_dir=str(out_dir),
                    log_problems=[ln.strip() for ln in stderr.splitlines() if LOG_PROBLEM_RE.search(ln)][-5:])
    missing: list[int] = []
    if metrics and "targets_total" in metrics:
        res.targets_found, res.targets_total = metrics["targets_found"], metrics["targets_total"]
        res.edges_ok, res.edges_total = metrics["edges_ok"], metrics["edges_total"]
        res.edge_policy, res.graph_travel_m = metrics.get("edge_policy", ""), metrics.get("graph_travel_m")
        res.nav_trials = int(metrics.get("nav_trials") or 0)
        res.nav_successes = round((metrics.get("nav_success_rate") or 0.0) * res.nav_trials)
        res.target_pos_err_m_median = metrics.get("target_pos_err_m_median")
        res.target_nees_median = metrics.get("target_nees_median")
        res.images_taken = metrics.get("images_taken")
        res.camera_images = metrics.get("camera_images") or res.images_taken
        if res.camera_images:
            res.cpu_ms_per_image = round(1000.0 * cpu_s / res.camera_images, 1)
        if summary is not None and summary.get("targets") is not None:
            found = {int(t) for t in summary["targets"]}
            missing = sorted(t.target_id for t in load_world(shipped_world_path(spec.world)).targets
                             if t.target_id not in found)
    nav_fail = [m.group(2) for m in nav_lines if m.group(3) == "False"]
    res.ok = bool(code == 0 and res.targets_total is not None and res.targets_found == res.targets_total
                  and res.edges_ok == res.edges_total and res.nav_successes == spec.nav_trials
                  and res.target_pos_err_m_median is not None and res.target_pos_err_m_median <= MAX_TARGET_ERR_M)
    if res.ok:
        res.phase = ""
    else:
        res.phase, res.reason = _diagnose(res, summary, stdout, stderr, timed_out, timeout_s, missing, nav_fail)
    return res


# ------------------------------------------------------------------ report
COLUMNS = ("world", "seed", "camera", "targets", "edges", "nav", "err_m", "nees", "images", "wall_s",
           "cpu_ms/img", "ok", "phase: reason")


def _frac(a, b) -> str:
    return "-" if a is None or b is None else f"{a}/{b}"


def row(r: RunResult) -> list[str]:
    fmt = (lambda v, f: "-" if v is None else format(v, f))
    return [r.world, str(r.seed), r.camera, _frac(r.targets_found, r.targets_total), _frac(r.edges_ok, r.edges_total),
            f"{r.nav_successes}/{r.nav_trials_requested}", fmt(r.target_pos_err_m_median, ".3f"),
            fmt(r.target_nees_median, ".2f"), fmt(r.images_taken, "d"), f"{r.wall_s:.0f}",
            fmt(r.cpu_ms_per_image, ".0f"), "ok" if r.ok else "FAIL", "" if r.ok else f"{r.phase}: {r.reason}"]


WIDTHS = (12, 4, 9, 7, 7, 5, 6, 6, 6, 6, 10, 4, 0)


def format_row(cells) -> str:
    return "  ".join(c.ljust(w) if w else c for c, w in zip(cells, WIDTHS))


def _median(v) -> float | None:
    v = [float(x) for x in v if x is not None]
    return round(statistics.median(v), 4) if v else None


def summarize(results: list[RunResult]) -> dict:
    """The summary keys of the module docstring."""
    out: dict = {}
    for prefix, cam in (("", "ideal"), ("realistic_", "realistic")):
        rs = [r for r in results if r.camera == cam]
        done = [r for r in rs if r.targets_total is not None]
        edges_total = sum(r.edges_total for r in done)
        trials = sum(r.nav_trials_requested for r in rs)
        n_ok = sum(r.ok for r in rs)
        out.update({
            f"{prefix}runs": len(rs), f"{prefix}runs_ok": n_ok,
            f"{prefix}mission_success_rate": round(n_ok / len(rs), 3) if rs else None,
            f"{prefix}edges_ok_rate": round(sum(r.edges_ok for r in done) / edges_total, 3) if edges_total else None,
            f"{prefix}nav_success_rate": round(sum(r.nav_successes for r in rs) / trials, 3) if trials else None,
            f"{prefix}target_pos_err_m_median": _median(r.target_pos_err_m_median for r in done),
            f"{prefix}target_nees_median": _median(r.target_nees_median for r in done),
        })
    out.update({"runs_all": len(results), "runs_ok_all": sum(r.ok for r in results),
                "wall_s_median": _median(r.wall_s for r in results if r.targets_total is not None),
                "cpu_ms_per_image_median": _median(r.cpu_ms_per_image for r in results)})
    return out


def summary_table(s: dict) -> str:
    keys = ("runs", "runs_ok", "mission_success_rate", "edges_ok_rate", "nav_success_rate",
            "target_pos_err_m_median", "target_nees_median")
    lines = [f"{'':24}{'ideal':>12}{'realistic':>12}"]
    for k in keys:
        a, b = s.get(k), s.get(f"realistic_{k}")
        lines.append(f"{k:24}{'-' if a is None else a!s:>12}{'-' if b is None else b!s:>12}")
    lines.append(f"all runs: {s['runs_ok_all']}/{s['runs_all']} ok, wall_s median {s['wall_s_median']}, "
                 f"cpu ms/image median {s['cpu_ms_per_image_median']}")
    return "\n".join(lines)


# ------------------------------------------------------------------ main
def _csv(text: str, kind=str) -> list:
    return [kind(x.strip()) for x in text.split(",") if x.strip()]


def matrix(args: argparse.Namespace) -> list[RunSpec]:
    worlds = _csv(args.worlds) if args.worlds else list(QUICK_WORLDS if args.quick else SHIPPED_WORLDS)
    seeds = _csv(args.seeds, int) if args.seeds else ([0] if args.quick else [0, 1])
    cameras = _csv(args.cameras) if args.cameras else (["ideal"] if args.quick else list(CAMERAS))
    bad = [w for w in worlds if w not in SHIPPED_WORLDS] + [c for c in cameras if c not in CAMERAS]
    if bad:
        raise SystemExit(f"missions: unknown world or camera {', '.join(bad)} (worlds: {', '.join(SHIPPED_WORLDS)}; "
                         f"cameras: {', '.join(CAMERAS)})")
    return [RunSpec(w, s, c, args.nav_trials) for w in worlds for s in seeds for c in cameras]


def expected_cost(spec: RunSpec) -> float:
    """A run's expected length, for the order of the runs only: floor area times targets."""
    import numpy as np

    from service.sim.world_geometry import signed_area

    w = load_world(shipped_world_path(spec.world))
    area_m2 = sum(abs(signed_area(np.asarray(r.points, float))) for r in w.rooms)
    return area_m2 * len(w.targets) * (1.3 if spec.camera == "realistic" else 1.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="OUT", help="per-run results and the summary keys")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (default 1)")
    ap.add_argument("--worlds", help=f"comma-separated shipped worlds (default all: {','.join(SHIPPED_WORLDS)})")
    ap.add_argument("--seeds", help="comma-separated seeds (default 0,1)")
    ap.add_argument("--cameras", help="comma-separated camera profiles (default ideal,realistic)")
    ap.add_argument("--quick", action="store_true", help=f"seed 0, ideal camera, worlds {','.join(QUICK_WORLDS)}")
    ap.add_argument("--nav-trials", type=int, default=5, help="navigation trials per run (default 5)")
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per-run time limit (default 1800)")
    ap.add_argument("--work-dir", help="keep every run's output here (default: a temporary directory)")
    args = ap.parse_args(argv)
    try:
        specs = matrix(args)
    except ValueError as e:
        raise SystemExit(f"missions: bad --seeds: {e}") from None
    if args.jobs < 1 or args.nav_trials < 0:
        raise SystemExit("missions: --jobs must be >= 1 and --nav-trials >= 0")
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="visnav-missions-"))
    print(f"{len(specs)} runs, {args.jobs} at once, outputs in {work}", flush=True)
    print(format_row(COLUMNS), flush=True)
    lock = threading.Lock()
    t0 = time.perf_counter()

    def job(spec: RunSpec) -> RunResult:
        r = run_one(spec, work, args.timeout_s)
        with lock:
            print(format_row(row(r)), flush=True)
        return r

    # the longest runs first (largest floor area, most targets), so no long run starts last and runs alone
    order = sorted(range(len(specs)), key=lambda k: -expected_cost(specs[k]))
    try:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            done = dict(zip(order, pool.map(job, [specs[k] for k in order])))
    except OSError as e:  # the work directory unwritable or its disk full: the runs so far are in it
        raise SystemExit(f"missions: cannot write {e.filename or work}: {e.strerror or e}") from None
    results = [done[k] for k in range(len(specs))]
    s = summarize(results)
    print(summary_table(s))
    out = {"bench": "missions", "wall_s": round(time.perf_counter() - t0, 1), "jobs": args.jobs,
           "nav_trials": args.nav_trials, "work_dir": str(work), **s, "results": [asdict(r) for r in results]}
    Path(args.json).write_text(json.dumps(out, indent=2))
    figures = {k: v for k, v in s.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if figures.get("runs"):
        write_result("missions", command_line("missions", argv), figures, headline(
            figure="missions ok (every target, every edge, every navigation, target error <= 0.05 m)", unit="",
            ours=figures.get("mission_success_rate", 0.0), peer_name="target", peer=0.95,
            target="ideal >= 0.95, realistic >= 0.9"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
