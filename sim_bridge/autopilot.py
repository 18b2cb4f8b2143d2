"""One vessel's ArduRover emulation as a pure state machine: modes, arming, GUIDED targets,
RC overrides, the mission, timeouts, and the generalized force it puts on the hull.

Nothing here does I/O: every handler takes the :class:`AutopilotState` and returns a new
one plus what to tell the ground station (MAV_RESULT, STATUSTEXT lines).
:mod:`sim_bridge.mavlink_endpoint` turns MAVLink messages into these calls.

Behaviour follows ``docs/ardupilot.md`` and the captures in ``tests/fixtures/ardurover/``:
* custom modes MANUAL 0, HOLD 4, LOITER 5, AUTO 10, GUIDED 15, INITIALISING 16 (boot);
* GUIDED velocity targets become heading ``atan2(vy, vx)`` and speed ``|v|``; heading and
  speed targets expire after ``guided_timeout_s`` with ``target not received last 3secs,
  stopping`` and the boat brakes, staying in GUIDED;
* RC_CHANNELS_OVERRIDE only from ``gcs_sysid``; UINT16_MAX ignores a channel, 0 releases
  it (channels 9-18: 0 and UINT16_MAX ignore, UINT16_MAX-1 releases); each channel expires
  ``rc_override_time_s`` after it was last set; in MANUAL the [[pwm]] channels pass the RC
  values straight to the thrusters (RCIN passthrough);
* AUTO sails to the scenario's target at ``wp_speed_mps`` and switches to HOLD within
  ``wp_radius_m``; HOLD brakes to a stop.

The heading and speed controller acts on the body force directly (sway force zero):
``tau_r = Kp_psi e_psi - Kd_psi r`` and ``tau_u = X(u_d) + Kp_u (u_d - u) + Ki_u int(u_d - u)``,
where ``X(u_d)`` is the hull's surge damping at the target speed (feed-forward), both
saturated at the paper's +-2 limits. Servo outputs are reported like the stock boat of
the captures in the autopilot's own modes (servo1 steering, servo3 throttle) and as the
RC channels in MANUAL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np

from companion.config import spec
from companion.geodesy import DEFAULT_HOME, Home, ned_to_geodetic
from companion.geometry import rotate, wrap_pi
from companion.vessel import Hydrodynamics, VesselConfig
from sim_bridge.servo_mapping import channel_table_tau

UINT16_MAX = 65535
RC_CHANNELS = 18
SERVO_CHANNELS = 16
RC_NEUTRAL_US = 1500  # what RC_CHANNELS reports with no radio (captures)


class Mode(IntEnum):
    """ArduRover's custom_mode numbers (HEARTBEAT.custom_mode, DO_SET_MODE param2)."""

    MANUAL = 0
    HOLD = 4
    LOITER = 5
    AUTO = 10
    GUIDED = 15
    INITIALISING = 16


SETTABLE_MODES = frozenset({Mode.MANUAL, Mode.HOLD, Mode.LOITER, Mode.AUTO, Mode.GUIDED})


class Result(IntEnum):
    """MAV_RESULT values used in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


# MAV_MODE_FLAG bits of HEARTBEAT.base_mode
CUSTOM_MODE_ENABLED = 0x01
GUIDED_ENABLED = 0x08
MANUAL_INPUT_ENABLED = 0x40
SAFETY_ARMED = 0x80

# MAV_FRAME values accepted by SET_POSITION_TARGET_LOCAL_NED
FRAME_LOCAL_NED = 1
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9

# POSITION_TARGET_TYPEMASK bits (set = ignore that field)
_POS_BITS = 0b111
_VEL_BITS = 0b111 << 3
_ACC_BITS = 0b111 << 6
_YAW_BIT = 1 << 10
_YAW_RATE_BIT = 1 << 11

SEV_WARNING = 4
SEV_INFO = 6

GUIDED_TIMEOUT_TEXT = "target not received last 3secs, stopping"  # motorboat_guided_ais.tlog, 77.80 s


@dataclass(frozen=True, slots=True, kw_only=True)
class ControllerGains:
    """Heading PD and speed PI of the autopilot's own controller (GUIDED, AUTO, HOLD)."""

    heading_kp_nm_per_rad: float = spec(4.0, unit="N m/rad", lo=0.0)
    heading_kd_nms_per_rad: float = spec(6.0, unit="N m s/rad", lo=0.0)
    speed_kp_ns_per_m: float = spec(20.0, unit="N s/m", lo=0.0)
    speed_ki_n_per_m: float = spec(4.0, unit="N/m", lo=0.0)
    tau_u_max_n: float = spec(2.0, unit="N", lo=0.0, lo_open=True, doc="paper: +-2")
    tau_r_max_nm: float = spec(2.0, unit="N m", lo=0.0, lo_open=True, doc="paper: +-2")
    turn_slowdown: bool = spec(True, doc="scale the target speed by max(0, cos(heading error))")


