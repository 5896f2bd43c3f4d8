"""The commands in flight (control/dead_time.py): the state a tick's command will meet."""

from __future__ import annotations

import numpy as np
import pytest

from kinojgm_onboard.control.dead_time import CommandsInFlight
from kinojgm_onboard.model import G_MPS2, rate_command_rk4

TAU = np.array([0.1, 0.1, 0.3])


def _hover_x() -> np.ndarray:
    x = np.zeros(13)
    x[2], x[6] = 1.0, 1.0
    return x


def _fly(x: np.ndarray, u: np.ndarray, t_s: float) -> np.ndarray:
    for _ in range(int(round(t_s / 0.001))):
        x = rate_command_rk4(x, u, np.zeros(3), 0.001, TAU)
    return x


def _hover_then_roll_at_0_95(keep_s: float) -> tuple[CommandsInFlight, np.ndarray, np.ndarray]:
    """Commands sent at 20 Hz: a level hover, then a 1 rad/s roll at t = 0.95 s."""
    inflight = CommandsInFlight(keep_s=keep_s)
    hover, roll = np.array([G_MPS2, 0, 0, 0]), np.array([G_MPS2, 1.0, 0, 0])
    for k in range(19):
        inflight.sent(0.05 * k, hover)
    inflight.sent(0.95, roll)
    return inflight, hover, roll


def test_the_state_met_is_flown_by_the_commands_sent_a_dead_time_before():
    """Ticks at 20 Hz: a level hover command, then a 1 rad/s roll command at t = 0.95.
    With a 70 ms dead time, the tick at 1.0 s solves from the state at 1.07 s: the vehicle
    still flies the hover command until 1.02 s and the roll command after it."""
    inflight, hover, roll = _hover_then_roll_at_0_95(keep_s=0.2)
    x0 = _hover_x()
    met = inflight.state_at(x0, 1.0, 1.0, 0.07, np.zeros(3), TAU)
    expected = _fly(_fly(x0, hover, 0.02), roll, 0.05)
    assert met == pytest.approx(expected, abs=1e-5)
    assert met[10] == pytest.approx(1.0 - np.exp(-0.05 / 0.1), abs=1e-4)


def test_no_dead_time_is_the_measured_state_and_an_unknown_command_gives_none():
    inflight = CommandsInFlight(keep_s=0.2)
    x0 = _hover_x()
    assert np.array_equal(inflight.state_at(x0, 1.0, 1.0, 0.0, np.zeros(3), TAU), x0)
    assert inflight.state_at(x0, 1.0, 1.0, 0.05, np.zeros(3), TAU) is None     # nothing sent
    inflight.sent(0.98, np.array([G_MPS2, 0, 0, 0]))
    assert inflight.state_at(x0, 1.0, 1.0, 0.05, np.zeros(3), TAU) is None     # 0.95 unknown
    inflight.sent(0.99, None)                  # a fallback: the record starts again
    inflight.sent(1.0, np.array([G_MPS2, 0, 0, 0]))
    assert inflight.state_at(x0, 1.01, 1.01, 0.02, np.zeros(3), TAU) is None
    assert inflight.state_at(x0, 1.03, 1.03, 0.02, np.zeros(3), TAU) is not None


def test_a_state_measured_before_the_tick_is_flown_on_through_its_age_as_well():
    """Odometry 40 ms old at a tick at 1.0 s (it waited in a busy computer), a 30 ms dead
    time: the state met at 1.03 s is flown from 0.96 s, by the hover command sent at
    0.9 s until 0.98 s and the roll command sent at 0.95 s after it. Flown from the tick
    as if the state were fresh, it misses the roll rate built up over those 40 ms."""
    inflight, hover, roll = _hover_then_roll_at_0_95(keep_s=0.3)
    x0 = _hover_x()
    met = inflight.state_at(x0, 0.96, 1.0, 0.03, np.zeros(3), TAU)
    expected = _fly(_fly(x0, hover, 0.02), roll, 0.05)
    assert met == pytest.approx(expected, abs=1e-5)
    as_if_fresh = inflight.state_at(x0, 1.0, 1.0, 0.03, np.zeros(3), TAU)
    assert abs(as_if_fresh[10] - expected[10]) > 0.1
    # with no dead time the age alone is flown: the roll command from 0.95 s on
    aged = inflight.state_at(x0, 0.94, 1.0, 0.0, np.zeros(3), TAU)
    assert aged == pytest.approx(_fly(_fly(x0, hover, 0.01), roll, 0.05), abs=1e-5)


def test_the_record_of_held_commands_keeps_the_one_held_over_its_horizon():
    """What both the rate-loop estimate and the commands in flight read back: a command
    sent before the horizon but still held at it stays; older ones go; the mean over an
    interval weighs each command by how long it was held in it."""
    from kinojgm_onboard.estimation.held_commands import HeldCommands, held_mean

    sent = HeldCommands()
    for k, c in enumerate([0.0, 1.0, 2.0, 3.0]):
        sent.append(0.05 * k, np.full(3, c))          # sent at 0, 0.05, 0.10, 0.15 s
    sent.keep_from(0.12)
    times, commands = sent.arrays()
    assert times == pytest.approx([0.10, 0.15]) and sent.first_s == pytest.approx(0.10)
    # over [0.12, 0.17]: 2 for 0.03 s, then 3 for 0.02 s
    assert held_mean(times, commands, np.array([0.12]), np.array([0.17]))[0] == \
        pytest.approx(np.full(3, (2 * 0.03 + 3 * 0.02) / 0.05))
    sent.clear()
    assert len(sent) == 0
