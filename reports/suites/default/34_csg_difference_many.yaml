suite: {description: "CSG difference with four subtracted operands (three spheres and a cylinder): every operand bites, and each bite's surface is a subtracted operand's reversed normal"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - name: bitten cube
    shape: difference
    material: blue
    transform: [{scale: 0.8}, {rotate: [20, 35, 0]}]
    children:
      - {shape: cube}
      - {shape: sphere, transform: [{scale: 0.6}, {translate: [1, 1, 1]}]}
      - {shape: sphere, transform: [{scale: 0.55}, {translate: [-1, 0.2, 1]}]}
      - {shape: sphere, transform: [{scale: 0.5}, {translate: [0.3, 1, -0.9]}]}
      - {shape: tapered_cylinder, transform: [{scale: [0.3, 0.3, 3]}, {rotate: [0, 90, 0]}, {translate: [-1.5, -0.3, 0.2]}]}
