"""The one mapping between thruster commands and RC PWM (channel table of the vessel TOML).

Used by the companion's ``actuators`` output and by sim_bridge's RC-override/MANUAL path.
Linear from trim (value 0) to each end; inside the deadband around trim the value is 0.
"""

from __future__ import annotations

from companion.actuators import PwmChannel


def value_to_pwm(ch: PwmChannel, value: float) -> int:
    """Force (N) or azimuth (deg) to a PWM pulse width (us), clamped to the channel's range."""
    lo, trim, hi = ch.pwm_range_us
    vlo, vhi = ch.value_range
    if value >= 0.0:
        span = (hi - trim) - ch.deadband_us
        pwm = trim + (ch.deadband_us + span * min(value / vhi, 1.0) if value > 0.0 else 0.0)
    else:
        span = (trim - lo) - ch.deadband_us
        pwm = trim - ch.deadband_us - span * min(value / vlo, 1.0)
    return int(round(pwm))


def pwm_to_value(ch: PwmChannel, pwm_us: float) -> float:
    """PWM pulse width (us) to force (N) or azimuth (deg); inverse of :func:`value_to_pwm`."""
    lo, trim, hi = ch.pwm_range_us
    vlo, vhi = ch.value_range
    d = pwm_us - trim
    if abs(d) <= ch.deadband_us:
        return 0.0
    if d > 0:
        return vhi * min((d - ch.deadband_us) / ((hi - trim) - ch.deadband_us), 1.0)
    return vlo * min((-d - ch.deadband_us) / ((trim - lo) - ch.deadband_us), 1.0)
