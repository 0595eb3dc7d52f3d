suite: {description: "A glass ball with max_depth 2 in front of a bright background: the ray leaving the ball runs out of depth and is black, never the background"}
camera: {eye: [0.4, 1.4, 6.0], look_at: [0, 0.1, 0], fov: 40, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
render: {max_depth: 2, background: [0.85, 0.85, 0.8]}
materials:
  glass: {color: [1, 1, 1], ambient: 0, diffuse: 0, specular: 0.6, shininess: 120, transmit: 0.9, ior: 1.5}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
  green: {color: [0.2, 0.8, 0.3], ambient: 0.15, diffuse: 0.7}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: glass ball, shape: sphere, transform: [{scale: 0.9}, {translate: [0, 0.1, 0.5]}], material: glass}
  - {name: post, shape: cube, transform: [{scale: [0.15, 0.7, 0.15]}, {translate: [1.3, -0.3, -1.0]}], material: green}
