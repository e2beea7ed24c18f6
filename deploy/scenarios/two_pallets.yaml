# Two pallets side by side, one loaded, one slightly yawed and worn.
name: two_pallets
description: "Two EPALs side by side at 3.5 m, one loaded"
seed: 2
laser: sick_s3000
warehouse: true
pallets:
  - {id: left, x: 3.55, y: 0.65, yaw_deg: 4.0, loaded: true, load_height: 0.9}
  - {id: right, x: 3.45, y: -0.60, yaw_deg: -8.0, worn: 0.6}
