"""A draining flight battery for the SITL's SYS_STATUS, pure: charge drawn at a current
that grows with the collective thrust (hover current at hover thrust, as a multirotor's
power grows with thrust^1.5), and a resting voltage linear in the charge left."""

from __future__ import annotations

from sitl.config import BatterySettings

CELL_FULL_V, CELL_EMPTY_V = 4.2, 3.5


class Battery:
    def __init__(self, settings: BatterySettings, hover_thrust: float) -> None:
        self.s = settings
        self.hover_thrust = hover_thrust
        self.charge_mAh = settings.capacity_mAh * settings.start_pct / 100.0
        self.current_A = 0.0

    def drain(self, dt_s: float, thrust: float, armed: bool) -> None:
        """thrust: the normalised collective thrust commanded (0..1)."""
        load = max(thrust, 0.0) / self.hover_thrust
        self.current_A = self.s.idle_current_A + (self.s.hover_current_A * load ** 1.5
                                                  if armed else 0.0)
        self.charge_mAh = max(self.charge_mAh - self.current_A * dt_s / 3.6, 0.0)

    @property
    def remaining_pct(self) -> int:
        return int(round(100.0 * self.charge_mAh / self.s.capacity_mAh))

    @property
    def voltage_V(self) -> float:
        frac = self.charge_mAh / self.s.capacity_mAh
        return self.s.cells * (CELL_EMPTY_V + frac * (CELL_FULL_V - CELL_EMPTY_V))
