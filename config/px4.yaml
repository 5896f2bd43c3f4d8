# kinojgm-onboard on a PX4 vehicle: the companion computer's UART to a TELEM port.
# Only what differs from config/default.yaml (every key is documented there).
# PX4 side: MAV_1_CONFIG = the TELEM port, MAV_1_MODE = Onboard, SER_TELx_BAUD = 921600,
# MAV_1_FORWARD = 1 (ground-station goals reach component 191), COM_OF_LOSS_T = 1.
link:
  url: serial:/dev/ttyTHS2:921600
  autopilot: px4
  signing_key_file: null          # e.g. /etc/kinojgm-onboard/signing.key
zenoh:
  multicast: false
  listen: [tcp/127.0.0.1:7447]    # VID-Fusion and the depth camera's driver connect here
mission:
  gp_model_file: /var/lib/kinojgm-onboard/gp_residual.npz
# mapping.camera_fov_deg / camera_pixels / camera_range_m describe the depth camera whose
# clouds arrive on zenoh (README, "Map"); the defaults are the SITL camera's. Set them to yours.