@dataclass(frozen=True, slots=True, kw_only=True)
class AutopilotParams:
    """Fixed per-vessel settings (ArduRover parameter names in the docs)."""

    sysid: int = spec(lo=1, hi=254, doc="MAV_SYSID")
    gcs_sysid: int = spec(255, lo=1, hi=255, doc="MAV_GCS_SYSID")
    vessel: VesselConfig = spec(doc="hull: hydrodynamics for feed-forward, [[pwm]] table for RC passthrough")
    target_ned_m: tuple[float, float] = spec(unit="m", doc="the mission's one waypoint")
    home: Home = DEFAULT_HOME
    guided_timeout_s: float = spec(3.0, unit="s", lo=0.0, lo_open=True)
    rc_override_time_s: float = spec(3.0, unit="s", lo=0.0, lo_open=True, doc="RC_OVERRIDE_TIME")
    wp_speed_mps: float = spec(0.4, unit="m/s", lo=0.0, lo_open=True, doc="WP_SPEED: AUTO and position targets")
    wp_radius_m: float = spec(0.5, unit="m", lo=0.0, lo_open=True, doc="WP_RADIUS")
    speed_max_mps: float = spec(1.0, unit="m/s", lo=0.0, lo_open=True, doc="clamp of GUIDED speed targets")
    boot_s: float = spec(2.0, unit="s", lo=0.0, doc="INITIALISING until then (capture: 2.27 s)")
    ekf_ready_s: float = spec(3.0, unit="s", lo=0.0, doc="EKF uses GPS from then on; arming needs it")
    gains: ControllerGains = ControllerGains()


@dataclass(frozen=True, slots=True)
class GuidedTarget:
    """What GUIDED steers to. kind: 'course' (heading + speed), 'position', 'rate' (yaw rate + speed)."""

    kind: str
    received_t_s: float
    heading_rad: float = 0.0
    speed_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    pos_ned_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True, slots=True)
class AutopilotState:
    """Everything the autopilot remembers. ``rc_override_us[i]`` 0 means channel i+1 not overridden."""

    mode: Mode = Mode.INITIALISING
    armed: bool = False
    guided: GuidedTarget | None = None
    guided_stopped: bool = False  # the 3 s timeout fired; braking until a new target
    rc_override_us: tuple[int, ...] = (0,) * RC_CHANNELS
    rc_override_t_s: tuple[float, ...] = (-math.inf,) * RC_CHANNELS
    speed_integral_m: float = 0.0
    mission_complete: bool = False
    servo_us: tuple[int, ...] = (RC_NEUTRAL_US, 0, RC_NEUTRAL_US) + (0,) * (SERVO_CHANNELS - 3)
    throttle_pct: int = 0


@dataclass(frozen=True, slots=True)
class StepOutput:
    """tau_body (3,) [X N, Y N, N N m] for the world, plus events of this step."""

    tau_body: np.ndarray
    texts: tuple[tuple[int, str], ...] = ()
    mode_changed: bool = False


Texts = tuple[tuple[int, str], ...]


