# No pallet at all: every object looks like a pallet to one sensor. A correct system
# answers NO_PALLET here. Laser negatives: box row at pallet spacing, aligned loose blocks,
# shelf legs, a person's legs, fence posts. Camera negatives: stacked planks, slatted crate.
name: no_pallet_distractors
description: "Hard negatives only: pallet-like to the laser or to the camera, never to both"
seed: 4
laser: sick_s3000
warehouse: true
pallets: []
objects:
  - {type: box_row, x: 3.0, y: 0.0, yaw_deg: 0, count: 3, spacing: 0.35, width_min: 0.10, width_max: 0.15}
  - {type: loose_blocks, x: 2.5, y: -1.4, yaw_deg: 15, count: 3, spacing: 0.35, aligned: true}
  - {type: planks, x: 4.5, y: 1.6, yaw_deg: -10, layers: 4, boards: 6, length: 1.2}
  - {type: crate, x: 5.0, y: -1.2, yaw_deg: 5, width: 0.8, depth: 1.0, height: 0.6}
  - {type: shelf, x: 6.5, y: 2.8, yaw_deg: -30, legs: 3, spacing: 0.36}
  - {type: person, x: 2.0, y: 1.5, yaw_deg: -40, stance: 0.28}
  - {type: fence, x: 8.0, y: -3.0, yaw_deg: 20, posts: 4, spacing: 0.35, post_width: 0.12}
