suite: {description: "Two mirrors in a 50-degree wedge with max_depth 3 and a blue background: a path that runs out of depth is black (POV-Ray's max_trace_level), never the background"}
camera: {eye: [0.2, 1.2, 6.0], look_at: [0, 0.1, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [3, 6, 6], color: [0.9, 0.9, 0.9]}
render: {max_depth: 3, background: [0.35, 0.5, 0.8]}
materials:
  mirror: {color: [1, 1, 1], ambient: 0, diffuse: 0.05, reflect: 0.9}
  floor:  {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
  red:    {color: [0.9, 0.2, 0.15], ambient: 0.15, diffuse: 0.7}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: left mirror, shape: cube, transform: [{scale: [0.05, 1.2, 1.6]}, {rotate: [0, -25, 0]}, {translate: [-0.72, 0.25, -0.05]}], material: mirror}
  - {name: right mirror, shape: cube, transform: [{scale: [0.05, 1.2, 1.6]}, {rotate: [0, 25, 0]}, {translate: [0.72, 0.25, -0.05]}], material: mirror}
  - {name: ball, shape: sphere, transform: [{scale: 0.3}, {translate: [0, -0.7, 0.3]}], material: red}