# ---------------------------------------------------------------- derived values

def heartbeat_fields(st: AutopilotState) -> tuple[int, int, int]:
    """(base_mode, custom_mode, system_status) as ArduRover fills HEARTBEAT (captures: 0x41/0xC1, 0x09/0x89)."""
    if st.mode in (Mode.MANUAL, Mode.INITIALISING):
        base = MANUAL_INPUT_ENABLED
    elif st.mode in (Mode.GUIDED, Mode.AUTO):
        base = GUIDED_ENABLED
    else:
        base = 0
    base |= CUSTOM_MODE_ENABLED | (SAFETY_ARMED if st.armed else 0)
    status = 2 if st.mode == Mode.INITIALISING else 4  # MAV_STATE_CALIBRATING, then ACTIVE even disarmed
    return base, int(st.mode), status


def ekf_flags(params: AutopilotParams, t_s: float) -> int:
    """EKF_STATUS_REPORT.flags: 831 (0x33f, GPS in use) once ready, 167 (attitude, no position) before."""
    return 831 if t_s >= params.ekf_ready_s else 167


def rc_channels_us(params: AutopilotParams, st: AutopilotState, t_s: float) -> tuple[int, ...]:
    """The 18 RC inputs as RC_CHANNELS reports them: live overrides, else neutral 1500 (no radio)."""
    out = []
    for i in range(RC_CHANNELS):
        v = st.rc_override_us[i]
        live = v != 0 and t_s - st.rc_override_t_s[i] < params.rc_override_time_s
        out.append(v if live else RC_NEUTRAL_US)
    return tuple(out)


def mission_items(params: AutopilotParams) -> tuple[tuple[float, float, float], ...]:
    """(lat_deg, lon_deg, alt_m) of seq 0 (home, absolute alt) and seq 1 (the target, relative alt 0)."""
    lat, lon = ned_to_geodetic(params.target_ned_m[0], params.target_ned_m[1], params.home)
    return ((params.home.lat_deg, params.home.lon_deg, params.home.alt_m), (lat, lon, 0.0))


def mission_current(st: AutopilotState) -> tuple[int, int, int, int]:
    """MISSION_CURRENT (seq, total, mission_state, mission_mode); total excludes home, like ArduPilot."""
    if st.mission_complete:
        state = 5  # MISSION_STATE_COMPLETE
    elif st.mode == Mode.AUTO:
        state = 3  # ACTIVE
    else:
        state = 2  # NOT_STARTED
    return (1, 1, state, 1 if st.mode == Mode.AUTO else 0)


# ---------------------------------------------------------------- commands

def boot(params: AutopilotParams, st: AutopilotState, t_s: float) -> tuple[AutopilotState, Texts]:
    """INITIALISING -> MANUAL once ``boot_s`` has passed (``ArduPilot Ready``)."""
    if st.mode == Mode.INITIALISING and t_s >= params.boot_s:
        return replace(st, mode=Mode.MANUAL), ((SEV_INFO, "ArduPilot Ready"),)
    return st, ()


def set_mode(params: AutopilotParams, st: AutopilotState, custom_mode: int, t_s: float
             ) -> tuple[AutopilotState, Result]:
    """MAV_CMD_DO_SET_MODE / SET_MODE; unknown or unsupported modes FAILED, like ArduPilot's _set_mode_common."""
    if st.mode == Mode.INITIALISING:
        return st, Result.TEMPORARILY_REJECTED
    try:
        mode = Mode(int(custom_mode))
    except ValueError:
        return st, Result.FAILED
    if mode not in SETTABLE_MODES:
        return st, Result.FAILED
    if mode == st.mode:
        return st, Result.ACCEPTED
    return replace(st, mode=mode, guided=None, guided_stopped=False, speed_integral_m=0.0,
                   mission_complete=False if mode == Mode.AUTO else st.mission_complete), Result.ACCEPTED


