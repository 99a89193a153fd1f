"""Messages: round trips for every type, schemas Foxglove recognises, and every refusal reason."""

from __future__ import annotations

import base64
import json
import math

import numpy as np
import pytest
from service_samples import HDR, gray, sample_messages

from service import messages as m

ALL = sample_messages()


@pytest.mark.parametrize("msg", ALL,
                         ids=lambda x: type(x).__name__ + (x.kind if isinstance(x, m.MeasurementMsg) else ""))
def test_round_trip_every_message(msg):
    payload = m.encode(msg)
    back = m.decode(payload, type(msg), robot_id="r1")
    assert back == msg
    assert m.decode(payload) == msg  # by schema name alone
    assert json.loads(payload)["schema"] == msg.SCHEMA
    assert msg.SCHEMA.startswith("visnav.") and msg.SCHEMA.rsplit(".", 1)[-1].startswith("v")


def test_every_message_type_has_a_sample_and_a_topic():
    assert {type(x) for x in ALL} == set(m.MESSAGE_TYPES)
    carried = {spec.message for spec in m.TOPICS}
    assert carried == set(m.MESSAGE_TYPES)


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_json_schema_lists_every_field(cls):
    s = m.json_schema(cls)
    import dataclasses

    for f in dataclasses.fields(cls):
        assert f.name in s["properties"]
    assert m.log_schema_name(cls) == (cls.FOXGLOVE or cls.SCHEMA)


def test_foxglove_fields():
    img = ALL[0]
    d = json.loads(m.encode(img))
    assert base64.b64decode(d["data"]) == img.data and d["format"] == "jpeg"
    assert d["timestamp"] == {"sec": HDR["stamp_ns"] // 10**9, "nsec": HDR["stamp_ns"] % 10**9}
    est = next(x for x in ALL if isinstance(x, m.PoseEstimate))
    q = json.loads(m.encode(est))["pose"]["orientation"]
    assert math.isclose(2 * math.atan2(q["z"], q["w"]), est.theta_rad)
    g = json.loads(m.encode(next(x for x in ALL if isinstance(x, m.TargetGraphMsg))))
    assert len(g["entities"][0]["arrows"]) == 2 and len(g["entities"][0]["lines"][0]["points"]) == 2


def test_image_pixels_survive_png():
    img = gray(seed=3)
    msg = m.CameraImage(**HDR, camera_id="cam0", pose_index=0, command_id=1, format=m.ImageFormat.PNG,
                        width_px=img.shape[1], height_px=img.shape[0], data=m.encode_image(img))
    np.testing.assert_array_equal(m.decode(m.encode(msg)).to_array(), img)


def _odo_dict(**changes):
    odo = next(x for x in ALL if isinstance(x, m.Odometry))
    d = json.loads(m.encode(odo))
    d.update(changes)
    return d


@pytest.mark.parametrize("payload, reason", [
    (b"\x00\xff garbage", "not_json"),
    (b"[1, 2, 3]", "not_json"),
    (json.dumps(_odo_dict(schema="visnav.Command.v1")).encode(), "wrong_schema"),
    (json.dumps(_odo_dict(schema="visnav.Odometry.v0")).encode(), "wrong_schema"),
    (json.dumps(_odo_dict(beta_rad=float("nan"))).encode(), "non_finite"),
    (json.dumps(_odo_dict(dist_m=float("inf"))).encode(), "non_finite"),
    (json.dumps(_odo_dict(sigma_dist_m=-0.1)).encode(), "bad_sigma"),
    (json.dumps(_odo_dict(sigma_beta_rad=0.0)).encode(), "bad_sigma"),
    (json.dumps(_odo_dict(seq=-1)).encode(), "bad_field"),
    (json.dumps(_odo_dict(seq="7")).encode(), "bad_field"),
    (json.dumps(_odo_dict(robot_id="r2")).encode(), "unknown_robot"),
    (json.dumps({k: v for k, v in _odo_dict().items() if k != "dist_m"}).encode(), "bad_field"),
    (b"{" * 100_000, "not_json"),
    (b" " * (m.MAX_PAYLOAD_BYTES + 1), "too_large"),
])
def test_decode_refuses_with_reason(payload, reason):
    with pytest.raises(m.MessageError) as e:
        m.decode(payload, m.Odometry, robot_id="r1")
    assert e.value.reason == reason, str(e.value)


def test_decode_refuses_bad_covariance_and_measurements():
    est = json.loads(m.encode(next(x for x in ALL if isinstance(x, m.PoseEstimate))))
    est["covariance"] = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]
    with pytest.raises(m.MessageError) as e:
        m.decode(json.dumps(est).encode(), m.PoseEstimate)
    assert e.value.reason == "bad_covariance"
    meas = json.loads(m.encode(next(x for x in ALL if isinstance(x, m.MeasurementMsg))))
    meas["measurement"]["sigma_dist_m"] = -1.0
    with pytest.raises(m.MessageError) as e:
        m.decode(json.dumps(meas).encode(), m.MeasurementMsg)
    assert e.value.reason == "bad_sigma"
    meas["measurement"] = {"type": "teleport"}
    with pytest.raises(m.MessageError, match="unknown measurement type"):
        m.decode(json.dumps(meas).encode(), m.MeasurementMsg)
    img = json.loads(m.encode(ALL[0]))
    img["data"] = base64.b64encode(b"not an image").decode()
    with pytest.raises(m.MessageError) as e:
        m.decode(json.dumps(img).encode(), m.CameraImage)
    assert e.value.reason == "bad_image"


def test_camera_info_carries_planar_motion_and_refuses_a_non_bool():
    info = next(x for x in ALL if isinstance(x, m.CameraInfo))
    back = m.decode(m.encode(info), m.CameraInfo)
    assert back.planar_motion is False and back.to_camera().planar_motion is False
    d = json.loads(m.encode(info))
    del d["planar_motion"]  # a log from before the field: planar
    assert m.decode(json.dumps(d).encode(), m.CameraInfo).planar_motion is True
    d["planar_motion"] = "no"
    with pytest.raises(m.MessageError) as e:
        m.decode(json.dumps(d).encode(), m.CameraInfo)
    assert e.value.reason == "bad_field"


def test_nan_never_encoded():
    st = m.NodeStatus(**HDR, node="x", state=m.NodeState.RUNNING, info={"a": 1.0})
    object.__setattr__(st, "info", {"a": float("nan")})
    with pytest.raises(m.MessageError):
        m.encode(st)


def test_sequence_tracker_drops_duplicates_counts_gaps():
    t = m.SequenceTracker()
    assert [t.accept("k", "p", s) for s in (0, 1, 1, 0, 4, 5)] == [True, True, False, False, True, True]
    assert (t.duplicates, t.gaps, t.missing) == (2, 1, 2)
    assert t.accept("k", "other-publisher", 0)  # a restarted node has a new publisher name


def test_topic_table():
    assert m.spec_for_key("visnav/r1/meas/mission").message is m.MeasurementMsg
    assert m.spec_for_key("visnav/r1/status/driver").message is m.NodeStatus
    assert m.spec_for_key("visnav/r1/camera/image").reliable is False
    assert m.spec_for_key("visnav/r1/camera/capture").reliable is True
    assert m.spec_for_key("visnav/r1/nothing") is None
    assert m.spec_for_key("other/r1/cmd") is None
