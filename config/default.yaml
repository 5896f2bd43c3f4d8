# kinojgm-onboard service settings: every key, with its default.
# Units are SI; frames ENU (world) and FLU (body).
# Regenerate with: kinojgm-onboard default-config > config/default.yaml

# vehicle name used in zenoh keys kinojgm/<name>/...
vehicle_name: uav1

# the vehicle's physical parameters
vehicle:
  # vehicle mass m [0.05 .. 50.0]
  mass_kg: 1.0
  # diagonal of the inertia J about body x, y, z [1e-06 .. 10.0]
  inertia_kgm2: [0.0049, 0.0049, 0.0088]
  # centre-to-rotor distance [0.02 .. 2.0]
  arm_length_m: 0.15
  # lowest thrust of one rotor [0.0 .. 100.0]
  rotor_thrust_min_N: 0.0
  # highest thrust of one rotor [0.01 .. 200.0]
  rotor_thrust_max_N: 5.0
  # yaw reaction torque per newton of rotor thrust [0.0 .. 1.0]
  torque_coeff_m: 0.016
  # radius of the sphere that bounds the vehicle (collisions, map inflation) [0.01 .. 5.0]
  radius_m: 0.2

# route search and mapping
planning:
  # voxel size of the occupancy map [0.02 .. 1.0]
  map_resolution_m: 0.1

  # shared search settings
  search:
    # per-axis velocity limit (paper: 3 m/s) [0.1 .. 30.0]
    max_vel_mps: 3.0
    # per-axis acceleration limit (paper: 2 m/s^2) [0.1 .. 30.0]
    max_acc_mps2: 2.0
    # a bound on the route's speed, not per axis (null: none). Where the safe route keeps to observed space (mapping.track_observed), the searches also keep below the speed that can stop within the depth camera's range [0.1 .. 50.0]
    max_speed_mps: null
    # duration of one expansion (Fast-Planner max_tau) [0.05 .. 5.0]
    max_tau_s: 0.6
    # longest first expansion from a moving start (Fast-Planner init_max_tau) [0.05 .. 5.0]
    init_max_tau_s: 0.8
    # weight of time against acceleration energy in the edge cost (|u|^2 + w_time) tau and the heuristic [0.0 .. 10000.0]
    w_time: 10.0
    # Kino-RS's heuristic weight (Fast-Planner lambda_heu; its published 5): 2.5 as bench tune-flights chose it on Table II flights over tuning seed 0, as for Kino-JSS (docs/benchmarks/flights.md) [0.0 .. 100.0]
    lambda_heu: 2.5
    # closed-set voxel size (Fast-Planner resolution_astar) [0.01 .. 2.0]
    resolution_m: 0.1
    # Kino-RS input grid: steps of max_acc * this per axis [0.05 .. 1.0]
    acc_resolution: 0.5
    # clearance kept beyond the vehicle radius (the map adds its own discretisation bound) [0.0 .. 2.0]
    margin_m: 0.0
    # spacing of collision checks along every edge [0.005 .. 1.0]
    check_step_m: 0.05
    # try the one-shot to the goal from nodes this close [0.1 .. 100.0]
    shot_radius_m: 4.0
    # a route may end this close to the goal when no shot to it is feasible [0.0 .. 10.0]
    goal_tolerance_m: 1.0
    # Kino-RS's heuristic: admissible (the OBVP cost, its time bound at the velocity limit), or fast_planner, as kinodynamic_astar.cpp computes it: twice that cost (its tie-breaker term) with the time bound at half the velocity limit, so lambda_heu 5 weighs it about 10 (docs/benchmarks/routes.md has both)
    kino_rs_heuristic: admissible
    # bound on expanded nodes per search. A plan is one or two passes (the second at retry_resolution_m, where the cap ended the first) and in Kino-JSS a pass is a flat search, or, where that runs out of nodes under the cap, a full one after it: a plan expands under 2x this (Kino-RS) or 4x (Kino-JSS) [1 .. 10000000]
    max_expansions: 20000
    # bound on wall time per search [0.001 .. 60.0]
    max_time_s: 1.0
    # a search that runs out of expansions (not of time) searches again with this closed-set voxel, coarser, within what is left of max_time_s and with that share of max_expansions; null: no retry. A coarser closed set floods a pocket (a wall's face) in fewer expansions but prunes cheaper routes, so only searches the cap ended use it (docs/benchmarks/routes.md) [0.01 .. 2.0]
    retry_resolution_m: 0.2
    # cell of the guide, the obstacle-aware distance to the goal whose time at max_vel_mps bounds the heuristic from below (planning/guide.py; Hybrid A*'s second heuristic), a multiple of the map's resolution; null: the OBVP heuristic alone [0.05 .. 5.0]
    guide_cell_m: 0.5
    # with guide_cell_m: a search expands this many nodes without the guide first, and only where they bring no route builds the field and goes on with it from where it stalled, its open nodes keyed again, in the rest of the expansions and time (a plan's later searches are guided from the start); null: with the guide from the start (faster on tune, but its routes cost up to 17 % more: docs/benchmarks/routes.md) [1 .. 10000000]
    guide_after_expansions: 2000
    # with the guide on, the planner's heuristic weight (lambda_heu) times this: the guide's bound is the tighter heuristic, so weighed as heavily it makes the search greedier than the planner was tuned to be [0.2 .. 1.0]
    guided_lambda_scale: 1.0

  # Kino-JSS settings
  kino_jss:
    # spread of the JSSMotion pyramid around the heading (Fig. 4) [1.0 .. 89.0]
    pyramid_half_angle_deg: 60.0
    # the pyramid's axis: the node's velocity, or the direction to the goal
    pyramid_axis: velocity
    # the pyramid's spread vertically, as a fraction of its horizontal spread [0.0 .. 1.0]
    vertical_tilt_scale: 0.3
    # search with the pyramid's horizontal tilts only first, and with the vertical ones too only where that search runs out of nodes
    flat_first: true
    # search flat first only on maps where at least this fraction of the obstacle columns stand floor to ceiling (VoxelMap.full_height_fraction), and with the vertical tilts from the start elsewhere; null: flat first on every map. On the tune split's floating blocks the flat search goes round blocks that the full one climbs over (docs/benchmarks/routes.md) [0.0 .. 1.0]
    flat_first_min_full_height: null
    # nested pyramids at max_acc, max_acc / 2, ..., the inner ones tilted horizontally only (1: the paper's single pyramid) [1 .. 4]
    pyramid_layers: 2
    # checkOccupiedAround: a jump stops where an obstacle is this close beyond the clearance [0.0 .. 5.0]
    around_m: 0.45
    # how E_fcor enters JSSMotion (Alg. 3): paper: the motions are thrust inputs u, each pyramid edge the thrust that gives the route its acceleration along that edge as far as thrust_acc_mps2 allows under E_f; the route flies a = u + E_fcor (line 3), checkFea bounds a, v and u, the edge cost prices u, so the wind shapes the route where it overpowers the thrust; cost_only: the pyramid is the route's own acceleration and E_f enters only the edge cost (docs/benchmarks/disturbance.md has both)
    disturbance: cost_only
    # disturbance: paper: per-axis bound on what a route may ask of the thrust, u = a - E_f (m/s^2; the MPC's 35 degree tilt bound gives about 6.9 at hover, the rest is the MPC's to reject what the estimate misses) [0.1 .. 30.0]
    thrust_acc_mps2: 3.0
    # the edge cost: the thrust's energy to rest at the goal, (|a|^2 + |E_f|^2) per second (every second against the wind costs), or the route's own |a|^2, as Kino-RS's
    edge_cost: thrust
    # Kino-JSS's own heuristic weight (null: search.lambda_heu): 2.5 as bench tune-flights chose it on Table II flights over tuning seed 0 [0.0 .. 100.0]
    lambda_heu: 2.5
    # checkOccupiedAround also looks where the node coasts in this many expansions [0.0 .. 10.0]
    around_lookahead_steps: 2.0
    # longest jump, in expansions of max_tau_s [1 .. 1000]
    jump_max_steps: 12
    # longest jump of the inner pyramid layers' gentler motions, in expansions (a greedy search takes a long gentle jump for the ground it covers) [1 .. 1000]
    inner_jump_steps: 1
    # JSSNeighbor: largest half-size of the forced-neighbour cuboid (Fig. 3) [0.1 .. 10.0]
    neighbour_offset_m: 0.8
    # JSSNeighbor: nested cuboids, as fractions of the reach neighbour_cuboid sizes them to (more give cheaper routes and slower searches) [0.05 .. 1.0]
    neighbour_scales: [1.0]
    # JSSNeighbor's cuboid: world (world-aligned, sized to what the pyramid's magnitude reaches: every point a feasible motion) or heading (as first built: in the node's heading frame, sized to what max_acc reaches; checkFea then drops most of its points, all at a heading along a world axis)
    neighbour_cuboid: world
    # std of the Gaussian noise added to E_f in JSSMotion (Alg. 3 line 1) [0.0 .. 5.0]
    force_noise_mps2: 0.1
  # when Kino-JSS finds no route from the vehicle itself (a standstill next to obstacles), search once more with Kino-RS's input grid
  recovery_planner: kino_rs
  # where a replan starts along the route: committed_end, the committed route's end H (Fig. 2; FASTER), but not sooner than replan_lead_s ahead; lead: replan_lead_s ahead of now (docs/benchmarks/flights.md has both)
  replan_start: lead
  # a replan starts at least this far ahead along the route (a search's time) [0.0 .. 5.0]
  replan_lead_s: 0.3
  # reference yaw: along the route's horizontal velocity (the forward depth camera looks where the vehicle flies), or fixed at 0 (east)
  heading: velocity
  # with heading velocity: the yaw points to where the route will be this much later (0: along the velocity), so the camera sees a turn before it is flown [0.0 .. 5.0]
  heading_lookahead_s: 1.0

