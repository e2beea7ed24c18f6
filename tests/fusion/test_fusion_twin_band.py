"""The twin rule tests a band of radii: an object 0.8 m from the laser pallet on its camera
ray (the statistical tier's one false confirmation, seed 0) must look like a twin."""

import numpy as np

from calibration.file import default_calibration
from services.fusion.fuse import FusionConfig, band_twin_distance, twin_distance
from services.fusion.synthetic import true_pixel


def test_object_08m_along_the_camera_ray_is_a_twin_of_the_band_not_of_the_1m_circle():
    cal = default_calibration()
    cfg = FusionConfig()
    foot = np.asarray(cal.laser_T_camera, dtype=float)[:2]
    C = np.eye(2)[None] * 1.0  # 1 px: both identifications sharp
    missed_by_circle = 0
    for d in (2.0, 3.0, 4.0):
        p = np.array([[d, -0.5, 0.0]])
        ray = (p[0, :2] - foot) / np.linalg.norm(p[0, :2] - foot)
        for s in (0.8, -0.8):  # behind and in front of the laser pallet
            uv, _ = true_pixel(cal, [p[0, :2] + s * ray])
            band = band_twin_distance(p, C, uv[:1], C, cal, cfg)[0, 0]
            circle = twin_distance(p, C, uv[:1], C, cal, cfg, cfg.max_depth_ambiguity_m)[0, 0]
            assert band < cfg.threshold, (d, s, band)
            assert band <= circle
            missed_by_circle += circle >= cfg.threshold
    assert missed_by_circle == 6  # the 1 m circle alone would have let every one pass


def test_the_pallet_itself_is_not_its_own_twin():
    """A camera identification of the laser pallet itself stays far from every twin up to
    4 m (sharp identifications): the band costs no true pair inside the envelope there."""
    cal = default_calibration()
    cfg = FusionConfig()
    C = np.eye(2)[None] * 9.0  # 3 px
    for d in (1.5, 2.5, 3.5, 4.0):
        p = np.array([[d, 0.2, 0.0]])
        uv, _ = true_pixel(cal, [p[0, :2]])
        assert band_twin_distance(p, C, uv[:1], C, cal, cfg)[0, 0] >= cfg.threshold, d
