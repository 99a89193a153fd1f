"""The coverage of a search goes out on the room map it belongs to, also after the map grew."""

from __future__ import annotations

import numpy as np

from service.mission.coverage import N_THETA, ConfigGrid, coverage_on_map
from service.mission.roommap import RoomMap


def _room(nx: int, ny: int, ox: float, oy: float) -> RoomMap:
    free = np.ones((nx, ny), bool)
    return RoomMap(walls=np.zeros((0, 4)), obstacle_points=np.zeros((0, 2)), free=free,
                   occupied=np.zeros_like(free), origin_x_m=ox, origin_y_m=oy, resolution_m=0.1,
                   points=np.zeros((0, 2)))


def test_coverage_is_placed_by_origin_into_a_grown_map():
    grid = ConfigGrid(0.0, 0.0, 0.1, np.ones((3, 2), bool))
    yes = np.zeros((3, 2, N_THETA), bool)
    yes[1, 1, : N_THETA // 2] = True  # half the headings of cell (1, 1) covered
    room = _room(6, 5, -0.2, -0.1)  # grew by 2 cells in -x and 1 in -y
    cov = coverage_on_map(grid, yes, room)
    assert cov.shape == room.free.shape
    assert cov[3, 2] == 0.5 and cov[2, 1] == 0.0  # grid cell (i, j) is map cell (i + 2, j + 1)
    assert np.isnan(cov[0, 0]) and np.count_nonzero(np.isfinite(cov)) == 6


def test_same_grid_same_map_is_the_plain_fraction():
    grid = ConfigGrid(0.0, 0.0, 0.1, np.array([[True, False], [True, True]]))
    yes = np.ones((2, 2, N_THETA), bool)
    cov = coverage_on_map(grid, yes, _room(2, 2, 0.0, 0.0))
    assert np.array_equal(np.isnan(cov), ~grid.free) and np.all(cov[grid.free] == 1.0)
