"""Fig. 5.12-style overlay draws both ellipses where the distributions are."""

import numpy as np

from calibration.file import default_calibration
from services.fusion.fuse import fuse
from services.fusion.plot import BLUE, RED, draw_fused
from services.fusion.synthetic import camera_id, laser_id, true_pixel


def test_overlay_draws_laser_red_and_camera_blue():
    cal = default_calibration()
    uv, z = true_pixel(cal, [[2.5, 0.3]])
    li = laser_id([2.5, 0.3, 0.0], np.diag([0.02, 0.02, 0.02]) ** 2, None)
    ci = camera_id(uv[0] + [40.0, 0.0], z[0], cal, np.eye(2) * 16.0, None)
    f = fuse([li], [ci], cal, 0, 0)
    img = draw_fused(np.zeros((768, 1024, 3), np.uint8), f)
    red = np.argwhere(np.all(img == RED, axis=2))
    blue = np.argwhere(np.all(img == BLUE, axis=2))
    assert len(red) > 20 and len(blue) > 20
    assert abs(red[:, 1].mean() - uv[0, 0]) < 60 and abs(blue[:, 1].mean() - uv[0, 0] - 40) < 15


def test_motion_chart_needs_the_split(tmp_path):
    from services.fusion.plot import motion_chart

    m = {"pallets_in_envelope": 10, "confirmed_ratio": 0.8, "confirmed_ratio_ci95": [0.5, 0.95]}
    tier = {**m, "by_motion": {"stationary": m, "moving": {**m, "confirmed_ratio": None,
                                                           "confirmed_ratio_ci95": None}}}
    f = motion_chart({"tiers": {"rendered": tier, "statistical": None}}, tmp_path)
    assert f is not None and f.stat().st_size > 1000
    assert motion_chart({"tiers": {"rendered": {"confirmed_ratio": 0.5}}}, tmp_path) is None
