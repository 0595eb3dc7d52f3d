# The quickstart scene: small enough to gate in seconds against both references.
# A sphere casting a shadow, and a CSG difference (a cube drilled by a sphere).
suite: {description: "Quickstart: a sphere with a shadow and a drilled cube (CSG difference), 64x48"}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [64, 48]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7, specular: 0.4, shininess: 30}
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: floor, shape: plane, transform: [{translate: [0, -1, 0]}], material: floor}
  - {name: ball, shape: sphere, transform: [{scale: 0.6}, {translate: [-0.9, -0.2, 0.3]}], material: red}
  - name: drilled
    shape: difference
    material: blue
    children:
      - {shape: cube, transform: [{scale: 0.5}, {rotate: [0, 30, 0]}, {translate: [0.7, -0.3, 0]}]}
      - {shape: sphere, transform: [{scale: 0.62}, {translate: [0.7, 0.1, 0.2]}]}
