# Simulated AGV camera (forksight.sim.rig.default_intrinsics) + pallet detector settings.
# pallet_detector: roi [v0, v1] rows (null = full frame), image_scale 0.5–1.0 (thesis),
# rejection thresholds (thesis §3.2.3.1); threshold / correction (eq. 5.10) / cov_scale
# default to the values fitted with the model (see docs/qualification/camera_training.md).
# low_light_mean / low_light_blur: frames darker than this mean grey level are denoised
# (Gaussian σ px) before the HOG pyramid; chosen on the control set (camera_training.md):
# σ 2 → 3 px found 3 more of 32 low-light control pallets, σ 4 gave clutter false accepts.
# per_octave / fusion_octaves: 15 pyramid levels per octave and the eq. 3.2 product over the
# levels within ±0.8 octave of a detection — chosen on the control set (camera_training.md):
# more multiplied level maps give the sharper eq. 3.3 map the 50 % ellipse test needs.
# threshold, correction, cov_scale and the appearance offset regressor come from the model
# (fitted on control images drawn like the evaluation's, inside the thesis envelope
# 1.5–4 m / ±15°); offset_regressor: false switches the regressor off (eq. 5.10 only).
# backlight_model: backlit frames (≥ backlight_min_fraction of the pixels at grey ≥
# backlight_level: the open door the exposure metered on) are scored by this second filter,
# trained on backlit pallets and calibrated on backlit control frames; the main model is
# calibrated on the other frames (services/camera/gate.py, camera_training.md, eighth round).
# low_light_model (null): the same for dark frames — measured, not adopted.
# burst_frames: a dark frame taken while the vehicle stands still is identified on the mean
# of the last 3 still frames (services/camera/burst.py; noise / √3), with the σ scale the
# model fitted for dark bursts (`forksight train camera-burst`); 1 = single frames only.
# verifier_model: a second stage (services/camera/verifier.py, tenth round): the root filter
# proposes candidates down to score −1.0; one that passes the thesis's shape tests is
# accepted when a linear SVM on its root window and score-map shape reaches its frame
# class's threshold (fitted on calibration clutter, `forksight train camera-verifier`).
# Single dark frames keep the root threshold. null = root thresholds only.
# verifier_floor: 0.0 — the verifier sees only candidates the root filter itself scores
# positive (its SVM's boundary), so it raises the bar and never lowers it below 0 (eleventh
# round: a clutter plank stack at root −0.40 reached the verifier's threshold; 3 of 3,769
# calibration faces score below 0). null = down to the verifier file's proposal (−1.0).
# offset_model: the appearance offset regressors (offset.py) refitted per light (lit, dark,
# backlit) on 6,618 of the deployed detector's own accepted windows, with the peak's shift
# from its box centre as an extra feature (services/camera/offset_fit.py, eleventh round,
# `forksight train camera-offset`); null = the filter files' own regressors.
# covariance_model: the σ scale of each frame class refitted on the deployed pipeline
# (services/camera/covariance_fit.py, `forksight train camera-covariance`); null = the
# filter files' scales. Refitted in the twelfth round on 13,000 calibration scenes (10,000 in
# the evaluation's mix + 3,000 dark; 12,304 faces) instead of 4,000.
# ground_model: the ground-plane check (services/camera/ground.py, twelfth round): a box
# whose height does not match the height its centre row implies for a pallet face on the
# floor (camera 0.50 m over the floor, pitched 10° down: the simulator rig) is rejected;
# limits −0.273 / +0.238 in log height around the median of 3,991 faces over the operating
# range (1–6 m, ±30°; 0 outside), widened by 2 × 0.2° pitch uncertainty propagated to each
# box (`forksight train camera-ground`). null = off (pallets on racks or on other
# pallets); refit for another mounting.
# openings_model: the fork-pocket check (services/camera/openings.py, thirteenth round): a
# box whose pocket band (15–55 % of its height from the bottom) shows no contrast between
# blocks and openings is a solid face (a plank stack's sleeper), not a pallet; per frame
# class the minimum Michelson contrast sits under every one of 8,127 calibration faces
# (1–6 m, ±30°, dark and backlit blocks; `forksight train camera-openings`). null = off.
image_width: 1024
image_height: 768
camera_name: camera
camera_matrix:
  rows: 3
  cols: 3
  data:
  - 1364.86
  - 0.0
  - 511.5
  - 0.0
  - 1359.88
  - 383.5
  - 0.0
  - 0.0
  - 1.0
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data:
  - -0.10569
  - 0.079738
  - -0.00223
  - 6.26e-05
  - 0.0
camera_matrix_std:
  rows: 3
  cols: 3
  data:
  - 1.5
  - 0.0
  - 1.2
  - 0.0
  - 1.5
  - 1.2
  - 0.0
  - 0.0
  - 0.0
distortion_coefficients_std:
  rows: 1
  cols: 5
  data:
  - 0.004
  - 0.01
  - 0.0004
  - 0.0004
  - 0.0
pallet_detector:
  model: models/pallet_hog.npz
  backlight_model: models/pallet_hog_backlight.npz
  backlight_level: 250.0
  backlight_min_fraction: 0.001
  burst_frames: 3
  verifier_model: models/pallet_verifier.npz
  verifier_floor: 0.0
  offset_model: models/camera_offset.npz
  covariance_model: models/camera_covariance.json
  ground_model: models/camera_ground.json
  openings_model: models/camera_openings.json
  low_light_model: null
  low_light_mean: 36.0
  low_light_blur: 3.0
  per_octave: 15
  fusion_octaves: 0.8
  roi: null
  image_scale: 1.0
  max_shift: 0.2
  max_ellipse: 0.5
  nms_overlap: 0.5