# the tracking MPC
mpc:
  # gp_mpc: Eq. 1 with e_f and the GP mean (KinoJGM); nmpc: with e_f, no GP ('Wu'); nominal: neither
  model: gp_mpc
  # shooting intervals N [2 .. 200]
  horizon: 20
  # interval Ts [0.005 .. 0.5]
  dt_s: 0.05
  # QP solver of the real-time iteration: HPIPM (it ships in the casadi wheel), called directly on the stage-structured QP (control/hpipm.py)
  qp_solver: hpipm
  # HPIPM's preset (iterations and tolerances); the benchmarks fly robust. speed once let one loop-back flight in seven fall while every step reported success (through CasADi's plugin, docs/bench/mpc_hpipm_speed.json; cause not isolated)
  hpipm_mode: robust
  # iteration limit of the QP solver; a QP that hits it is a failed step [1 .. 10000]
  qp_max_iter: 100
  # a state estimate older than this is refused [0.001 .. 10.0]
  max_state_age_s: 0.2
  # stage weight on position error [0.0 .. 1000000.0]
  weight_position: 60.0
  # stage weight on velocity error [0.0 .. 1000000.0]
  weight_velocity: 4.0
  # stage weight on quaternion error [0.0 .. 1000000.0]
  weight_attitude: 2.0
  # stage weight on body rates [0.0 .. 1000000.0]
  weight_rates: 0.2
  # stage weight on collective thrust (m/s^2) away from 1 g. At 0.02 the first stage's thrust was almost free and swung between its bounds tick by tick in loop-back flights (step RMS 0.04-0.13 of full thrust; 0.02-0.04 at 0.1, for mean tracking error 0.14-0.17 m against 0.11-0.14; docs/benchmarks/vehicles.md) [0.0 .. 1000000.0]
  weight_thrust: 0.1
  # stage weight on the commanded body rates [0.0 .. 1000000.0]
  weight_rate_command: 0.3
  # weight on the first stage's collective thrust (m/s^2) away from the last one commanded: damps the thrust's change from tick to tick. On RotorPy's PX4 SIH airframe (motors lag 50 ms) 0.1 ended the thrust's tick-by-tick alternation and lowered its change, but held-out loop-back flights took 0.3-4.0 s longer and two vehicle cells tracked 7-10 mm worse (docs/benchmarks/vehicles.md), so it is off [0.0 .. 1000000.0]
  weight_thrust_change: 0.0
  # weight on the first stage's commanded body rates away from the last ones commanded. It delays the rate commands: on RotorPy's PX4 SIH airframe, with a slow rate loop, 1 and 3 made the roll and pitch commands sit at their bounds more, not less [0.0 .. 1000000.0]
  weight_rate_change: 0.0
  # time constants of the flight controller's closed rate loop per axis roll, pitch, yaw (command to body rate, first order): about inertia / rate P plus the motors' lag; PX4 airframes 0.04-0.15 s in roll and pitch, slower in yaw [0.005 .. 2.0]
  rate_time_constant_s: [0.08, 0.08, 0.25]
  # learn rate_time_constant_s in flight from the body rates' response to the commands (estimation/rate_response.py); rate_time_constant_s is the start
  estimate_rate_time_constant: true
  # with estimate_rate_time_constant: learn the rate loop's dead time too, and solve each tick from the state its command will meet, predicted through the commands still in flight (control/dead_time.py). Off: the command is taken to act at once. RotorPy's PX4 SIH airframe answers a rate step 58 ms late; without it, a loop-back flight on it rocked between the rate bounds and tilted 45.9 degrees against max_tilt_deg 35
  compensate_dead_time: true
  # bounds on the commanded body rates roll, pitch, yaw (FLU). At 3 rad/s, on an airframe hovering at 0.65 thrust or with a slow rate loop, the roll and pitch commands flipped between the bounds tick by tick and the vehicle sank to the ground (docs/benchmarks/vehicles.md) [0.05 .. 50.0]
  max_rate_radps: [2.0, 2.0, 1.5]
  # bound on the predicted tilt (soft, with the corridor's slack) [1.0 .. 89.0]
  max_tilt_deg: 35.0
  # bound on the normalised collective thrust commanded [0.1 .. 1.0]
  max_thrust: 0.9
  # least normalised collective thrust commanded, where the mixer keeps torque to answer the rate commands (PX4's MPC_THR_MIN); at 0.05 RotorPy's PX4 SIH airframe rolled against its command into the ground [0.0 .. 0.5]
  min_thrust: 0.12
  # the least thrust is at most this share of the estimated hover thrust, so a vehicle hovering near min_thrust can still descend (RotorPy's Hummingbird hovers at 0.098 and could not, under 0.12) [0.0 .. 0.9]
  min_thrust_of_hover: 0.5
  # terminal weights = stage weights x this [0.0 .. 10000.0]
  terminal_scale: 5.0
  # half-spaces per stage kept from the corridor [1 .. 200]
  corridor_faces: 16
  # linear (exact) penalty on corridor slack; its quadratic penalty is 1 % of it [0.0 .. 1000000000.0]
  slack_weight: 1000.0
  # each stage's reference is kept at least this far inside its corridor: a face the reference lies on, or within this of (either side), is moved out to leave it this margin; a face it is further outside stays (a route the map has since closed). At 0, a hold on a face pressed by the wind swung the thrust between its bounds (control/mpc.py admit_reference) [0.0 .. 1.0]
  corridor_margin_m: 0.1
  # 0: off. Above 0, a corridor face the vehicle is already outside of is moved out to where it can be at each stage: its motion outwards stopped at the hard brake, then pressing back in at this acceleration, never beyond the plane before the vehicle's radius was taken off (control/mpc.py admit_vehicle). A vehicle 0.085 m outside a face got rates at their bounds and thrust 0.05 then 0.90 with it off, 0.37-0.53 at 0.5 (tests/test_mpc.py; at weight_thrust 0.02); but at 0.5, Zhou + GP-MPC timed out stuck in 3 of 80 held-out sensed flights, one of them again when re-flown (docs/notes.md), so it stays off until shown not to [0.0 .. 20.0]
  corridor_return_mps2: 0.0
  # level: a corridor face within 30 degrees of vertical is taken at each stage's reference altitude, so the slack's penalty cannot be paid by changing altitude (as_built let the MPC dive into the ground at a hold pressed against a face, control/mpc.py level_walls); as_built: the faces as the corridor made them
  corridor_walls: level
  # the MPC's QP data compiled to C and cached (kinojgm_onboard/compiled.py): background: fly on CasADi's interpreter until the compiled library is built or found; startup: build it before READY=1; off: never
  solver_build: background
  # where compiled solvers are kept, relative to this file (null: $KINOJGM_CACHE_DIR, else ~/.cache/kinojgm-onboard)
  solver_cache_dir: null

