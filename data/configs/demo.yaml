# The README's embedded default: a short curved metro tunnel with known truth, small enough to
# generate and clean in seconds.
name: demo
scheme: full
length: 40.0
resolution: 0.025
roughness: 0.002
profile:
  kind: circle
  radius: 2.75
  pavement_z: -2.05
alignment:
  horizontal_radius: 250.0
  grade: 0.01
  curve_direction: left
pose:
  yaw_deg: 35.0
  offset: [512000.0, 5402000.0, 212.0]
density:
  mode: uniform
cavities:
  ratio_lining: 0.05
  ratio_pavement: 0.02
  max_radius: 0.5
noise:
  ratio_lining: 0.05
  ratio_pavement: 0.01
  resolution: 0.05
  max_side: 0.5
  edge_fraction: 0.2
  stray_ratio: 0.0005
joints:
  enabled: true
  ring_width: 1.2
ancillary:
  track:
    enabled: true
  walkway:
    enabled: true
  cables:
    enabled: true
  pipes:
    enabled: true
  fixtures:
    enabled: true
deformation:
  ovalisation: 0.01
  ovalisation_angle_deg: 10.0
