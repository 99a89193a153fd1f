"""The room map as foxglove.Grid and visnav's scene messages: conform to Foxglove's published schemas,
geometry consistent, round trip through the MCAP log."""

from __future__ import annotations

import base64
import itertools
import json
import math
import time
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from service.live.scene import (
    CELL_STRIDE,
    GRID_FIELDS,
    GridError,
    check_grid,
    grid_arrays,
    grid_message,
    path_scene,
    reference_transform,
    robot_scene,
    walls_from_scene,
    walls_scene,
)
from service.mcap_log import read_log
from service.mission.roommap import grid_from_segments
from service.nodes.runner import publish_room_map
from service.recorder import McapRecorder

SCHEMAS = Path(__file__).parent / "foxglove_schemas"
NUMERIC_TYPES = {o["const"]: o["title"] for o in json.loads((SCHEMAS / "Grid.json").read_text())
                 ["properties"]["fields"]["items"]["properties"]["type"]["oneOf"]}
TYPE_SIZE = {"UINT8": 1, "INT8": 1, "UINT16": 2, "INT16": 2, "UINT32": 4, "INT32": 4, "FLOAT32": 4, "FLOAT64": 8}


def schema(name: str) -> dict:
    return json.loads((SCHEMAS / f"{name}.json").read_text())


def room_and_coverage(seed: int = 0):
    """An L-shaped room 4 x 3 m with a box obstacle, and a random coverage on its free cells."""
    walls = np.array([[0, 0, 4, 0], [4, 0, 4, 1.5], [4, 1.5, 2, 1.5], [2, 1.5, 2, 3], [2, 3, 0, 3], [0, 3, 0, 0]],
                     float)
    box = np.array([[0.8, 0.8], [1.2, 0.8], [1.2, 1.2], [0.8, 1.2]])
    room = grid_from_segments(walls, [box], (-0.5, -0.5, 4.7, 3.3), 0.1, 0.2, (0.5, 0.5))
    rng = np.random.default_rng(seed)
    cov = np.where(room.free, rng.uniform(0, 1, room.free.shape), np.nan)
    return room, cov, walls


def assert_grid_consistent(msg: dict) -> None:
    jsonschema.validate(msg, schema("Grid"))
    data = base64.b64decode(msg["data"])
    rows = len(data) // msg["row_stride"]
    assert msg["row_stride"] == msg["column_count"] * msg["cell_stride"]
    assert len(data) == rows * msg["column_count"] * msg["cell_stride"]  # cell count = rows x columns
    for f in msg["fields"]:
        kind = NUMERIC_TYPES[f["type"]]
        assert kind != "UNKNOWN" and f["offset"] + TYPE_SIZE[kind] <= msg["cell_stride"]
    ranges = sorted((f["offset"], f["offset"] + TYPE_SIZE[NUMERIC_TYPES[f["type"]]]) for f in msg["fields"])
    assert all(a[1] <= b[0] for a, b in itertools.pairwise(ranges)), "fields overlap"


def test_grid_of_a_room_map_conforms_and_round_trips():
    room, cov, _ = room_and_coverage()
    msg = grid_message(room, cov, 1_700_000_000_500_000_000)
    assert_grid_consistent(msg)
    nx, ny = room.free.shape
    assert msg["column_count"] == nx and check_grid(msg) == ny  # columns along x, rows along y
    assert [f["name"] for f in msg["fields"]] == [n for n, _ in GRID_FIELDS] and msg["cell_stride"] == CELL_STRIDE
    assert msg["timestamp"] == {"sec": 1_700_000_000, "nsec": 500_000_000}
    back = grid_arrays(msg)
    np.testing.assert_array_equal(back.free, room.free)
    np.testing.assert_array_equal(back.occupied, room.occupied)
    np.testing.assert_allclose(back.coverage[room.free], cov[room.free], atol=1e-6)  # float32 on the wire
    assert np.isnan(back.coverage[~room.free]).all()
    assert back.bounds == pytest.approx(room.bounds)


def test_grid_cell_order_is_y_major():
    """Foxglove reads data row by row along y: the cell at column i, row j is room.free[i, j]."""
    room, cov, _ = room_and_coverage()
    msg = grid_message(room, cov, 0)
    raw = base64.b64decode(msg["data"])
    off = next(f["offset"] for f in msg["fields"] if f["name"] == "free")
    i, j = np.argwhere(room.free)[7]
    assert raw[j * msg["row_stride"] + i * msg["cell_stride"] + off] == 1
    i, j = np.argwhere(~room.free)[3]
    assert raw[j * msg["row_stride"] + i * msg["cell_stride"] + off] == 0


def test_bad_grids_are_refused_with_the_reason():
    room, cov, _ = room_and_coverage()
    msg = grid_message(room, cov, 0)
    with pytest.raises(GridError, match="row_stride"):
        check_grid({**msg, "row_stride": msg["row_stride"] + 1})
    with pytest.raises(GridError, match="outside a 6-byte cell"):
        check_grid({**msg, "fields": [*msg["fields"], {"name": "x", "offset": 4, "type": 8}]})
    with pytest.raises(GridError, match="coverage"):
        grid_message(room, cov[:-1], 0)


