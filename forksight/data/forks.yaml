# Fork profiles (metres). interaxis = distance between the two tine centre lines.
default:
  description: "Pallet-truck forks for EPAL short-side entry"
  tine_length: 1.150
  tine_width: 0.120
  tine_thickness: 0.045
  interaxis: 0.373
