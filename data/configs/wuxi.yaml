# Metro shield tunnel (the method's "Wuxi" TLS case): circular segmental lining of radius 2.75 m
# cut at the invert by the track bed, rings with joints and bolt pockets; 2 classes lining / other.
# Beyond the method: track bed and rails, walkway, cable brackets and cables, pipes, wall boxes and
# poles with the shadows they cast, TLS-like density fall-off, noise at edges, stray points.
name: wuxi
scheme: wuxi
length: 40.0
resolution: 0.01
roughness: 0.002
tangential_jitter: 1.0
profile:
  kind: circle
  radius: [2.65, 2.85]
  pavement_z: [-2.2, -1.9]
alignment:
  horizontal_radius: null
  grade: 0.0
pose:
  yaw_deg: [0.0, 360.0]
density:
  mode: scanner
  scanner_spacing: 25.0
  reference_range: 4.0
  min_keep: 0.15
cavities:
  ratio_lining: 0.0
  ratio_pavement: 0.0
  max_radius: 1.0
noise:
  ratio_lining: 0.05
  ratio_pavement: 0.01
  resolution: 0.05
  max_side: 0.5
  max_offset: 0.3
  max_tilt_deg: 90.0
  edge_fraction: 0.2
  edge_width: 0.1
  stray_ratio: 0.0005
joints:
  enabled: true
  ring_width: [1.2, 1.5]
  segments: 6
  joint_width: 0.02
  joint_depth: 0.012
  bolt_pockets: true
  circumferential_bolts: 16
  pocket_offset: [0.15, 0.3]
  pocket_size: [0.08, 0.18]
  pocket_depth: [0.03, 0.08]
  ring_step: 0.003
ancillary:
  track:
    enabled: true
    bed_width: [2.4, 3.2]
    bed_height: [0.02, 0.1]
    fill_height: [0.0, 0.25]
  walkway:
    enabled: true
    probability: 0.8
  cables:
    enabled: true
  pipes:
    enabled: true
  surface_cables:
    enabled: true
    count: [0, 4]
  fixtures:
    enabled: true
  shadows: true
deformation:
  ovalisation: [0.0, 0.02]
  ovalisation_angle_deg: [-20.0, 20.0]
