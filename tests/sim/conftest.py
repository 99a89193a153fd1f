"""Shared fixtures for the simulator tests: shipped worlds and a writer for small test worlds."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from service.sim.world import load_world, shipped_world_path

MINIMAL_WORLD = """
name = "test"
wall_height_m = 2.5
clearance_m = 0.3
floor_texture = "floor"
ceiling_texture = "ceil"

[textures.floor]
procedural = "tiles"
seed = 1
size_m = [1.0, 1.0]
[textures.ceil]
procedural = "plain"
seed = 2
size_m = [2.0, 2.0]
px_per_m = 20
[textures.checker]
procedural = "checker"
size_m = [0.8, 0.8]
px_per_m = 200
[textures.wall]
procedural = "noise"
seed = 3
size_m = [4.0, 2.5]

[[rooms]]
name = "r"
points = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0], [0.0, 0.0]]
wall_textures = ["checker", "checker", "wall", "wall"]

[[obstacles]]
name = "box"
center = [1.0, 3.0]
size_m = [0.6, 0.6, 1.0]
textures = "wall"

[camera.ideal]
[camera.realistic]
pitch_deg = 3.0
roll_deg = 1.0
jitter_sigma_deg = 0.3
k1 = -0.25
k2 = 0.08

[odometry]
rot_sigma_per_rad = 0.05
rot_sigma_per_m = 0.02
rot_sigma_floor_deg = 0.5
dist_sigma_per_m = 0.04
dist_sigma_floor_m = 0.01

[start]
x = 2.0
y = 2.0
theta_deg = 0.0

[[targets]]
id = 1
x = 2.0
y = 1.2
theta_deg = -90.0
"""


@pytest.fixture(scope="session")
def minimal_world_text() -> str:
    return MINIMAL_WORLD


@pytest.fixture(scope="session")
def room_world():
    return load_world(shipped_world_path("room"))


@pytest.fixture(scope="session")
def test_world(tmp_path_factory):
    d = tmp_path_factory.mktemp("world")
    p = d / "test.toml"
    p.write_text(MINIMAL_WORLD)
    return load_world(p)


@pytest.fixture
def write_world(tmp_path):
    """Write a (modified) minimal world file; returns its path."""

    def _write(text: str = MINIMAL_WORLD, name: str = "w.toml") -> Path:
        p = tmp_path / name
        p.write_text(textwrap.dedent(text))
        return p

    return _write
