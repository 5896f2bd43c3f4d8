"""The service's settings, as frozen dataclasses (config/default.yaml documents each key)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

from kinojgm_onboard.settings import load_yaml, setting

G_MPS2 = 9.81  # standard gravity used throughout (paper: g_W = [0, 0, -g])
HOVER_THRUST_RANGE = (0.05, 0.95)   # normalised hover thrusts the MPC accepts (estimated ones)


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body and rotor parameters of the quadrotor in Eq. 1 (X layout, FLU body)."""

    mass_kg: float = setting(1.0, "vehicle mass m", lo=0.05, hi=50.0)
    inertia_kgm2: tuple[float, float, float] = setting(
        (0.0049, 0.0049, 0.0088), "diagonal of the inertia J about body x, y, z", lo=1e-6, hi=10.0)
    arm_length_m: float = setting(0.15, "centre-to-rotor distance", lo=0.02, hi=2.0)
    rotor_thrust_min_N: float = setting(0.0, "lowest thrust of one rotor", lo=0.0, hi=100.0)
    rotor_thrust_max_N: float = setting(5.0, "highest thrust of one rotor", lo=0.01, hi=200.0)
    torque_coeff_m: float = setting(0.016, "yaw reaction torque per newton of rotor thrust",
                                    lo=0.0, hi=1.0)
    radius_m: float = setting(0.2, "radius of the sphere that bounds the vehicle (collisions, "
                                   "map inflation)", lo=0.01, hi=5.0)

    def __post_init__(self) -> None:
        if self.rotor_thrust_max_N <= self.rotor_thrust_min_N:
            raise ValueError("rotor_thrust_max_N must exceed rotor_thrust_min_N")
        if 4 * self.rotor_thrust_max_N <= self.mass_kg * G_MPS2:
            raise ValueError(
                f"4 * rotor_thrust_max_N = {4 * self.rotor_thrust_max_N:.2f} N cannot lift "
                f"mass_kg * g = {self.mass_kg * G_MPS2:.2f} N")

    @property
    def hover_thrust(self) -> float:
        """Normalised collective thrust (0..1) that balances gravity."""
        return self.mass_kg * G_MPS2 / (4.0 * self.rotor_thrust_max_N)


@dataclass(frozen=True)
class SearchSettings:
    """Shared by Kino-RS and Kino-JSS (defaults: Fast-Planner's kino_algorithm.xml)."""

    max_vel_mps: float = setting(3.0, "per-axis velocity limit (paper: 3 m/s)", lo=0.1, hi=30.0)
    max_acc_mps2: float = setting(2.0, "per-axis acceleration limit (paper: 2 m/s^2)", lo=0.1,
                                  hi=30.0)
    max_speed_mps: Optional[float] = setting(
        None, "a bound on the route's speed, not per axis (null: none). Where the safe route "
              "keeps to observed space (mapping.track_observed), the searches also keep below "
              "the speed that can stop within the depth camera's range", lo=0.1, hi=50.0)
    max_tau_s: float = setting(0.6, "duration of one expansion (Fast-Planner max_tau)", lo=0.05,
                               hi=5.0)
    init_max_tau_s: float = setting(0.8, "longest first expansion from a moving start "
                                         "(Fast-Planner init_max_tau)", lo=0.05, hi=5.0)
    w_time: float = setting(10.0, "weight of time against acceleration energy in the edge cost "
                                  "(|u|^2 + w_time) tau and the heuristic", lo=0.0, hi=1e4)
    lambda_heu: float = setting(
        2.5, "Kino-RS's heuristic weight (Fast-Planner lambda_heu; its published 5): 2.5 as "
             "bench tune-flights chose it on Table II flights over tuning seed 0, as for "
             "Kino-JSS (docs/benchmarks/flights.md)", lo=0.0, hi=100.0)
    resolution_m: float = setting(0.1, "closed-set voxel size (Fast-Planner resolution_astar)",
                                  lo=0.01, hi=2.0)
    acc_resolution: float = setting(0.5, "Kino-RS input grid: steps of max_acc * this per axis",
                                    lo=0.05, hi=1.0)
    margin_m: float = setting(0.0, "clearance kept beyond the vehicle radius (the map adds its "
                                        "own discretisation bound)", lo=0.0, hi=2.0)
    check_step_m: float = setting(0.05, "spacing of collision checks along every edge",
                                  lo=0.005, hi=1.0)
    shot_radius_m: float = setting(4.0, "try the one-shot to the goal from nodes this close",
                                   lo=0.1, hi=100.0)
    goal_tolerance_m: float = setting(1.0, "a route may end this close to the goal when no "
                                           "shot to it is feasible", lo=0.0, hi=10.0)
    kino_rs_heuristic: Literal["admissible", "fast_planner"] = setting(
        "admissible", "Kino-RS's heuristic: admissible (the OBVP cost, its time bound at the "
                      "velocity limit), or fast_planner, as kinodynamic_astar.cpp computes "
                      "it: twice that cost (its tie-breaker term) with the time bound at half "
                      "the velocity limit, so lambda_heu 5 weighs it about 10 "
                      "(docs/benchmarks/routes.md has both)")
    max_expansions: int = setting(
        20000, "bound on expanded nodes per search. A plan is one or two passes (the "
               "second at retry_resolution_m, where the cap ended the first) and in "
               "Kino-JSS a pass is a flat search, or, where that runs out of nodes under "
               "the cap, a full one after it: a plan expands under 2x this (Kino-RS) or "
               "4x (Kino-JSS)",
        lo=1, hi=10**7)
    max_time_s: float = setting(1.0, "bound on wall time per search", lo=0.001, hi=60.0)
    retry_resolution_m: Optional[float] = setting(
        0.2, "a search that runs out of expansions (not of time) searches again with this "
             "closed-set voxel, coarser, within what is left of max_time_s and with that "
             "share of max_expansions; null: no retry. A coarser closed set floods a "
             "pocket (a wall's face) in fewer expansions but prunes cheaper routes, so "
             "only searches the cap ended use it (docs/benchmarks/routes.md)",
        lo=0.01, hi=2.0)
    guide_cell_m: Optional[float] = setting(
        0.5, "cell of the guide, the obstacle-aware distance to the goal whose time at "
              "max_vel_mps bounds the heuristic from below (planning/guide.py; Hybrid "
              "A*'s second heuristic), a multiple of the map's resolution; null: the OBVP "
              "heuristic alone",
        lo=0.05, hi=5.0)
    guide_after_expansions: Optional[int] = setting(
        2000, "with guide_cell_m: a search expands this many nodes without the guide "
              "first, and only where they bring no route builds the field and goes on "
              "with it from where it stalled, its open nodes keyed again, in the rest of "
              "the expansions and time (a plan's later searches are guided from the "
              "start); null: with the guide from the start (faster on tune, but its "
              "routes cost up to 17 % more: docs/benchmarks/routes.md)",
        lo=1, hi=10**7)
    guided_lambda_scale: float = setting(
        1.0, "with the guide on, the planner's heuristic weight (lambda_heu) times this: "
             "the guide's bound is the tighter heuristic, so weighed as heavily it makes "
             "the search greedier than the planner was tuned to be",
        lo=0.2, hi=1.0)


