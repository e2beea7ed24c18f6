# A pallet standing on an 8 cm floor plate: the scan plane (6 cm) passes below its blocks,
# so the laser sees only the plate's edge while the camera sees a pallet (thesis §7.3).
name: raised_plate
description: "EPAL on an 8 cm plate: blocks above the scan plane, laser cannot see it"
seed: 5
laser: sick_s3000
warehouse: true
pallets:
  - {id: p1, x: 3.05, y: 0.0, yaw_deg: 0.0, plate: 0.08}
