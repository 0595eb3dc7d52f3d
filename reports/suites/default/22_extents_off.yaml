suite: {description: "Several objects with extents off: the same images, no culling"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7, specular: 0.4, shininess: 30}
  green: {color: [0.2, 0.8, 0.3], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 20}
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
render: {extents: false}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: a, shape: sphere, transform: [{scale: 0.4}, {translate: [-1, -0.6, 0]}], material: red}
  - {name: b, shape: cube, transform: [{scale: 0.35}, {rotate: [0, 40, 0]}, {translate: [0, -0.65, 0.5]}], material: blue}
  - {name: c, shape: torus, major_radius: 0.4, minor_radius: 0.12, transform: [{rotate: [70, 0, 0]}, {translate: [1, -0.45, 0]}], material: green}