@dataclass(frozen=True)
class KinoJSSSettings:
    """Kino-JSS choices the paper leaves open (see planning/kino_jss.py)."""

    pyramid_half_angle_deg: float = setting(60.0, "spread of the JSSMotion pyramid around the "
                                                  "heading (Fig. 4)", lo=1.0, hi=89.0)
    pyramid_axis: Literal["velocity", "goal"] = setting(
        "velocity", "the pyramid's axis: the node's velocity, or the direction to the goal")
    vertical_tilt_scale: float = setting(0.3, "the pyramid's spread vertically, as a fraction "
                                              "of its horizontal spread", lo=0.0, hi=1.0)
    flat_first: bool = setting(True, "search with the pyramid's horizontal tilts only first, and "
                                     "with the vertical ones too only where that search runs "
                                     "out of nodes")
    flat_first_min_full_height: Optional[float] = setting(
        None, "search flat first only on maps where at least this fraction of the obstacle "
              "columns stand floor to ceiling (VoxelMap.full_height_fraction), and with the "
              "vertical tilts from the start elsewhere; null: flat first on every map. On "
              "the tune split's floating blocks the flat search goes round blocks that the "
              "full one climbs over (docs/benchmarks/routes.md)", lo=0.0, hi=1.0)
    pyramid_layers: int = setting(2, "nested pyramids at max_acc, max_acc / 2, ..., the inner "
                                     "ones tilted horizontally only (1: the paper's single "
                                     "pyramid)", lo=1, hi=4)
    around_m: float = setting(0.45, "checkOccupiedAround: a jump stops where an obstacle is "
                                    "this close beyond the clearance", lo=0.0, hi=5.0)
    disturbance: Literal["cost_only", "paper"] = setting(
        "cost_only", "how E_fcor enters JSSMotion (Alg. 3): paper: the motions are thrust "
                     "inputs u, each pyramid edge the thrust that gives the route its "
                     "acceleration along that edge as far as thrust_acc_mps2 allows under "
                     "E_f; the route flies a = u + E_fcor (line 3), checkFea bounds a, v and "
                     "u, the edge cost prices u, so the wind shapes the route where it "
                     "overpowers the thrust; cost_only: the pyramid is the route's own "
                     "acceleration and E_f enters only the edge cost "
                     "(docs/benchmarks/disturbance.md has both)")
    thrust_acc_mps2: float = setting(
        3.0, "disturbance: paper: per-axis bound on what a route may ask of the thrust, "
             "u = a - E_f (m/s^2; the MPC's 35 degree tilt bound gives about 6.9 at hover, "
             "the rest is the MPC's to reject what the estimate misses)", lo=0.1, hi=30.0)
    edge_cost: Literal["thrust", "kinematic"] = setting(
        "thrust", "the edge cost: the thrust's energy to rest at the goal, (|a|^2 + |E_f|^2) "
                  "per second (every second against the wind costs), or the route's own "
                  "|a|^2, as Kino-RS's")
    lambda_heu: Optional[float] = setting(
        2.5, "Kino-JSS's own heuristic weight (null: search.lambda_heu): 2.5 as bench "
             "tune-flights chose it on Table II flights over tuning seed 0", lo=0.0,
        hi=100.0)
    around_lookahead_steps: float = setting(2.0, "checkOccupiedAround also looks where the "
                                                 "node coasts in this many expansions",
                                            lo=0.0, hi=10.0)
    jump_max_steps: int = setting(12, "longest jump, in expansions of max_tau_s", lo=1, hi=1000)
    inner_jump_steps: int = setting(
        1, "longest jump of the inner pyramid layers' gentler motions, in expansions (a "
           "greedy search takes a long gentle jump for the ground it covers)", lo=1, hi=1000)
    neighbour_offset_m: float = setting(0.8, "JSSNeighbor: largest half-size of the "
                                             "forced-neighbour cuboid (Fig. 3)", lo=0.1, hi=10.0)
    neighbour_scales: tuple[float, ...] = setting(
        (1.0,), "JSSNeighbor: nested cuboids, as fractions of the reach neighbour_cuboid "
                "sizes them to (more give cheaper routes and slower searches)", lo=0.05, hi=1.0)
    neighbour_cuboid: Literal["world", "heading"] = setting(
        "world", "JSSNeighbor's cuboid: world (world-aligned, sized to what the pyramid's "
                 "magnitude reaches: every point a feasible motion) or heading (as first "
                 "built: in the node's heading frame, sized to what max_acc reaches; checkFea "
                 "then drops most of its points, all at a heading along a world axis)")
    force_noise_mps2: float = setting(0.1, "std of the Gaussian noise added to E_f in JSSMotion "
                                           "(Alg. 3 line 1)", lo=0.0, hi=5.0)


