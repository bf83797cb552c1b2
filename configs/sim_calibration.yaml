# Simulated calibration session: the arm views a ChArUco board from several distances and
# tilts (trajectory.type: calibration). The simulated camera's true optics depart from the
# metadata model (focus not at infinity, principal-point offset, radial distortion) and its
# true camera-in-flange is off the config's nominal one by a few mm and a degree -- what a
# board calibration has to find: `rlff-capture calibrate SESSION.mcap` (figures reached:
# benchmarks/bench_calibration.py).
session:
  name: sim_calibration
  output_dir: sessions
  notes: ChArUco board seen from 3 distances x (1 + 2 tilts x 4 azimuths) = 27 poses

arm:
  type: sim
  speed_m_s: 0.2
  acceleration_m_s2: 0.8
  settle_time_s: 0.05
  tool_offset:                 # nominal camera-in-flange (the true one is in scene.true_optics)
    xyz_m: [0.0, 0.0, 0.08]
  workspace:
    min_m: [0.05, -0.35, 0.15]
    max_m: [0.75, 0.35, 0.8]

camera:
  type: sim
  source: render
  exposure:
    mode: manual
    iso: 100
    shutter_s: 0.01
  exposure_latency_s: 0.05

sync:
  type: none

capture:
  retries: 2
  retry_delay_s: 0.1

trajectory:
  type: calibration
  board:                       # the printed board, as measured (the simulated one below)
    squares: [5, 4]
    square_m: 0.03
    marker_m: 0.022
    dictionary: DICT_4X4_50
  board_center_m: [0.4, 0.0, 0.002]
  board_normal: [0.0, 0.0, 1.0]
  distances_m: [0.22, 0.32, 0.45]  # a wide 1/z range separates the view baseline from the
                                   # focus coupling (0.25-0.4: view scales ~1 % off)
  tilts_deg: [20.0, 35.0]      # +-35 deg: at least 30 deg, as the calibration needs
  n_azimuths: 4
  aim_spread_m: 0.02           # the board lands on different parts of the field of view
  roll_deg: [0.0, 15.0, -15.0]

scene:
  seed: 11
  refractive_objects: []
  lenslet:                          # 1/3 of the Illum's linear size: views of 142 x 200 px
    width_px: 2576
    height_px: 1792
    focal_length_m: 5.0e-3
    aperture_samples: 3             # each pixel integrates its lenslet's aperture (9 rays), as
                                    # a real sensor does; 1 point-samples: aliased board edges
  boards:
    - center_m: [0.4, 0.0, 0.002]   # lying on the table, 2 mm thick
      squares: [5, 4]
      square_m: 0.03
      marker_m: 0.022
      dictionary: DICT_4X4_50
  true_optics:
    focus_distance_m: 0.8
    focal_scale: 1.01
    principal_point_offset_px: [1.5, -1.0]
    radial_k: [0.08, 0.0]
    camera_offset:                  # true camera pose in the nominal camera frame
      xyz_m: [0.003, -0.002, 0.002]
      rpy_deg: [0.6, -0.5, 0.4]

quality:
  enabled: false
