camera: {eye: [0, 0, 5], look_at: [0, 0, 0], half_width: 0.5, half_height: 0.5, resolution: [16384, 4096]}
lights: [{position: [4, 6, 8]}]
materials: {m: {color: [0.8, 0.6, 0.4]}}
objects:
  - {shape: sphere}