# the MAVLink link
link:
  # udpin:HOST:PORT (listen; reply to the flight controller's address), udpout:HOST:PORT (send there), or serial:DEVICE:BAUD, e.g. serial:/dev/ttyTHS2:921600
  url: udpin:127.0.0.1:14540
  # setpoint and mode conventions: px4 (OFFBOARD, body rates + thrust) or ardupilot (GUIDED_NOGPS, attitude + rates + thrust; set GUID_OPTIONS bit 3 so thrust is thrust)
  autopilot: px4
  # the flight controller's system id (the service takes it too) [1 .. 255]
  fc_sysid: 1
  # the flight controller's component id [1 .. 255]
  fc_compid: 1
  # system ids whose goals and commands are accepted (255: QGroundControl / MAVProxy, 245: MAVSDK); anything else is counted and refused [1 .. 255]
  gcs_sysids: [255, 245]
  # MAVLink 2 signing: a file holding the 32-byte secret key (raw, or 64 hex digits; `kinojgm-onboard keygen` writes one). With a key, outgoing messages are signed and every message taken, the flight controller's too, must be signed with it
  signing_key_file: null
  # who may send goals and commands over MAVLink: signed (a valid signature with signing_key_file; without a key none are taken) or allow_list (no key: unsigned goals from gcs_sysids are taken, which anyone on the link can forge; only where signing is impossible, and said at every start)
  authority: signed
  # udpin: the flight controller's HOST:PORT; nothing else is read or sent to (null: the first address that sends the flight controller's messages, pinned for the life of the process)
  fc_address: null
  # ODOMETRY rate requested from the flight controller [5.0 .. 500.0]
  odometry_rate_hz: 100.0
  # HIGHRES_IMU rate requested (the force observer) [1.0 .. 500.0]
  imu_rate_hz: 50.0
  # SET_ATTITUDE_TARGET stream rate (PX4 needs >= 2 Hz; the service keeps it up in every state while it controls) [5.0 .. 500.0]
  setpoint_rate_hz: 100.0
  # no HEARTBEAT from the flight controller this long: the link is lost [0.2 .. 30.0]
  heartbeat_timeout_s: 1.5
  # wait this long for a COMMAND_ACK before a retry [0.05 .. 10.0]
  command_timeout_s: 0.5
  # retries of an unacknowledged command [0 .. 20]
  command_retries: 3

