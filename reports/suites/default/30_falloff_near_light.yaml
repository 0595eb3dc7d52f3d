suite: {description: "Inverse-square falloff from a light just above the floor: the brightness falls by 10x across the image (POV-Ray fade_power 2, and Mitsuba)"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [0.5, -0.35, 0.9], color: [0.45, 0.45, 0.45], falloff: inverse_square}
materials:
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.05, diffuse: 0.7}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.05, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: ball, shape: sphere, transform: [{scale: 0.5}, {translate: [-0.5, -0.5, 0.3]}], material: red}
