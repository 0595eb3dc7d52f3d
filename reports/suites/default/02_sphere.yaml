suite: {description: "One lit sphere: the seed's generic sphere, ambient + diffuse + specular", error_vs_time: true}
camera: {eye: [0.6, 2.2, 6.5], look_at: [0, 0.3, 0], fov: 45, resolution: [96, 72]}
lights:
  - {position: [4, 7, 5], color: [0.9, 0.9, 0.9]}
materials:
  red:   {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7, specular: 0.4, shininess: 30}
  green: {color: [0.2, 0.8, 0.3], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 20}
  blue:  {color: [0.2, 0.35, 0.9], ambient: 0.1, diffuse: 0.7, specular: 0.3, shininess: 50}
  floor: {color: [0.75, 0.75, 0.7], ambient: 0.15, diffuse: 0.6}
objects:
  - {name: ball, shape: sphere, material: red}
