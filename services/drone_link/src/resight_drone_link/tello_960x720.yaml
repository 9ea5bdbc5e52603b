# A real Tello's camera at 960 x 720, as published by clydemcqueen/tello_ros
# (tello_driver/cfg/camera_info.yaml, verbatim below; drone_link reads the camera matrix and the distortion,
# not the projection matrix); drone_link's default camera model (RESIGHT_DRONE_LINK_CAMERA_FILE=tello).
# Calibrate your own unit with `resight calibrate camera` (Tello calibrations differ from unit to unit).
image_width: 960
image_height: 720
camera_name: tello
camera_matrix:
  rows: 3
  cols: 3
  data: [921.170702, 0.000000, 459.904354, 0.000000, 919.018377, 351.238301, 0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.033458, 0.105152, 0.001256, -0.006647, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 1.000000]
projection_matrix:
  rows: 3
  cols: 4
  data: [925.811035, 0.000000, 454.815025, 0.000000, 0.000000, 927.915833, 352.139027, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000]
