"""The service's small parts: command retries, the force estimate, systemd notify, URLs."""

import socket

import numpy as np
import pytest

from kinojgm_onboard.config import EstimationSettings, VehicleParams
from kinojgm_onboard.estimation.force_observer import ForceObserver
from kinojgm_onboard.estimation.force_source import ForceSource
from kinojgm_onboard.link.commands import CommandTracker
from kinojgm_onboard.link.transport import parse_url
from kinojgm_onboard.service.notify import Notifier
from sitl.config import DisturbanceSettings, SensorSettings, SimConfig
from sitl.vehicle import SimVehicle


def test_commands_are_retried_until_acked_and_fail_when_retries_run_out():
    tr = CommandTracker(timeout_s=0.5, retries=2)
    assert tr.submit(0.0, 176, b"mode", "mode:offboard") == b"mode"
    assert tr.due(0.4) == []
    assert tr.due(0.6) == [b"mode"]                      # first retry
    tr.on_ack(176, 5)                                    # IN_PROGRESS: keep waiting
    assert tr.busy("mode:offboard")
    tr.on_ack(176, 0)
    (res,) = tr.drain()
    assert res.accepted and res.label == "mode:offboard" and not tr.pending
    tr.submit(1.0, 400, b"arm", "arm:True")
    assert tr.due(1.6) == [b"arm"] and tr.due(2.2) == [b"arm"]
    assert tr.due(2.8) == []                             # out of retries
    (res,) = tr.drain()
    assert not res.accepted and res.result == -1
    tr.on_ack(999, 0)                                    # an ack nobody asked for
    assert tr.drain() == []


def test_the_observer_recovers_the_wind_from_the_imu_and_the_commanded_thrust():
    """Hover in the stepping SITL under a [0, 2, 0] disturbance; feed the observer what the
    service would have: the IMU's specific force, the attitude, the commanded thrust."""
    sim = SimVehicle(SimConfig(disturbance=DisturbanceSettings(nominal_W_mps2=(0.0, 2.0, 0.0),
                                                               noise_sigma_mps2=0.0),
                               sensor=SensorSettings(enabled=False)))
    sim.hover_in_offboard(np.array([0.0, 0.0, 2.0]))
    obs = ForceObserver(VehicleParams(), EstimationSettings())
    hover = VehicleParams().hover_thrust
    for _ in range(60):                                  # 3 s at 20 Hz, level and still
        sim.xs[3:6] = 0.0
        sim.set_attitude_target(np.array([1.0, 0, 0, 0]), hover)
        sim.advance(sim.t_s + 0.05)
        e_f = obs.update(sim.t_s, sim.specific_force_B(), sim.q_WB, hover)
    # the vertical part is what the service's thrust model gets wrong about this airframe
    thrust_error = 9.81 * (hover / sim.physics.airframe.hover_thrust - 1.0)
    assert e_f == pytest.approx([0.0, 2.0, thrust_error], abs=0.3)


def test_an_external_estimate_is_used_while_fresh_then_the_observer_then_none():
    src = ForceSource(EstimationSettings(external_timeout_s=0.3))
    assert src.current(0.0)[1] == "none"
    src.observer(0.0, np.array([0.1, 0.0, 0.0]))
    src.external(0.1, np.array([0.0, 2.0, 0.0]), "vid-fusion")
    e_f, source = src.current(0.2)
    assert source == "external:vid-fusion" and e_f == pytest.approx([0, 2, 0])
    assert not src.external(0.25, np.array([np.nan, 0, 0]))          # refused, counted
    assert src.rejected == 1
    src.observer(0.5, np.array([0.0, 1.5, 0.0]))
    e_f, source = src.current(0.6)                                   # external is stale
    assert source == "observer" and e_f == pytest.approx([0, 1.5, 0])
    assert src.current(2.0)[1] == "none"


def test_notify_speaks_the_systemd_protocol_to_a_path_and_an_abstract_socket(tmp_path):
    path = str(tmp_path / "notify")
    for address, env in ((path, path), ("\0kinojgm-test-notify", "@kinojgm-test-notify")):
        server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        server.bind(address)
        server.settimeout(2.0)
        n = Notifier({"NOTIFY_SOCKET": env, "WATCHDOG_USEC": "3000000"})
        assert n.watchdog_s == 3.0
        assert n.notify("READY=1", "STATUS=link up")
        assert server.recv(256) == b"READY=1\nSTATUS=link up"
        n.close()
        server.close()
    assert not Notifier({}).enabled and not Notifier({}).notify("READY=1")


@pytest.mark.parametrize("url, kind", [("udpin:127.0.0.1:14540", "udpin"),
                                       ("udpout:10.0.0.2:14550", "udpout"),
                                       ("serial:/dev/ttyTHS0:921600", "serial")])
def test_link_urls_parse(url, kind):
    assert parse_url(url).kind == kind


@pytest.mark.parametrize("url", ["tcp:1.2.3.4:5", "udpin:host", "serial:/dev/ttyS0:123",
                                 "udpin:1.2.3.4:99999", "nonsense"])
def test_bad_link_urls_say_what_was_expected(url):
    with pytest.raises(ValueError, match="link url"):
        parse_url(url)
