"""World files for the simulated robot: rooms, box obstacles, textures, cameras, odometry.

A world is data (TOML, read with `tomllib`): vertical textured walls given as
closed polylines (rooms; doorways cut gaps into them), box obstacles, the
textures of every face, camera profiles (`ideal`, `realistic`: mount tilt,
floor-unevenness jitter and lens distortion), the thesis' odometry
noise (rotate beta then travel d, seed slide 32), the start pose, the target
poses (the mission's input images are taken there, seed slides 5 and 9) and
optional changes applied after the target images are taken (seed slide 5:
"robust to small changes in the environment").

Validation is strict: every problem raises one `WorldError` naming the file,
the key path and what was expected. The format reference is in the README
("World files"); the shipped worlds in `service/worlds/` are annotated examples.

The code lives in `world_records` (data types), `world_model` (`World`: geometry queries and
changes), `world_geometry` (planar geometry helpers) and `world_loader` (TOML loading and
validation); this module re-exports the public names.
"""

from service.sim.world_loader import SHIPPED_WORLDS, WORLDS_DIR, load_shipped_world, load_world, shipped_world_path
from service.sim.world_model import World
from service.sim.world_records import (
    CLOSE_TOL_M,
    DOOR_ON_WALL_TOL_M,
    CameraProfile,
    Change,
    Doorway,
    Face,
    FreeSpaceGrid,
    Obstacle,
    OdometryNoise,
    Room,
    Target,
    TextureSpec,
    WorldError,
)

__all__ = [
    "CLOSE_TOL_M", "DOOR_ON_WALL_TOL_M", "SHIPPED_WORLDS", "WORLDS_DIR", "CameraProfile", "Change", "Doorway",
    "Face", "FreeSpaceGrid", "Obstacle", "OdometryNoise", "Room", "Target", "TextureSpec", "World", "WorldError",
    "load_shipped_world", "load_world", "shipped_world_path",
]
