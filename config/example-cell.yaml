# A realistic cell: 4 GigE Vision cameras (5 MPix, hardware-triggered on
# line0) around a fixture with 6 surveyed control targets. Every key that
# sepadjd reads is here, with its unit; optional keys show their default.
# Relative paths are relative to this file.
#   sepadjd --check-config /etc/sepadj/sepadj.yaml
system_id: cell-a                    # required; key of every DDS sample

cameras:                             # required, at least sync.min_cameras
  - id: cam1                         # required, unique
    driver: aravis                   # aravis | libcamera | player | synthetic
    settings:
      serial: "AC-40112233"          # exactly one of address, serial, user_id
      pixel_format: Mono8            # Mono8 | Mono12 | Mono16
      exposure_us: 800               # > 0
      gain_db: 0                     # >= 0
      trigger: line0                 # free-run | software | line0..line3
      packet_size: 8228              # bytes, 576..9216 (jumbo frames)
      packet_delay_ns: 2000
      socket_buffer: auto            # auto | fixed
    calibration:
      file: calibration/cell-a-cam1.yml   # OpenCV cv::FileStorage (YAML or XML)
    pose:                            # starting pose: rotation_vector + translation,
      center: [-2100, -1650, 1900]   # or center + omega_phi_kappa_deg
      omega_phi_kappa_deg: [38.0, -42.5, 12.0]
    fixed: false                     # true: the pose is not adjusted
  - id: cam2
    driver: aravis
    settings: {serial: "AC-40112234", pixel_format: Mono8, exposure_us: 800, trigger: line0}
    calibration:                     # inline: the opencv or photogrammetric model
      model: opencv                  # of shared/spec/network-format.md
      width: 2448
      height: 2048
      intrinsics: {fx: 4648.9, fy: 4648.2, cx: 1226.3, cy: 1021.0,
                   k1: -0.0815, k2: 0.1432, p1: 0.0001, p2: -0.0002}
    pose: {center: [2100, -1650, 1900], omega_phi_kappa_deg: [38.0, 42.5, -12.0]}
  - id: cam3
    driver: aravis
    settings: {address: "10.20.0.13", pixel_format: Mono8, exposure_us: 800, trigger: line0}
    calibration:
      model: photogrammetric
      width: 2448
      height: 2048
      intrinsics: {pixel_size_mm: [0.00345, 0.00345], c_mm: 16.046, xp_mm: 4.2213,
                   yp_mm: 3.5138, k1: -3.12e-4, k2: 1.9e-6, p1: 2.0e-6, p2: -1.1e-6}
    pose: {center: [2100, 1650, 1900], omega_phi_kappa_deg: [-38.0, 42.5, 168.0]}
  - id: cam4
    driver: aravis
    settings: {user_id: "cell-a-4", pixel_format: Mono8, exposure_us: 800, trigger: line0}
    calibration:
      model: opencv
      width: 2448
      height: 2048
      intrinsics: {fx: 4655.0, fy: 4654.1, cx: 1219.8, cy: 1025.4, k1: -0.0829, k2: 0.1511}
    pose: {center: [-2100, 1650, 1900], omega_phi_kappa_deg: [-38.0, -42.5, -168.0]}

detection:
  threshold: 40                      # grey levels above background, 1..65535
  min_diameter_px: 4                 # > 0
  max_diameter_px: 30                # > min_diameter_px
  min_circularity: 0.6               # (0, 1]
  max_targets_per_camera: 512

control:                             # either points: [{id, xyz, sigma}] or file:
  file: example-control.csv          # CSV: id, x, y, z[, sx, sy, sz]
  diameter: 10                       # target diameter, cell unit, > 0 (rendering,
                                     # detection expectations)

targets:                             # optional: the moving part's targets
  diameter: 6                        # cell unit, > 0 (default 10)
  points:                            # either points: [{id, xyz}] or file: part.csv
    - {id: 1, xyz: [-120, -80, 60]}  #   (CSV: id, x, y, z; no sigma). Nominal
    - {id: 2, xyz: [120, -80, 60]}   #   start coordinates, tracked from there;
    - {id: 3, xyz: [120, 80, 60]}    #   ids unique among control and part targets
    - {id: 4, xyz: [-120, 80, 110]}  #   They are one rigid part: a target hidden
                                     #   while it moves is predicted from the
                                     #   others (its id kept).

scene:                               # optional; rendered by driver: synthetic
  motion:                            # cameras only (read and checked always)
    center: [0, 0, 0]                # a point of the rotation axis, cell unit
    axis: [0, 0, 1]                  # not zero; normalised
    rotation_deg_per_s: 0            # about axis through center (default 0)
    oscillation_mm: [0, 0, 0]        # amplitude of a sin(2 pi t / period) shift
    oscillation_period_s: 8          # > 0; required when oscillation_mm is not 0
  signal_e: 2000                     # e- in a pixel inside a target, > 0
  background_e: 100                  # e- per pixel, >= 0
  read_noise_e: 5                    # e- rms, >= 0
  psf_sigma_px: 0.8                  # Gaussian blur, 0.25..20 px
  pixel_format: Mono8                # Mono8 | Mono16
  bit_depth: 8                       # Mono8: 8; Mono16: 9..16 (default 16)
  full_well_e: 4000                  # > signal_e + background_e
  # Every target's normal points at the mean of the camera centres (part
  # targets' normals then turn with the part): each camera sees it.

solver:
  method: accelerated                # separate | accelerated | bundle
  max_iterations: 30                 # per frame set, 1..100000
  time_budget_us: 2000               # per frame set, >= 0 (0: none); gone before
                                     # a set's first iteration (the host stalled):
                                     # that set is published with nothing measured
  tolerance: 1.0e-7                  # relative decrease of phi, (0, 1)
  datum: control                     # control | fixed-cameras | free
  outlier_threshold: 4.0             # normalised residual, > 0
  drop_outliers: false

sync:
  mode: sequence                     # sequence (trigger counter) | timestamp
  max_wait_ms: 20                    # > 0: how long a set waits for a missing camera
                                     # (a camera absent from two sets in a row: a quarter)
  incomplete: partial                # drop | partial
  min_cameras: 3                     # 2..number of cameras

# How targets are found again in each frame set (a restart applies changes).
correspondence:
  gate_px: 3                         # > 0: a detection this close to a predicted target is a candidate
  new_targets: 64                    # 0..4096 targets not listed here, found by multi-view
                                     # matching and given new ids (0: off, the default)
  new_target_timeout: 10             # frame sets unseen before a new target's id is retired
  max_ray_residual_ratio: 10         # 0 (off), or > 1: a ray this many times the median
                                     # normalised residual off its target loses its label
                                     # (a target standing in for one whose image is missing)

outputs:
  dds:
    enabled: true
    domain: 0                        # 0..232
    topic_prefix: cella_             # topics cella_targets, cella_camera_poses, cella_status
    reliability: reliable            # reliable | best-effort
    history_depth: 8                 # 1..10000
    deadline_ms: 100                 # >= 0 (0: none)
    profile: cyclonedds-loopback.xml # Cyclone DDS XML; sets CYCLONEDDS_URI
    queue_capacity: 64               # frames between the pipeline and DDS, 1..4096
  results_file: /tmp/cell-a-results.jsonl   # JSON Lines; directory must exist

logging:
  level: info                        # trace | debug | info | warn | error | critical | off
  frame_messages_per_s: 1            # rate limit of messages from the frame path
