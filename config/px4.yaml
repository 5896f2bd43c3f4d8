# kinojgm-onboard on a PX4 vehicle: the companion computer's UART to a TELEM port.
# Only what differs from config/default.yaml (every key is documented there).
# PX4 side: MAV_1_CONFIG = the TELEM port, MAV_1_MODE = Onboard, SER_TELx_BAUD = 921600,
# MAV_1_FORWARD = 1 (ground-station goals reach component 191), COM_OF_LOSS_T = 1,
# COM_OBL_RC_ACT = Land (or Hold). Signing (docs/service.md, "Who may command the vehicle"): give
# PX4 the same key (MAVLink console: `mavlink sign`, or QGroundControl's signing page,
# which writes it to the SD card's key file) and set MAV_SIGN_CFG = 1 (signed on every link
# but USB), then give the key to the ground station too.
link:
  # the Manifold 2-C (x86): /dev/ttyS* or a USB adapter (/dev/ttyUSB0, /dev/ttyACM0);
  # the Jetson-based Manifold 2-G and other Jetsons: /dev/ttyTHS*
  url: serial:/dev/ttyUSB0:921600
  autopilot: px4
  signing_key_file: /etc/kinojgm-onboard/signing.key   # kinojgm-onboard keygen FILE
zenoh:
  listen: [tcp/127.0.0.1:7448]    # VID-Fusion and the depth camera's driver connect here
  users_file: /etc/kinojgm-onboard/zenoh_users        # kinojgm-onboard zenoh-users FILE
mission:
  gp_model_file: /var/lib/kinojgm-onboard/gp_residual.npz
# mapping.camera_fov_deg / camera_pixels / camera_range_m describe the depth camera whose
# clouds arrive on zenoh (docs/service.md, "Map"); the defaults are the SITL camera's. Set them to yours.