@dataclass(frozen=True)
class PlanningSettings:
    """Route search and mapping."""

    map_resolution_m: float = setting(0.1, "voxel size of the occupancy map", lo=0.02, hi=1.0)
    search: SearchSettings = setting(SearchSettings(), "shared search settings")
    kino_jss: KinoJSSSettings = setting(KinoJSSSettings(), "Kino-JSS settings")
    recovery_planner: Literal["kino_rs", "none"] = setting(
        "kino_rs", "when Kino-JSS finds no route from the vehicle itself (a standstill next "
                   "to obstacles), search once more with Kino-RS's input grid")
    replan_start: Literal["committed_end", "lead"] = setting(
        "lead", "where a replan starts along the route: committed_end, the committed route's "
                "end H (Fig. 2; FASTER), but not sooner than replan_lead_s ahead; lead: "
                "replan_lead_s ahead of now (docs/benchmarks/flights.md has both)")
    replan_lead_s: float = setting(
        0.3, "a replan starts at least this far ahead along the route (a search's time)",
        lo=0.0, hi=5.0)
    heading: Literal["velocity", "fixed"] = setting(
        "velocity", "reference yaw: along the route's horizontal velocity (the forward depth "
                    "camera looks where the vehicle flies), or fixed at 0 (east)")
    heading_lookahead_s: float = setting(
        1.0, "with heading velocity: the yaw points to where the route will be this much "
             "later (0: along the velocity), so the camera sees a turn before it is flown",
        lo=0.0, hi=5.0)


