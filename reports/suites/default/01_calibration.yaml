# Markers at known world points in an asymmetric layout: every marker must land
# on the pixel the camera formula predicts, in all three renderers.
suite: {description: "Calibration: handedness, image y direction and pixel centres", features: [camera_conventions]}
camera: {eye: [0.3, 0.4, 8], look_at: [0.1, 0.2, 0], up: [0, 1, 0], fov: 40, resolution: [96, 72]}
render: {ambient_light: [1, 1, 1]}
materials:
  marker: {color: [1, 1, 1], ambient: 1.0, diffuse: 0}
objects:
  - {name: origin,  shape: sphere, transform: [{scale: 0.12}], material: marker}
  - {name: plus_x,  shape: sphere, transform: [{scale: 0.12}, {translate: [2, 0, 0]}], material: marker}
  - {name: plus_y,  shape: sphere, transform: [{scale: 0.12}, {translate: [0, 1.5, 0]}], material: marker}
  - {name: plus_xy, shape: sphere, transform: [{scale: 0.12}, {translate: [-1.8, -1.1, 0.5]}], material: marker}
  - {name: near,    shape: sphere, transform: [{scale: 0.12}, {translate: [1.1, -0.9, 2]}], material: marker}
