# sepadjd's embedded default: a 4-camera cell rendered by the synthetic
# source (no hardware), published over DDS on loopback only.
#   sepadjd --check-config config/demo.yaml
# Every key is described in example-cell.yaml.
system_id: demo-cell

cameras:
  - id: cam0
    driver: synthetic
    settings: {frame_rate_hz: 30, seed: 1, noise_px: 0.02}
    calibration:
      model: opencv
      width: 1024
      height: 1024
      intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}
    pose: {rotation_vector: [0, 0.5, 0], translation: [0, 0, 3000]}
  - id: cam1
    driver: synthetic
    settings: {frame_rate_hz: 30, seed: 2, noise_px: 0.02}
    calibration:
      model: opencv
      width: 1024
      height: 1024
      intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}
    pose: {rotation_vector: [0, -0.5, 0], translation: [0, 0, 3000]}
  - id: cam2
    driver: synthetic
    settings: {frame_rate_hz: 30, seed: 3, noise_px: 0.02}
    calibration:
      model: opencv
      width: 1024
      height: 1024
      intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}
    pose: {rotation_vector: [0.5, 0, 0], translation: [0, 0, 3000]}
  - id: cam3
    driver: synthetic
    settings: {frame_rate_hz: 30, seed: 4, noise_px: 0.02}
    calibration:
      model: opencv
      width: 1024
      height: 1024
      intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}
    pose: {rotation_vector: [-0.5, 0, 0], translation: [0, 0, 3000]}

detection:
  threshold: 40
  min_diameter_px: 4
  max_diameter_px: 30

# Targets on the fixture: the datum of every frame (mm). 20 mm targets
# are 8-10 px across in these cameras.
control:
  diameter: 20
  points:
    - {id: 1001, xyz: [-400, -400, 0]}
    - {id: 1002, xyz: [400, -400, 0]}
    - {id: 1003, xyz: [400, 400, 0]}
    - {id: 1004, xyz: [-400, 400, 0]}
    - {id: 1005, xyz: [0, -400, 150]}
    - {id: 1006, xyz: [0, 400, 150]}

# The part: a 300 x 220 mm block with a 100 mm step, 24 targets of 16 mm
# (6-8 px) in two rows of six on each of its two faces, z = 50 (y < 0) and
# z = 150 (y > 0); the faces' targets are 120 mm apart, well beyond the
# step's parallax in these cameras (~50 mm), so their images never meet.
# Nominal start coordinates; the synthetic scene moves them as
# scene.motion says.
targets:
  diameter: 16
  points:
    - {id: 1, xyz: [-140, -100, 50]}
    - {id: 2, xyz: [-84, -100, 50]}
    - {id: 3, xyz: [-28, -100, 50]}
    - {id: 4, xyz: [28, -100, 50]}
    - {id: 5, xyz: [84, -100, 50]}
    - {id: 6, xyz: [140, -100, 50]}
    - {id: 7, xyz: [-140, -60, 50]}
    - {id: 8, xyz: [-84, -60, 50]}
    - {id: 9, xyz: [-28, -60, 50]}
    - {id: 10, xyz: [28, -60, 50]}
    - {id: 11, xyz: [84, -60, 50]}
    - {id: 12, xyz: [140, -60, 50]}
    - {id: 13, xyz: [-140, 60, 150]}
    - {id: 14, xyz: [-84, 60, 150]}
    - {id: 15, xyz: [-28, 60, 150]}
    - {id: 16, xyz: [28, 60, 150]}
    - {id: 17, xyz: [84, 60, 150]}
    - {id: 18, xyz: [140, 60, 150]}
    - {id: 19, xyz: [-140, 100, 150]}
    - {id: 20, xyz: [-84, 100, 150]}
    - {id: 21, xyz: [-28, 100, 150]}
    - {id: 22, xyz: [28, 100, 150]}
    - {id: 23, xyz: [84, 100, 150]}
    - {id: 24, xyz: [140, 100, 150]}

# What the synthetic cameras render (ignored by real cameras): the part
# turns 6 deg/s about z through the origin and swings 40 mm along x every
# 8 s (at most ~50 mm/s: under 1 px of image motion per frame at 30 Hz).
# Every target faces the mean of the camera centres.
scene:
  motion:
    center: [0, 0, 0]
    axis: [0, 0, 1]
    rotation_deg_per_s: 6
    oscillation_mm: [40, 0, 0]
    oscillation_period_s: 8
  signal_e: 2500
  background_e: 100
  read_noise_e: 5
  psf_sigma_px: 0.8
  pixel_format: Mono8
  bit_depth: 8

solver:
  method: accelerated
  max_iterations: 30
  time_budget_us: 2000
  tolerance: 1.0e-7
  datum: control

sync:
  mode: sequence
  max_wait_ms: 50
  incomplete: partial
  min_cameras: 2

outputs:
  dds:
    domain: 0
    topic_prefix: sepadj_
    reliability: reliable
    history_depth: 8
    profile: cyclonedds-loopback.xml
    queue_capacity: 64

logging:
  level: info