@dataclass(frozen=True)
class MPCSettings:
    """The GP-MPC of Eq. 7 (and its baselines, by ``model``)."""

    model: Literal["gp_mpc", "nmpc", "nominal"] = setting(
        "gp_mpc", "gp_mpc: Eq. 1 with e_f and the GP mean (KinoJGM); nmpc: with e_f, no GP "
                  "('Wu'); nominal: neither")
    horizon: int = setting(20, "shooting intervals N", lo=2, hi=200)
    dt_s: float = setting(0.05, "interval Ts", lo=0.005, hi=0.5)
    qp_solver: Literal["hpipm"] = setting(
        "hpipm", "QP solver of the real-time iteration: HPIPM (it ships in the casadi wheel), "
                 "called directly on the stage-structured QP (control/hpipm.py)")
    hpipm_mode: Literal["speed_abs", "speed", "balance", "robust"] = setting(
        "robust", "HPIPM's preset (iterations and tolerances); the benchmarks fly robust. "
                  "speed once let one loop-back flight in seven fall while every step "
                  "reported success (through CasADi's plugin, docs/bench/mpc_hpipm_speed.json;"
                  " cause not isolated)")
    qp_max_iter: int = setting(100, "iteration limit of the QP solver; a QP that hits it is a "
                                    "failed step", lo=1, hi=10000)
    max_state_age_s: float = setting(0.2, "a state estimate older than this is refused",
                                     lo=0.001, hi=10.0)
    weight_position: float = setting(60.0, "stage weight on position error", lo=0.0, hi=1e6)
    weight_velocity: float = setting(4.0, "stage weight on velocity error", lo=0.0, hi=1e6)
    weight_attitude: float = setting(2.0, "stage weight on quaternion error", lo=0.0, hi=1e6)
    weight_rates: float = setting(0.2, "stage weight on body rates", lo=0.0, hi=1e6)
    weight_thrust: float = setting(
        0.1, "stage weight on collective thrust (m/s^2) away from 1 g. At 0.02 the first "
             "stage's thrust was almost free and swung between its bounds tick by tick in "
             "loop-back flights (step RMS 0.04-0.13 of full thrust; 0.02-0.04 at 0.1, for "
             "mean tracking error 0.14-0.17 m against 0.11-0.14; docs/benchmarks/vehicles.md)",
        lo=0.0, hi=1e6)
    weight_rate_command: float = setting(0.3, "stage weight on the commanded body rates",
                                         lo=0.0, hi=1e6)
    weight_thrust_change: float = setting(
        0.0, "weight on the first stage's collective thrust (m/s^2) away from the last one "
             "commanded: damps the thrust's change from tick to tick. On RotorPy's PX4 SIH "
             "airframe (motors lag 50 ms) 0.1 ended the thrust's tick-by-tick alternation "
             "and lowered its change, but held-out loop-back flights took 0.3-4.0 s longer "
             "and two vehicle cells tracked 7-10 mm worse (docs/benchmarks/vehicles.md), "
             "so it is off", lo=0.0, hi=1e6)
    weight_rate_change: float = setting(
        0.0, "weight on the first stage's commanded body rates away from the last ones "
             "commanded. It delays the rate commands: on RotorPy's PX4 SIH airframe, with "
             "a slow rate loop, 1 and 3 made the roll and pitch commands sit at their "
             "bounds more, not less", lo=0.0, hi=1e6)
    rate_time_constant_s: tuple[float, float, float] = setting(
        (0.08, 0.08, 0.25), "time constants of the flight controller's closed rate loop per "
                            "axis roll, pitch, yaw (command to body rate, first order): about "
                            "inertia / rate P plus the motors' lag; PX4 airframes 0.04-0.15 s "
                            "in roll and pitch, slower in yaw", lo=0.005, hi=2.0)
    estimate_rate_time_constant: bool = setting(
        True, "learn rate_time_constant_s in flight from the body rates' response to the "
              "commands (estimation/rate_response.py); rate_time_constant_s is the start")
    compensate_dead_time: bool = setting(
        True, "with estimate_rate_time_constant: learn the rate loop's dead time too, and "
              "solve each tick from the state its command will meet, predicted through the "
              "commands still in flight (control/dead_time.py). Off: the command is taken "
              "to act at once. RotorPy's PX4 SIH airframe answers a rate step 58 ms late; "
              "without it, a loop-back flight on it rocked between the rate bounds and "
              "tilted 45.9 degrees against max_tilt_deg 35")
    max_rate_radps: tuple[float, float, float] = setting(
        (2.0, 2.0, 1.5), "bounds on the commanded body rates roll, pitch, yaw (FLU). At 3 "
                         "rad/s, on an airframe hovering at 0.65 thrust or with a slow rate "
                         "loop, the roll and pitch commands flipped between the bounds tick "
                         "by tick and the vehicle sank to the ground "
                         "(docs/benchmarks/vehicles.md)", lo=0.05, hi=50.0)
    max_tilt_deg: float = setting(35.0, "bound on the predicted tilt (soft, with the "
                                        "corridor's slack)", lo=1.0, hi=89.0)
    max_thrust: float = setting(0.9, "bound on the normalised collective thrust commanded",
                                lo=0.1, hi=1.0)
    min_thrust: float = setting(
        0.12, "least normalised collective thrust commanded, where the mixer keeps torque to "
              "answer the rate commands (PX4's MPC_THR_MIN); at 0.05 RotorPy's PX4 SIH "
              "airframe rolled against its command into the ground", lo=0.0, hi=0.5)
    min_thrust_of_hover: float = setting(
        0.5, "the least thrust is at most this share of the estimated hover thrust, so a "
             "vehicle hovering near min_thrust can still descend (RotorPy's Hummingbird "
             "hovers at 0.098 and could not, under 0.12)", lo=0.0, hi=0.9)
    terminal_scale: float = setting(5.0, "terminal weights = stage weights x this", lo=0.0,
                                    hi=1e4)
    corridor_faces: int = setting(16, "half-spaces per stage kept from the corridor", lo=1,
                                  hi=200)
    slack_weight: float = setting(1e3, "linear (exact) penalty on corridor slack; its "
                                       "quadratic penalty is 1 % of it", lo=0.0,
                                  hi=1e9)
    corridor_margin_m: float = setting(
        0.1, "each stage's reference is kept at least this far inside its corridor: a face "
             "the reference lies on, or within this of (either side), is moved out to leave "
             "it this margin; a face it is further outside stays (a route the map has since "
             "closed). At 0, a hold on a face pressed by the wind swung the thrust between "
             "its bounds (control/mpc.py admit_reference)", lo=0.0, hi=1.0)
    corridor_return_mps2: float = setting(
        0.0, "0: off. Above 0, a corridor face the vehicle is already outside of is moved out "
             "to where it can be at each stage: its motion outwards stopped at the hard brake, "
             "then pressing back in at this acceleration, never beyond the plane before the "
             "vehicle's radius was taken off (control/mpc.py admit_vehicle). A vehicle 0.085 m "
             "outside a face got rates at their bounds and thrust 0.05 then 0.90 with it off, "
             "0.37-0.53 at 0.5 (tests/test_mpc.py; at weight_thrust 0.02); but at 0.5, "
             "Zhou + GP-MPC timed out stuck in 3 of 80 held-out sensed flights, one of them "
             "again when re-flown "
             "(docs/notes.md), so it stays off until shown not to", lo=0.0, hi=20.0)
    corridor_walls: Literal["level", "as_built"] = setting(
        "level", "level: a corridor face within 30 degrees of vertical is taken at each "
                 "stage's reference altitude, so the slack's penalty cannot be paid by "
                 "changing altitude (as_built let the MPC dive into the ground at a hold "
                 "pressed against a face, control/mpc.py level_walls); as_built: the faces "
                 "as the corridor made them")
    solver_build: Literal["background", "startup", "off"] = setting(
        "background", "the MPC's QP data compiled to C and cached (kinojgm_onboard/compiled.py): "
                      "background: fly on CasADi's interpreter until the compiled library "
                      "is built or found; startup: build it before READY=1; off: never")
    solver_cache_dir: Optional[str] = setting(
        None, "where compiled solvers are kept, relative to this file (null: "
              "$KINOJGM_CACHE_DIR, else ~/.cache/kinojgm-onboard)")

    def __post_init__(self) -> None:
        if not self.min_thrust < self.max_thrust:
            raise ValueError(f"min_thrust = {self.min_thrust} is not below max_thrust = "
                             f"{self.max_thrust}")


