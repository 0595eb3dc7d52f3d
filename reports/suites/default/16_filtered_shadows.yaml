suite: {description: "transparent_shadows: a glass slab filters the light (POV-Ray's rule)"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
render: {transparent_shadows: true}
materials:
  tinted: {color: [1, 1, 1], ambient: 0.05, diffuse: 0.2, transmit: 0.6, ior: 1.0}
  floor:  {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: slab, shape: cube, transform: [{scale: [0.8, 0.05, 0.8]}, {translate: [0, 0.2, 0]}], material: tinted}
