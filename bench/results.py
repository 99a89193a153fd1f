"""The result envelope every benchmark writes to `bench/results/NAME.json` (read by `bench.report`).

    {"bench": "relpose", "command": "python -m bench.relpose --quick", "date": "2026-01-31",
     "commit": "1a2b3c4", "figures": {"ours_ms": 1.9, ...},
     "headline": {"figure": "time per call", "unit": "ms", "ours": 1.9, "peer_name": "PoseLib",
                  "peer": 39.4, "ratio": 0.05, "target": "<= 0.1"}}

`figures` holds the handful of numbers a reader compares (the bench's full output stays in its own
`--json OUT`); `headline` is the one figure of the benchmarks table, ours next to a peer measured in the
same run, with `ratio = ours / peer`.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import shlex
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from visnav.errors import VisnavError

RESULTS_DIR = Path(__file__).resolve().parent / "results"
ENVELOPE_KEYS = ("bench", "command", "date", "commit", "figures", "headline")
HEADLINE_KEYS = ("figure", "unit", "ours", "peer_name", "peer", "ratio", "target")


class ResultError(VisnavError, ValueError):
    """A result file that is not a valid envelope."""


@dataclass(frozen=True)
class Headline:
    """One figure, ours next to a peer measured in the same run; `ratio` is ours / peer."""

    figure: str
    unit: str
    ours: float
    peer_name: str
    peer: float
    ratio: float
    target: str = ""


def headline(*, figure: str, unit: str, ours: float, peer_name: str, peer: float, target: str = "",
             ratio: float | None = None) -> Headline:
    """The headline; `ratio` defaults to ours / peer (NaN when the peer is 0 or not finite)."""
    if ratio is None:
        ratio = ours / peer if peer and math.isfinite(peer) else math.nan
    return Headline(figure=figure, unit=unit, ours=float(ours), peer_name=peer_name, peer=float(peer),
                    ratio=float(ratio), target=target)


PATH_PLACEHOLDERS = {"--json": "OUT", "--work-dir": "DIR"}
"""Options naming where a run writes: shown as placeholders, the figures do not depend on them."""


def command_line(name: str, argv: list[str] | None = None) -> str:
    """`python -m bench.NAME ARGS` as it was run, the values of `PATH_PLACEHOLDERS`' options replaced."""
    args = list(sys.argv[1:] if argv is None else argv)
    for i, a in enumerate(args):
        opt, eq, _ = a.partition("=")
        if opt in PATH_PLACEHOLDERS and eq:
            args[i] = f"{opt}={PATH_PLACEHOLDERS[opt]}"
        elif a in PATH_PLACEHOLDERS and i + 1 < len(args):
            args[i + 1] = PATH_PLACEHOLDERS[a]
    return shlex.join(["python", "-m", f"bench.{name}", *args])


def current_commit(repo: Path | None = None) -> str:
    """Short hash of HEAD, with `-dirty` when the working tree differs from it; `unknown` outside git."""
    cwd = repo or Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def _plain(v):
    """A JSON-ready figure: numpy scalars as Python numbers, a non-finite float as null."""
    if hasattr(v, "item") and not isinstance(v, list | dict | str):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_result(name: str, command: str, figures: dict, headline: Headline,
                 results_dir: Path | None = None) -> Path:
    """Write the envelope of one benchmark run to `results_dir/NAME.json` (default `bench/results/`)."""
    env = {
        "bench": name,
        "command": command,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d"),
        "commit": current_commit(),
        "figures": {k: _plain(v) for k, v in figures.items()},
        "headline": {k: _plain(v) for k, v in asdict(headline).items()},
    }
    out_dir = results_dir or RESULTS_DIR
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.json"
    path.write_text(json.dumps(env, indent=2) + "\n")
    print(f"result envelope: {path}")
    return path


def read_result(path: Path) -> dict:
    """One envelope, checked for its keys; ResultError names the file and what is wrong."""
    try:
        env = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ResultError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(env, dict):
        raise ResultError(f"{path}: expected a JSON object")
    missing = [k for k in ENVELOPE_KEYS if k not in env]
    if missing:
        raise ResultError(f"{path}: missing keys {', '.join(missing)}")
    if not isinstance(env["headline"], dict) or [k for k in HEADLINE_KEYS if k not in env["headline"]]:
        raise ResultError(f"{path}: headline needs keys {', '.join(HEADLINE_KEYS)}")
    if env["bench"] != path.stem:
        raise ResultError(f"{path}: bench is {env['bench']!r}, expected {path.stem!r} (the file name)")
    return env


def read_results(results_dir: Path | None = None) -> list[dict]:
    """Every envelope in the results folder, sorted by bench name."""
    d = results_dir or RESULTS_DIR
    return [read_result(p) for p in sorted(d.glob("*.json"))]
