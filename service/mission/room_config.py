"""Room estimation's settings and error (seed slides 23-25): what the scan, the stereo geometry and the map share."""

from __future__ import annotations

from dataclasses import dataclass

from visnav.errors import VisnavError

FLOOR_MARGIN_M = 0.05
OBSTACLE_TOP_M = 2.0


class RoomEstimationError(VisnavError, RuntimeError):
    """Room estimation could not produce a usable map (with the reason)."""


@dataclass(frozen=True)
class RoomEstimationConfig:
    """Everything room estimation decides with; defaults are the shipped behaviour."""

    n_headings: int = 12
    baseline_m: float = 0.30
    min_baseline_m: float = 0.05
    """a pair whose sideways step (left, else right) covered less than this is not triangulated."""
    min_left_step_fraction: float = 0.5
    """a left step stopped short of this fraction of `baseline_m` is replaced by a step to the right."""
    resolution_m: float = 0.10
    robot_radius_m: float = 0.20
    epipolar_tol: float = 4e-3
    """max |distance to the epipolar plane| of a unit ray pair (about pixels / f)."""
    min_points_per_cell: int = 2
    max_range_m: float = 12.0
    min_parallax_rad: float = 0.004
    angular_bins: int = 180
    wall_ransac_tol_m: float = 0.06
    wall_min_inliers: int = 25
    shadow_fill_deg: float = 36.0
    shadow_fill_max_m: float = 3.0
    seed: int = 0
    camera_height_m: float = 0.5
    """height of the camera's centre over the floor (rays start there; `estimate_room` sets the camera's)."""
    ray_check: bool = True
    """drop points the rays of the others contradict (phantoms in free space, points behind walls)."""
    carve_margin_m: float = 0.15
    carve_margin_per_m: float = 0.04
    """a ray proves free space up to this far short of its point: margin + per_m * range (depth noise)."""
    pass_ratio: float = 1.0
    """a cell stays occupied while rays passing below its points' top number at most this many per point."""
    height_tol_m: float = 0.05
    top_quantile: float = 0.9
    """a cell's evidence top: this quantile of its points' heights."""
    bound_chords: bool = True
    """free-space bound across directions without evidence: the straight chord between the evidence at the
    gap's ends (a flat wall) instead of interpolating the range (which bulges through the wall)."""
    clip_at_walls: bool = True
    """the free-space bound never reaches past the first fitted wall along a direction."""
    clip_wall_min_len_m: float = 1.5
    walls_block_free: bool = True
    """the clipping walls are also planning evidence: free space seen from two scans never joins across a wall
    where its points are sparse (a view through a door and the room beside it), so no leg crosses a wall."""
    """only walls at least this long clip the bound (a box face fitted as a short wall must not cut its shadow)."""
    unknown_reachable_only: bool = True
    """unknown = only what the free space reaches without crossing walls or evidence (no frontiers behind walls)."""
    wall_extend_max_m: float = 3.0
    """fitted walls are lengthened across blind stretches (nothing seen beyond) by at most this much."""
    occlusion_depth_m: float = 0.5
    """behind an obstacle's seen face this much is kept out of the free space (the box's unseen body)."""
    rescue_rotation: bool = True
    """a pair whose images give no rotation gets it from agreement with the other pairs, or is dropped."""
    rescue_max_deg: float = 5.0
    rescue_step_deg: float = 0.1
    rescue_min_agree: float = 0.5
    rescue_min_points: int = 30

    @classmethod
    def raw(cls, **kw) -> RoomEstimationConfig:
        """The map without the refinements (no ray check, interpolated bound, no wall clipping, no rotation rescue,
        unknown behind walls): the peer `bench/roommap.py` scores ours against."""
        return cls(ray_check=False, bound_chords=False, clip_at_walls=False, walls_block_free=False,
                   unknown_reachable_only=False,
                   rescue_rotation=False, occlusion_depth_m=0.0, wall_extend_max_m=0.0, **kw)
