"""A still of what the Foxglove 3D panel shows for a run log: the last `foxglove.Grid` (coverage over
the free cells, occupancy dark), the walls and target-graph `foxglove.SceneUpdate`s and the robot's
estimated path, drawn with matplotlib from the Foxglove JSON itself (a check of what was published)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from service.live.scene import grid_arrays
from service.log_segments import read_run_contents


def _quat_yaw(q: dict) -> float:
    return 2.0 * math.atan2(q["z"], q["w"])


def render_log(log_path: str | Path, out_png: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    contents = read_run_contents(log_path)
    last: dict[str, dict] = {}
    path_xy = {}
    for r in contents.records:
        suffix = r.topic.split("/", 2)[-1]
        if suffix in ("map/room_grid", "map/room_walls", "map/target_graph"):
            last[suffix] = json.loads(r.payload)
        elif suffix == "estimate/pose":
            d = json.loads(r.payload)
            if d["key"].startswith("x"):
                p = d["pose"]["position"]  # the Foxglove PoseInFrame fields
                path_xy[int(d["key"][1:])] = (p["x"], p["y"])
    fig, ax = plt.subplots(figsize=(8, 7))
    if "map/room_grid" in last:
        g = grid_arrays(last["map/room_grid"])
        x0, y0, x1, y1 = g.bounds
        im = ax.imshow(g.coverage.T, origin="lower", extent=(x0, x1, y0, y1), cmap="turbo", vmin=0, vmax=1)
        ax.imshow(np.where(g.occupied.T, 1.0, np.nan), origin="lower", extent=(x0, x1, y0, y1), cmap="gray_r",
                  vmin=0, vmax=1.5, alpha=0.8)
        fig.colorbar(im, ax=ax, label="grid field 'coverage' (fraction of headings covered Yes)")
    for e in last.get("map/room_walls", {}).get("entities", []):
        for ln in e["lines"]:
            p = np.array([[q["x"], q["y"]] for q in ln["points"]]).reshape(-1, 2, 2)
            for i, s in enumerate(p):
                ax.plot(s[:, 0], s[:, 1], color="tab:blue", lw=2, label="walls (SceneUpdate)" if i == 0 else None)
    if path_xy:
        t = np.array([path_xy[k] for k in sorted(path_xy)])
        ax.plot(t[:, 0], t[:, 1], color="w", lw=0.8, alpha=0.8, label="robot estimates (PoseInFrame)")
    for e in last.get("map/target_graph", {}).get("entities", []):
        for ln in e["lines"]:
            p = np.array([[q["x"], q["y"]] for q in ln["points"]]).reshape(-1, 2, 2)
            for i, s in enumerate(p):
                ax.plot(s[:, 0], s[:, 1], color="gold", lw=2, label="graph edges" if i == 0 else None)
        for a in e["arrows"]:
            pos, yaw = a["pose"]["position"], _quat_yaw(a["pose"]["orientation"])
            ax.arrow(pos["x"], pos["y"], 0.3 * math.cos(yaw), 0.3 * math.sin(yaw), head_width=0.08,
                     color="magenta")
        for tx in e["texts"]:
            ax.annotate(tx["text"], (tx["pose"]["position"]["x"], tx["pose"]["position"]["y"]), color="magenta",
                        fontsize=10, weight="bold")
    ax.plot([0], [0], "k*", ms=12, label="reference")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{Path(log_path).parent.name}: Grid, walls, targets and edges as published")
    ax.set_xlabel("x [m] (frame ref)"), ax.set_ylabel("y [m]")
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out


if __name__ == "__main__":
    import sys

    if len(sys.argv) != 3:
        raise SystemExit("usage: python -m service.live.render LOG OUT.png")
    print(render_log(sys.argv[1], sys.argv[2]))
