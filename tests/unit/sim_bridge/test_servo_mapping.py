"""PWM of ArduPilot's servo outputs -> tau on Cybership II, checked by hand against its TOML.

Cybership II (config/vessels/cybership2.toml): azimuths at (-0.25, +0.25) and (-0.25, -0.25),
+-2 N, +-35 deg; bow tunnel at x = 1.0, +-2 N. Channel table: 1 stbd force, 2 stbd azimuth,
3 port force, 4 port azimuth, 5 tunnel force; 1100/1500/1900 us; force deadband 10 us.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from companion.actuators import thruster_columns
from companion.pwm import value_to_pwm
from companion.vessel import load_vessel
from sim_bridge.servo_mapping import (
    RudderThrottle, channel_table_command, channel_table_tau, normalized, rudder_throttle_command, rudder_throttle_tau,
)

CS2 = load_vessel("cybership2")
D = math.radians


def _guided_packets() -> dict[int, tuple[int, ...]]:
    blob = Path(os.environ["ARDUROVER_FIXTURES"], "json_servo_packets_guided_52400-54399.bin").read_bytes()
    rows = [struct.unpack_from("<HHI16H", blob, i) for i in range(0, len(blob), 40)]
    return {r[2]: tuple(r[3:]) for r in rows}


def hand_tau_two_aft_azimuths(force_each_n: float, azimuth_rad: float) -> np.ndarray:
    """Both azimuths at x = -0.25, y = +-0.25 with equal force and angle: the y moments cancel."""
    return 2 * force_each_n * np.array([math.cos(azimuth_rad), math.sin(azimuth_rad), -0.25 * math.sin(azimuth_rad)])


def test_pwm_at_arming_gives_no_force_in_either_layout():
    pwm = _guided_packets()[52524]  # ARM ACK frame (README section 3)
    assert pwm[:4] == (1500, 0, 1500, 0)
    assert rudder_throttle_tau(CS2, pwm) == pytest.approx(np.zeros(3), abs=1e-15)
    assert channel_table_tau(CS2, pwm) == pytest.approx(np.zeros(3), abs=1e-15)


def test_the_first_guided_pwm_maps_to_a_gentle_right_turn_with_a_little_throttle():
    pwm = _guided_packets()[53001]  # ch1 1517, ch3 1502
    s, t = 17 / 500, 2 / 500
    cmd = rudder_throttle_command(CS2.actuator, pwm)
    assert cmd.force_n == pytest.approx([2.0 * t, 2.0 * t, 0.0])
    assert cmd.azimuth_rad == pytest.approx([-s * D(35), -s * D(35), 0.0])  # aft thrusters point to port
    tau = rudder_throttle_tau(CS2, pwm)
    assert tau == pytest.approx(hand_tau_two_aft_azimuths(0.008, -0.034 * D(35)), abs=1e-12)
    assert tau[2] > 0.0  # right rudder yaws to starboard


def test_the_last_guided_pwm_is_a_left_turn_at_a_quarter_throttle():
    pwm = _guided_packets()[54393]  # ch1 1469, ch3 1629
    tau = rudder_throttle_tau(CS2, pwm)
    assert tau == pytest.approx(hand_tau_two_aft_azimuths(2.0 * 129 / 500, 31 / 500 * D(35)), abs=1e-12)
    assert tau[2] < 0.0


def test_the_first_guided_pwm_through_the_channel_table_is_a_small_starboard_push():
    pwm = _guided_packets()[53001]
    cmd = channel_table_command(CS2, pwm)
    stbd = 2.0 * (17 - 10) / (400 - 10)  # outside the 10 us deadband
    assert cmd.force_n == pytest.approx([stbd, 0.0, 0.0])  # ch3 1502 is inside the port deadband
    assert cmd.azimuth_rad == pytest.approx(np.zeros(3))   # ch2, ch4 undriven (0 us)
    # stbd azimuth at y = +0.25 pushing ahead yaws the bow to port: N = -l_y f
    assert channel_table_tau(CS2, pwm) == pytest.approx([stbd, 0.0, -0.25 * stbd], abs=1e-12)


@pytest.mark.parametrize("steer_us", [1510, 1600, 1800, 2000])
def test_right_rudder_turns_the_boat_to_starboard_and_left_to_port(steer_us):
    pwm = [0] * 16
    pwm[0], pwm[2] = steer_us, 1700
    assert rudder_throttle_tau(CS2, pwm)[2] > 0.0
    pwm[0] = 3000 - steer_us
    assert rudder_throttle_tau(CS2, pwm)[2] < 0.0


def test_full_rudder_and_throttle_reach_the_ends_of_the_actuator_ranges():
    pwm = [0] * 16
    pwm[0], pwm[2] = 2000, 1000
    cmd = rudder_throttle_command(CS2.actuator, pwm)
    assert cmd.force_n == pytest.approx([-2.0, -2.0, 0.0])
    assert cmd.azimuth_rad == pytest.approx([-D(35), -D(35), 0.0])
    pwm[0], pwm[2] = 2400, 2400  # beyond SERVOn_MAX: clamped
    cmd = rudder_throttle_command(CS2.actuator, pwm)
    assert cmd.force_n == pytest.approx([2.0, 2.0, 0.0])
    assert cmd.azimuth_rad == pytest.approx([-D(35), -D(35), 0.0])


def test_other_servo_numbers_can_carry_steering_and_throttle():
    pwm = [0] * 16
    pwm[5], pwm[6] = 1750, 1750
    cmd = rudder_throttle_command(CS2.actuator, pwm, RudderThrottle(steering_servo=6, throttle_servo=7))
    assert cmd.force_n == pytest.approx([1.0, 1.0, 0.0])
    assert cmd.azimuth_rad == pytest.approx([-0.5 * D(35), -0.5 * D(35), 0.0])


def test_undriven_outputs_are_zero_not_full_reverse():
    assert normalized(0, (1000, 1500, 2000)) == 0.0
    assert normalized(1000, (1000, 1500, 2000)) == -1.0
    assert rudder_throttle_tau(CS2, [0] * 16) == pytest.approx(np.zeros(3))
    assert channel_table_tau(CS2, [0] * 16) == pytest.approx(np.zeros(3))


def test_sitl_boot_pwm_of_1000_on_channel_5_is_full_reverse_on_the_tunnel():
    # SITL's initial outputs are 1500 x 4 then 1000 (fixture json_servo_packets.bin); with the
    # channel table that is the tunnel at its -2 N end, pushing to port (ahead of the origin).
    pwm = (1500, 1500, 1500, 1500) + (1000,) * 12
    assert channel_table_tau(CS2, pwm) == pytest.approx([0.0, -2.0, -2.0 * 1.0])


def test_channel_table_decodes_what_value_to_pwm_encodes():
    force = np.array([1.3, -0.7, 0.9])
    az_deg = np.array([20.0, -12.0, 0.0])
    pwm = [0] * 16
    for ch in CS2.pwm:
        i = [a.name for a in CS2.actuator].index(ch.actuator)
        pwm[ch.channel - 1] = value_to_pwm(ch, force[i] if ch.quantity == "force" else az_deg[i])
    expected = thruster_columns(CS2.actuator, np.radians(az_deg)) @ force
    # one microsecond is 2/390 N and 35/400 deg: the tolerance of integer PWM
    assert channel_table_tau(CS2, pwm) == pytest.approx(expected, abs=0.01)


@pytest.mark.parametrize("share", [0.5, 1.0])
def test_the_bow_tunnel_on_the_helm_pushes_its_share_to_starboard_on_right_rudder(share):
    pwm = [1750, 0, 1500] + [0] * 13   # half right rudder, no throttle
    cmd = rudder_throttle_command(CS2.actuator, pwm, RudderThrottle(steer_tunnels=share))
    assert cmd.force_n.tolist() == pytest.approx([0.0, 0.0, share * 0.5 * 2.0])
    # tunnel at x = 1.0: column [0, 1, 1.0], so the yaw moment is its force times 1 m, to starboard
    assert rudder_throttle_tau(CS2, pwm, RudderThrottle(steer_tunnels=share)) == pytest.approx(
        [0.0, share, share * 1.0])
    assert rudder_throttle_tau(CS2, pwm)[2] == pytest.approx(0.0)   # stock layout: tunnel idle, no thrust, no moment


def test_that_an_output_the_frame_does_not_carry_is_neutral_and_the_last_one_it_carries_is_read():
    """Steering on servo 1, throttle on servo 3: a frame of 2 outputs has no throttle (no force, not full
    astern); a frame of exactly 3 reads servo 3. The channel table likewise reads its highest channel (5)
    from a frame of 5 and leaves it at 0 N in a frame of 4."""
    short = rudder_throttle_command(CS2.actuator, [1500, 1500])
    assert np.all(short.force_n == 0.0)
    full = rudder_throttle_command(CS2.actuator, [1500, 1500, 1750])      # t = 250 / 500
    assert full.force_n == pytest.approx([1.0, 1.0, 0.0])
    tunnel = value_to_pwm(next(ch for ch in CS2.pwm if ch.channel == 5), 1.0)
    five = channel_table_command(CS2, [1500, 1500, 1500, 1500, tunnel])
    assert five.force_n[2] == pytest.approx(1.0, abs=2.0 / 390)           # 1 us of the 390 us span
    assert channel_table_command(CS2, [1500, 1500, 1500, 1500]).force_n[2] == 0.0


def test_that_pwm_beyond_the_servo_range_is_clamped_at_both_ends():
    assert normalized(900, (1000, 1500, 2000)) == -1.0 and normalized(2100, (1000, 1500, 2000)) == 1.0
    assert normalized(1250, (1000, 1500, 2000)) == -0.5 and normalized(0, (1000, 1500, 2000)) == 0.0