@dataclass(frozen=True)
class LinkSettings:
    """The MAVLink link to the flight controller (link/)."""

    url: str = setting("udpin:127.0.0.1:14540", "udpin:HOST:PORT (listen; reply to the flight "
                                                 "controller's address), udpout:HOST:PORT "
                                                 "(send there), or serial:DEVICE:BAUD, e.g. "
                                                 "serial:/dev/ttyTHS2:921600")
    autopilot: Literal["px4", "ardupilot"] = setting(
        "px4", "setpoint and mode conventions: px4 (OFFBOARD, body rates + thrust) or ardupilot "
               "(GUIDED_NOGPS, attitude + rates + thrust; set GUID_OPTIONS bit 3 so thrust is "
               "thrust)")
    fc_sysid: int = setting(1, "the flight controller's system id (the service takes it too)",
                            lo=1, hi=255)
    fc_compid: int = setting(1, "the flight controller's component id", lo=1, hi=255)
    gcs_sysids: tuple[int, ...] = setting(
        (255, 245), "system ids whose goals and commands are accepted (255: QGroundControl / "
                    "MAVProxy, 245: MAVSDK); anything else is counted and refused", lo=1, hi=255)
    signing_key_file: Optional[str] = setting(
        None, "MAVLink 2 signing: a file holding the 32-byte secret key (raw, or 64 hex "
              "digits; `kinojgm-onboard keygen` writes one). With a key, outgoing messages are "
              "signed and every message taken, the flight controller's too, must be signed "
              "with it")
    authority: Literal["signed", "allow_list"] = setting(
        "signed", "who may send goals and commands over MAVLink: signed (a valid signature "
                  "with signing_key_file; without a key none are taken) or allow_list (no "
                  "key: unsigned goals from gcs_sysids are taken, which anyone on the link can "
                  "forge; only where signing is impossible, and said at every start)")
    fc_address: Optional[str] = setting(
        None, "udpin: the flight controller's HOST:PORT; nothing else is read or sent to "
              "(null: the first address that sends the flight controller's messages, pinned "
              "for the life of the process)")
    odometry_rate_hz: float = setting(100.0, "ODOMETRY rate requested from the flight "
                                            "controller", lo=5.0, hi=500.0)
    imu_rate_hz: float = setting(50.0, "HIGHRES_IMU rate requested (the force observer)",
                                 lo=1.0, hi=500.0)
    setpoint_rate_hz: float = setting(100.0, "SET_ATTITUDE_TARGET stream rate (PX4 needs "
                                             ">= 2 Hz; the service keeps it up in every state "
                                             "while it controls)", lo=5.0, hi=500.0)
    heartbeat_timeout_s: float = setting(1.5, "no HEARTBEAT from the flight controller this "
                                              "long: the link is lost", lo=0.2, hi=30.0)
    command_timeout_s: float = setting(0.5, "wait this long for a COMMAND_ACK before a retry",
                                       lo=0.05, hi=10.0)
    command_retries: int = setting(3, "retries of an unacknowledged command", lo=0, hi=20)


@dataclass(frozen=True)
class ZenohSettings:
    """Zenoh: point clouds and force estimates in, telemetry out (the service flies on
    without it)."""

    enabled: bool = setting(True, "open a zenoh session")
    listen: tuple[str, ...] = setting(
        ("tcp/127.0.0.1:7448",), "endpoints to listen on; loopback only by default (7448: "
                                 "7447 is rmw_zenoh's router)")
    connect: tuple[str, ...] = setting((), "endpoints to connect to")
    multicast: bool = setting(False, "multicast scouting (finds and joins peers on every "
                                     "interface)")
    users_file: Optional[str] = setting(
        None, "zenoh user/password authentication: a file of user:password lines, the "
              "service's own (zenoh.user) among them; a peer not in it cannot connect. Every "
              "user may read telemetry; only command_users may send on cmd/*, only "
              "sensor_users on sensing/* and estimation/* (zenoh access control)")
    user: str = setting("kinojgm-onboard", "the service's own zenoh user name")
    command_users: tuple[str, ...] = setting(("operator",), "users allowed to send goals and "
                                                            "LAND (cmd/*)")
    sensor_users: tuple[str, ...] = setting(("sensors",), "users allowed to send depth clouds "
                                                          "and force estimates")
    unauthenticated_inputs: bool = setting(
        False, "without users_file, still take goals, LAND, clouds and forces from any peer "
               "(a bench set-up; said at every start). Off: without users_file zenoh carries "
               "telemetry only")
    telemetry_rate_hz: float = setting(10.0, "rate of the state, MPC and health streams",
                                       lo=0.1, hi=100.0)


