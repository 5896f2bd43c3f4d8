# kinojgm-onboard on an ArduPilot Copter: GUIDED_NOGPS with attitude + thrust setpoints.
# Only what differs from config/default.yaml (every key is documented there).
# ArduPilot side: SERIALn_PROTOCOL = 2 (MAVLink 2), SERIALn_BAUD = 921, GUID_OPTIONS bit 3
# set (the setpoint's thrust field is thrust, not climb rate), GUID_TIMEOUT = 1.
link:
  url: serial:/dev/ttyTHS2:921600
  autopilot: ardupilot
zenoh:
  multicast: false
  listen: [tcp/127.0.0.1:7447]
mission:
  gp_model_file: /var/lib/kinojgm-onboard/gp_residual.npz
# mapping.camera_fov_deg / camera_pixels / camera_range_m describe the depth camera whose
# clouds arrive on zenoh (README, "Map"); the defaults are the SITL camera's. Set them to yours.
