suite: {description: "A cube with three boxes subtracted (all faces planar, so Mitsuba's mesh boolean is exact): the notches' faces are the subtracted boxes' reversed normals, gated against both references"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.2, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  orange: {color: [0.9, 0.5, 0.15], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  floor:  {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1.3, 0]}], material: floor}
  - name: notched cube
    shape: difference
    material: orange
    transform: [{scale: 0.8}, {rotate: [15, 30, 0]}]
    children:
      - {shape: cube}
      - {shape: cube, transform: [{scale: 0.6}, {rotate: [0, 0, 30]}, {translate: [1.0, 1.0, 0.3]}]}
      - {shape: cube, transform: [{scale: [0.35, 0.5, 0.8]}, {rotate: [20, 0, 0]}, {translate: [-0.4, 0.1, 1.1]}]}
      - {shape: cube, transform: [{scale: [2, 0.25, 0.3]}, {rotate: [0, 10, 0]}, {translate: [0, -0.55, 0.9]}]}
