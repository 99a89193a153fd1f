"""Pictures of a world for people: rendered views and a top-down map.

`save_world_views(world, out_dir)` writes, per world: the view from every
target pose, from the start pose, into two room corners (seams), one view with
the realistic camera (tilt + distortion), one after the world's changes, and a
top-down map (walls, doorways, obstacles, free space, targets, start). Uses
only the simulator and OpenCV.

    python -m service.sim.views [--out logs/views] [WORLD ...]
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from service.sim.robot import SimRobot
from service.sim.world import SHIPPED_WORLDS, World, load_world, shipped_world_path

log = logging.getLogger(__name__)

MAP_PX_PER_M = 80
MAP_MARGIN_PX = 30
# wall colour by texture kind: failure-mode walls (plain, stripes, tiles, brick) stand out
_KIND_COLOURS = {"posters": (160, 0, 160), "noise": (0, 110, 0), "brick": (30, 60, 150), "plain": (170, 170, 170),
                 "stripes": (0, 150, 255), "tiles": (160, 160, 0), "wood": (40, 80, 140), "checker": (0, 0, 0),
                 "file": (200, 0, 0)}


def draw_map(world: World, show_changes: bool = True) -> np.ndarray:
    """BGR top-down map: free space (light green), walls coloured and labelled by texture, obstacles (grey;
    after the changes: orange outline), targets (blue arrows with ids), start (red arrow). 1 m grid lines."""
    x0, y0, x1, y1 = world.bounds
    s = MAP_PX_PER_M
    w = int((x1 - x0) * s) + 2 * MAP_MARGIN_PX
    h = int((y1 - y0) * s) + 2 * MAP_MARGIN_PX
    img = np.full((h, w, 3), 255, np.uint8)

    def px(p):
        return (int(round(MAP_MARGIN_PX + (p[0] - x0) * s)), int(round(h - MAP_MARGIN_PX - (p[1] - y0) * s)))

    grid = world.free_space_mask(1.0 / s * 2)
    ys, xs = np.nonzero(grid.mask)
    cx, cy = grid.cell_centers()
    for iy, ix in zip(ys, xs):
        cv2.circle(img, px((cx[ix], cy[iy])), 1, (200, 240, 200), -1)
    for gx in range(int(math.floor(x0)), int(math.ceil(x1)) + 1):
        cv2.line(img, px((gx, y0)), px((gx, y1)), (230, 230, 230), 1)
    for gy in range(int(math.floor(y0)), int(math.ceil(y1)) + 1):
        cv2.line(img, px((x0, gy)), px((x1, gy)), (230, 230, 230), 1)
    for f in world.faces():
        if not f.owner.startswith("room:"):
            continue
        spec = world.textures[f.texture]
        colour = _KIND_COLOURS.get(spec.procedural or "file", (0, 0, 0))
        cv2.line(img, px(f.a), px(f.b), colour, 4)
        mid = (0.5 * (f.a[0] + f.b[0]), 0.5 * (f.a[1] + f.b[1]))
        # label on the room side of the wall (the face's front is to the right of a -> b)
        nx, ny = f.b[1] - f.a[1], -(f.b[0] - f.a[0])
        nn = math.hypot(nx, ny) or 1.0
        lp = px((mid[0] + 0.2 * nx / nn, mid[1] + 0.2 * ny / nn))
        (tw, th), _ = cv2.getTextSize(f.texture, cv2.FONT_HERSHEY_SIMPLEX, 0.33, 1)
        org = (int(lp[0] - tw / 2 + (tw / 2 + 2) * nx / nn), int(lp[1] + th / 2 - (th / 2 + 2) * ny / nn))
        cv2.putText(img, f.texture, org, cv2.FONT_HERSHEY_SIMPLEX, 0.33, colour, 1, cv2.LINE_AA)
    for ob in world.obstacles:
        cv2.fillPoly(img, [np.array([px(p) for p in ob.corners()], np.int32)], (150, 150, 150))
        cv2.putText(img, ob.name, px(ob.center), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    if show_changes and world.changes:
        for ob in world.with_changes().obstacles:
            cv2.polylines(img, [np.array([px(p) for p in ob.corners()], np.int32)], True, (0, 140, 255), 2)

    def arrow(pose, colour, label):
        p0 = px(pose[:2])
        p1 = px((pose[0] + 0.45 * math.cos(pose[2]), pose[1] + 0.45 * math.sin(pose[2])))
        cv2.arrowedLine(img, p0, p1, colour, 2, cv2.LINE_AA, tipLength=0.35)
        cv2.putText(img, label, (p0[0] + 6, p0[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)

    for t in world.targets:
        arrow((t.x, t.y, t.theta), (200, 80, 0), f"t{t.target_id}")
    arrow(world.start_pose, (0, 0, 220), "start")
    cv2.putText(img, f"{world.name}  (1 m grid)", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _corner_poses(world: World, n: int = 2) -> list[tuple[float, float, float]]:
    """Poses 1.8 m from room corners looking into them (to check seams at corners)."""
    poses = []
    for room in world.rooms:
        pts = np.asarray(room.points[:-1])
        centre = pts.mean(axis=0)
        for c in pts[:n]:
            d = centre - c
            d /= np.linalg.norm(d)
            p = c + 1.8 * d
            if world.is_free(*p):
                poses.append((float(p[0]), float(p[1]), float(math.atan2(-d[1], -d[0]))))
    return poses


def save_world_views(world: World, out_dir: str | Path) -> list[Path]:
    """Write PNG views and the top-down map of `world` into out_dir; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def save(name: str, img: np.ndarray) -> None:
        p = out / f"{world.name}_{name}.png"
        cv2.imwrite(str(p), img)
        written.append(p)

    save("map", draw_map(world))
    rb = SimRobot(world, "ideal", seed=0)
    for t in world.targets:
        rb.teleport((t.x, t.y, t.theta))
        save(f"target{t.target_id}", rb.capture_color())
    rb.teleport(world.start_pose)
    save("start", rb.capture_color())
    for i, pose in enumerate(_corner_poses(world)):
        rb.teleport(pose)
        save(f"corner{i}", rb.capture_color())
    if "realistic" in world.cameras:
        real = SimRobot(world, "realistic", seed=0)
        real.teleport(world.start_pose)
        save("start_realistic", real.capture_color())
    if world.changes:
        rb.teleport(world.start_pose)
        rb.apply_changes()
        save("start_changed", rb.capture_color())
    log.info("wrote %d views of %s to %s", len(written), world.name, out)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Save rendered views and a top-down map of worlds.")
    ap.add_argument("worlds", nargs="*", help="world names or .toml paths (default: all shipped)")
    ap.add_argument("--out", type=Path, default=Path("logs/views"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    for name in args.worlds or SHIPPED_WORLDS:
        world = load_world(shipped_world_path(name) if name in SHIPPED_WORLDS else Path(name))
        for p in save_world_views(world, args.out):
            print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
