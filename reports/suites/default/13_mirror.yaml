suite: {description: "A mirror: reflection rays and the light tree"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  red:    {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7, specular: 0.4, shininess: 30}
  floor:  {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
  mirror: {color: [1, 1, 1], ambient: 0, diffuse: 0.05, reflect: 0.85}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: mirror, shape: cube, transform: [{scale: [1.6, 1.1, 0.05]}, {rotate: [0, -20, 0]}, {translate: [0, 0.1, -1.5]}], material: mirror}
  - {name: ball, shape: sphere, transform: [{scale: 0.55}, {translate: [0.4, -0.45, 0.8]}], material: red}
