# One pallet among hard negatives: things a laser alone might take for a pallet
# (boxes at pallet spacing, loose blocks, shelf legs, a person) and a second pallet right
# behind the first whose blocks show through the fork openings.
name: cluttered_aisle
description: "EPAL at 4 m with a pallet behind it and laser-confusing clutter"
seed: 3
laser: sick_s3000
velocity: {v: 0.3, omega: 0.0}
asynchrony_s: 0.03
warehouse: true
pallets:
  - {id: p1, x: 4.05, y: 0.3, yaw_deg: 10.0, loaded: true}
  - {id: p1_behind, x: 5.432, y: 0.544, yaw_deg: 10.0}
objects:
  - {type: box_row, x: 2.8, y: 2.2, yaw_deg: -30, count: 3, spacing: 0.35}
  - {type: loose_blocks, x: 2.2, y: -1.6, yaw_deg: 20, count: 3, spacing: 0.35, aligned: true}
  - {type: shelf, x: 5.5, y: -2.8, yaw_deg: 25, legs: 3, spacing: 0.38, leg_width: 0.07}
  - {type: person, x: 6.5, y: 1.8, yaw_deg: -15, stance: 0.3}
  - {type: fence, x: 8.5, y: -1.0, yaw_deg: 0, posts: 5, spacing: 0.6}
