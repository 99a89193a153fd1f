"""`visnav replay LOG --foxglove 127.0.0.1:0`: a Foxglove WebSocket client sees the log's topics advertised
under the log's schemas and gets pose messages.

The client offers both subprotocols: foxglove-sdk 0.30 answers only `foxglove.sdk.v1`, the successor of
`foxglove.websocket.v1` with the same JSON operations and binary message-data frames."""

from __future__ import annotations

import json
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from websockets.sync.client import connect

from service.config import ServiceConfig
from service.live.server import DERIVED_TOPICS, LiveAddressError, parse_address
from service.mcap_log import read_log
from service.messages import PoseEstimate, decode
from service.nodes.runner import run_all

ROOT = Path(__file__).resolve().parents[2]
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def scripted_log(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("live")
    cfg = ServiceConfig(log_dir=str(tmp)).with_overrides(**{"recorder.flush_period_s": 0.1, "sim.world": "small",
                                                           "robot_id": "livetest"})
    out = run_all(cfg, mission="scripted", run_dir=tmp / "run")
    return Path(out.log_path)


def test_foxglove_addresses_parse_or_fail_with_one_line():
    assert parse_address(None) == ("127.0.0.1", 8765)
    assert parse_address("127.0.0.1:0") == ("127.0.0.1", 0)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("9001") == ("127.0.0.1", 9001)
    with pytest.raises(LiveAddressError, match="the port must be a number"):
        parse_address("localhost:http")
    with pytest.raises(LiveAddressError, match="port 70000 is outside 0..65535"):
        parse_address("127.0.0.1:70000")


@pytest.mark.slow
def test_replay_serves_the_log_topics_and_poses_to_a_foxglove_client(scripted_log, tmp_path):
    contents = read_log(scripted_log)
    log_topics = {r.topic: r.schema_name for r in contents.records}
    zcfg = tmp_path / "zenoh.json5"  # a session of its own: no hub, no other process sees the replay
    zcfg.write_text('{mode: "peer", scouting: {multicast: {enabled: false}}, listen: {endpoints: []}}')
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "replay", str(scripted_log), "--speed", "0.2",
                             "--foxglove", "127.0.0.1:0", "--zenoh-config", str(zcfg)],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        m = re.match(r"foxglove: ws://127\.0\.0\.1:(\d+)$", line.strip())
        assert m, line
        port = int(m.group(1))
        assert port != 0
        channels: dict[str, dict] = {}
        with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            robot = next(iter(log_topics)).split("/")[1]
            expected = set(log_topics) | {f"visnav/{robot}/{s}" for s in DERIVED_TOPICS}
            deadline = time.monotonic() + 10
            while expected - set(channels) and time.monotonic() < deadline:
                msg = ws.recv(timeout=5)
                if isinstance(msg, str):
                    op = json.loads(msg)
                    if op["op"] == "advertise":
                        channels.update({c["topic"]: c for c in op["channels"]})
            assert set(channels) == expected
            for topic, schema_name in log_topics.items():  # the log's schema names and encodings
                c = channels[topic]
                assert (c["schemaName"], c["encoding"], c["schemaEncoding"]) == (schema_name, "json", "jsonschema")
            pose_ch = channels[f"visnav/{robot}/estimate/pose"]
            assert json.loads(pose_ch["schema"])["title"] == "foxglove.PoseInFrame"
            subs = {7: pose_ch, 8: channels[f"visnav/{robot}/live/robot"], 9: channels[f"visnav/{robot}/live/frames"]}
            ws.send(json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": i, "channelId": c["id"]} for i, c in subs.items()]}))
            got: dict[int, bytes] = {}
            deadline = time.monotonic() + 20
            while set(subs) - set(got) and time.monotonic() < deadline:
                msg = ws.recv(timeout=20)
                if isinstance(msg, bytes) and msg[0] == 0x01:  # message data: op, subscription id, time, payload
                    sub_id, _ = struct.unpack_from("<IQ", msg, 1)
                    got.setdefault(sub_id, msg[13:])
            assert set(got) == set(subs)
            pose = decode(got[7], PoseEstimate)
            assert pose.robot_id == robot
            assert json.loads(got[7])["pose"]["position"]["x"] == pytest.approx(pose.x_m)
            assert json.loads(got[8])["entities"][0]["id"] == "robot"
            truth0 = next(m for _, m in contents.messages("/truth/pose") if m.pose_index == 0)
            frames = json.loads(got[9])
            assert (frames["parent_frame_id"], frames["child_frame_id"]) == ("world", "ref")
            assert (frames["translation"]["x"], frames["translation"]["y"]) == pytest.approx((truth0.x_m, truth0.y_m))
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert f"replayed {len(contents.records)} messages" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _collect_channels(port: int, stop, out: dict, first_data: dict) -> None:
    """A Foxglove client: every advertised channel, subscribed; the first payload per topic.

    A channel still without data is subscribed again each second under a new subscription id: the SDK
    server can advertise a channel to a connected client a moment before it accepts subscriptions to it
    ("attempted to subscribe to unknown channel")."""
    with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
        by_sub: dict[int, str] = {}
        next_sub, last_retry = 0, time.monotonic()

        def subscribe(channels: list[dict]) -> None:
            nonlocal next_sub
            subs = []
            for c in channels:
                by_sub[next_sub] = c["topic"]
                subs.append({"id": next_sub, "channelId": c["id"]})
                next_sub += 1
            if subs:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

        while not stop.is_set():
            if time.monotonic() - last_retry > 1.0:
                last_retry = time.monotonic()
                subscribe([c for t, c in out.items() if t not in first_data])
            try:
                msg = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "advertise":
                    for c in op["channels"]:
                        out[c["topic"]] = c
                    subscribe(op["channels"])
            elif msg[0] == 0x01:
                sub_id, _ = struct.unpack_from("<IQ", msg, 1)
                first_data.setdefault(by_sub[sub_id], msg[13:])


@pytest.mark.slow
def test_a_live_run_reaches_a_connected_client(tmp_path):
    """`run_all(live=...)`: the bus topics reach a client as the scripted mission runs, under the log's schemas."""
    import threading

    from service.live.server import LiveServer

    cfg = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{"recorder.flush_period_s": 0.1, "sim.world": "small",
                                                                "robot_id": "liverun"})
    live = LiveServer("127.0.0.1", 0, robot_id="liverun")
    stop, channels, data = threading.Event(), {}, {}
    th = threading.Thread(target=_collect_channels, args=(live.port, stop, channels, data), daemon=True)
    th.start()
    try:
        time.sleep(0.5)
        out = run_all(cfg, mission="scripted", run_dir=tmp_path / "run", live=live)
        time.sleep(0.5)
    finally:
        stop.set()
        th.join(5)
        live.close()
    logged = {r.topic: r.schema_name for r in read_log(out.log_path).records}
    for suffix in ("camera/capture", "estimate/pose", "odometry", "map/target_graph", "status/planner"):
        topic = f"visnav/liverun/{suffix}"
        assert channels[topic]["schemaName"] == logged[topic]
        assert topic in data  # at least one message went out while the mission ran
    img = json.loads(data["visnav/liverun/camera/capture"])
    assert img["frame_id"] == "cam0" and img["format"] in ("png", "jpeg")
    assert json.loads(data["visnav/liverun/live/pose_sigma"])["sigma_x_m"] >= 0.0


def _advertised_at_connect(live) -> set[str]:
    """The topics a client is told about within 1 s of connecting (nothing published yet)."""
    topics: set[str] = set()
    with connect(f"ws://127.0.0.1:{live.port}", subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            try:
                msg = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                topics |= {c["topic"] for c in json.loads(msg)["channels"]}
    return topics


def test_a_live_server_advertises_its_fixed_channels_before_a_client_connects():
    from service.live.server import LiveServer

    live = LiveServer("127.0.0.1", 0, robot_id="early")
    try:
        topics = _advertised_at_connect(live)
    finally:
        live.close()
    assert {"visnav/early/estimate/pose", "visnav/early/camera/capture", "visnav/early/map/room_grid"} <= topics
    assert {f"visnav/early/{s}" for s in DERIVED_TOPICS} <= topics
    replay = LiveServer("127.0.0.1", 0, robot_id="early", channels={"visnav/early/odometry": "visnav.Odometry"})
    try:  # a replay's server: its log's topics and the derived ones, not the bus's other topics
        expected = {"visnav/early/odometry"} | {f"visnav/early/{s}" for s in DERIVED_TOPICS}
        assert _advertised_at_connect(replay) == expected
    finally:
        replay.close()
