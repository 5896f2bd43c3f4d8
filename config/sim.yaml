# SITL settings: python -m sitl --config FILE. Every key, with its default;
# command-line flags override them. Regenerate with: python -m sitl --print-config

# name in the zenoh keys kinojgm/<name>/...
vehicle_name: uav1

# the simulated airframe's true parameters (its own)
vehicle:
  # vehicle mass [0.05 .. 50.0]
  mass_kg: 1.3
  # diagonal of the inertia about body x, y, z [1e-06 .. 10.0]
  inertia_kgm2: [0.011, 0.012, 0.021]
  # centre-to-rotor distance [0.02 .. 2.0]
  arm_length_m: 0.175
  # rotor speed at full throttle [10.0 .. 100000.0]
  rotor_speed_max_radps: 1100.0
  # rotor thrust T = k w^2 [1e-12 .. 1.0]
  thrust_coeff_N_per_radps2: 5.8e-06
  # rotor drag torque per newton of its thrust [0.0 .. 1.0]
  torque_coeff_m: 0.012
  # radius of the sphere that bounds the vehicle (collisions) [0.01 .. 5.0]
  radius_m: 0.2

# integration and unmodelled effects
physics:
  # native: this package's rigid body (fast, for benchmarks); rotorpy: RotorPy's multirotor physics (pip install '.[rotorpy]'), the same inner loop on top
  backend: native
  # with backend rotorpy: the airframe module of rotorpy.vehicles (px4_sihsim_quadx, hummingbird, crazyflie); vehicle: is unused
  rotorpy_airframe: px4_sihsim_quadx
  # physics (and inner loop) rate [100.0 .. 4000.0]
  rate_hz: 400.0
  # first-order rotor speed lag (PX4 SIH_T_TAU) [0.0 .. 0.5]
  motor_time_constant_s: 0.05
  # rotor and body drag per unit mass along body x, y, z, linear in the velocity: a = -R D R^T v [0.0 .. 5.0]
  drag_body_per_s: [0.35, 0.35, 0.05]
  # normalised thrust at hover; null derives it from the vehicle's rotors, a number rescales their thrust coefficient so the vehicle hovers there [0.05 .. 0.95]
  hover_thrust: null

# inner attitude controller
inner_loop:
  # attitude P gains roll, pitch, yaw (1/s), MC_ROLL_P, MC_PITCH_P, MC_YAW_P [0.0 .. 50.0]
  attitude_gain: [6.5, 6.5, 2.8]
  # rate P, MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P [0.0 .. 10.0]
  rate_p: [0.15, 0.15, 0.2]
  # rate I, MC_*RATE_I [0.0 .. 10.0]
  rate_i: [0.2, 0.2, 0.1]
  # rate D on the filtered angular acceleration, MC_*RATE_D [0.0 .. 1.0]
  rate_d: [0.003, 0.003, 0.0]
  # rate feed-forward, MC_*RATE_FF [0.0 .. 10.0]
  rate_ff: [0.0, 0.0, 0.0]
  # rate integrator limit, MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM [0.0 .. 10.0]
  rate_int_lim: [0.3, 0.3, 0.3]
  # low-pass cutoff of the D term, IMU_DGYRO_CUTOFF [1.0 .. 1000.0]
  dterm_cutoff_hz: 30.0
  # body-rate setpoint limits, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX [1.0 .. 2000.0]
  max_rate_dps: [220.0, 220.0, 200.0]
  # the allocation's rotor thrust coefficient (N at full throttle), CA_ROTOR0_CT [0.01 .. 200.0]
  rotor_ct_N: 6.5
  # the allocation's rotor moment ratio, CA_ROTOR0_KM [0.0 .. 1.0]
  rotor_km_m: 0.05

# wind (paper IV-A)
disturbance:
  # nominal force n_f, ENU [-20 .. 20]
  nominal_W_mps2: [0.0, 0.0, 0.0]
  # standard deviation of w_k per axis [0.0 .. 5.0]
  noise_sigma_mps2: 0.2
  # |w_k| is clipped to this per axis [0.0 .. 10.0]
  noise_bound_mps2: 0.5
  # w_k is drawn at this rate and held between draws [0.1 .. 4000.0]
  noise_rate_hz: 20.0
  # stationary std of a slowly varying gust added to n_f (Ornstein-Uhlenbeck); 0 turns gusts off [0.0 .. 10.0]
  gust_sigma_mps2: 0.0
  # correlation time of the gust [0.1 .. 600.0]
  gust_time_constant_s: 3.0
  # std of the noise on the published force estimate (the stand-in for VID-Fusion) [0.0 .. 5.0]
  estimate_noise_mps2: 0.1

