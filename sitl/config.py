"""The SITL's settings (config/sim.yaml documents each key; CLI flags override them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

from kinojgm_onboard.settings import setting

G_MPS2 = 9.81   # the SITL's own constant (sitl/ takes nothing of the service's model)


@dataclass(frozen=True)
class AirframeSettings:
    """The simulated airframe's true parameters: the SITL's own, never the service's.

    Defaults are a 1.3 kg, 0.35 m (motor to motor) quadrotor of the X500 class, on
    purpose not the service's config/default.yaml vehicle: a user's first config is
    wrong about inertia, hover thrust and inner-loop bandwidth, and so is this one.
    Rotor layout X, FLU: 0 front-left, 1 rear-left, 2 rear-right, 3 front-right.
    """

    mass_kg: float = setting(1.3, "vehicle mass", lo=0.05, hi=50.0)
    inertia_kgm2: tuple[float, float, float] = setting(
        (0.011, 0.012, 0.021), "diagonal of the inertia about body x, y, z", lo=1e-6, hi=10.0)
    arm_length_m: float = setting(0.175, "centre-to-rotor distance", lo=0.02, hi=2.0)
    rotor_speed_max_radps: float = setting(1100.0, "rotor speed at full throttle", lo=10.0,
                                           hi=1e5)
    thrust_coeff_N_per_radps2: float = setting(
        5.8e-6, "rotor thrust T = k w^2", lo=1e-12, hi=1.0)
    torque_coeff_m: float = setting(0.012, "rotor drag torque per newton of its thrust",
                                    lo=0.0, hi=1.0)
    radius_m: float = setting(0.2, "radius of the sphere that bounds the vehicle (collisions)",
                              lo=0.01, hi=5.0)

    def __post_init__(self) -> None:
        if self.rotor_thrust_max_N * 4.0 <= self.mass_kg * G_MPS2:
            raise ValueError(f"4 rotors of {self.rotor_thrust_max_N:.2f} N at most cannot lift "
                             f"{self.mass_kg} kg")

    @property
    def rotor_thrust_max_N(self) -> float:
        """One rotor's thrust at full throttle."""
        return self.thrust_coeff_N_per_radps2 * self.rotor_speed_max_radps ** 2

    @property
    def hover_thrust(self) -> float:
        """Normalised collective thrust (0..1) that balances gravity (thrust linear in
        the normalised command, as PX4 with THR_MDL_FAC = 1 makes it)."""
        return self.mass_kg * G_MPS2 / (4.0 * self.rotor_thrust_max_N)


@dataclass(frozen=True)
class PhysicsSettings:
    """Integration and the effects the controller's nominal model does not know."""

    backend: Literal["native", "rotorpy"] = setting(
        "native", "native: this package's rigid body (fast, for benchmarks); rotorpy: RotorPy's "
                  "multirotor physics (pip install '.[rotorpy]'), the same inner loop on top")
    rotorpy_airframe: str = setting(
        "px4_sihsim_quadx", "with backend rotorpy: the airframe module of rotorpy.vehicles "
                            "(px4_sihsim_quadx, hummingbird, crazyflie); vehicle: is unused")
    rate_hz: float = setting(400.0, "physics (and inner loop) rate", lo=100.0, hi=4000.0)
    motor_time_constant_s: float = setting(0.05, "first-order rotor speed lag (PX4 SIH_T_TAU)",
                                           lo=0.0, hi=0.5)
    drag_body_per_s: tuple[float, float, float] = setting(
        (0.35, 0.35, 0.05), "rotor and body drag per unit mass along body x, y, z, linear in "
                            "the velocity: a = -R D R^T v", lo=0.0, hi=5.0)
    hover_thrust: Optional[float] = setting(
        None, "normalised thrust at hover; null derives it from the vehicle's rotors, a number "
              "rescales their thrust coefficient so the vehicle hovers there", lo=0.05, hi=0.95)