def arm_disarm(params: AutopilotParams, st: AutopilotState, arm: bool, force: bool, t_s: float
               ) -> tuple[AutopilotState, Result, Texts]:
    """MAV_CMD_COMPONENT_ARM_DISARM; arming needs the EKF (unless forced with param2 = 21196)."""
    if arm == st.armed:
        return st, Result.ACCEPTED, ()
    if arm:
        if not force and (st.mode == Mode.INITIALISING or ekf_flags(params, t_s) & 16 == 0):
            return st, Result.FAILED, ((2, "PreArm: AHRS: waiting for home"),)
        return replace(st, armed=True, speed_integral_m=0.0), Result.ACCEPTED, ((SEV_INFO, "Throttle armed"),)
    return replace(st, armed=False, speed_integral_m=0.0), Result.ACCEPTED, ((SEV_INFO, "Throttle disarmed"),)


def set_position_target_local_ned(params: AutopilotParams, st: AutopilotState, frame: int, type_mask: int,
                                  pos_m: tuple[float, float, float], vel_mps: tuple[float, float, float],
                                  yaw_rad: float, yaw_rate_radps: float, eta: np.ndarray, t_s: float
                                  ) -> AutopilotState:
    """SET_POSITION_TARGET_LOCAL_NED in GUIDED; anything else is ignored silently, like ArduRover.

    Masks whose acceleration bits are not all set are rejected. Velocity becomes heading
    ``atan2(vy, vx)`` and speed ``|v|`` (clamped to ``speed_max_mps``); with a yaw given the
    heading is that yaw and the speed ``|v|`` signed by vx (reverse); with a yaw rate, that
    rate at the speed. A position target sails there at ``wp_speed_mps``. ``eta`` (3,) is
    the vessel's [north, east, heading] for the body and offset frames.
    """
    if st.mode != Mode.GUIDED or (type_mask & _ACC_BITS) != _ACC_BITS:
        return st
    if frame not in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
        return st
    use_pos = (type_mask & _POS_BITS) != _POS_BITS
    use_vel = (type_mask & _VEL_BITS) != _VEL_BITS
    use_yaw = not type_mask & _YAW_BIT
    use_rate = not type_mask & _YAW_RATE_BIT
    used = (*(pos_m[:2] if use_pos else ()), *(vel_mps[:2] if use_vel else ()), *((yaw_rad,) if use_yaw else ()),
            *((yaw_rate_radps,) if use_rate else ()))
    if not all(math.isfinite(x) for x in used):
        return st   # NaN or inf in a field it would use: dropped, it must never reach the physics (tools.fuzz)
    psi = float(eta[2])
    body = frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
    def to_ned(x: float, y: float) -> tuple[float, float]:
        return rotate(x, y, psi) if body else (x, y)

    if use_pos and not use_vel:
        n, e = to_ned(pos_m[0], pos_m[1])
        if frame != FRAME_LOCAL_NED:
            n, e = n + float(eta[0]), e + float(eta[1])
        target = GuidedTarget("position", t_s, pos_ned_m=(n, e))
    elif use_vel:
        vn, ve = to_ned(vel_mps[0], vel_mps[1])
        speed = min(math.hypot(vn, ve), params.speed_max_mps)
        if use_yaw:
            yaw = yaw_rad + psi if body else yaw_rad
            target = GuidedTarget("course", t_s, heading_rad=wrap_pi(yaw),
                                  speed_mps=speed if vel_mps[0] >= 0.0 else -speed)
        elif use_rate:
            target = GuidedTarget("rate", t_s, speed_mps=speed if vel_mps[0] >= 0.0 else -speed,
                                  yaw_rate_radps=yaw_rate_radps)
        else:
            # a vanishing velocity keeps the present heading rather than turning north
            heading = math.atan2(ve, vn) if speed > 0.01 else psi
            target = GuidedTarget("course", t_s, heading_rad=heading, speed_mps=speed)
    elif use_yaw:
        yaw = yaw_rad + psi if body else yaw_rad
        target = GuidedTarget("course", t_s, heading_rad=wrap_pi(yaw), speed_mps=0.0)
    elif use_rate:
        target = GuidedTarget("rate", t_s, yaw_rate_radps=yaw_rate_radps)
    else:
        return st
    return replace(st, guided=target, guided_stopped=False)


