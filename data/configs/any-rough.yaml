# Rough unlined tunnels and line scanners, a complement of `any` for the default model `tunnel`:
# drill-and-blast rock and shotcrete are rough at every scale (overbreak bumps of 5-15 cm over
# 0.2-3 m), and profile / mobile scanners see noise and the surface as lines. Everything not
# named here is the `any` preset's; variants and sensors merge by name (weight 0 drops one).
extends: any
name: any-rough
variants:
  - name: metro-circle
    weight: 1
  - name: road-ellipse
    weight: 0
  - name: utility
    weight: 1
  - name: box
    weight: 1
  - name: horseshoe-rail
    weight: 3
    set:
      rock: {amplitude: [0.02, 0.10], scale: [0.6, 3.0], octaves: 3, persistence: 0.6}
  - name: horseshoe-double-track
    weight: 3
    set:
      rock: {amplitude: [0.02, 0.10], scale: [0.6, 3.0], octaves: 3, persistence: 0.6}
  - name: natm-3arc
    weight: 2
    set:
      rock: {amplitude: [0.01, 0.08], scale: [0.6, 3.0], octaves: 3, persistence: 0.6}
  - name: natm-5arc-invert
    weight: 2
    set:
      rock: {amplitude: [0.01, 0.08], scale: [0.6, 3.0], octaves: 3, persistence: 0.6}
sensors:
  - name: tls
    weight: 2
  - name: mls
    weight: 3
  - name: profile
    weight: 4
  - name: uav
    weight: 1
  - name: uniform
    weight: 0