@dataclass(frozen=True)
class InnerLoopSettings:
    """PX4's multicopter attitude (P) and body-rate (P, I, D, FF) loops and its control
    allocation, with PX4's parameter names and default values (mc_att_control,
    mc_rate_control, control_allocator). The rate loop's output is a normalised torque
    that the allocation turns into rotor commands through the geometry it is told
    (CA_ROTOR_CT, CA_ROTOR_KM), which is not the airframe's true one."""

    attitude_gain: tuple[float, float, float] = setting(
        (6.5, 6.5, 2.8), "attitude P gains roll, pitch, yaw (1/s), MC_ROLL_P, MC_PITCH_P, "
                         "MC_YAW_P", lo=0.0, hi=50.0)
    rate_p: tuple[float, float, float] = setting(
        (0.15, 0.15, 0.2), "rate P, MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P", lo=0.0, hi=10.0)
    rate_i: tuple[float, float, float] = setting(
        (0.2, 0.2, 0.1), "rate I, MC_*RATE_I", lo=0.0, hi=10.0)
    rate_d: tuple[float, float, float] = setting(
        (0.003, 0.003, 0.0), "rate D on the filtered angular acceleration, MC_*RATE_D", lo=0.0,
        hi=1.0)
    rate_ff: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "rate feed-forward, MC_*RATE_FF", lo=0.0, hi=10.0)
    rate_int_lim: tuple[float, float, float] = setting(
        (0.3, 0.3, 0.3), "rate integrator limit, MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM",
        lo=0.0, hi=10.0)
    dterm_cutoff_hz: float = setting(30.0, "low-pass cutoff of the D term, IMU_DGYRO_CUTOFF",
                                     lo=1.0, hi=1000.0)
    max_rate_dps: tuple[float, float, float] = setting(
        (220.0, 220.0, 200.0), "body-rate setpoint limits, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, "
                               "MC_YAWRATE_MAX", lo=1.0, hi=2000.0)
    rotor_ct_N: float = setting(6.5, "the allocation's rotor thrust coefficient (N at full "
                                     "throttle), CA_ROTOR0_CT", lo=0.01, hi=200.0)
    rotor_km_m: float = setting(0.05, "the allocation's rotor moment ratio, CA_ROTOR0_KM",
                                lo=0.0, hi=1.0)


@dataclass(frozen=True)
class DisturbanceSettings:
    """Section IV-A: e_f = n_f + w_k, a nominal force plus bounded Gaussian noise (m/s^2)."""

    nominal_W_mps2: tuple[float, float, float] = setting((0.0, 0.0, 0.0),
                                                         "nominal force n_f, ENU", lo=-20, hi=20)
    noise_sigma_mps2: float = setting(0.2, "standard deviation of w_k per axis", lo=0.0, hi=5.0)
    noise_bound_mps2: float = setting(0.5, "|w_k| is clipped to this per axis", lo=0.0, hi=10.0)
    noise_rate_hz: float = setting(20.0, "w_k is drawn at this rate and held between draws",
                                   lo=0.1, hi=4000.0)
    gust_sigma_mps2: float = setting(0.0, "stationary std of a slowly varying gust added to n_f "
                                          "(Ornstein-Uhlenbeck); 0 turns gusts off", lo=0.0, hi=10.0)
    gust_time_constant_s: float = setting(3.0, "correlation time of the gust", lo=0.1, hi=600.0)
    estimate_noise_mps2: float = setting(0.1, "std of the noise on the published force estimate "
                                              "(the stand-in for VID-Fusion)", lo=0.0, hi=5.0)


@dataclass(frozen=True)
class WorldSettings:
    """Random forests like the paper's maps (Fast-Planner random_forest style)."""

    obstacles: int = setting(0, "number of square pillars (paper: 499, 249, 149)", lo=0, hi=20000)
    seed: int = setting(0, "seed of the forest, the noise and the sensor", lo=0)
    size_m: tuple[float, float, float] = setting((40.0, 40.0, 5.0), "map extent x, y, z",
                                                 lo=1.0, hi=1000.0)
    pillar_width_m: tuple[float, float] = setting((0.5, 0.7), "pillar width range", lo=0.05,
                                                  hi=10.0)
    clearance_m: float = setting(2.0, "no pillar within this distance of start or goal (xy)",
                                 lo=0.0, hi=100.0)
    start_W_m: tuple[float, float, float] = setting((-18.0, 0.0, 0.0),
                                                    "vehicle start (on the ground)", lo=-1e4, hi=1e4)
    goal_W_m: tuple[float, float, float] = setting((18.0, 0.0, 1.0),
                                                   "default goal kept clear of pillars", lo=-1e4,
                                                   hi=1e4)
    file: Optional[str] = setting(None, "load the world from this .npz instead of generating it")


