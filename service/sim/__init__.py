"""The simulated robot: world files, ray-cast camera, noisy odometry (ideal and realistic cameras).

    from service.sim import load_world, shipped_world_path, SimRobot
    robot = SimRobot(load_world(shipped_world_path("room")), camera_profile="realistic", seed=0)
"""

from service.sim.render import Renderer
from service.sim.robot import SimRobot
from service.sim.world import SHIPPED_WORLDS, World, WorldError, load_shipped_world, load_world, shipped_world_path

__all__ = ["Renderer", "SimRobot", "SHIPPED_WORLDS", "World", "WorldError", "load_shipped_world", "load_world",
           "shipped_world_path"]
