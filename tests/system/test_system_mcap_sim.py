"""MCAP sink/reader round trip (no processes) and the simulated AGV's ground-truth outcome."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from forksight.bus import codec
from forksight.bus.mcap_io import McapSink, read_native
from forksight.bus.qos import Msg
from forksight.errors import InputError
from forksight.formats import LaserScan
from forksight.geometry import Pose2
from forksight.messages import CameraImage, Decision, Odometry, PickDecision, Timestamp
from forksight.sim.agv_service import fleet_world, pick_outcome

KEY = "forksight/s/agv/a1"


def _msgs():
    rng = np.random.default_rng(0)
    r = rng.uniform(0.5, 5, 50)
    r[[3, 7]] = np.nan
    scan = LaserScan(ranges=np.round(r, 5), start_angle=-1.0, end_angle=1.0, t_ns=123_000_000_001)
    data, enc = codec.encode_scan(scan)
    yield Msg(f"{KEY}/sensor/scan", data, str(enc), None, "PUT"), scan
    meta = CameraImage(width=4, height=2, format="png", timestamp=Timestamp.from_ns(5))
    img, enc, att = codec.encode_image(meta, b"\x89PNG-not-really")
    yield Msg(f"{KEY}/sensor/image", img, str(enc), att, "PUT"), (meta, img)
    o = Odometry(
        pose=(1.0, 2.0, 0.5), covariance=np.eye(3).tolist(), timestamp=Timestamp.from_ns(9)
    )
    data, enc = codec.encode_model(o)
    yield Msg(f"{KEY}/sensor/odom", data, str(enc), None, "PUT"), o


def test_sink_round_trip_and_foxglove_schemas(tmp_path):
    p = tmp_path / "r.mcap"
    sink = McapSink(p)
    expected = list(_msgs())
    for m, _ in expected:
        sink.add(m)
    sink.close()
    native = {k: (s, d) for k, s, d, _ in read_native(p)}
    schema, data = native[f"{KEY}/sensor/scan"]
    assert schema == "foxglove.LaserScan"
    back = codec.decode_scan(data)
    scan = expected[0][1]
    assert back.id == scan.id and back.t_ns == scan.t_ns
    np.testing.assert_array_equal(np.isnan(back.ranges), np.isnan(scan.ranges))
    np.testing.assert_allclose(
        back.ranges[~np.isnan(back.ranges)], scan.ranges[~np.isnan(scan.ranges)]
    )
    schema, data = native[f"{KEY}/sensor/image"]
    assert schema == "foxglove.CompressedImage"
    d = json.loads(data)
    import base64

    meta, img = expected[1][1]
    assert (
        base64.b64decode(d["data"]) == img and d["meta"]["id"] == meta.id and d["format"] == "png"
    )
    assert native[f"{KEY}/sensor/odom"][0] == "forksight.Odometry"
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    names = {s.name for s in summary.schemas.values()}
    assert {"foxglove.LaserScan", "foxglove.CompressedImage", "foxglove.FrameTransform"} <= names
    topics = {c.topic for c in summary.channels.values()}
    assert "/tf/a1" in topics


def test_read_native_rejects_garbage(tmp_path):
    p = tmp_path / "bad.mcap"
    p.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError):
        read_native(p)
    with pytest.raises(InputError):
        read_native(tmp_path / "missing.mcap")


def _decision(ref) -> PickDecision:
    return PickDecision(request_id="r", decision=Decision.PICK, reference_pose=ref)


def test_pick_outcome_from_ground_truth():
    scene = fleet_world(1)
    p = scene.pallets[0].pose
    vehicle = p.compose(Pose2(-3.0, 0.0, 0.0))  # 3 m in front of the face, square
    exact = vehicle.inverse().compose(p).as_array()  # the true face pose in the vehicle frame
    assert pick_outcome(scene, vehicle, _decision(tuple(exact)))[0] == "picked"
    small = vehicle.inverse().compose(p.compose(Pose2(0.0, 0.02, np.deg2rad(0.5)))).as_array()
    assert pick_outcome(scene, vehicle, _decision(tuple(small)))[0] == "picked"
    # 9 cm sideways: a tine lands on a block (EPAL fork clearance is about ±5 cm)
    off = vehicle.inverse().compose(p.compose(Pose2(0.0, 0.09, 0.0))).as_array()
    assert pick_outcome(scene, vehicle, _decision(tuple(off)))[0] == "impact"
    # 4° yaw error over 1.15 m tines: impact as well
    rot = vehicle.inverse().compose(p.compose(Pose2(0.0, 0.0, np.deg2rad(4.0)))).as_array()
    assert pick_outcome(scene, vehicle, _decision(tuple(rot)))[0] == "impact"
    # nothing there
    far = vehicle.inverse().compose(p.compose(Pose2(0.0, 1.4, 0.0))).as_array()
    assert pick_outcome(scene, vehicle, _decision(tuple(far)))[0] == "no_pallet_found"
    assert pick_outcome(scene, vehicle, _decision(None))[0] == "aborted"
