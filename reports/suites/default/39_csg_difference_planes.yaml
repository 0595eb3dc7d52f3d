suite: {description: "A cube cut by two slanted half-spaces (planes) and a box (all faces planar, exact in Mitsuba's mesh boolean): the cut faces are the subtracted planes' reversed normals, gated against both references"}
camera: {eye: [-0.8, 2.4, 6.5], look_at: [0, 0.2, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [-3, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  teal:  {color: [0.15, 0.7, 0.65], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1.3, 0]}], material: floor}
  - name: cut cube
    shape: difference
    material: teal
    transform: [{scale: 0.8}, {rotate: [10, -25, 0]}]
    children:
      - {shape: cube}
      - {shape: plane, transform: [{rotate: [0, 0, 180]}, {rotate: [35, 0, 20]}, {translate: [0, 0.55, 0.3]}]}
      - {shape: plane, transform: [{rotate: [0, 0, 180]}, {rotate: [0, 0, -50]}, {translate: [-0.6, 0, 0]}]}
      - {shape: cube, transform: [{scale: [0.3, 0.3, 2]}, {rotate: [0, 0, 45]}, {translate: [0.9, -0.5, 0]}]}
