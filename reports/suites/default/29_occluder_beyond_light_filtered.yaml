suite: {description: "Filtered shadows with a tinted pane and a wall beyond the light: only surfaces between a point and the light may filter it", features: [occluder_beyond_light]}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [-0.6, 1.0, 0.4], color: [0.9, 0.9, 0.9]}
render: {transparent_shadows: true}
materials:
  tinted: {color: [1, 1, 1], ambient: 0.05, diffuse: 0.2, transmit: 0.6, ior: 1.0}
  wall:   {color: [0.5, 0.55, 0.6], ambient: 0.15, diffuse: 0.6}
  green:  {color: [0.2, 0.8, 0.3], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 20}
  floor:  {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: pane, shape: cube, transform: [{scale: [1.2, 0.04, 1.2]}, {translate: [-0.9, 1.6, 0.3]}], material: tinted}
  - {name: wall, shape: cube, transform: [{scale: [0.08, 2, 2.5]}, {translate: [-2.4, 0.5, -0.5]}], material: wall}
  - {name: ball, shape: sphere, transform: [{scale: 0.45}, {translate: [0.7, -0.55, 0.3]}], material: green}