def rc_override(params: AutopilotParams, st: AutopilotState, sender_sysid: int, channels_us: tuple[int, ...],
                t_s: float) -> AutopilotState:
    """RC_CHANNELS_OVERRIDE ``chan1_raw..chan18_raw`` (18 values) from ``sender_sysid``."""
    if sender_sysid != params.gcs_sysid:
        return st
    values = list(st.rc_override_us)
    times = list(st.rc_override_t_s)
    for i, v in enumerate(channels_us[:RC_CHANNELS]):
        v = int(v)
        if i < 8:
            if v == UINT16_MAX:
                continue
        else:
            if v in (0, UINT16_MAX):
                continue
            if v == UINT16_MAX - 1:
                v = 0
        values[i] = v
        times[i] = t_s
    return replace(st, rc_override_us=tuple(values), rc_override_t_s=tuple(times))


# ---------------------------------------------------------------- the control step

def commanded(st: AutopilotState) -> bool:
    """Armed and driven by a companion: GUIDED with a target, or MANUAL with an RC override
    (sim_bridge --hold-until-commanded releases the world once every vessel is)."""
    return st.armed and ((st.mode == Mode.GUIDED and st.guided is not None)
                         or (st.mode == Mode.MANUAL and any(st.rc_override_us)))


def step(params: AutopilotParams, st: AutopilotState, eta: np.ndarray, nu: np.ndarray, t_s: float,
         dt_s: float) -> tuple[AutopilotState, StepOutput]:
    """One autopilot cycle at sim time ``t_s``: timeouts, mode logic and the force on the hull.

    ``eta`` = [north_m, east_m, heading_rad], ``nu`` = [u_mps, v_mps, r_radps] of this vessel.
    """
    st, texts = boot(params, st, t_s)
    texts = list(texts)
    mode_changed = bool(texts)
    rc = rc_channels_us(params, st, t_s)
    if st.armed and st.mode == Mode.MANUAL:
        servo = _passthrough_servos(params, rc)
        tau = channel_table_tau(params.vessel, servo)
        st = replace(st, servo_us=servo, throttle_pct=_pct(tau[0], params.gains.tau_u_max_n))
        return st, StepOutput(tau, tuple(texts), mode_changed)
    if not st.armed or st.mode in (Mode.MANUAL, Mode.INITIALISING):
        st = replace(st, servo_us=_steer_throttle_servos(0.0, 0.0), throttle_pct=0, speed_integral_m=0.0)
        return st, StepOutput(np.zeros(3), tuple(texts), mode_changed)

    heading, speed, rate = float(eta[2]), 0.0, None
    if st.mode == Mode.GUIDED and st.guided is not None and not st.guided_stopped:
        g = st.guided
        if g.kind != "position" and t_s - g.received_t_s >= params.guided_timeout_s:
            st = replace(st, guided_stopped=True)
            texts.append((SEV_WARNING, GUIDED_TIMEOUT_TEXT))
        elif g.kind == "course":
            heading, speed = g.heading_rad, g.speed_mps
        elif g.kind == "rate":
            rate, speed = g.yaw_rate_radps, g.speed_mps
        else:
            heading, speed, arrived = _to_point(params, eta, g.pos_ned_m)
    elif st.mode == Mode.AUTO and not st.mission_complete:
        heading, speed, arrived = _to_point(params, eta, params.target_ned_m)
        if arrived:
            st = replace(st, mode=Mode.HOLD, mission_complete=True, speed_integral_m=0.0)
            texts += [(SEV_INFO, "Reached destination"), (SEV_INFO, "Mission Complete")]
            mode_changed = True
            heading, speed = float(eta[2]), 0.0
    # HOLD, LOITER, a stopped or absent GUIDED target: brake to a stop, keep the heading
    tau, integral = heading_speed_tau(params.gains, params.vessel.hydrodynamics, heading, speed, nu,
                                      float(eta[2]), st.speed_integral_m, dt_s, yaw_rate_radps=rate)
    g = params.gains
    st = replace(st, speed_integral_m=integral, throttle_pct=_pct(tau[0], g.tau_u_max_n),
                 servo_us=_steer_throttle_servos(tau[2] / g.tau_r_max_nm, tau[0] / g.tau_u_max_n))
    return st, StepOutput(tau, tuple(texts), mode_changed)


