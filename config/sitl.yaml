# kinojgm-onboard against the bundled SITL (python -m sitl) on this machine.
# Only what differs from config/default.yaml; relative paths are relative to this file.
# The secrets live in config/local/ (git-ignored); make them once:
#   kinojgm-onboard keygen config/local/signing.key
#   kinojgm-onboard zenoh-users config/local/zenoh_users
link:
  url: udpin:127.0.0.1:14540
  signing_key_file: local/signing.key     # the SITL: --signing-key config/local/signing.key
zenoh:
  listen: [tcp/127.0.0.1:7448]
  users_file: local/zenoh_users           # the SITL: --zenoh-auth config/local/zenoh_users.sensors
mission:
  gp_model_file: gp_sitl.npz
planning:
  search:
    margin_m: 0.2
