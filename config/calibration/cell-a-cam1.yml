%YAML:1.0
---
# Written by OpenCV's calibration sample (cv::FileStorage), 5 MPix camera
# with a 16 mm lens; imported by config/example-cell.yaml.
calibration_time: "2026-11-02 09:14:51"
image_width: 2448
image_height: 2048
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.6512e+03, 0., 1.2241e+03, 0., 4.6509e+03, 1.0187e+03, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -8.21e-02, 1.47e-01, 1.2e-04, -3.1e-04, 0. ]
avg_reprojection_error: 0.041