@dataclass(frozen=True)
class SensorSettings:
    """A depth camera looking along body x: obstacle surface points by ray casting."""

    enabled: bool = setting(True, "simulate the depth sensor")
    range_m: float = setting(5.0, "maximum range", lo=0.1, hi=100.0)
    fov_deg: tuple[float, float] = setting((90.0, 60.0), "horizontal and vertical field of view",
                                           lo=1.0, hi=180.0)
    pixels: tuple[int, int] = setting((48, 32), "rays horizontally and vertically", lo=1, hi=2000)
    rate_hz: float = setting(10.0, "frame rate", lo=0.1, hi=100.0)
    noise_m: float = setting(0.0, "std of Gaussian range noise", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class AutopilotSettings:
    """PX4-like behaviour of the simulated flight controller."""

    com_of_loss_t_s: float = setting(1.0, "offboard setpoint loss time before failsafe "
                                          "(PX4 COM_OF_LOSS_T)", lo=0.1, hi=60.0)
    offboard_min_rate_hz: float = setting(2.0, "setpoint stream rate needed to enter OFFBOARD",
                                          lo=0.5, hi=100.0)
    failsafe_hold_s: float = setting(3.0, "time in HOLD after offboard loss before LAND", lo=0.0,
                                     hi=600.0)
    takeoff_alt_m: float = setting(2.5, "takeoff height when the command gives none "
                                        "(PX4 MIS_TAKEOFF_ALT)", lo=0.2, hi=100.0)
    land_speed_mps: float = setting(0.7, "descent speed in LAND (PX4 MPC_LAND_SPEED)", lo=0.1,
                                    hi=5.0)
    disarm_after_land_s: float = setting(2.0, "auto-disarm delay once landed "
                                              "(PX4 COM_DISARM_LAND)", lo=0.0, hi=60.0)
    trusted_sysids: tuple[int, ...] = setting(
        (1, 245, 255), "MAVLink system ids whose messages are handled (1: the onboard computer, "
                       "245: MAVSDK, 255: QGroundControl / MAVProxy); others are counted and "
                       "dropped", lo=1, hi=255)
    refuse_modes: tuple[str, ...] = setting(
        (), "modes this flight controller refuses to enter (fault injection: e.g. offboard, "
            "as an FC whose pre-flight checks fail)")
    hover_thrust_error: float = setting(
        0.04, "relative error of the flight controller's own hover-thrust estimate (PX4 "
              "MPC_THR_HOVER, learned on earlier flights) against the airframe's true one: "
              "its position control uses it, and it serves it as the parameter", lo=-0.5,
        hi=0.5)
    home_lat_lon_alt: tuple[float, float, float] = setting(
        (51.4988, -0.1749, 20.0), "geodetic position of the world origin (deg, deg, m AMSL)",
        lo=-180.0, hi=10000.0)


@dataclass(frozen=True)
class LinkSettings:
    """Where the SITL speaks MAVLink (UDP) and zenoh."""

    onboard: str = setting("127.0.0.1:14540", "API / onboard link: the address the SITL sends "
                                               "to (PX4 SITL's 14540)")
    gcs: str = setting("127.0.0.1:14550", "ground-station link: the address the SITL sends to; "
                                           "'' turns it off")
    zenoh: bool = setting(True, "publish depth points and the force estimate on zenoh")
    zenoh_listen: tuple[str, ...] = setting((), "zenoh endpoints to listen on, e.g. "
                                                "tcp/127.0.0.1:7447; empty: zenoh's default")
    zenoh_connect: tuple[str, ...] = setting((), "zenoh endpoints to connect to")
    zenoh_multicast: bool = setting(True, "zenoh multicast scouting (off in tests)")
    zenoh_auth_file: Optional[str] = setting(
        None, "a file with one user:password line: the SITL's zenoh credentials (the "
              "service's zenoh.users_file lists them under its sensor_users)")
    signing_key_file: Optional[str] = setting(
        None, "MAVLink 2 signing as PX4's MAV_SIGN_CFG: sign everything sent, and take only "
              "frames signed with this key (32 raw bytes or 64 hex digits)")


@dataclass(frozen=True)
class BatterySettings:
    """The flight battery SYS_STATUS reports (a 4S pack of the X500 class)."""

    capacity_mAh: float = setting(5000.0, "capacity", lo=1.0, hi=100000.0)
    start_pct: float = setting(100.0, "charge at start", lo=0.0, hi=100.0)
    cells: int = setting(4, "cells in series", lo=1, hi=14)
    hover_current_A: float = setting(18.0, "current at hover thrust", lo=0.0, hi=500.0)
    idle_current_A: float = setting(0.5, "current with the motors off", lo=0.0, hi=50.0)


@dataclass(frozen=True)
class SimConfig:
    """Root of config/sim.yaml: the simulated vehicle, its world and its links."""

    vehicle_name: str = setting("uav1", "name in the zenoh keys kinojgm/<name>/...")
    vehicle: AirframeSettings = setting(AirframeSettings(), "the simulated airframe's true "
                                                            "parameters (its own)")
    physics: PhysicsSettings = setting(PhysicsSettings(), "integration and unmodelled effects")
    inner_loop: InnerLoopSettings = setting(InnerLoopSettings(), "inner attitude controller")
    disturbance: DisturbanceSettings = setting(DisturbanceSettings(), "wind (paper IV-A)")
    world: WorldSettings = setting(WorldSettings(), "obstacles, start and goal")
    sensor: SensorSettings = setting(SensorSettings(), "depth sensor")
    autopilot: AutopilotSettings = setting(AutopilotSettings(), "flight-controller behaviour")
    battery: BatterySettings = setting(BatterySettings(), "the flight battery")
    link: LinkSettings = setting(LinkSettings(), "MAVLink and zenoh endpoints")
