# Pallet profiles, all lengths in metres, in the pallet *base* frame: x into the pallet from
# the fork face (x = 0), y to the left, z up from the floor. Columns are the block columns
# seen on the fork face; rows are the block rows along the fork-entry axis.
# Tolerances: thesis §3.3.1 quotes ±1 cm along the face (block width) and ±2 cm across it.
epal:
  description: "EUR/EPAL 1 block pallet 1200x800x144, entered on the 800 mm face (EN 13698-1)"
  width: 0.800          # fork face
  depth: 1.200          # along the fork-entry axis
  height: 0.144
  column_centers_y: [-0.350, 0.0, 0.350]   # block centre spacing 350 mm
  column_widths: [0.100, 0.145, 0.100]     # outer blocks 100 mm, centre block 145 mm
  row_centers_x: [0.0725, 0.600, 1.1275]
  row_depths: [0.145, 0.145, 0.145]
  bottom_board_height: 0.022
  block_height: 0.078
  cross_board_height: 0.022
  top_deck_height: 0.022
  top_deck_boards: 5
  tolerance:
    block_width: 0.010    # along the face
    block_depth: 0.020    # along the entry axis
    position: 0.005       # block placement
    angle_deg: 8.0        # alignment of the face segments (thesis step 4)
    spacing: 0.020        # block centre spacing (35 ± 2 cm)
epal2:
  description: "EPAL 2 / ISO 1 block pallet 1200x1000x162, entered on the 1000 mm face (approximate block layout)"
  width: 1.000
  depth: 1.200
  height: 0.162
  column_centers_y: [-0.4375, 0.0, 0.4375]
  column_widths: [0.125, 0.145, 0.125]
  row_centers_x: [0.0725, 0.600, 1.1275]
  row_depths: [0.145, 0.145, 0.145]
  bottom_board_height: 0.022
  block_height: 0.096
  cross_board_height: 0.022
  top_deck_height: 0.022
  top_deck_boards: 7
  tolerance:
    block_width: 0.010
    block_depth: 0.020
    position: 0.005
    angle_deg: 8.0
    spacing: 0.020
