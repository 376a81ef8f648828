# Any tunnel, for the default model `tunnel` (4 classes: lining 64, pavement / track bed 2,
# noise 7, ancillary 65). Each sample draws one tunnel kind (profile family, size, use and its
# clutter) and, independently, one sensor model; every [lo, hi] is then drawn per sample.
# Sizes: half-widths from about 1.5 m (utility) to 8 m (large road tunnels). Noise clusters and
# cavities follow the method's Table 1 (noise 5 % lining / 1 % pavement at 5 cm, clusters up to
# 0.5 x 0.5 m; cavities up to 1 m radius), plus edge clusters and stray points.
name: any
scheme: full
length: [12.0, 24.0]
resolution: [0.015, 0.03]
roughness: [0.001, 0.004]
tangential_jitter: 1.0
pose:
  yaw_deg: [0.0, 360.0]
  offset: [0.0, 0.0, 0.0]
alignment:
  horizontal_radius: null
  grade: [-0.03, 0.03]
cavities:
  ratio_lining: [0.0, 0.5]
  ratio_pavement: [0.0, 0.1]
  max_radius: 1.0
noise:
  ratio_lining: [0.01, 0.06]
  ratio_pavement: [0.0, 0.015]
  resolution: 0.05
  max_side: 0.5
  max_offset: 0.3
  max_tilt_deg: 90.0
  edge_fraction: 0.2
  edge_width: 0.1
  stray_ratio: [0.0, 0.001]
deformation:
  ovalisation: [0.0, 0.02]
  ovalisation_angle_deg: [-20.0, 20.0]
variants:
  - name: metro-circle
    weight: 3
    set:
      profile: {kind: circle, radius: [2.65, 2.85], pavement_z: [-2.2, -1.9], scale: [0.75, 1.3]}
      joints: {enabled: true, ring_width: [1.0, 1.6], segments: 6, ring_step: 0.003}
      ancillary:
        track: {enabled: true, bed_width: [2.0, 3.2], bed_height: [0.02, 0.1], fill_height: [0.0, 0.25]}
        walkway: {enabled: true, probability: 0.7}
        cables: {enabled: true}
        pipes: {enabled: true}
        surface_cables: {enabled: true, count: [0, 4]}
        fixtures: {enabled: true}
        catenary: {enabled: true, drop: [0.3, 0.6]}
  - name: road-ellipse
    weight: 2
    set:
      profile: {kind: ellipse, a: [5.18, 7.42], b: [5.18, 7.42], pavement_z: -2.8, crown_z: 2.8, scale: [0.6, 1.1]}
      ancillary:
        hanging: {enabled: true}
        pipes: {enabled: true, count: [0, 2]}
        fixtures: {enabled: true, boxes_per_100m: 10.0, poles_per_100m: 6.0}
  - name: horseshoe-rail
    weight: 2
    set:
      profile: {kind: horseshoe, width: 8.5, height: [5.9, 7.8], scale: [0.5, 0.85]}
      rock: {amplitude: [0.0, 0.04], scale: [0.3, 2.0]}
      ancillary:
        track: {enabled: true, bed_width: [2.6, 3.6], bed_height: [0.1, 0.4]}
        walkway: {enabled: true, probability: 0.6}
        cables: {enabled: true, levels: [1, 4]}
        surface_cables: {enabled: true, count: [0, 3]}
        fixtures: {enabled: true, boxes_per_100m: 10.0, poles_per_100m: 2.0}
        catenary: {enabled: true}
  - name: horseshoe-double-track
    weight: 3
    set:
      profile: {kind: horseshoe, width: 8.5, height: [5.9, 7.4], scale: [0.9, 1.4]}
      rock: {amplitude: [0.0, 0.05], scale: [0.3, 2.5]}
      ancillary:
        track: {enabled: true, bed_width: [5.0, 8.0], bed_height: [0.1, 0.5]}
        walkway: {enabled: true, probability: 0.6}
        cables: {enabled: true, levels: [1, 4]}
        pipes: {enabled: true, count: [0, 2]}
        surface_cables: {enabled: true, count: [0, 3]}
        fixtures: {enabled: true, boxes_per_100m: 10.0, poles_per_100m: 2.0}
        catenary: {enabled: true, tracks: [2, 2]}
  - name: natm-3arc
    weight: 2
    set:
      profile: {kind: multicentre, n_arcs: 3, half_width: [3.0, 7.5]}
      rock: {amplitude: [0.0, 0.03], scale: [0.5, 2.0]}
      ancillary:
        hanging: {enabled: true}
        pipes: {enabled: true, count: [0, 2]}
        cables: {enabled: true, levels: [1, 3]}
        fixtures: {enabled: true, boxes_per_100m: 10.0, poles_per_100m: 4.0}
  - name: natm-5arc-invert
    weight: 2
    set:
      profile: {kind: multicentre, n_arcs: 5, invert: true, half_width: [3.5, 8.0]}
      rock: {amplitude: [0.0, 0.03], scale: [0.5, 2.0]}
      ancillary:
        hanging: {enabled: true}
        surface_cables: {enabled: true, count: [0, 3]}
        fixtures: {enabled: true, boxes_per_100m: 10.0, poles_per_100m: 4.0}
        catenary: {enabled: true, tracks: [1, 2]}
  - name: box
    weight: 2
    set:
      profile: {kind: box, half_width: [2.5, 8.0], box_height: [3.5, 6.5]}
      ancillary:
        hanging: {enabled: true}
        pipes: {enabled: true, count: [0, 3]}
        cables: {enabled: true, levels: [1, 4]}
        fixtures: {enabled: true}
  - name: utility
    weight: 2
    set:
      profile: {kind: circle, radius: 2.75, pavement_z: [-2.3, -1.9], scale: [0.5, 0.8]}
      ancillary:
        walkway: {enabled: true, probability: 0.3, height_above_pavement: [0.3, 0.6], width: [0.4, 0.6]}
        cables: {enabled: true, levels: [2, 6], arm_length: [0.15, 0.35]}
        pipes: {enabled: true, count: [1, 4], radius: [0.05, 0.3], standoff: [0.05, 0.25]}
        surface_cables: {enabled: true, count: [0, 3]}
        fixtures: {enabled: true, poles_per_100m: 0.0}
sensors:
  - name: tls
    weight: 3
    set:
      resolution: [0.01, 0.02]
      density: {mode: scanner, scanner_spacing: [8.0, 30.0], reference_range: [4.0, 10.0], min_keep: 0.12,
                incidence_power: 1.0, station_offset: [0.0, 0.8]}
  - name: mls
    weight: 2
    set:
      resolution: [0.01, 0.02]
      density: {mode: mls, mls_pitch: [0.02, 0.1]}
  - name: profile
    weight: 2
    set:
      resolution: [0.006, 0.012]
      density: {mode: profile, profile_spacing: [0.1, 1.0]}
  - name: uav
    weight: 2
    set:
      resolution: [0.02, 0.04]
      roughness: [0.003, 0.012]
      density: {mode: patchy, min_keep: 0.2, patch_scale: [1.0, 4.0]}
  - name: uniform
    weight: 1
    set:
      density: {mode: uniform}
