"""MCAP logs: round trip of every message with Foxglove schema names; truncated and killed-writer logs."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from service_samples import sample_messages

from service import messages as m
from service.mcap_log import _read_indexed, _read_stream, read_log
from service.recorder import McapRecorder

TOPIC_OF = {m.CameraImage: "camera/image", m.CameraInfo: "camera/info", m.TargetRegistration: "targets/image",
            m.Odometry: "odometry", m.Command: "cmd", m.MeasurementMsg: "meas/mission",
            m.PoseEstimate: "estimate/pose", m.TruthPose: "truth/pose",
            m.TargetGraphMsg: "map/target_graph", m.NodeStatus: "status/test", m.GotoResult: "goto/result"}


def _write(path, n_rounds=30, flush_period_s=0.5, sleep_every=0):
    rec = McapRecorder(path, flush_period_s=flush_period_s)
    msgs = []
    for r in range(n_rounds):
        for x in sample_messages():
            x = dataclasses.replace(x, seq=r, stamp_ns=1_000_000 + len(msgs))
            key = f"visnav/r1/{TOPIC_OF[type(x)]}"
            rec.write_message(key, x, m.encode(x))
            msgs.append((key, x))
        if sleep_every and r % sleep_every == 0:
            time.sleep(flush_period_s * 1.2)
    return rec, msgs


def test_round_trip_and_schema_names(tmp_path):
    path = tmp_path / "run.mcap"
    rec, msgs = _write(path, n_rounds=3)
    rec.close()
    c = read_log(path)
    assert not c.truncated and len(c.records) == len(msgs)
    got = list(c.messages())
    assert [(k, x) for k, x in got] == msgs
    with open(path, "rb") as f:
        schemas = {ch.topic: sc.name for sc, ch, _ in make_reader(f).iter_messages()}
    assert schemas["visnav/r1/camera/image"] == "foxglove.CompressedImage"
    assert schemas["visnav/r1/estimate/pose"] == "foxglove.PoseInFrame"
    assert schemas["visnav/r1/map/target_graph"] == "foxglove.SceneUpdate"
    assert schemas["visnav/r1/odometry"] == "visnav.Odometry.v1"
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for sc in summary.schemas.values():
            assert sc.encoding == "jsonschema" and "properties" in json.loads(sc.data)
        for ch in summary.channels.values():
            assert ch.message_encoding == "json"


def test_the_room_maps_json_channels_are_not_read_as_bus_messages(tmp_path, caplog):
    from service.live.scene import GRID_SCHEMA, schema_bytes

    path = tmp_path / "run.mcap"
    rec, msgs = _write(path, n_rounds=1)
    rec.write_json("visnav/r1/map/room_grid", GRID_SCHEMA, schema_bytes(GRID_SCHEMA), b'{"cell_size": 0.1}', 5)
    rec.close()
    c = read_log(path)
    assert len(c.records) == len(msgs) + 1
    with caplog.at_level("WARNING"):
        assert list(c.messages()) == msgs
    assert "skipping" not in caplog.text


def test_both_readers_agree_on_a_finished_log(tmp_path):
    path = tmp_path / "run.mcap"
    rec, _ = _write(path, n_rounds=5)
    rec.close()
    a, b = _read_indexed(path), _read_stream(path)
    assert a.records == b.records and not b.truncated


@pytest.mark.parametrize("seed", range(6))
def test_truncated_at_random_byte_keeps_complete_chunks(tmp_path, seed):
    path = tmp_path / "run.mcap"
    rec, msgs = _write(path, n_rounds=40, flush_period_s=0.02, sleep_every=4)
    rec.close()
    data = path.read_bytes()
    cut = int(np.random.default_rng(seed).integers(len(data) // 4, len(data) - 1))
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(data[:cut])
    c = read_log(cut_path)
    assert c.truncated
    assert 0 < len(c.records) < len(msgs)
    # what survives is an exact prefix of what was written
    assert [(k, x) for k, x in c.messages()] == msgs[:len(c.records)]


def test_killed_recorder_loses_at_most_the_flush_period(tmp_path):
    """Snapshot the file while the writer is still open (what a SIGKILL leaves behind)."""
    path = tmp_path / "run.mcap"
    flush = 0.1
    rec, msgs = _write(path, n_rounds=5, flush_period_s=flush)
    time.sleep(flush * 5)  # no traffic: the timer thread must flush by itself (period + slack for a busy CPU)
    snapshot = path.read_bytes()
    (tmp_path / "killed.mcap").write_bytes(snapshot)
    c = read_log(tmp_path / "killed.mcap")
    assert c.truncated and len(c.records) == len(msgs)
    rec.close()