# zenoh in and out
zenoh:
  # open a zenoh session
  enabled: true
  # endpoints to listen on; loopback only by default (7448: 7447 is rmw_zenoh's router)
  listen: [tcp/127.0.0.1:7448]
  # endpoints to connect to
  connect: []
  # multicast scouting (finds and joins peers on every interface)
  multicast: false
  # zenoh user/password authentication: a file of user:password lines, the service's own (zenoh.user) among them; a peer not in it cannot connect. Every user may read telemetry; only command_users may send on cmd/*, only sensor_users on sensing/* and estimation/* (zenoh access control)
  users_file: null
  # the service's own zenoh user name
  user: kinojgm-onboard
  # users allowed to send goals and LAND (cmd/*)
  command_users: [operator]
  # users allowed to send depth clouds and force estimates
  sensor_users: [sensors]
  # without users_file, still take goals, LAND, clouds and forces from any peer (a bench set-up; said at every start). Off: without users_file zenoh carries telemetry only
  unauthenticated_inputs: false
  # rate of the state, MPC and health streams [0.1 .. 100.0]
  telemetry_rate_hz: 10.0

# the service's map
mapping:
  # min corner of the mission area, ENU [-100000.0 .. 100000.0]
  origin_m: [-20.0, -20.0, 0.0]
  # extent of the mission area (also the geofence) [1.0 .. 10000.0]
  size_m: [40.0, 40.0, 5.0]
  # a virtual ceiling (ENU height): the planners' map ends here, routes keep their clearance below it. A forward depth camera sees little above the vehicle, and a search that counts unseen space as free climbs over what it has not seen (null: the mission area's top) [-100000.0 .. 100000.0]
  ceiling_m: 3.0
  # a world .npz (boxes, origin, size) loaded as known obstacles at start-up
  prior_file: null
  # the distance field is kept exactly up to this distance and capped beyond it (incremental updates) [0.3 .. 10.0]
  esdf_max_m: 1.5
  # keep the safe route in space the depth camera has seen, and stop along the route before unobserved space (off: unobserved space counts as free; on with a prior map: the prior counts as seen)
  track_observed: true
  # the depth camera's horizontal and vertical field of view [1.0 .. 180.0]
  camera_fov_deg: [90.0, 60.0]
  # its rays (pixels) horizontally and vertically, evenly spread over the field of view [1 .. 4000]
  camera_pixels: [48, 32]
  # its range: a ray with no return saw free space this far [0.1 .. 100.0]
  camera_range_m: 5.0
  # its frame rate: between two frames the seen space ahead shrinks by the way flown, which the speed bound allows for [0.1 .. 1000.0]
  camera_rate_hz: 10.0
  # a depth cloud with more points is decimated to about this many (every k-th point) [64 .. 1000000]
  max_cloud_points: 4096
  # cell size of the observed-space grid [0.02 .. 2.0]
  observed_cell_m: 0.2

