suite: {description: "A sphere minus a union of two crossed rods, minus a cube: the inner walls (subtracted operands' normals, reversed) face the camera and the light"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [2, 6, 6], color: [0.9, 0.9, 0.9]}
materials:
  gold:  {color: [0.95, 0.75, 0.3], ambient: 0.1, diffuse: 0.6, specular: 0.5, shininess: 40}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - name: carved ball
    shape: difference
    material: gold
    transform: [{scale: 0.9}, {rotate: [-25, 20, 0]}, {translate: [0, 0, 0.2]}]
    children:
      - {shape: sphere}
      - shape: union
        children:
          - {shape: tapered_cylinder, transform: [{scale: [0.3, 0.3, 3]}, {translate: [0, 0, -1.5]}]}
          - {shape: tapered_cylinder, transform: [{scale: [0.25, 0.25, 3]}, {rotate: [0, 90, 0]}, {translate: [-1.5, 0.2, 0]}]}
      - {shape: cube, transform: [{scale: 0.45}, {rotate: [45, 0, 45]}, {translate: [0, 1, 0]}]}
