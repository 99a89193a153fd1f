"""The snippet of docs/frontend-library.md, run as written on two rendered images, against the simulator's truth."""

import math
import re
from pathlib import Path

from frontend.geometry.synthetic import true_planar_pose
from service.sim import robot as sim_robot
from service.sim import world as sim_world

DOC = Path(__file__).resolve().parents[2] / "docs" / "frontend-library.md"
BEARING_TOL_DEG = 0.5
DTHETA_TOL_DEG = 0.1


def _snippet() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 1, "the library doc holds exactly one python snippet"
    return blocks[0]


def test_library_snippet_on_rendered_images_matches_the_truth(capsys):
    world = sim_world.load_world(sim_world.shipped_world_path("room"))
    robot = sim_robot.SimRobot(world, camera_profile="ideal", seed=0)
    t = world.targets[0]
    # 0.5 m behind the target pose and 0.15 m to its side, then a step forward-left with a 6 deg turn
    c, s = math.cos(t.theta), math.sin(t.theta)
    wTa = (t.x - 0.5 * c + 0.15 * s, t.y - 0.5 * s - 0.15 * c, t.theta)
    wTb = (wTa[0] + 0.25 * c - 0.1 * s, wTa[1] + 0.25 * s + 0.1 * c, t.theta + math.radians(6.0))
    cam = robot.camera
    scope = {"img_a": robot.render_at(wTa), "img_b": robot.render_at(wTb),
             "width_px": cam.width_px, "height_px": cam.height_px, "focal_px": cam.fx_px}
    exec(compile(_snippet(), str(DOC), "exec"), scope)  # noqa: S102 - the documented snippet itself
    est = scope["est"]
    assert est.valid and est.bearing_valid, est.reason
    bearing, dtheta = true_planar_pose(cam, wTa, wTb)
    assert abs(math.degrees(math.remainder(est.bearing_rad - bearing, 2 * math.pi))) < BEARING_TOL_DEG
    assert abs(math.degrees(est.dtheta_rad - dtheta)) < DTHETA_TOL_DEG
    assert scope["camera"].cx_px == (cam.width_px - 1) / 2 and scope["camera"].cy_px == (cam.height_px - 1) / 2
    out = capsys.readouterr().out
    assert "bearing" in out and "dtheta" in out
