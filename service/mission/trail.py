"""The robot's driven trail: where it has been with its pose known, as free-space evidence for the room map.

A homing can take the robot through a room no scan has mapped (`three_rooms`: from room A through B into C).
The scans' free space then holds no way back, though the robot has just driven one. Each step between two
consecutive robot poses whose position sigmas are both at most `max_sigma_m` is a stretch the robot's centre
swept. A frontier scan's rebuild takes the whole trail (`map_from_scans`' `trail_m`), a mission drive with
no path the trail driven since (`open_trail`; `docs/decisions/0051-the-driven-trail-is-free-space.md`).
"""

from __future__ import annotations

import numpy as np

from factors.measurements import robot
from service.mission.reloc import position_sigma_m
from service.mission.room_mapping import trail_cells
from service.mission.roommap import RoomMap


def driven_trail_m(ctx, last_index: int, max_sigma_m: float, first_index: int = 0) -> np.ndarray:
    """(K, 4) segments (x0, y0, x1, y1) in the reference frame between consecutive robot poses X(first)..X(last)
    that the estimator holds with a position 1-sigma (largest axis) of at most `max_sigma_m`; steps that did
    not move (turns) are left out. Every step is taken as driven: the only jumps without a drive are the
    evaluation's kidnaps, made after the mission's scans."""
    segs = []
    prev = None
    for k in range(first_index, last_index + 1):
        e = ctx.estimate(robot(k))
        here = None
        if e is not None and position_sigma_m(e[1]) <= max_sigma_m:
            here = np.asarray(e[0], float)[:2]
        if here is not None and prev is not None and not np.allclose(here, prev):
            segs.append((prev[0], prev[1], here[0], here[1]))
        prev = here
    return np.asarray(segs, float).reshape(-1, 4)


def open_trail(room: RoomMap, trail_m: np.ndarray, robot_radius_m: float) -> int:
    """Free the room map's cells the driven trail crosses (`trail_cells`, not grown: a bump closes cells
    from half a cell ahead of the robot's centre on, and those stay closed), in place. Returns the number
    of cells freed."""
    evidence = room.evidence if room.evidence is not None else room.occupied
    cells = trail_cells(trail_m, evidence, (room.origin_x_m, room.origin_y_m), room.resolution_m,
                        robot_radius_m) & ~room.free
    room.free[cells] = True
    room.occupied[cells] = False
    if room.unknown is not None:
        room.unknown[cells] = False
    return int(cells.sum())
