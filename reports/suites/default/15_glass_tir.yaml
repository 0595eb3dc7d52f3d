suite: {description: "Total internal reflection inside a tilted glass box", features: [tir]}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  glass: {color: [1, 1, 1], ambient: 0, diffuse: 0, transmit: 0.95, ior: 1.6}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7}
render: {max_depth: 8}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: glass box, shape: cube, transform: [{scale: [0.8, 0.5, 0.5]}, {rotate: [30, 40, 0]}, {translate: [0, 0, 0.5]}], material: glass}
  - {name: back, shape: sphere, transform: [{scale: 0.5}, {translate: [-0.6, -0.5, -1.2]}], material: blue}
