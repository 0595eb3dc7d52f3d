camera: {eye: [1.0e+308, 1.0e+308, 1.0e+308], look_at: [-1.0e+308, -1.0e+308, -1.0e+308], half_width: 0.5, half_height: 0.5, resolution: [8, 8]}
lights: [{position: [4, 6, 8]}]
materials: {m: {color: [0.8, 0.6, 0.4]}}
objects:
  - {shape: sphere}
