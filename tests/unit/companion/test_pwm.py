import pytest

from companion.actuators import PwmChannel
from companion.pwm import pwm_to_value, value_to_pwm
from companion.vessel import load_vessel

FORCE = PwmChannel(channel=1, actuator="a", quantity="force", pwm_range_us=(1100, 1500, 1900),
                   value_range=(-2.0, 2.0), deadband_us=10)
ASYM = PwmChannel(channel=2, actuator="a", quantity="azimuth_deg", pwm_range_us=(1000, 1400, 2000),
                  value_range=(-30.0, 45.0), deadband_us=0)


def test_that_zero_is_trim_and_the_range_ends_are_the_pwm_ends():
    assert value_to_pwm(FORCE, 0.0) == 1500
    assert value_to_pwm(FORCE, 2.0) == 1900 and value_to_pwm(FORCE, -2.0) == 1100
    assert value_to_pwm(ASYM, 45.0) == 2000 and value_to_pwm(ASYM, -30.0) == 1000


def test_that_the_mapping_is_linear_outside_the_deadband_by_hand():
    # +1 N: trim + deadband + (400 - 10) * 0.5 = 1500 + 10 + 195
    assert value_to_pwm(FORCE, 1.0) == 1705
    assert pwm_to_value(FORCE, 1705) == pytest.approx(1.0)
    # asymmetric: +22.5 deg is half of 600 us above trim; -15 deg half of 400 us below
    assert value_to_pwm(ASYM, 22.5) == 1700 and value_to_pwm(ASYM, -15.0) == 1200


def test_that_pulses_inside_the_deadband_read_as_zero():
    for pwm in (1490, 1495, 1500, 1505, 1510):
        assert pwm_to_value(FORCE, pwm) == 0.0
    assert pwm_to_value(FORCE, 1511) > 0.0 and pwm_to_value(FORCE, 1489) < 0.0


def test_that_values_beyond_the_range_are_clamped():
    assert value_to_pwm(FORCE, 5.0) == 1900 and value_to_pwm(FORCE, -5.0) == 1100
    assert pwm_to_value(FORCE, 2100) == 2.0 and pwm_to_value(FORCE, 900) == -2.0


def test_that_every_shipped_channel_round_trips_to_within_one_microsecond_of_resolution():
    for ch in load_vessel("cybership2").pwm:
        lo, hi = ch.value_range
        for k in range(-20, 21):
            v = (hi if k > 0 else -lo) * k / 20.0
            back = pwm_to_value(ch, value_to_pwm(ch, v))
            step = max(hi, -lo) / ((ch.pwm_range_us[2] - ch.pwm_range_us[1]) - ch.deadband_us)
            assert back == pytest.approx(v, abs=step) or abs(v) <= step * ch.deadband_us