@dataclass(frozen=True)
class MappingSettings:
    """The service's map: a fixed mission area, fused from depth clouds (and a prior)."""

    origin_m: tuple[float, float, float] = setting((-20.0, -20.0, 0.0), "min corner of the "
                                                   "mission area, ENU", lo=-1e5, hi=1e5)
    size_m: tuple[float, float, float] = setting((40.0, 40.0, 5.0), "extent of the mission "
                                                 "area (also the geofence)", lo=1.0, hi=1e4)
    ceiling_m: Optional[float] = setting(
        3.0, "a virtual ceiling (ENU height): the planners' map ends here, routes keep their "
             "clearance below it. A forward depth camera sees little above the vehicle, and a "
             "search that counts unseen space as free climbs over what it has not seen "
             "(null: the mission area's top)", lo=-1e5, hi=1e5)
    prior_file: Optional[str] = setting(None, "a world .npz (boxes, origin, size) loaded as "
                                              "known obstacles at start-up")
    esdf_max_m: float = setting(1.5, "the distance field is kept exactly up to this "
                                     "distance and capped beyond it (incremental updates)",
                                lo=0.3, hi=10.0)
    track_observed: bool = setting(True, "keep the safe route in space the depth camera has "
                                         "seen, and stop along the route before unobserved "
                                         "space (off: unobserved space counts as free; on "
                                         "with a prior map: the prior counts as seen)")
    camera_fov_deg: tuple[float, float] = setting((90.0, 60.0), "the depth camera's horizontal "
                                                  "and vertical field of view", lo=1.0,
                                                  hi=180.0)
    camera_pixels: tuple[int, int] = setting((48, 32), "its rays (pixels) horizontally and "
                                             "vertically, evenly spread over the field of view",
                                             lo=1, hi=4000)
    camera_range_m: float = setting(5.0, "its range: a ray with no return saw free space this "
                                         "far", lo=0.1, hi=100.0)
    camera_rate_hz: float = setting(10.0, "its frame rate: between two frames the seen space "
                                          "ahead shrinks by the way flown, which the speed "
                                          "bound allows for", lo=0.1, hi=1000.0)
    max_cloud_points: int = setting(4096, "a depth cloud with more points is decimated to "
                                          "about this many (every k-th point)", lo=64,
                                    hi=1_000_000)
    observed_cell_m: float = setting(0.2, "cell size of the observed-space grid", lo=0.02,
                                     hi=2.0)

    def __post_init__(self) -> None:
        if self.ceiling_m is not None and self.ceiling_m <= self.origin_m[2] + 1.0:
            raise ValueError(f"ceiling_m = {self.ceiling_m} leaves less than 1 m above the "
                             f"mission area's floor (origin_m z = {self.origin_m[2]})")


@dataclass(frozen=True)
class EstimationSettings:
    """The force estimate e_f: external (zenoh, VID-Fusion's place) or the observer."""

    external_timeout_s: float = setting(0.3, "an external estimate older than this is stale; "
                                             "the observer takes over", lo=0.01, hi=10.0)
    observer_time_constant_s: float = setting(0.3, "low-pass time constant of the built-in "
                                                   "observer", lo=0.01, hi=10.0)
    max_force_mps2: float = setting(4.0, "bound on the norm of any force estimate used (4 "
                                         "m/s^2 tilts a hover by 22 degrees)", lo=0.1,
                                    hi=20.0)
    max_force_rate_mps3: float = setting(20.0, "an external estimate moves from the one in use "
                                               "at most this fast", lo=0.1, hi=1000.0)
    nominal_force_window_s: float = setting(
        0.3, "the external estimates are averaged over this window into the nominal force "
             "n_f the planner and the MPC use (Sec. III-D: e_f,k = n_f + w_k); 0: the newest "
             "estimate alone. 0.3 s: the built-in observer's time constant", lo=0.0, hi=10.0)
    odometry_max_speed_mps: float = setting(20.0, "odometry faster than this is refused (as "
                                                  "stale)", lo=1.0, hi=200.0)
    odometry_max_rate_radps: float = setting(30.0, "odometry with body rates above this is "
                                                   "refused", lo=1.0, hi=200.0)
    odometry_area_slack_m: float = setting(5.0, "odometry farther than this outside the "
                                                "mission area is refused", lo=0.0, hi=1000.0)
    odometry_max_position_std_m: float = setting(
        1.0, "odometry whose own position standard deviation (ODOMETRY.pose_covariance) is "
             "above this is refused", lo=0.01, hi=100.0)
    odometry_min_quality: int = setting(0, "ODOMETRY.quality below this is refused (-1: the "
                                           "estimator failed; 0: not reported)", lo=-1, hi=100)
    hover_thrust_estimate: bool = setting(
        True, "estimate the flight controller's hover thrust in flight (the scale of the "
              "thrust setpoint) from the IMU, starting from vehicle: (PX4's hover thrust "
              "estimator)")
    hover_thrust_from_fc: bool = setting(
        True, "the first guess of the hover thrust is the flight controller's own estimate "
              "when it has one (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER, read at link "
              "up), not vehicle:'s")
    hover_thrust_std: float = setting(0.05, "standard deviation of the first guess of the hover "
                                           "thrust (normalised)", lo=0.001, hi=1.0)
    hover_thrust_drift_per_s: float = setting(0.002, "how fast the hover thrust may drift "
                                                     "(battery sag), per sqrt(s)", lo=0.0,
                                              hi=1.0)
    hover_thrust_accel_noise_mps2: float = setting(
        2.0, "noise of the filtered body-z specific force the estimate weighs (larger than the "
              "IMU's: successive filtered samples are not independent)", lo=0.01, hi=20.0)
    hover_thrust_filter_s: float = setting(0.1, "low-pass time constant applied alike to the "
                                                "specific force and the thrust command",
                                           lo=0.005, hi=5.0)