# obstacles, start and goal
world:
  # number of square pillars (paper: 499, 249, 149) [0 .. 20000]
  obstacles: 0
  # seed of the forest, the noise and the sensor [0 .. None]
  seed: 0
  # map extent x, y, z [1.0 .. 1000.0]
  size_m: [40.0, 40.0, 5.0]
  # pillar width range [0.05 .. 10.0]
  pillar_width_m: [0.5, 0.7]
  # no pillar within this distance of start or goal (xy) [0.0 .. 100.0]
  clearance_m: 2.0
  # vehicle start (on the ground) [-10000.0 .. 10000.0]
  start_W_m: [-18.0, 0.0, 0.0]
  # default goal kept clear of pillars [-10000.0 .. 10000.0]
  goal_W_m: [18.0, 0.0, 1.0]
  # load the world from this .npz instead of generating it
  file: null

# depth sensor
sensor:
  # simulate the depth sensor
  enabled: true
  # maximum range [0.1 .. 100.0]
  range_m: 5.0
  # horizontal and vertical field of view [1.0 .. 180.0]
  fov_deg: [90.0, 60.0]
  # rays horizontally and vertically [1 .. 2000]
  pixels: [48, 32]
  # frame rate [0.1 .. 100.0]
  rate_hz: 10.0
  # std of Gaussian range noise [0.0 .. 1.0]
  noise_m: 0.0

# flight-controller behaviour
autopilot:
  # offboard setpoint loss time before failsafe (PX4 COM_OF_LOSS_T) [0.1 .. 60.0]
  com_of_loss_t_s: 1.0
  # setpoint stream rate needed to enter OFFBOARD [0.5 .. 100.0]
  offboard_min_rate_hz: 2.0
  # time in HOLD after offboard loss before LAND [0.0 .. 600.0]
  failsafe_hold_s: 3.0
  # takeoff height when the command gives none (PX4 MIS_TAKEOFF_ALT) [0.2 .. 100.0]
  takeoff_alt_m: 2.5
  # descent speed in LAND (PX4 MPC_LAND_SPEED) [0.1 .. 5.0]
  land_speed_mps: 0.7
  # auto-disarm delay once landed (PX4 COM_DISARM_LAND) [0.0 .. 60.0]
  disarm_after_land_s: 2.0
  # MAVLink system ids whose messages are handled (1: the onboard computer, 245: MAVSDK, 255: QGroundControl / MAVProxy); others are counted and dropped [1 .. 255]
  trusted_sysids: [1, 245, 255]
  # modes this flight controller refuses to enter (fault injection: e.g. offboard, as an FC whose pre-flight checks fail)
  refuse_modes: []
  # relative error of the flight controller's own hover-thrust estimate (PX4 MPC_THR_HOVER, learned on earlier flights) against the airframe's true one: its position control uses it, and it serves it as the parameter [-0.5 .. 0.5]
  hover_thrust_error: 0.04
  # geodetic position of the world origin (deg, deg, m AMSL) [-180.0 .. 10000.0]
  home_lat_lon_alt: [51.4988, -0.1749, 20.0]

# the flight battery
battery:
  # capacity [1.0 .. 100000.0]
  capacity_mAh: 5000.0
  # charge at start [0.0 .. 100.0]
  start_pct: 100.0
  # cells in series [1 .. 14]
  cells: 4
  # current at hover thrust [0.0 .. 500.0]
  hover_current_A: 18.0
  # current with the motors off [0.0 .. 50.0]
  idle_current_A: 0.5

# MAVLink and zenoh endpoints
link:
  # API / onboard link: the address the SITL sends to (PX4 SITL's 14540)
  onboard: 127.0.0.1:14540
  # ground-station link: the address the SITL sends to; '' turns it off
  gcs: 127.0.0.1:14550
  # publish depth points and the force estimate on zenoh
  zenoh: true
  # zenoh endpoints to listen on, e.g. tcp/127.0.0.1:7447; empty: zenoh's default
  zenoh_listen: []
  # zenoh endpoints to connect to
  zenoh_connect: []
  # zenoh multicast scouting (off in tests)
  zenoh_multicast: true
  # a file with one user:password line: the SITL's zenoh credentials (the service's zenoh.users_file lists them under its sensor_users)
  zenoh_auth_file: null
  # MAVLink 2 signing as PX4's MAV_SIGN_CFG: sign everything sent, and take only frames signed with this key (32 raw bytes or 64 hex digits)
  signing_key_file: null
