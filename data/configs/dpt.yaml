# Road tunnel (the method's "DPT" case, Table 1): elliptical profile cut by the pavement and at
# the crown, Poisson cavities and rectangular noise clusters; 3 classes pavement / lining / noise.
# Semi-axes are drawn per sample: a ~ U(5.18, 7.42), b = min(a, U(5.18, 7.42)); then the whole
# profile, its pavement and crown cuts included, is scaled by U(0.9, 1.1).
name: dpt
scheme: dpt
length: 40.0
resolution: 0.01
roughness: 0.003
tangential_jitter: 1.0
profile:
  kind: ellipse
  a: [5.18, 7.42]
  b: [5.18, 7.42]
  pavement_z: -2.8
  crown_z: 2.8
  scale: [0.9, 1.1]
alignment:
  horizontal_radius: null
  grade: 0.0
pose:
  yaw_deg: [0.0, 360.0]
density:
  mode: uniform
cavities:
  ratio_lining: 0.5
  ratio_pavement: 0.1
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
