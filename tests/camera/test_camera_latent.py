"""Positive placement (centred, latent) and localisation negatives of the training code."""

from __future__ import annotations

import numpy as np

from services.camera.hog import Level
from services.camera.train import (
    FILTER_CELLS,
    OBJECT_CELLS,
    Sample,
    _loc_negative,
    _negative_ok,
    positive_windows,
)

FH, FW = FILTER_CELLS


def _sample(box: tuple[float, float, float, float]) -> Sample:
    b = np.array([box], float)
    c = 0.5 * (b[:, :2] + b[:, 2:])
    return Sample(np.zeros((10, 10), np.uint8), b, c, c, np.array([3.0]), np.array([0.0]), 0,
                  {"_ignore_boxes": []})


def _level(rng: np.random.Generator, h: int = 30, w: int = 60) -> Level:
    return Level(1.0, rng.normal(size=(h, w, 31)).astype(np.float32))


def test_centred_positive_is_the_window_whose_object_box_is_the_face_box():
    rng = np.random.default_rng(0)
    lv = _level(rng)
    top, left, bottom, right = OBJECT_CELLS
    x, y = 7, 5  # window at cell (y, x): object box in pixels (scale 1, 8-px cells)
    box = (8 * (x + 1 + left) - 0.5, 8 * (y + 1 + top) - 0.5,
           8 * (x + 1 + right) - 0.5, 8 * (y + 1 + bottom) - 0.5)
    got = positive_windows([lv], _sample(box), FILTER_CELLS, n_levels=1)
    assert len(got) == 1
    np.testing.assert_array_equal(got[0], lv.features[y:y + FH, x:x + FW].reshape(-1))


def test_latent_placement_picks_the_best_scoring_nearby_window():
    rng = np.random.default_rng(1)
    lv = _level(rng)
    top, left, bottom, right = OBJECT_CELLS
    x, y = 7, 5
    box = (8 * (x + 1 + left) - 0.5, 8 * (y + 1 + top) - 0.5,
           8 * (x + 1 + right) - 0.5, 8 * (y + 1 + bottom) - 0.5)
    target = lv.features[y:y + FH, x + 1:x + 1 + FW].reshape(-1)  # one cell to the right
    w = target / np.linalg.norm(target)  # a filter that likes exactly that window
    got = positive_windows([lv], _sample(box), FILTER_CELLS, n_levels=1, weights=w, shift=1,
                           min_iou=0.7)
    np.testing.assert_array_equal(got[0], target)
    # a window 1 cell down overlaps the 4-cell-high face by IoU 0.6 < 0.7: never picked
    down = lv.features[y + 1:y + 1 + FH, x:x + FW].reshape(-1)
    got = positive_windows([lv], _sample(box), FILTER_CELLS, n_levels=1,
                           weights=down / np.linalg.norm(down), shift=1, min_iou=0.7)
    assert not np.array_equal(got[0], down)


def test_localisation_negatives_are_anisotropic():
    gt = np.array([[100.0, 100.0, 320.0, 140.0]])  # 220 × 40 px face
    shifted = np.array([
        [100.0, 100.0, 320.0, 140.0],  # the face itself
        [110.0, 100.0, 330.0, 140.0],  # 10 px right: 4.5 % of the width → not a negative
        [100.0, 110.0, 320.0, 150.0],  # 10 px down: 25 % of the height → negative
        [140.0, 100.0, 360.0, 140.0],  # 40 px right: 18 % of the width → negative
        [80.0, 96.0, 340.0, 144.0],    # 18 % larger → not a negative
        [60.0, 92.0, 360.0, 148.0],    # 36 % larger → negative
    ])
    got = _loc_negative(shifted, gt, (0.12, 0.2, 1.25))[:, 0]
    np.testing.assert_array_equal(got, [False, False, True, True, False, True])
    s = _sample(tuple(gt[0]))
    ok_iou = _negative_ok(shifted, s, 0.5)
    ok_loc = _negative_ok(shifted, s, 0.5, (0.12, 0.2, 1.25))
    assert not ok_iou[2] and ok_loc[2]  # IoU 0.6: only the localisation rule makes it negative
    assert not ok_loc[0] and not ok_loc[1]


def test_latent_per_level_keeps_one_window_per_level():
    rng = np.random.default_rng(2)
    top, left, bottom, right = OBJECT_CELLS
    lvs = [Level(s, rng.normal(size=(40, 80, 31)).astype(np.float32))
           for s in (1.0, 2.0 ** -0.1, 2.0 ** -0.2)]
    x, y = 7, 5
    box = (8 * (x + 1 + left) - 0.5, 8 * (y + 1 + top) - 0.5,
           8 * (x + 1 + right) - 0.5, 8 * (y + 1 + bottom) - 0.5)
    w = rng.normal(size=FH * FW * 31).astype(np.float32)
    best = positive_windows(lvs, _sample(box), FILTER_CELLS, n_levels=3, weights=w)
    per = positive_windows(lvs, _sample(box), FILTER_CELLS, n_levels=3, weights=w,
                           per_level=True)
    assert len(best) == 1 and len(per) == 3
    assert any(np.array_equal(best[0], p) for p in per)  # the overall best is one of them
    assert float(best[0] @ w) >= max(float(p @ w) for p in per) - 1e-4
