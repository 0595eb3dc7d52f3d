suite: {description: "A light under an opaque ceiling: the ceiling lies beyond the light on every feeler, so it must cast no shadow (feelers end at the light)", features: [occluder_beyond_light]}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [0.4, 1.5, 0.6], color: [0.9, 0.9, 0.9]}
materials:
  red:     {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7, specular: 0.4, shininess: 30}
  blue:    {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  ceiling: {color: [0.6, 0.6, 0.6], ambient: 0.2, diffuse: 0.5}
  floor:   {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: ball, shape: sphere, transform: [{scale: 0.55}, {translate: [-0.7, -0.45, 0.2]}], material: red}
  - {name: block, shape: cube, transform: [{scale: [0.35, 0.5, 0.35]}, {rotate: [0, 25, 0]}, {translate: [1.0, -0.5, -0.4]}], material: blue}
  - {name: ceiling, shape: cube, transform: [{scale: [4, 0.08, 4]}, {translate: [0, 2.3, -1.5]}], material: ceiling}