# the force estimate
estimation:
  # an external estimate older than this is stale; the observer takes over [0.01 .. 10.0]
  external_timeout_s: 0.3
  # low-pass time constant of the built-in observer [0.01 .. 10.0]
  observer_time_constant_s: 0.3
  # bound on the norm of any force estimate used (4 m/s^2 tilts a hover by 22 degrees) [0.1 .. 20.0]
  max_force_mps2: 4.0
  # an external estimate moves from the one in use at most this fast [0.1 .. 1000.0]
  max_force_rate_mps3: 20.0
  # the external estimates are averaged over this window into the nominal force n_f the planner and the MPC use (Sec. III-D: e_f,k = n_f + w_k); 0: the newest estimate alone. 0.3 s: the built-in observer's time constant [0.0 .. 10.0]
  nominal_force_window_s: 0.3
  # odometry faster than this is refused (as stale) [1.0 .. 200.0]
  odometry_max_speed_mps: 20.0
  # odometry with body rates above this is refused [1.0 .. 200.0]
  odometry_max_rate_radps: 30.0
  # odometry farther than this outside the mission area is refused [0.0 .. 1000.0]
  odometry_area_slack_m: 5.0
  # odometry whose own position standard deviation (ODOMETRY.pose_covariance) is above this is refused [0.01 .. 100.0]
  odometry_max_position_std_m: 1.0
  # ODOMETRY.quality below this is refused (-1: the estimator failed; 0: not reported) [-1 .. 100]
  odometry_min_quality: 0
  # estimate the flight controller's hover thrust in flight (the scale of the thrust setpoint) from the IMU, starting from vehicle: (PX4's hover thrust estimator)
  hover_thrust_estimate: true
  # the first guess of the hover thrust is the flight controller's own estimate when it has one (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER, read at link up), not vehicle:'s
  hover_thrust_from_fc: true
  # standard deviation of the first guess of the hover thrust (normalised) [0.001 .. 1.0]
  hover_thrust_std: 0.05
  # how fast the hover thrust may drift (battery sag), per sqrt(s) [0.0 .. 1.0]
  hover_thrust_drift_per_s: 0.002
  # noise of the filtered body-z specific force the estimate weighs (larger than the IMU's: successive filtered samples are not independent) [0.01 .. 20.0]
  hover_thrust_accel_noise_mps2: 2.0
  # low-pass time constant applied alike to the specific force and the thrust command [0.005 .. 5.0]
  hover_thrust_filter_s: 0.1

