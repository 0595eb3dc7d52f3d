camera: {eye: [0, 0, 5], look_at: [0, 0, 0], half_width: 0.5, half_height: 0.5, resolution: [8, 8]}
lights: [{position: [4, 6, 8]}]
materials: {g: {reflect: 1.0, transmit: 1.0, ior: 1.5}}
render: {max_depth: 64}
objects:
  - {shape: sphere, material: g}
  - {shape: sphere, material: g, transform: [{scale: 3}]}
