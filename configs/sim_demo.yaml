# Simulated capture session: the default config of the README's first command.
# A fake UR-like arm moves a simulated Lytro Illum sideways above a textured table with a
# toric (astigmatic) glass lens in between; every capture is a real LFR file rendered from
# the simulated world and recorded, with its pose, to one MCAP file.
session:
  name: sim_demo
  output_dir: sessions
  operator: demo
  notes: simulated sideways sequence over a toric lens

arm:
  type: sim
  speed_m_s: 0.15              # TCP speed of each linear move
  acceleration_m_s2: 0.6
  settle_time_s: 0.05          # wait after each move before triggering
  tool_offset:                 # camera optical centre in the flange frame
    xyz_m: [0.0, 0.0, 0.08]
  workspace:                   # the TCP (camera) must stay inside this box (base frame)
    min_m: [0.1, -0.4, 0.3]
    max_m: [0.7, 0.4, 0.9]

camera:
  type: sim
  source: render               # render the simulated world at the arm's true pose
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
  type: linear                 # sideways, camera looking straight down (rotvec [pi, 0, 0])
  start_m: [0.4, -0.06, 0.6]
  direction: [0.0, 1.0, 0.0]
  length_m: 0.12
  n_poses: 8

scene:
  seed: 7                      # defaults: textured table at z = 0 and a toric lens
  lenslet:                     # a 1/4-size Illum sensor (the built-in default is 1/6): at 1/6 the
    width_px: 1932             # main-lens aperture is so small (~0.3 px of disparity across the
    height_px: 1344            # views at 0.6 m) that RLFF depths are noise and the refracted /
    focal_length_m: 3.75e-3    # Lambertian decision is unreliable

quality:
  enabled: true                # the on-line check; its verdict ends the run
  method: rlff-hybrid          # SIFT where the view is Lambertian, RLFF finds where it is not
  rlff_refracted: drop
