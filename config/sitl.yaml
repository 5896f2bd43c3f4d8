# kinojgm-onboard against the bundled SITL (python -m sitl) on this machine.
# Only what differs from config/default.yaml; relative paths are relative to this file.
link:
  url: udpin:127.0.0.1:14540
zenoh:
  multicast: false
  listen: [tcp/127.0.0.1:7447]
mission:
  gp_model_file: gp_sitl.npz
planning:
  search:
    margin_m: 0.2
