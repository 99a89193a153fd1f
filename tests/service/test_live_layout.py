"""`visnav layout`: the shipped Foxglove layout names only topics a run publishes."""

from __future__ import annotations

import json
import re

from service.cli import main
from service.live.server import DERIVED_TOPICS
from service.messages import TOPICS

RUN_SUFFIXES = ({t.suffix for t in TOPICS if "*" not in t.suffix} | {"map/room_grid", "map/room_walls"}
                | set(DERIVED_TOPICS))


def test_layout_prints_valid_json_naming_published_topics(capsys):
    assert main(["layout"]) == 0
    layout = json.loads(capsys.readouterr().out)
    panels = layout["configById"]
    assert {k.split("!")[0] for k in panels} == {"3D", "Image", "Plot"}
    topics = set(panels["3D!visnav"]["topics"]) | {panels["Image!visnav"]["imageMode"]["imageTopic"]}
    topics |= {p["value"].split(".")[0] for p in panels["Plot!visnav"]["paths"]}
    suffixes = {re.sub(r"^visnav/r1/", "", t) for t in topics}
    assert all(t.startswith("visnav/r1/") for t in topics) and suffixes <= RUN_SUFFIXES, suffixes - RUN_SUFFIXES
    assert {"map/room_grid", "map/target_graph", "live/robot", "camera/capture", "live/pose_sigma"} <= suffixes
    assert panels["3D!visnav"]["topics"]["visnav/r1/map/room_grid"]["colorField"] == "coverage"
    # every panel of the config is placed in the mosaic
    placed = set(re.findall(r'"(\w+!visnav)"', json.dumps(layout["layout"])))
    assert placed == set(panels)


def test_a_bad_foxglove_address_is_one_line(tmp_path, capsys):
    log = tmp_path / "run.mcap"
    log.write_bytes(b"")
    assert main(["replay", str(log), "--foxglove", "here:there"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("visnav replay: --foxglove 'here:there': the port must be a number") and err.count("\n") == 1