def heading_speed_tau(gains: ControllerGains, hydro: Hydrodynamics, heading_rad: float, speed_mps: float,
                      nu: np.ndarray, psi_rad: float, integral_m: float, dt_s: float,
                      yaw_rate_radps: float | None = None) -> tuple[np.ndarray, float]:
    """tau_body (3,) steering the hull to ``heading_rad`` (or turning at ``yaw_rate_radps``) at ``speed_mps``.

    Returns (tau, new speed-error integral in m). The integral is frozen while the surge
    force saturates (anti-windup).
    """
    u, r = float(nu[0]), float(nu[2])
    if yaw_rate_radps is None:
        err = wrap_pi(heading_rad - psi_rad)
        tau_r = gains.heading_kp_nm_per_rad * err - gains.heading_kd_nms_per_rad * r
    else:
        err = 0.0
        tau_r = gains.heading_kd_nms_per_rad * (yaw_rate_radps - r)
    u_ref = speed_mps * max(0.0, math.cos(err)) if gains.turn_slowdown else speed_mps
    e_u = u_ref - u
    ff = -(hydro.X_u_kgps * u_ref + hydro.X_uu_kgpm * abs(u_ref) * u_ref + hydro.X_uuu_kgspm2 * u_ref ** 3)
    tau_u_raw = ff + gains.speed_kp_ns_per_m * e_u + gains.speed_ki_n_per_m * integral_m
    lim_u, lim_r = gains.tau_u_max_n, gains.tau_r_max_nm
    tau_u = min(max(tau_u_raw, -lim_u), lim_u)
    if tau_u == tau_u_raw or (tau_u_raw > lim_u) != (e_u > 0.0):
        integral_m += e_u * dt_s
    tau_r = min(max(tau_r, -lim_r), lim_r)
    return np.array([tau_u, 0.0, tau_r]), integral_m


def _to_point(params: AutopilotParams, eta: np.ndarray, target: tuple[float, float]) -> tuple[float, float, bool]:
    dn, de = target[0] - float(eta[0]), target[1] - float(eta[1])
    dist = math.hypot(dn, de)
    if dist <= params.wp_radius_m:
        return float(eta[2]), 0.0, True
    # slow down over the last metres so the stop lands inside the radius
    speed = min(params.wp_speed_mps, 0.5 * dist)
    return math.atan2(de, dn), speed, False


def _passthrough_servos(params: AutopilotParams, rc: tuple[int, ...]) -> tuple[int, ...]:
    """Servo n = RC channel n for every [[pwm]] channel of the hull (SERVOn_FUNCTION = RCINn); others 0."""
    out = [0] * SERVO_CHANNELS
    for ch in params.vessel.pwm:
        if ch.channel <= SERVO_CHANNELS:
            out[ch.channel - 1] = rc[ch.channel - 1]
    return tuple(out)


def _steer_throttle_servos(steer: float, throttle: float) -> tuple[int, ...]:
    """The stock boat's outputs (captures): servo1 steering, servo3 throttle, 1000..2000 us, others 0."""
    out = [0] * SERVO_CHANNELS
    out[0] = int(round(1500 + 500 * min(max(steer, -1.0), 1.0)))
    out[2] = int(round(1500 + 500 * min(max(throttle, -1.0), 1.0)))
    return tuple(out)


def _pct(tau_u: float, tau_u_max: float) -> int:
    return int(round(100.0 * min(max(tau_u / tau_u_max, -1.0), 1.0)))
