"""The service's settings, as frozen dataclasses (config/default.yaml documents each key)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kinojgm_onboard.settings import load_yaml, setting

G_MPS2 = 9.81  # standard gravity used throughout (paper: g_W = [0, 0, -g])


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
class ServiceConfig:
    """Root of config/default.yaml."""

    vehicle_name: str = setting("uav1", "vehicle name used in zenoh keys kinojgm/<name>/...")
    vehicle: VehicleParams = setting(VehicleParams(), "the vehicle's physical parameters")


def load_service_config(path: str | Path) -> ServiceConfig:
    """Load and validate a service config file (raises settings.ConfigError)."""
    return load_yaml(ServiceConfig, path)
