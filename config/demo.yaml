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

# Targets on the fixture: the datum of every frame (mm).
control:
  points:
    - {id: 1001, xyz: [-400, -400, 0]}
    - {id: 1002, xyz: [400, -400, 0]}
    - {id: 1003, xyz: [400, 400, 0]}
    - {id: 1004, xyz: [-400, 400, 0]}
    - {id: 1005, xyz: [0, -400, 150]}
    - {id: 1006, xyz: [0, 400, 150]}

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
