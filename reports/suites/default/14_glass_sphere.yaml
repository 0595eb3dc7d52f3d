suite: {description: "Refraction through a glass sphere (ior 1.5), binary shadows"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  glass: {color: [1, 1, 1], ambient: 0, diffuse: 0, specular: 0.6, shininess: 120, transmit: 0.9, ior: 1.5}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: glass ball, shape: sphere, transform: [{scale: 0.7}, {translate: [0, -0.2, 0.6]}], material: glass}
  - {name: post, shape: cube, transform: [{scale: [0.2, 0.8, 0.2]}, {translate: [0.3, -0.2, -1.2]}], material: red}
