suite: {description: "A large glass ball (ior 1.5) in front of coloured bars: the refracted image moves by many pixels with the ior"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
render: {max_depth: 6}
materials:
  glass: {color: [1, 1, 1], ambient: 0, diffuse: 0, specular: 0.6, shininess: 120, transmit: 0.9, ior: 1.5}
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.15, diffuse: 0.7}
  green: {color: [0.2, 0.8, 0.3], ambient: 0.15, diffuse: 0.7}
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.15, diffuse: 0.7}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: lens ball, shape: sphere, transform: [{scale: 1.0}, {translate: [0, 0, 1.2]}], material: glass}
  - {name: red bar, shape: cube, transform: [{scale: [0.15, 1.0, 0.15]}, {translate: [-0.8, 0, -1.5]}], material: red}
  - {name: green bar, shape: cube, transform: [{scale: [0.15, 1.0, 0.15]}, {translate: [0, 0, -1.5]}], material: green}
  - {name: blue bar, shape: cube, transform: [{scale: [0.15, 1.0, 0.15]}, {translate: [0.8, 0, -1.5]}], material: blue}
  - {name: cross bar, shape: cube, transform: [{scale: [1.4, 0.1, 0.1]}, {translate: [0, 0.5, -1.7]}], material: red}