@dataclass(frozen=True)
class FailsafeSettings:
    """Escalation after the MRS UAV System: hover, then the FC's hold, then land."""

    odometry_timeout_s: float = setting(0.2, "odometry older than this is stale", lo=0.01,
                                        hi=5.0)
    hover_s: float = setting(2.0, "time in HOVER (the service holds the vehicle itself) before "
                                  "escalating", lo=0.0, hi=60.0)
    hold_s: float = setting(5.0, "time in the flight controller's HOLD before LAND", lo=0.0,
                            hi=600.0)
    no_route_s: float = setting(3.0, "no route to the goal for this long: escalate", lo=0.1,
                                hi=600.0)
    look_s: float = setting(
        15.0, "while the searches find routes that the core holds back to look at the "
              "unobserved space they start into (turning, backing off), the goal counts as "
              "routed for up to this long; then no_route_s runs", lo=0.0, hi=600.0)
    solver_failures: int = setting(10, "consecutive failed MPC steps that escalate", lo=1,
                                   hi=10000)
    geofence_margin_m: float = setting(0.0, "the fence is the mission area shrunk by this "
                                            "(routes keep their clearance from its faces)",
                                       lo=0.0, hi=100.0)
    control_deadline_s: float = setting(0.04, "a control tick slower than this is a missed "
                                              "deadline (its setpoint is still used)",
                                        lo=0.005, hi=1.0)
    link_silence_s: float = setting(
        0.5, "every message from the flight controller (odometry at 100 Hz among them) stopped "
             "this long: the link is lost, without waiting for link.heartbeat_timeout_s",
        lo=0.05, hi=30.0)
    link_lost_s: float = setting(
        1.0, "once the link is lost, keep holding this much longer (at once, without a state to "
             "hold with), then stop streaming setpoints so the flight controller's own "
             "offboard-loss failsafe acts (PX4 COM_OF_LOSS_T, COM_OBL_RC_ACT)", lo=0.0, hi=30.0)
    open_loop_max_s: float = setting(
        3.0, "never fly the open-loop level hover (no usable state) longer than this: then "
             "stop streaming, for the flight controller's failsafe", lo=0.1, hi=60.0)
    battery_hold_pct: float = setting(25.0, "remaining battery at or below this: HOLD, then "
                                            "LAND; no new goal is taken", lo=0.0, hi=100.0)
    battery_land_pct: float = setting(15.0, "remaining battery at or below this: LAND now",
                                      lo=0.0, hi=100.0)
    battery_hold_V: Optional[float] = setting(None, "battery voltage at or below this: as "
                                                    "battery_hold_pct (null: not checked)",
                                              lo=0.0, hi=100.0)
    battery_land_V: Optional[float] = setting(None, "battery voltage at or below this: as "
                                                    "battery_land_pct (null: not checked)",
                                              lo=0.0, hi=100.0)
    takeoff_timeout_s: float = setting(15.0, "the take-off has not reached its height after "
                                             "this long: HOLD, then LAND", lo=1.0, hi=600.0)
    arrival_timeout_s: float = setting(300.0, "a goal not reached this long after it was "
                                              "given: HOVER, HOLD, then LAND", lo=1.0,
                                       hi=36000.0)

    def __post_init__(self) -> None:
        if self.battery_land_pct > self.battery_hold_pct:
            raise ValueError("battery_land_pct must not exceed battery_hold_pct")
        if None not in (self.battery_land_V, self.battery_hold_V) and \
                self.battery_land_V > self.battery_hold_V:
            raise ValueError("battery_land_V must not exceed battery_hold_V")


