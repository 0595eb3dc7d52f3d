suite: {description: "Inverse-square point lights (Mitsuba's model): diffuse shading against Mitsuba", error_vs_time: true}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [3, 5, 4], color: [30, 30, 30], falloff: inverse_square}
  - {position: [-4, 3, 1], color: [10, 10, 12], falloff: inverse_square}
materials:
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.0, diffuse: 0.7}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.0, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: ball, shape: sphere, transform: [{scale: 0.8}, {translate: [0, -0.2, 0]}], material: red}
