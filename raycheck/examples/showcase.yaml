# The showcase scene: every primitive, CSG, a mirror and glass.
camera:
  eye: [0, 2.2, 7.5]
  look_at: [0, 0.6, 0]
  up: [0, 1, 0]
  distance: 1.0
  fov: 50
  resolution: [480, 360]
render:
  samples: 2
  max_depth: 5
  background: [0.05, 0.07, 0.12]
  ambient_light: [1, 1, 1]
lights:
  - {position: [5, 8, 6], color: [0.8, 0.8, 0.8]}
  - {position: [-6, 5, 3], color: [0.4, 0.4, 0.45]}
materials:
  red:    {color: [0.9, 0.15, 0.12], ambient: 0.1, diffuse: 0.7, specular: 0.5, shininess: 40}
  green:  {color: [0.2, 0.75, 0.3], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 30}
  blue:   {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7, specular: 0.4, shininess: 60}
  gold:   {color: [0.95, 0.75, 0.3], ambient: 0.1, diffuse: 0.6, specular: 0.6, shininess: 80}
  floor:  {color: [0.8, 0.8, 0.75], ambient: 0.15, diffuse: 0.7}
  glass:  {color: [1, 1, 1], ambient: 0, diffuse: 0, specular: 0.8, shininess: 200, transmit: 0.9, ior: 1.5}
  mirror: {color: [1, 1, 1], ambient: 0, diffuse: 0, reflect: 0.85}
objects:
  - name: floor
    shape: plane
    transform: [{translate: [0, -0.5, 0]}]
    material: floor
  - name: ellipsoid
    shape: sphere
    transform: [{scale: [0.5, 0.9, 0.5]}, {translate: [-2.4, 0.45, -0.5]}]
    material: red
  - name: drilled cube
    shape: difference
    material: blue
    transform: [{scale: 0.55}, {rotate: [0, 30, 0]}, {translate: [-0.9, 0.1, 0.6]}]
    children:
      - {shape: cube}
      - {shape: tapered_cylinder, transform: [{scale: [0.55, 0.55, 3]}, {translate: [0, 0, -1.5]}]}
      - {shape: sphere, transform: [{scale: 1.3}]}
  - name: lens
    shape: intersection
    material: glass
    transform: [{scale: 0.9}, {translate: [0.9, 0.55, 1.6]}]
    children:
      - {shape: sphere, transform: [{translate: [0, 0, -0.7]}]}
      - {shape: sphere, transform: [{translate: [0, 0, 0.7]}]}
  - name: cone
    shape: tapered_cylinder
    s: 0.25
    transform: [{scale: [0.5, 0.5, 1.2]}, {rotate: [-90, 0, 0]}, {translate: [1.2, -0.5, -0.8]}]
    material: green
  - name: torus
    shape: torus
    major_radius: 0.6
    minor_radius: 0.2
    transform: [{rotate: [70, 0, 20]}, {translate: [2.7, 0.35, 0.3]}]
    material: gold
  - name: mirror
    shape: cube
    transform: [{scale: [2.2, 1.3, 0.05]}, {translate: [0, 0.8, -2.6]}]
    material: mirror
  - name: tetrahedron
    shape: mesh
    vertices: [[0, 1, 0], [-0.8, -0.5, 0.5], [0.8, -0.5, 0.5], [0, -0.5, -0.9]]
    faces: [[1, 2, 0], [2, 3, 0], [3, 1, 0], [1, 3, 2]]
    transform: [{scale: 0.45}, {translate: [-0.3, -0.27, 2.3]}]
    material: gold
