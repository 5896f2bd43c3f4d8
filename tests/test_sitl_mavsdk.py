"""MAVSDK, a real third-party MAVLink client, flies the SITL over UDP on 127.0.0.1."""

import asyncio
import contextlib

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from conftest import free_udp_port, run
from sitl.config import DisturbanceSettings, LinkSettings, PhysicsSettings, SimConfig
from sitl.realtime import RealtimeSitl


@contextlib.asynccontextmanager
async def flying_sitl(cfg_kwargs: dict):
    """A running SITL and a MAVSDK System connected to it, with its plugins."""
    port = free_udp_port()
    cfg = SimConfig(link=LinkSettings(onboard=f"127.0.0.1:{port}", gcs="", zenoh=False),
                    **cfg_kwargs)
    async with RealtimeSitl(cfg) as sitl:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK found no autopilot"
            yield sitl, TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        finally:
            mavsdk.destroy()


async def first(gen, where=lambda v: True, timeout_s=5.0):
    async def take():
        async for value in gen:
            if where(value):
                return value
    return await asyncio.wait_for(take(), timeout_s)


async def take_off(tel, action, height_m=2.5):
    await action.arm()
    await action.takeoff()
    await first(tel.subscribe_position_velocity_ned(),
                lambda pv: -pv.position.down_m > height_m - 0.1, timeout_s=15.0)
    await asyncio.sleep(1.0)


async def start_level_offboard(offboard, thrust):
    # yaw 90 deg NED faces east, the SITL's initial heading (ENU yaw 0)
    await offboard.set_attitude(Attitude(0.0, 0.0, 90.0, thrust))
    await asyncio.sleep(0.3)
    await offboard.start()


def test_mavsdk_reads_telemetry_arms_and_holds_altitude_in_offboard():
    calm = {"disturbance": DisturbanceSettings(noise_sigma_mps2=0.0)}

    async def body():
        async with flying_sitl(calm) as (sitl, tel, action, offboard):
            pv = await first(tel.subscribe_position_velocity_ned(),
                             lambda pv: np.isfinite(pv.position.north_m))
            assert (pv.position.north_m, pv.position.east_m, pv.position.down_m) == \
                pytest.approx((0.0, -18.0, 0.0), abs=1e-3)   # ENU start (-18, 0, 0)
            euler = await first(tel.subscribe_attitude_euler(),
                                lambda e: np.isfinite(e.yaw_deg))
            assert euler.yaw_deg == pytest.approx(90.0, abs=0.5)
            assert abs(euler.roll_deg) < 0.5 and abs(euler.pitch_deg) < 0.5
            q = await first(tel.subscribe_attitude_quaternion(), lambda q: np.isfinite(q.w))
            assert np.linalg.norm([q.w, q.x, q.y, q.z]) == pytest.approx(1.0)

            await take_off(tel, action)
            assert await first(tel.subscribe_armed(), timeout_s=3.0)
            await start_level_offboard(offboard, sitl.vehicle.physics.airframe.hover_thrust)
            assert await offboard.is_active()
            heights = []
            loop = asyncio.get_running_loop()
            t_end = loop.time() + 5.0
            async for pv in tel.subscribe_position_velocity_ned():
                heights.append(-pv.position.down_m)
                if loop.time() > t_end:
                    break
            assert len(heights) > 20
            assert np.max(np.abs(np.array(heights) - heights[0])) < 0.2
    run(body(), 60)


def test_wind_drifts_a_level_vehicle_along_plus_y_enu_as_the_model_predicts():
    wind = {"disturbance": DisturbanceSettings(nominal_W_mps2=(0.0, 2.0, 0.0),
                                              noise_sigma_mps2=0.0),
            "physics": PhysicsSettings(drag_body_per_s=(0.0, 0.0, 0.0))}

    async def body():
        async with flying_sitl(wind) as (sitl, tel, action, offboard):
            await take_off(tel, action)
            await start_level_offboard(offboard, sitl.vehicle.physics.airframe.hover_thrust)
            await asyncio.sleep(0.5)  # attitude settles level
            loop = asyncio.get_running_loop()
            t, east_v, north_v = [], [], []
            t_end = loop.time() + 2.0
            async for pv in tel.subscribe_position_velocity_ned():
                t.append(loop.time())
                east_v.append(pv.velocity.east_m_s)
                north_v.append(pv.velocity.north_m_s)
                if t[-1] > t_end:
                    break
            # Eq. 1 at level attitude and hover thrust: v_dot = e_f = +2 along ENU y, which
            # is north on the NED wire (ENU x is east).
            slope_east = np.polyfit(t, east_v, 1)[0]
            slope_north = np.polyfit(t, north_v, 1)[0]
            assert slope_north == pytest.approx(2.0, rel=0.1)
            assert abs(slope_east) < 0.2
    run(body(), 60)
