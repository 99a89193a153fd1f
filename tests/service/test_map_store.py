"""The map on disk: a round trip keeps everything, a damaged map is refused with what is wrong."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from factors.graph import TargetEdge, TargetGraph, TargetNode
from factors.measurements import REFERENCE, NodeKey, NodeKind, PosePrior, robot, target
from frontend.calibration import TiltCalibration
from frontend.camera import PinholeCamera
from service import cli
from service.map_service import keyframe_key, map_priors
from service.map_store import (
    MAP_FORMAT_VERSION,
    MapError,
    MapSource,
    StoredKeyframe,
    StoredMap,
    load_map,
    map_from_mission,
    save_map,
)
from service.mission.reloc import Keyframe
from service.mission.roommap import RoomMap


def _image(seed: int, shape=(48, 64)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def _graph() -> TargetGraph:
    cov = ((4e-4, 1e-5, 0.0), (1e-5, 5e-4, 2e-6), (0.0, 2e-6, 1e-4))
    nodes = (TargetNode(1, 1.0, 0.5, 0.3, cov), TargetNode(2, -0.7, 1.25, -2.0, cov), TargetNode(3, 2.0, 2.0, 3.1, cov))
    edges = (TargetEdge.from_pose_cov(1, 2, (-1.1, 0.9, -2.3), np.diag([0.01, 0.02, 0.003])),
             TargetEdge.from_pose_cov(1, 3, (1.2, 1.0, 2.8), np.diag([0.02, 0.01, 0.002])),
             TargetEdge.failed(2, 3))
    return TargetGraph(nodes=nodes, edges=edges)


def _room() -> RoomMap:
    rng = np.random.default_rng(3)
    free = rng.random((20, 15)) < 0.6
    return RoomMap(walls=np.array([[0.0, 0.0, 2.0, 0.0], [2.0, 0.0, 2.0, 1.5]]), obstacle_points=rng.random((5, 2)),
                   free=free, occupied=~free, origin_x_m=-1.05, origin_y_m=-0.55, resolution_m=0.1,
                   points=rng.random((30, 3)), unknown=rng.random((20, 15)) < 0.1, evidence=None)


def _stored() -> StoredMap:
    kf_cov = tuple(tuple(float(v) for v in r) for r in np.diag([1e-4, 2e-4, 1e-5]))
    keyframes = (StoredKeyframe(REFERENCE, (0.0, 0.0, 0.0), kf_cov, _image(10)),
                 StoredKeyframe(robot(7), (0.4, -0.2, 1.5), kf_cov, _image(11)),
                 StoredKeyframe(robot(31), (1.4, 0.8, -0.5), kf_cov, _image(12)))
    tilt = TiltCalibration(True, "", math.radians(3.0), math.radians(-1.0), np.array([0.0, -1.0, 0.05]) /
                           math.hypot(1.0, 0.05), 18, 3, 1e-4, math.radians(0.2))
    return StoredMap(graph=_graph(), target_images={1: _image(1), 2: _image(2), 3: _image(3)}, keyframes=keyframes,
                     room=_room(), camera=PinholeCamera(width_px=64, height_px=48, fx_px=50.0, fy_px=50.0,
                                                        pitch_rad=0.01),
                     tilt=tilt, source=MapSource("small", 4, "realistic", "r1", "2026-12-23T19:00:00Z"))


def _assert_same(a: StoredMap, b: StoredMap) -> None:
    assert b.graph == a.graph
    assert b.graph.to_dict() == a.graph.to_dict()
    assert sorted(b.target_images) == sorted(a.target_images)
    for tid, img in a.target_images.items():
        assert np.array_equal(b.target_images[tid], img)
    assert [k.key for k in b.keyframes] == [k.key for k in a.keyframes]
    for ka, kb in zip(a.keyframes, b.keyframes):
        assert kb.pose_xyt == ka.pose_xyt and kb.covariance == ka.covariance
        assert np.array_equal(kb.image, ka.image)
    for n in ("walls", "obstacle_points", "free", "occupied", "points", "unknown"):
        x, y = getattr(a.room, n), getattr(b.room, n)
        assert x.dtype == y.dtype and np.array_equal(x, y), n
    assert b.room.evidence is None
    assert (b.room.origin_x_m, b.room.origin_y_m, b.room.resolution_m) == (-1.05, -0.55, 0.1)
    assert b.camera == a.camera
    assert b.source == a.source
    assert b.tilt.pitch_rad == pytest.approx(a.tilt.pitch_rad, abs=1e-12)
    assert b.tilt.roll_rad == pytest.approx(a.tilt.roll_rad, abs=1e-12)


def test_round_trip_keeps_graph_images_room_camera_and_tilt(tmp_path):
    stored = _stored()
    p = save_map(tmp_path / "map", stored)
    back = load_map(p)
    _assert_same(stored, back)
    assert back.format_version == MAP_FORMAT_VERSION and back.path == p
    # saving what was loaded writes the same image files, byte for byte
    q = save_map(tmp_path / "again", back)
    for f in sorted(p.rglob("*.png")):
        assert (q / f.relative_to(p)).read_bytes() == f.read_bytes(), f
    assert len(list(p.rglob("*.png"))) == 6
    assert (p / "graph.json").read_text() == (q / "graph.json").read_text()


def test_saving_over_a_map_replaces_it_whole(tmp_path):
    first = _stored()
    save_map(tmp_path / "map", first)
    second = StoredMap(graph=TargetGraph(nodes=first.graph.nodes[:2], edges=first.graph.edges[:1]),
                       target_images={1: _image(5), 2: _image(6)}, keyframes=first.keyframes[:1], room=None,
                       camera=first.camera)
    save_map(tmp_path / "map", second)
    back = load_map(tmp_path / "map")
    assert back.graph == second.graph and back.room is None and back.tilt is None
    assert np.array_equal(back.target_images[1], _image(5))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["map"]  # no temporary or old directory left
    assert not (tmp_path / "map" / "targets" / "3.png").exists()


@pytest.fixture
def saved(tmp_path) -> Path:
    return save_map(tmp_path / "map", _stored())


def _refused(path: Path) -> str:
    with pytest.raises(MapError) as e:
        load_map(path)
    return str(e.value)


def _edit_manifest(p: Path, **changes) -> None:
    man = json.loads((p / "manifest.json").read_text())
    man.update(changes)
    (p / "manifest.json").write_text(json.dumps(man))


@pytest.mark.parametrize("version", [0, 2])
def test_other_format_versions_are_refused(saved, version):
    _edit_manifest(saved, format_version=version)
    assert _refused(saved) == f"map {saved}: map format {version} is not supported (this visnav reads 1)"


def test_truncated_manifest_is_refused(saved):
    text = (saved / "manifest.json").read_text()
    (saved / "manifest.json").write_text(text[:20])
    assert _refused(saved).startswith(f"map {saved}: manifest.json is not valid JSON (")


def test_truncated_manifest_message_names_the_place(saved):
    (saved / "manifest.json").write_text('{"format_version": 1, "graph": ')
    assert _refused(saved) == (f"map {saved}: manifest.json is not valid JSON "
                               "(Expecting value: line 1 column 32 (char 31))")


def test_truncated_graph_is_refused(saved):
    (saved / "graph.json").write_text('{"version": 1, "nodes": [')
    assert _refused(saved) == (f"map {saved}: graph.json is not valid JSON "
                               "(Expecting value: line 1 column 26 (char 25))")


def test_missing_manifest_and_directory(saved, tmp_path):
    assert _refused(tmp_path / "nowhere") == f"map {tmp_path / 'nowhere'}: no such map directory"
    (saved / "manifest.json").unlink()
    assert _refused(saved) == f"map {saved}: missing file manifest.json"


def test_no_format_version_is_refused(saved):
    man = json.loads((saved / "manifest.json").read_text())
    del man["format_version"]
    (saved / "manifest.json").write_text(json.dumps(man))
    assert _refused(saved) == f"map {saved}: manifest.json has no format_version"


def test_missing_keyframe_image_is_refused(saved):
    (saved / "keyframes" / "x7.png").unlink()
    assert _refused(saved) == f"map {saved}: missing file keyframes/x7.png"


def test_image_that_does_not_decode_is_refused(saved):
    (saved / "targets" / "2.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    assert _refused(saved) == f"map {saved}: targets/2.png does not decode as an image"


def test_corrupt_room_map_is_refused(saved):
    (saved / "room.npz").write_bytes(b"PK\x03\x04 not a zip")
    assert _refused(saved).startswith(f"map {saved}: room.npz is not a readable room map (")


def test_graph_target_without_image_is_refused(saved):
    man = json.loads((saved / "manifest.json").read_text())
    man["targets"] = [t for t in man["targets"] if t["id"] != 3]
    (saved / "manifest.json").write_text(json.dumps(man))
    assert _refused(saved) == f"map {saved}: graph target(s) 3 have no image in manifest.json"


def test_file_names_outside_the_map_are_refused(saved):
    man = json.loads((saved / "manifest.json").read_text())
    man["keyframes"][0]["image"] = "../elsewhere.png"
    (saved / "manifest.json").write_text(json.dumps(man))
    assert _refused(saved) == f"map {saved}: manifest.json: bad file name '../elsewhere.png'"


def test_a_bad_update_record_is_refused(saved):
    _edit_manifest(saved, updates=[{"utc": "2026-12-23T23:00:00Z", "edges_remeasured": "1-2"}])
    assert _refused(saved) == (f"map {saved}: manifest.json: bad update record "
                               '{"utc": "2026-12-23T23:00:00Z", "edges_remeasured": "1-2"}')
    _edit_manifest(saved, updates={"utc": "x"})
    assert _refused(saved) == f"map {saved}: manifest.json: updates must be a list of records"


def test_serve_refuses_a_bad_map_in_one_line(saved, capsys):
    _edit_manifest(saved, format_version=0)
    assert cli.main(["serve", "--map", str(saved)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"visnav serve: map {saved}: map format 0 is not supported (this visnav reads 1)"]


class _Result:
    def __init__(self, graph, room):
        self.graph, self.room = graph, room
        self.reference_key, self.reference_image = REFERENCE, _image(20)
        self.keyframes = (Keyframe(robot(0), features=None, image=self.reference_image),  # the same image as R
                          Keyframe(robot(3), features=None, image=_image(21)),
                          Keyframe(robot(4), features=None, image=None),  # kept without its image
                          Keyframe(robot(5), features=None, image=_image(22)),  # the estimator lost it
                          Keyframe(robot(3), features=None, image=_image(21)))  # twice


def test_map_from_mission_keeps_the_estimated_keyframes_with_images():
    cov = np.diag([1e-4, 1e-4, 1e-6])
    est = {REFERENCE: (np.zeros(3), cov), robot(0): (np.zeros(3), cov), robot(3): (np.array([0.5, 0.1, 0.2]), cov),
           robot(4): (np.ones(3), cov)}
    stored = map_from_mission(_Result(_graph(), _room()), {1: _image(1), 2: _image(2), 3: _image(3)},
                              PinholeCamera(), est.get)
    assert [k.key for k in stored.keyframes] == [REFERENCE, robot(3)]
    assert stored.keyframes[1].pose_xyt == (0.5, 0.1, 0.2)
    assert np.array_equal(stored.keyframes[1].image, _image(21))
    with pytest.raises(MapError, match="no target graph"):
        map_from_mission(_Result(None, None), {}, PinholeCamera(), est.get)


def test_served_map_holds_targets_and_keyframes_at_their_stored_poses():
    stored = _stored()
    priors = map_priors(stored)
    by_key = {p.key: p for p in priors}
    assert all(isinstance(p, PosePrior) for p in priors)
    assert set(by_key) == {target(1), target(2), target(3), NodeKey(NodeKind.REFERENCE, 2),
                           NodeKey(NodeKind.REFERENCE, 3)}  # the reference image stays R, anchored already
    assert (by_key[target(2)].x_m, by_key[target(2)].y_m, by_key[target(2)].theta_rad) == (-0.7, 1.25, -2.0)
    assert by_key[NodeKey(NodeKind.REFERENCE, 3)].x_m == 1.4
    assert keyframe_key(REFERENCE, 0) == REFERENCE and keyframe_key(robot(7), 1) == NodeKey(NodeKind.REFERENCE, 2)


def test_add_target_stores_the_image_unplaced(saved, tmp_path):
    from service.map_targets import add_target, unplaced_targets

    img = _image(40)
    f = tmp_path / "t7.png"
    from service.messages.images import encode_image

    f.write_bytes(encode_image(img))
    back = add_target(saved, 7, f)
    assert unplaced_targets(back) == [7]
    assert np.array_equal(back.target_images[7], img)
    assert back.graph == _stored().graph  # nothing else changed
    assert sorted(x.name for x in saved.parent.iterdir()) == ["map", "t7.png"]  # no temporary directory left


def test_add_target_refusals(saved, tmp_path, capsys):
    from service.messages.images import encode_image

    f = tmp_path / "t.png"
    f.write_bytes(encode_image(_image(41)))
    assert cli.main(["add-target", "--map", str(saved), "--id", "2", "--image", str(f)]) == 2
    assert capsys.readouterr().err.strip() == f"visnav add-target: map {saved}: target 2 is already in the map"
    big = tmp_path / "big.png"
    big.write_bytes(encode_image(_image(42, (60, 80))))
    assert cli.main(["add-target", "--map", str(saved), "--id", "9", "--image", str(big)]) == 2
    assert capsys.readouterr().err.strip() == (f"visnav add-target: image {big} is 80x60 px; the map's camera "
                                               "takes 64x48")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    assert cli.main(["add-target", "--map", str(saved), "--id", "9", "--image", str(bad)]) == 2
    assert capsys.readouterr().err.strip() == f"visnav add-target: image {bad} does not decode as an image"
    assert cli.main(["add-target", "--map", str(saved), "--id", "9", "--image", str(tmp_path / "no.png")]) == 2
    assert capsys.readouterr().err.strip() == f"visnav add-target: image {tmp_path / 'no.png'}: no such file"
    assert sorted(load_map(saved).target_images) == [1, 2, 3]


class _EstimateCtx:
    """The two queries `extend_graph` makes, answered from fixed numbers."""

    def __init__(self, poses: dict, relatives: dict):
        self.poses, self.relatives = poses, relatives

    def estimate(self, key):
        return self.poses.get(key)

    def relative(self, a, b):
        return self.relatives.get((a, b))


def test_extend_graph_keeps_the_stored_edges_and_adds_the_new_ones():
    from service.map_targets import extend_graph

    g = _graph()
    cov = np.diag([1e-3, 2e-3, 3e-4])
    ctx = _EstimateCtx({target(5): (np.array([3.0, -1.0, 0.5]), cov)},
                       {(target(1), target(5)): (np.array([2.0, -1.5, 0.2]), 2 * cov)})
    grown = extend_graph(ctx, g, [5], {(1, 5)}, {(3, 5)})
    assert grown.nodes[:3] == g.nodes and grown.edges[:3] == g.edges  # the stored ones, untouched
    n5 = grown.node(5)
    assert (n5.x_m, n5.y_m, n5.theta_rad) == (3.0, -1.0, 0.5)
    assert np.allclose(n5.covariance_matrix, cov)
    e15 = grown.edge(1, 5)
    assert e15.ok and np.allclose(e15.relative_pose_xyt, [2.0, -1.5, 0.2]) and np.allclose(e15.covariance, 2 * cov)
    assert not grown.edge(3, 5).ok
    assert grown.edge(2, 5) is None  # never driven
    assert grown.shortest_path(2, 5).target_ids == (2, 1, 5)


def test_a_room_copy_shares_no_state_with_the_stored_map():
    from service.map_targets import room_copy

    room = _room()
    copy = room_copy(room)
    copy.free[0, 0] = not room.free[0, 0]
    copy.futile_bumps_m.append((1.0, 1.0))
    copy.closed_passages.append(np.array([[1, 1]]))
    assert copy.free[0, 0] != room.free[0, 0] and room.futile_bumps_m == [] and room.closed_passages == []
