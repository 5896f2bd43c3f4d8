# kinojgm-onboard on an ArduPilot Copter: GUIDED_NOGPS with attitude + thrust setpoints.
# Only what differs from config/default.yaml (every key is documented there).
# ArduPilot side: SERIALn_PROTOCOL = 2 (MAVLink 2), SERIALn_BAUD = 921, GUID_OPTIONS bit 3
# set (the setpoint's thrust field is thrust, not climb rate), GUID_TIMEOUT = 1.
# Signing: give ArduPilot the same key (MAVProxy: `signing setup KEY` then `signing key`,
# or Mission Planner's signing page); it then refuses unsigned frames on that link.
link:
  url: serial:/dev/ttyUSB0:921600   # 2-C (x86): ttyS* / ttyUSB*; Jetson (2-G): ttyTHS*
  autopilot: ardupilot
  signing_key_file: /etc/kinojgm-onboard/signing.key   # kinojgm-onboard keygen FILE
zenoh:
  listen: [tcp/127.0.0.1:7448]
  users_file: /etc/kinojgm-onboard/zenoh_users        # kinojgm-onboard zenoh-users FILE
mission:
  gp_model_file: /var/lib/kinojgm-onboard/gp_residual.npz
# mapping.camera_fov_deg / camera_pixels / camera_range_m describe the depth camera whose
# clouds arrive on zenoh (docs/service.md, "Map"); the defaults are the SITL camera's. Set them to yours.
