schema_version: 1
agv: agv0
created: '2026-01-01T00:00:00+00:00'
source:
  dataset: simulated rig nominal
  method: default
camera:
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
camera_correction:
  du_frac: 0.05
  dv_frac: 0.12
laser_camera:
  xyzrpy:
  - -0.15000000000000002
  - 0.0
  - 0.44
  - -1.7453292519943295
  - -0.0
  - -1.5707963267948966
  covariance:
  - - 1.6e-05
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
  - - 0.0
    - 1.6e-05
    - 0.0
    - 0.0
    - 0.0
    - 0.0
  - - 0.0
    - 0.0
    - 1.6e-05
    - 0.0
    - 0.0
    - 0.0
  - - 0.0
    - 0.0
    - 0.0
    - 1.2184696791468344e-05
    - 0.0
    - 0.0
  - - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 1.2184696791468344e-05
    - 0.0
  - - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 1.2184696791468344e-05
vehicle_laser:
  pose:
  - 0.05
  - 0.0
  - 0.0
  z: 0.06
  covariance:
  - - 9.0e-06
    - 0.0
    - 0.0
  - - 0.0
    - 9.0e-06
    - 0.0
  - - 0.0
    - 0.0
    - 3.046174197867086e-06
laser_model: sick_s3000
pallet_profile: epal
fork_profile: default