# the GP residual learned in flight
gp:
  # collect residuals in flight and refit the GP off the control path; a refit replaces the one in use only when it predicts held-out residuals better
  online: true
  # time between refits [1.0 .. 3600.0]
  refit_s: 10.0
  # samples in the buffer before the first refit [10 .. 100000]
  min_samples: 150
  # share of a refit's samples held out to judge it [0.05 .. 0.5]
  holdout_fraction: 0.25
  # a refit must lower the held-out RMS error by this share [0.0 .. 0.9]
  min_gain: 0.05
  # velocity cell of the buffer (each keeps its newest sample) [0.01 .. 5.0]
  buffer_cell_mps: 0.25
  # cells the buffer keeps (the oldest go first) [50 .. 100000]
  buffer_capacity: 2000
  # residuals larger than this per axis (a bump, a touch-down) are not learned [0.5 .. 50.0]
  max_residual_mps2: 8.0

# failsafe escalation
failsafe:
  # odometry older than this is stale [0.01 .. 5.0]
  odometry_timeout_s: 0.2
  # time in HOVER (the service holds the vehicle itself) before escalating [0.0 .. 60.0]
  hover_s: 2.0
  # time in the flight controller's HOLD before LAND [0.0 .. 600.0]
  hold_s: 5.0
  # no route to the goal for this long: escalate [0.1 .. 600.0]
  no_route_s: 3.0
  # while the searches find routes that the core holds back to look at the unobserved space they start into (turning, backing off), the goal counts as routed for up to this long; then no_route_s runs [0.0 .. 600.0]
  look_s: 15.0
  # consecutive failed MPC steps that escalate [1 .. 10000]
  solver_failures: 10
  # the fence is the mission area shrunk by this (routes keep their clearance from its faces) [0.0 .. 100.0]
  geofence_margin_m: 0.0
  # a control tick slower than this is a missed deadline (its setpoint is still used) [0.005 .. 1.0]
  control_deadline_s: 0.04
  # every message from the flight controller (odometry at 100 Hz among them) stopped this long: the link is lost, without waiting for link.heartbeat_timeout_s [0.05 .. 30.0]
  link_silence_s: 0.5
  # once the link is lost, keep holding this much longer (at once, without a state to hold with), then stop streaming setpoints so the flight controller's own offboard-loss failsafe acts (PX4 COM_OF_LOSS_T, COM_OBL_RC_ACT) [0.0 .. 30.0]
  link_lost_s: 1.0
  # never fly the open-loop level hover (no usable state) longer than this: then stop streaming, for the flight controller's failsafe [0.1 .. 60.0]
  open_loop_max_s: 3.0
  # remaining battery at or below this: HOLD, then LAND; no new goal is taken [0.0 .. 100.0]
  battery_hold_pct: 25.0
  # remaining battery at or below this: LAND now [0.0 .. 100.0]
  battery_land_pct: 15.0
  # battery voltage at or below this: as battery_hold_pct (null: not checked) [0.0 .. 100.0]
  battery_hold_V: null
  # battery voltage at or below this: as battery_land_pct (null: not checked) [0.0 .. 100.0]
  battery_land_V: null
  # the take-off has not reached its height after this long: HOLD, then LAND [1.0 .. 600.0]
  takeoff_timeout_s: 15.0
  # a goal not reached this long after it was given: HOVER, HOLD, then LAND [1.0 .. 36000.0]
  arrival_timeout_s: 300.0

