suite: {description: "The seed's ellipsoid: first S(1,4,4), then T(2,4,9)"}
camera: {eye: [8, 6, 24], look_at: [2, 4, 9], fov: 50, resolution: [96, 72]}
lights: [{position: [12, 20, 30]}]
materials:
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7, specular: 0.4, shininess: 30}
  green: {color: [0.2, 0.8, 0.3], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 20}
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: ellipsoid, shape: sphere, transform: [{scale: [1, 4, 4]}, {translate: [2, 4, 9]}], material: red}
