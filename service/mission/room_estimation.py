"""Room estimation from twelve stereo pairs around the start pose (seed slides 23-25): the public names.

Why (slide 23): the planner needs the space to cover and, for every image, the distance to the viewed
scene that sizes its single image cover. The work is split by job:
`room_config` (settings, error), `stereo` (triangulation of one pair), `room_mapping` (points -> map,
pure) and `room_scan` (`estimate_room`: drives the pairs on a `MissionContext`).
"""

from service.mission.room_config import (
                                          FLOOR_MARGIN_M,
                                          OBSTACLE_TOP_M,
                                          RoomEstimationConfig,
                                          RoomEstimationError,
)
from service.mission.room_mapping import (
                                          extend_walls,
                                          fit_walls,
                                          map_from_points,
                                          map_from_scans,
                                          rasterise_segments,
                                          ray_consistency,
)
from service.mission.room_scan import (
                                          HEADING_LINK_SIGMA_FLOOR_RAD,
                                          RoomEstimate,
                                          StereoPair,
                                          estimate_room,
)
from service.mission.stereo import (
                                          AMBIGUITY_AGREE_RAD,
                                          alternatives_agree,
                                          body_to_world,
                                          ideal_to_body,
                                          rescue_rotation,
                                          rotation_only,
                                          triangulate_midpoint,
                                          triangulate_pair,
                                          triangulate_rays,
                                          usable_relpose,
)

__all__ = ["AMBIGUITY_AGREE_RAD", "FLOOR_MARGIN_M", "HEADING_LINK_SIGMA_FLOOR_RAD", "OBSTACLE_TOP_M", "RoomEstimate",
           "RoomEstimationConfig", "RoomEstimationError", "StereoPair", "alternatives_agree", "body_to_world",
           "estimate_room", "extend_walls", "fit_walls", "ideal_to_body", "map_from_points", "map_from_scans",
           "rasterise_segments", "ray_consistency", "rescue_rotation", "rotation_only", "triangulate_midpoint",
           "triangulate_pair", "triangulate_rays", "usable_relpose"]
