# The `any` preset with the two noise types the method describes beside its clusters, each where
# its sensor makes it: bulk grain (loose points 3-20 cm in front of the lining, in patches) for
# UAV photogrammetry, fading lines (mixed-pixel streaks behind objects' edges along the beams,
# thinning with distance, ending on the lining) for the laser scanners. Everything
# not named here is the `any` preset's; sensors merge by name.
extends: any
name: any-artefacts
sensors:
  - name: tls
    set:
      noise: {streak_ratio: [0.002, 0.01]}
  - name: mls
    set:
      noise: {streak_ratio: [0.002, 0.01]}
  - name: profile
    set:
      noise: {streak_ratio: [0.002, 0.01]}
  - name: uav
    set:
      noise: {grain_ratio: [0.01, 0.06]}
  - name: uniform
    set:
      noise: {grain_ratio: [0.0, 0.03], streak_ratio: [0.0, 0.005]}