@dataclass(frozen=True)
class MissionSettings:
    """What the service does with a goal."""

    auto_takeoff: bool = setting(True, "on a goal while landed: stream, OFFBOARD, arm, climb")
    goal_in_manual: bool = setting(False, "take a goal while the vehicle flies in a mode the "
                                          "service did not ask for (the pilot's): off, the "
                                          "pilot keeps it until landed")
    request_attempts: int = setting(4, "mode and arm requests the flight controller refuses "
                                       "(or does not acknowledge) this often are given up, "
                                       "said on STATUSTEXT", lo=1, hi=100)
    request_backoff_s: float = setting(1.0, "wait after a refused request, doubling with each "
                                            "refusal", lo=0.05, hi=60.0)
    takeoff_height_m: float = setting(1.0, "climb to this height above the start first",
                                      lo=0.3, hi=50.0)
    takeoff_speed_mps: float = setting(0.8, "the take-off's hold point rises at this speed "
                                            "from where the vehicle stands (a step of "
                                            "takeoff_height_m had the MPC stream full thrust "
                                            "before arming, and the vehicle leapt off the "
                                            "ground)", lo=0.1, hi=5.0)
    arrival_radius_m: float = setting(0.4, "at rest this close to the goal: arrived", lo=0.05,
                                      hi=10.0)
    gp_model_file: Optional[str] = setting(None, "GPResidual .npz (mpc.model gp_mpc needs one; "
                                                 "train it with `kinojgm-onboard train-gp`)")


@dataclass(frozen=True)
class OnlineGPSettings:
    """The GP residual learned in flight (control/gp_online.py), with mpc.model gp_mpc."""

    online: bool = setting(True, "collect residuals in flight and refit the GP off the control "
                                 "path; a refit replaces the one in use only when it predicts "
                                 "held-out residuals better")
    refit_s: float = setting(10.0, "time between refits", lo=1.0, hi=3600.0)
    min_samples: int = setting(150, "samples in the buffer before the first refit", lo=10,
                               hi=100000)
    holdout_fraction: float = setting(0.25, "share of a refit's samples held out to judge it",
                                      lo=0.05, hi=0.5)
    min_gain: float = setting(0.05, "a refit must lower the held-out RMS error by this share",
                              lo=0.0, hi=0.9)
    buffer_cell_mps: float = setting(0.25, "velocity cell of the buffer (each keeps its newest "
                                           "sample)", lo=0.01, hi=5.0)
    buffer_capacity: int = setting(2000, "cells the buffer keeps (the oldest go first)", lo=50,
                                   hi=100000)
    max_residual_mps2: float = setting(8.0, "residuals larger than this per axis (a bump, a "
                                            "touch-down) are not learned", lo=0.5, hi=50.0)


@dataclass(frozen=True)
class RealtimeSettings:
    """How the control path is scheduled against other work on the computer."""

    fifo_priority: int = setting(10, "SCHED_FIFO priority of the event-loop and control "
                                     "threads (odometry in, tick, setpoint out), so a busy "
                                     "core cannot delay a tick; 0 leaves them normal threads. "
                                     "Needs RLIMIT_RTPRIO at least this (the unit's "
                                     "LimitRTPRIO=) or CAP_SYS_NICE; without, a warning and "
                                     "normal threads. The other threads stay normal", lo=0,
                                 hi=98)


@dataclass(frozen=True)
class RecordingSettings:
    """The flight recorder (recording/recorder.py): MCAP files to open in Foxglove and to
    replay with `kinojgm-onboard replay`."""

    enabled: bool = setting(True, "write an MCAP recording of every run")
    dir: str = setting("", "where (relative: to this file's directory); empty: systemd's "
                           "StateDirectory/recordings, else ./recordings")
    max_file_mb: float = setting(200.0, "start a new file past this size", lo=1.0, hi=1e6)
    max_total_mb: float = setting(2000.0, "delete the oldest recordings past this total",
                                  lo=1.0, hi=1e7)
    depth_frames: bool = setting(True, "record the depth clouds (replay of a flight on a "
                                       "sensed map needs them; they are most of the bytes)")
    foxglove_port: int = setting(0, "serve the recording's channels live over Foxglove's "
                                    "WebSocket protocol on this port (0: off; `run "
                                    "--foxglove` sets 8765)", lo=0, hi=65535)
    foxglove_host: str = setting("127.0.0.1", "address the live view listens on (loopback: "
                                              "reach it over an SSH tunnel)")


@dataclass(frozen=True)
class ServiceConfig:
    """Root of config/default.yaml."""

    vehicle_name: str = setting("uav1", "vehicle name used in zenoh keys kinojgm/<name>/...")
    vehicle: VehicleParams = setting(VehicleParams(), "the vehicle's physical parameters")
    planning: PlanningSettings = setting(PlanningSettings(), "route search and mapping")
    mpc: MPCSettings = setting(MPCSettings(), "the tracking MPC")
    link: LinkSettings = setting(LinkSettings(), "the MAVLink link")
    zenoh: ZenohSettings = setting(ZenohSettings(), "zenoh in and out")
    mapping: MappingSettings = setting(MappingSettings(), "the service's map")
    estimation: EstimationSettings = setting(EstimationSettings(), "the force estimate")
    gp: OnlineGPSettings = setting(OnlineGPSettings(), "the GP residual learned in flight")
    failsafe: FailsafeSettings = setting(FailsafeSettings(), "failsafe escalation")
    mission: MissionSettings = setting(MissionSettings(), "goals, take-off, arrival")
    realtime: RealtimeSettings = setting(RealtimeSettings(), "scheduling of the control path")
    recording: RecordingSettings = setting(RecordingSettings(), "the flight recorder")


def load_service_config(path: str | Path) -> ServiceConfig:
    """Load and validate a service config file (raises settings.ConfigError)."""
    return load_yaml(ServiceConfig, path)
