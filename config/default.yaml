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
    # duration of one expansion (Fast-Planner max_tau) [0.05 .. 5.0]
    max_tau_s: 0.6
    # longest first expansion from a moving start (Fast-Planner init_max_tau) [0.05 .. 5.0]
    init_max_tau_s: 0.8
    # weight of time against acceleration energy in the edge cost (|u|^2 + w_time) tau and the heuristic [0.0 .. 10000.0]
    w_time: 10.0
    # heuristic weight (Fast-Planner lambda_heu) [0.0 .. 100.0]
    lambda_heu: 5.0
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
    # bound on expanded nodes per search [1 .. 10000000]
    max_expansions: 20000
    # bound on wall time per search [0.001 .. 60.0]
    max_time_s: 1.0

  # Kino-JSS settings
  kino_jss:
    # spread of the JSSMotion pyramid around the heading (Fig. 4) [1.0 .. 89.0]
    pyramid_half_angle_deg: 60.0
    # the pyramid's axis: the node's velocity, or the direction to the goal
    pyramid_axis: velocity
    # the pyramid's spread vertically, as a fraction of its horizontal spread [0.0 .. 1.0]
    vertical_tilt_scale: 0.3
    # nested pyramids at max_acc, max_acc / 2, ... (1: the paper's single pyramid) [1 .. 4]
    pyramid_layers: 1
    # checkOccupiedAround: a jump stops where an obstacle is this close beyond the clearance [0.0 .. 5.0]
    around_m: 0.45
    # longest jump, in expansions of max_tau_s [1 .. 1000]
    jump_max_steps: 12
    # JSSNeighbor: largest half-size of the forced-neighbour cuboid (Fig. 3) [0.1 .. 10.0]
    neighbour_offset_m: 0.8
    # JSSNeighbor: nested cuboids, as fractions of what max_acc reaches in max_tau (more give cheaper routes and slower searches) [0.05 .. 1.0]
    neighbour_scales: [1.0]
    # std of the Gaussian noise added to E_f in JSSMotion (Alg. 3 line 1) [0.0 .. 5.0]
    force_noise_mps2: 0.1

# the tracking MPC
mpc:
  # gp_mpc: Eq. 1 with e_f and the GP mean (KinoJGM); nmpc: with e_f, no GP ('Wu'); nominal: neither
  model: gp_mpc
  # shooting intervals N [2 .. 200]
  horizon: 20
  # interval Ts [0.005 .. 0.5]
  dt_s: 0.05
  # QP solver of the real-time iteration (all ship in the casadi wheel; hpipm exploits the stage structure)
  qp_solver: hpipm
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
  # stage weight on rotor thrust away from hover [0.0 .. 1000000.0]
  weight_thrust: 0.05
  # terminal weights = stage weights x this [0.0 .. 10000.0]
  terminal_scale: 5.0
  # half-spaces per stage kept from the corridor [1 .. 200]
  corridor_faces: 16
  # linear (exact) penalty on corridor slack; its quadratic penalty is 1 % of it [0.0 .. 1000000000.0]
  slack_weight: 1000.0