# goals, take-off, arrival
mission:
  # on a goal while landed: stream, OFFBOARD, arm, climb
  auto_takeoff: true
  # take a goal while the vehicle flies in a mode the service did not ask for (the pilot's): off, the pilot keeps it until landed
  goal_in_manual: false
  # mode and arm requests the flight controller refuses (or does not acknowledge) this often are given up, said on STATUSTEXT [1 .. 100]
  request_attempts: 4
  # wait after a refused request, doubling with each refusal [0.05 .. 60.0]
  request_backoff_s: 1.0
  # climb to this height above the start first [0.3 .. 50.0]
  takeoff_height_m: 1.0
  # the take-off's hold point rises at this speed from where the vehicle stands (a step of takeoff_height_m had the MPC stream full thrust before arming, and the vehicle leapt off the ground) [0.1 .. 5.0]
  takeoff_speed_mps: 0.8
  # at rest this close to the goal: arrived [0.05 .. 10.0]
  arrival_radius_m: 0.4
  # GPResidual .npz (mpc.model gp_mpc needs one; train it with `kinojgm-onboard train-gp`)
  gp_model_file: null

# scheduling of the control path
realtime:
  # SCHED_FIFO priority of the event-loop and control threads (odometry in, tick, setpoint out), so a busy core cannot delay a tick; 0 leaves them normal threads. Needs RLIMIT_RTPRIO at least this (the unit's LimitRTPRIO=) or CAP_SYS_NICE; without, a warning and normal threads. The other threads stay normal [0 .. 98]
  fifo_priority: 10

# the flight recorder
recording:
  # write an MCAP recording of every run
  enabled: true
  # where (relative: to this file's directory); empty: systemd's StateDirectory/recordings, else ./recordings
  dir: ''
  # start a new file past this size [1.0 .. 1000000.0]
  max_file_mb: 200.0
  # delete the oldest recordings past this total [1.0 .. 10000000.0]
  max_total_mb: 2000.0
  # record the depth clouds (replay of a flight on a sensed map needs them; they are most of the bytes)
  depth_frames: true
  # serve the recording's channels live over Foxglove's WebSocket protocol on this port (0: off; `run --foxglove` sets 8765) [0 .. 65535]
  foxglove_port: 0
  # address the live view listens on (loopback: reach it over an SSH tunnel)
  foxglove_host: 127.0.0.1
