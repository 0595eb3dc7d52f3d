suite: {description: "Two coloured inverse-square lights close to the objects, with shadows: falloff per light (POV-Ray fade_power 2, and Mitsuba)"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [-1.3, -0.2, 0.8], color: [0.6, 0.3, 0.2], falloff: inverse_square}
  - {position: [1.4, 0.1, -0.2], color: [0.15, 0.3, 0.7], falloff: inverse_square}
materials:
  white: {color: [0.85, 0.85, 0.85], ambient: 0.03, diffuse: 0.7}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.03, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: ball, shape: sphere, transform: [{scale: 0.45}, {translate: [0, -0.55, 0.4]}], material: white}
  - {name: post, shape: cube, transform: [{scale: [0.15, 0.6, 0.15]}, {translate: [0.2, -0.4, -0.9]}], material: white}
