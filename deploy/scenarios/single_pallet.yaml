# Default demo scene: one empty EPAL squarely in front of the AGV, 3 m from the laser,
# in a racked aisle. Format: docs/scenarios.md
name: single_pallet
description: "One EPAL 3 m ahead in a racked aisle"
seed: 1
laser: sick_s3000
vehicle: {x: 0.0, y: 0.0, theta_deg: 0.0}
warehouse: true
pallets:
  - {id: p1, x: 3.05, y: 0.0, yaw_deg: 0.0, profile: epal}
