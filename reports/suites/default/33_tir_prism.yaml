suite: {description: "A glass cube turned 45 degrees: its side faces totally reflect most internal rays (TIR, ior 1.5), coloured objects around", features: [tir]}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
render: {max_depth: 10}
materials:
  glass: {color: [1, 1, 1], ambient: 0, diffuse: 0, transmit: 0.95, ior: 1.5}
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.15, diffuse: 0.7}
  green: {color: [0.2, 0.8, 0.3], ambient: 0.15, diffuse: 0.7}
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.15, diffuse: 0.7}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: glass cube, shape: cube, transform: [{scale: 0.7}, {rotate: [0, 45, 0]}, {rotate: [20, 0, 0]}, {translate: [0, 0, 0.6]}], material: glass}
  - {name: red ball, shape: sphere, transform: [{scale: 0.35}, {translate: [-1.4, -0.65, 0.2]}], material: red}
  - {name: green ball, shape: sphere, transform: [{scale: 0.35}, {translate: [1.4, -0.65, 0.4]}], material: green}
  - {name: blue wall, shape: cube, transform: [{scale: [2.5, 1.2, 0.1]}, {translate: [0, 0.2, -1.6]}], material: blue}
