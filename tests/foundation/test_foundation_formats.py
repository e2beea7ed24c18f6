"""File formats: Foxglove LaserScan JSON(L), ROS camera_info YAML, images — round trips
and strict readers (bad JSON, missing fields, length mismatch, NaN angles, no-return codes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forksight.errors import InputError
from forksight.formats import (
    LaserScan,
    intrinsics_from_dict,
    iter_scans_jsonl,
    read_image,
    read_intrinsics,
    read_scan,
    scan_from_dict,
    write_image,
    write_intrinsics,
    write_scan,
    write_scans_jsonl,
)
from forksight.sim.rig import default_intrinsics


def _scan(n=11, t_ns=1_500_000_123):
    r = np.linspace(1.0, 2.0, n)
    r[3] = np.nan
    return LaserScan(r, -0.5, 0.5, t_ns=t_ns, intensities=np.arange(n, dtype=float))


def _dict(**kw):
    d = _scan().to_dict()
    d.update(kw)
    return d


def test_scan_round_trip(tmp_path):
    s = _scan()
    p = tmp_path / "s.json"
    write_scan(s, p)
    raw = json.loads(p.read_text())
    assert raw["ranges"][3] is None  # writers write null for no return
    assert raw["timestamp"] == {"sec": 1, "nsec": 500_000_123}
    back = read_scan(p)
    np.testing.assert_allclose(back.ranges, s.ranges, equal_nan=True)
    np.testing.assert_allclose(back.angles, np.linspace(-0.5, 0.5, 11))
    np.testing.assert_allclose(back.intensities, s.intensities)
    assert back.t_ns == s.t_ns and back.id == s.id
    assert back.points().shape == (10, 2)


def test_jsonl_round_trip_and_line_numbers(tmp_path):
    p = tmp_path / "s.jsonl"
    write_scans_jsonl([_scan(t_ns=1), _scan(t_ns=2)], p)
    assert [s.t_ns for s in iter_scans_jsonl(p)] == [1, 2]
    p.write_text(p.read_text() + "{bad json\n")
    with pytest.raises(InputError, match=r"s\.jsonl:3: invalid JSON"):
        list(iter_scans_jsonl(p))


@pytest.mark.parametrize("value", [None, 0, 0.0, -1.0, "inf", "Infinity", "-inf", "nan"])
def test_no_return_encodings(value):
    d = _dict()
    d["ranges"][0] = value
    s = scan_from_dict(d)
    assert np.isnan(s.ranges[0]) and not s.valid[0]
    assert s.valid[1:].sum() == 9


def test_json_infinity_literal_is_no_return(tmp_path):
    p = tmp_path / "s.json"
    text = json.dumps(_dict()).replace("null", "Infinity", 1)
    p.write_text(text)
    assert np.isnan(read_scan(p).ranges[3])


@pytest.mark.parametrize(
    ("mutate", "msg"),
    [
        (lambda d: d.pop("ranges"), "missing field 'ranges'"),
        (lambda d: d.pop("timestamp"), "missing field 'timestamp'"),
        (lambda d: d.pop("start_angle"), "missing field 'start_angle'"),
        (lambda d: d.update(start_angle=float("nan")), "start_angle"),
        (lambda d: d.update(end_angle="x"), "end_angle"),
        (lambda d: d.update(end_angle=-1.0), "must be greater"),
        (lambda d: d.update(intensities=[1.0, 2.0]), "intensities has 2 values"),
        (lambda d: d.update(ranges=[1.0]), "at least 2"),
        (lambda d: d.update(ranges=[1.0, [2.0]]), r"ranges\[1\]"),
        (lambda d: d.update(ranges=[1.0, "abc"]), r"ranges\[1\]"),
        (lambda d: d.update(timestamp={"sec": 1}), "timestamp"),
    ],
)
def test_scan_reader_rejects(mutate, msg):
    d = _dict()
    mutate(d)
    with pytest.raises(InputError, match=msg):
        scan_from_dict(d, "f.json")


def test_read_scan_bad_files(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_scan(tmp_path / "missing.json")
    p = tmp_path / "bad.json"
    p.write_text('{"ranges": [1, 2')
    with pytest.raises(InputError, match="invalid JSON"):
        read_scan(p)
    p.write_text("[1, 2]")
    with pytest.raises(InputError, match="JSON object"):
        read_scan(p)
    # a NaN angle literal is valid JSON-with-constants but not a valid scan
    p.write_text(json.dumps(_dict()).replace('"start_angle": -0.5', '"start_angle": NaN'))
    with pytest.raises(InputError, match="start_angle"):
        read_scan(p)


def test_intrinsics_round_trip(tmp_path):
    cam = default_intrinsics()
    p = tmp_path / "camera.yaml"
    write_intrinsics(cam, p)
    back = read_intrinsics(p)
    assert (back.width, back.height) == (1024, 768)
    np.testing.assert_allclose(back.K, cam.K)
    np.testing.assert_allclose(back.D, cam.D)
    np.testing.assert_allclose(back.K_std, cam.K_std)
    np.testing.assert_allclose(back.D_std, cam.D_std)


@pytest.mark.parametrize(
    ("mutate", "msg"),
    [
        (lambda d: d.pop("camera_matrix"), "camera_matrix"),
        (lambda d: d.update(image_width=0), "positive"),
        (lambda d: d["camera_matrix"].update(data=[1.0] * 8), "3x3"),
        (lambda d: d.update(distortion_model="fisheye_x"), "not supported"),
        (lambda d: d["camera_matrix"]["data"].__setitem__(0, float("nan")), "finite"),
    ],
)
def test_intrinsics_reader_rejects(mutate, msg):
    d = default_intrinsics().to_dict()
    mutate(d)
    with pytest.raises(InputError, match=msg):
        intrinsics_from_dict(d)


def test_read_intrinsics_bad_yaml(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("image_width: [1,\n")
    with pytest.raises(InputError, match="invalid YAML"):
        read_intrinsics(p)


def test_images(tmp_path):
    img = np.zeros((6, 8, 3), np.uint8)
    img[2, 3] = (10, 20, 30)
    p = tmp_path / "i.png"
    write_image(img, p)
    np.testing.assert_array_equal(read_image(p, expect=(8, 6)), img)
    with pytest.raises(InputError, match="image is 8x6"):
        read_image(p, expect=(1024, 768))
    with pytest.raises(InputError, match="no such image"):
        read_image(tmp_path / "none.png")
    bad = tmp_path / "b.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(InputError, match="not a readable"):
        read_image(bad)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda d: d["camera_matrix"].update(rows="three"),
        lambda d: d["camera_matrix"].update(data="1 2 3"),
        lambda d: d.update(image_height=True),
    ],
)
def test_intrinsics_reader_rejects_odd_types(mutate):
    d = default_intrinsics().to_dict()
    mutate(d)
    with pytest.raises(InputError):
        intrinsics_from_dict(d)


def test_scan_reader_rejects_non_numeric_intensities():
    d = _dict()
    d["intensities"][0] = "bright"
    with pytest.raises(InputError, match="intensities"):
        scan_from_dict(d)