def test_scene_messages_conform_to_scene_update():
    _, _, walls = room_and_coverage()
    w = walls_scene(walls, 5)
    for msg in (w, robot_scene(1.0, 2.0, 0.3, np.diag([0.01, 0.04, 0.001]), 5), path_scene([(0, 0), (1, 1)], 5)):
        jsonschema.validate(msg, schema("SceneUpdate"))
    np.testing.assert_allclose(walls_from_scene(w), walls)


def test_reference_transform_conforms_and_places_ref_in_world():
    msg = reference_transform((1.0, -2.0, math.pi / 2), 7)
    jsonschema.validate(msg, schema("FrameTransform"))
    assert (msg["parent_frame_id"], msg["child_frame_id"]) == ("world", "ref")
    assert msg["translation"] == {"x": 1.0, "y": -2.0, "z": 0.0}
    assert msg["rotation"]["z"] == pytest.approx(math.sqrt(0.5))
    assert msg["rotation"]["w"] == pytest.approx(math.sqrt(0.5))


def test_room_map_goes_into_the_log_under_the_foxglove_schemas(tmp_path):
    """`publish_room_map` writes foxglove.Grid and the walls; the log's schema data is Foxglove's schema."""
    room, cov, _ = room_and_coverage()
    rec = McapRecorder(tmp_path / "run.mcap")
    nodes = SimpleNamespace(recorder=SimpleNamespace(recorder=rec), bus=SimpleNamespace(key=lambda s: f"visnav/r1/{s}"))
    publish_room_map(nodes, room, cov)
    rec.close()
    with open(tmp_path / "run.mcap", "rb") as f:
        got = {ch.topic: (sc.name, sc.encoding, json.loads(sc.data), ch.message_encoding, json.loads(m.data))
               for sc, ch, m in make_reader(f).iter_messages()}
    assert set(got) == {"visnav/r1/map/room_grid", "visnav/r1/map/room_walls"}
    name, enc, sch, menc, grid = got["visnav/r1/map/room_grid"]
    assert (name, enc, menc) == ("foxglove.Grid", "jsonschema", "json") and sch == schema("Grid")
    assert_grid_consistent(grid)
    name, _, sch, _, scene = got["visnav/r1/map/room_walls"]
    assert name == "foxglove.SceneUpdate" and sch == schema("SceneUpdate")
    jsonschema.validate(scene, sch)
    assert [r.schema_name for r in read_log(tmp_path / "run.mcap").records] == ["foxglove.Grid", "foxglove.SceneUpdate"]


def test_render_of_a_log_draws_the_published_grid(tmp_path):
    from service.live.render import render_log

    room, cov, _ = room_and_coverage()
    rec = McapRecorder(tmp_path / "run.mcap")
    publish_room_map(SimpleNamespace(recorder=SimpleNamespace(recorder=rec),
                                     bus=SimpleNamespace(key=lambda s: f"visnav/r1/{s}")),
                     room, cov)
    rec.close()
    out = render_log(tmp_path / "run.mcap", tmp_path / "grid.png")
    assert out.read_bytes().startswith(b"\x89PNG") and out.stat().st_size > 10_000


def test_a_planned_path_in_a_progress_event_is_drawn_on_live_plan():
    """The mission's `plan` event (waypoints) becomes the `live/plan` line strip, as published."""
    from websockets.sync.client import connect

    from service.live.server import LiveServer
    from service.messages import NodeState, NodeStatus, encode

    live = LiveServer("127.0.0.1", 0, robot_id="r1")
    try:
        live.channel("visnav/r1/live/plan", "foxglove.SceneUpdate")
        with connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                     open_timeout=10) as ws:
            chans = {}
            while "visnav/r1/live/plan" not in chans:
                op = json.loads(ws.recv(timeout=10))
                chans.update({c["topic"]: c["id"] for c in op.get("channels", [])})
            ws.send(json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": 3, "channelId": chans["visnav/r1/live/plan"]}]}))
            wp = [[0.0, 0.0], [1.0, 0.5], [1.5, 2.0]]
            msg = NodeStatus(robot_id="r1", publisher="planner-000001", seq=0, stamp_ns=10, node="planner",
                             state=NodeState.RUNNING, phase="plan", info={"waypoints": wp})
            deadline = time.monotonic() + 10
            data = None
            while data is None and time.monotonic() < deadline:
                live.publish("visnav/r1/status/planner", encode(msg), 10)  # until the subscription is in place
                try:
                    m = ws.recv(timeout=0.3)
                except TimeoutError:
                    continue
                if isinstance(m, bytes) and m[0] == 0x01:
                    data = json.loads(m[13:])
    finally:
        live.close()
    jsonschema.validate(data, schema("SceneUpdate"))
    assert [[p["x"], p["y"]] for p in data["entities"][0]["lines"][0]["points"]] == wp
