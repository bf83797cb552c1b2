# Lab template: UR e-Series arm (UR5e/UR10e) carrying a Lytro Illum, refractive object on a
# textured background. Copy this file per experiment and edit; check it with
#   rlff-capture plan configs/lab_ur_illum.yaml
# (prints every pose, checks the workspace box and speed limits, estimates duration, writes a
# path plot) before `rlff-capture run`. Set-up steps (robot remote mode, udev rule, ADB on the
# Illum) are in the README.
session:
  name: glass_sphere_sideways      # letters, digits, _ . - ; used in the file name
  output_dir: /data/rlff_sessions  # one MCAP per session is written here
  operator: your-name
  notes: 60 mm glass sphere in front of newspaper texture, 0.5 m stand-off

arm:
  type: ur
  host: 192.168.1.10               # controller IP (Settings > System > Network on Polyscope)
  move: linear                     # moveL: straight TCP path at speed_m_s
  speed_m_s: 0.05                  # slow is fine: the camera settles faster
  acceleration_m_s2: 0.25
  max_speed_m_s: 0.25              # hard limit; moves above it are refused
  settle_time_s: 0.5               # let vibrations die out before each exposure
  move_timeout_s: 30
  # Camera optical centre in the flange frame (from a hand-eye calibration; the Illum's
  # entrance pupil is ~0.12 m in front of the mounting plate on a typical bracket).
  tool_offset:
    xyz_m: [0.0, -0.045, 0.125]
    rotvec_rad: [0.0, 0.0, 0.0]
  workspace:                       # the camera must stay inside this box (robot base frame)
    min_m: [0.25, -0.35, 0.25]
    max_m: [0.75, 0.35, 0.80]
  auto_unlock_protective_stop: false   # true: the driver unlocks a protective stop by itself
  reconnect_attempts: 3

camera:
  type: illum
  exposure:
    mode: manual                   # manual | auto | iso_priority | shutter_priority
    iso: 200
    shutter_s: 0.02
    zoom_step: null                # keep the lens where it is (null) or set motor steps
    focus_step: null
  capture_timeout_s: 15
  delete_after_download: false     # keep the originals on the SD card
  download_retries: 2

sync:
  type: none                       # or: serial (see README "Sync box"), e.g.
  # type: serial
  # port: /dev/ttyACM0

capture:
  retries: 2                       # extra attempts after a failed capture
  retry_delay_s: 1.0
  reconnect_camera: true           # re-open USB after the camera drops off the bus
  ask_operator_on_protective_stop: false   # true: ask at the terminal before recovering

trajectory:                        # the paper's sideways motion; see README for all types
  type: linear
  start_m: [0.50, -0.15, 0.55]
  direction: [0.0, 1.0, 0.0]
  length_m: 0.30
  n_poses: 16
  orientation:
    rotvec_rad: [3.14159265, 0.0, 0.0]   # optical axis straight down

quality:
  enabled: false                   # on-line RLFF + SfM check (see README)
