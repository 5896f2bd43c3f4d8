"""The SITL's settings (config/sim.yaml documents each key; CLI flags override them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from kinojgm_onboard.config import VehicleParams
from kinojgm_onboard.settings import setting


@dataclass(frozen=True)
class PhysicsSettings:
    """Integration and the effects the controller's nominal model does not know."""

    rate_hz: float = setting(400.0, "physics (and inner attitude loop) rate", lo=100.0, hi=4000.0)
    motor_time_constant_s: float = setting(0.03, "first-order rotor thrust lag", lo=0.0, hi=0.5)
    drag_body_per_s: tuple[float, float, float] = setting(
        (0.3, 0.3, 0.1), "linear drag per unit mass along body x, y, z: a = -R D R^T v", lo=0.0,
        hi=5.0)
    hover_thrust: Optional[float] = setting(
        None, "normalised thrust at hover; null derives it from vehicle.rotor_thrust_max_N, a "
              "number rescales the simulated rotors so the vehicle hovers there", lo=0.05, hi=0.95)


@dataclass(frozen=True)
class InnerLoopSettings:
    """The PX4-like attitude (P) and body-rate (P, with gyroscopic feed-forward) loops."""

    attitude_gain: tuple[float, float, float] = setting(
        (6.5, 6.5, 2.8), "attitude P gains roll, pitch, yaw (1/s), as PX4 MC_*_P", lo=0.0, hi=50.0)
    rate_gain: tuple[float, float, float] = setting(
        (25.0, 25.0, 10.0), "body-rate P gains (1/s): tau = J k (w_sp - w) + w x J w", lo=0.0,
        hi=200.0)
    max_rate_dps: tuple[float, float, float] = setting(
        (220.0, 220.0, 200.0), "body-rate setpoint limits roll, pitch, yaw", lo=1.0, hi=2000.0)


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


@dataclass(frozen=True)
class SimConfig:
    """Root of config/sim.yaml: the simulated vehicle, its world and its links."""

    vehicle_name: str = setting("uav1", "name in the zenoh keys kinojgm/<name>/...")
    vehicle: VehicleParams = setting(VehicleParams(), "the simulated vehicle's true parameters")
    physics: PhysicsSettings = setting(PhysicsSettings(), "integration and unmodelled effects")
    inner_loop: InnerLoopSettings = setting(InnerLoopSettings(), "inner attitude controller")
    disturbance: DisturbanceSettings = setting(DisturbanceSettings(), "wind (paper IV-A)")
    world: WorldSettings = setting(WorldSettings(), "obstacles, start and goal")
    sensor: SensorSettings = setting(SensorSettings(), "depth sensor")
    autopilot: AutopilotSettings = setting(AutopilotSettings(), "flight-controller behaviour")
    link: LinkSettings = setting(LinkSettings(), "MAVLink and zenoh endpoints")
