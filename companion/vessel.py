"""Fossen 3-DOF surface-vessel model (paper eq. 1-3), shared by the simulator and the controller.

Frames, stated once for the whole project: the world frame is local NED (x north, y east,
heading psi clockwise from north); the body frame has x forward, y starboard.
``eta = [north_m, east_m, heading_rad]`` and ``nu = [u_mps, v_mps, r_radps]``.

    eta_dot = R(psi) nu
    M nu_dot + C(nu) nu + D(nu) nu = tau + R(psi)^T b
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion import config
from companion.actuators import Actuator, AllocationSettings, PwmChannel
from companion.config import spec


@dataclass(frozen=True, slots=True, kw_only=True)
class Hydrodynamics:
    """Rigid-body and hydrodynamic coefficients (Table 1, Fossen's notation, SI units)."""

    m_kg: float = spec(unit="kg", lo=0.0, lo_open=True)
    x_g_m: float = spec(unit="m")
    I_z_kgm2: float = spec(unit="kg m^2", lo=0.0, lo_open=True)
    X_udot_kg: float = spec(unit="kg")
    Y_vdot_kg: float = spec(unit="kg")
    Y_rdot_kgm: float = spec(unit="kg m")
    N_vdot_kgm: float = spec(unit="kg m")
    N_rdot_kgm2: float = spec(unit="kg m^2")
    X_u_kgps: float = spec(unit="kg/s")
    X_uu_kgpm: float = spec(unit="kg/m")
    X_uuu_kgspm2: float = spec(unit="kg s/m^2")
    Y_v_kgps: float = spec(unit="kg/s")
    Y_vv_kgpm: float = spec(unit="kg/m")
    Y_rv_kg: float = spec(unit="kg")
    Y_r_kgmps: float = spec(unit="kg m/s")
    Y_vr_kg: float = spec(unit="kg")
    Y_rr_kgm: float = spec(unit="kg m")
    N_v_kgmps: float = spec(unit="kg m/s")
    N_vv_kg: float = spec(unit="kg")
    N_rv_kgm: float = spec(unit="kg m")
    N_r_kgm2ps: float = spec(unit="kg m^2/s")
    N_vr_kgm: float = spec(unit="kg m")
    N_rr_kgm2: float = spec(unit="kg m^2")


@dataclass(frozen=True, slots=True, kw_only=True)
class VesselConfig:
    """One hull: hydrodynamics, thruster layout (eq. 6) and RC passthrough channel table."""

    name: str
    length_m: float = spec(unit="m", lo=0.0, lo_open=True)
    hydrodynamics: Hydrodynamics = spec()
    actuator: tuple[Actuator, ...] = spec()
    allocation: AllocationSettings = spec(AllocationSettings())
    pwm: tuple[PwmChannel, ...] = spec(())

    def __post_init__(self) -> None:
        names = [a.name for a in self.actuator]
        if len(set(names)) != len(names):
            raise ValueError(f"actuator names must be unique, got {names}")
        if not self.actuator:
            raise ValueError("at least one [[actuator]]")
        for ch in self.pwm:
            if ch.actuator not in names:
                raise ValueError(f"pwm channel {ch.channel} names unknown actuator {ch.actuator!r} (known: {names})")
        chans = [c.channel for c in self.pwm]
        if len(set(chans)) != len(chans):
            raise ValueError(f"pwm channels must be unique, got {chans}")


def load_vessel(name_or_path: str | Path) -> VesselConfig:
    """Load ``config/vessels/<name>.toml`` (or an explicit path)."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = config.CONFIG_DIR / "vessels" / f"{name_or_path}.toml"
    return config.load(VesselConfig, path)


@dataclass(frozen=True, eq=False)
class VesselModel:
    """Precomputed matrices of one hull; pass it to the pure functions below."""

    hydro: Hydrodynamics
    M: np.ndarray = field(repr=False)
    M_inv: np.ndarray = field(repr=False)

    @classmethod
    def from_hydro(cls, h: Hydrodynamics) -> "VesselModel":
        M = mass_matrix(h)
        return cls(h, M, np.linalg.inv(M))

    @classmethod
    def from_config(cls, vc: VesselConfig) -> "VesselModel":
        return cls.from_hydro(vc.hydrodynamics)


def rotation(heading_rad: float) -> np.ndarray:
    """R(psi) of eq. 2, (3, 3): body velocity to NED velocity."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def mass_matrix(h: Hydrodynamics) -> np.ndarray:
    """Inertia matrix M including added mass, (3, 3)."""
    return np.array([
        [h.m_kg - h.X_udot_kg, 0.0, 0.0],
        [0.0, h.m_kg - h.Y_vdot_kg, h.m_kg * h.x_g_m - h.Y_rdot_kgm],
        [0.0, h.m_kg * h.x_g_m - h.N_vdot_kgm, h.I_z_kgm2 - h.N_rdot_kgm2],
    ])


def coriolis_matrix(h: Hydrodynamics, nu: np.ndarray) -> np.ndarray:
    """C(nu), (3, 3), skew-symmetric: last row is [-c13, -c23, 0]."""
    u, v, r = nu
    c13 = -(h.m_kg - h.Y_vdot_kg) * v - (h.m_kg * h.x_g_m - h.Y_rdot_kgm) * r
    c23 = (h.m_kg - h.X_udot_kg) * u
    return np.array([[0.0, 0.0, c13], [0.0, 0.0, c23], [-c13, -c23, 0.0]])


def damping_matrix(h: Hydrodynamics, nu: np.ndarray) -> np.ndarray:
    """D(nu), (3, 3), nonlinear hydrodynamic damping (positive where it dissipates)."""
    u, v, r = nu
    au, av, ar = abs(u), abs(v), abs(r)
    d11 = -h.X_u_kgps - h.X_uu_kgpm * au - h.X_uuu_kgspm2 * u * u
    d22 = -h.Y_v_kgps - h.Y_vv_kgpm * av - h.Y_rv_kg * ar
    d23 = -h.Y_r_kgmps - h.Y_vr_kg * av - h.Y_rr_kgm * ar
    d32 = -h.N_v_kgmps - h.N_vv_kg * av - h.N_rv_kgm * ar
    d33 = -h.N_r_kgm2ps - h.N_vr_kgm * av - h.N_rr_kgm2 * ar
    return np.array([[d11, 0.0, 0.0], [0.0, d22, d23], [0.0, d32, d33]])


def coriolis_damping_force(h: Hydrodynamics, nu: np.ndarray) -> np.ndarray:
    """C(nu) nu + D(nu) nu, (3,), in N, N, N m."""
    return coriolis_matrix(h, nu) @ nu + damping_matrix(h, nu) @ nu


def state_derivative(model: VesselModel, eta: np.ndarray, nu: np.ndarray, tau_body: np.ndarray,
                     b_ned: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(eta_dot, nu_dot) of eq. 1 for generalized force ``tau_body`` (3,) and disturbance ``b_ned`` (3,)."""
    R = rotation(eta[2])
    force = tau_body - coriolis_damping_force(model.hydro, nu)
    if b_ned is not None:
        force = force + R.T @ b_ned
    return R @ nu, model.M_inv @ force


def rk4_step(model: VesselModel, eta: np.ndarray, nu: np.ndarray, tau_body: np.ndarray, dt_s: float,
             b_ned: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One classical Runge-Kutta step with tau and b held over ``dt_s``; inputs are not mutated.

    The returned heading is wrapped to (-pi, pi]. Evaluated on plain floats (4x cheaper than the
    matrix form of :func:`state_derivative`, which the tests hold it against).
    """
    f = _scalar_derivative(model)
    x = (float(eta[0]), float(eta[1]), float(eta[2]), float(nu[0]), float(nu[1]), float(nu[2]))
    t = (float(tau_body[0]), float(tau_body[1]), float(tau_body[2]))
    b = None if b_ned is None else (float(b_ned[0]), float(b_ned[1]), float(b_ned[2]))
    k1 = f(x, t, b)
    k2 = f(tuple(xi + 0.5 * dt_s * ki for xi, ki in zip(x, k1)), t, b)
    k3 = f(tuple(xi + 0.5 * dt_s * ki for xi, ki in zip(x, k2)), t, b)
    k4 = f(tuple(xi + dt_s * ki for xi, ki in zip(x, k3)), t, b)
    out = [xi + dt_s / 6.0 * (a + 2.0 * b2 + 2.0 * c + d) for xi, a, b2, c, d in zip(x, k1, k2, k3, k4)]
    out[2] = wrap_pi(out[2])
    return np.array(out[:3]), np.array(out[3:])


def _scalar_derivative(model: VesselModel):
    """The state derivative of eq. 1 as a closure over float coefficients (cached on the model)."""
    cached = _DERIV_CACHE.get(id(model))
    if cached is not None and cached[0] is model:
        return cached[1]
    h = model.hydro
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = model.M_inv.tolist()
    m_v, m_r, m_u = h.m_kg - h.Y_vdot_kg, h.m_kg * h.x_g_m - h.Y_rdot_kgm, h.m_kg - h.X_udot_kg
    Xu, Xuu, Xuuu = h.X_u_kgps, h.X_uu_kgpm, h.X_uuu_kgspm2
    Yv, Yvv, Yrv, Yr, Yvr, Yrr = h.Y_v_kgps, h.Y_vv_kgpm, h.Y_rv_kg, h.Y_r_kgmps, h.Y_vr_kg, h.Y_rr_kgm
    Nv, Nvv, Nrv, Nr, Nvr, Nrr = h.N_v_kgmps, h.N_vv_kg, h.N_rv_kgm, h.N_r_kgm2ps, h.N_vr_kgm, h.N_rr_kgm2
    cos, sin = math.cos, math.sin

    def f(x, tau, b):
        _, _, psi, u, v, r = x
        c, s = cos(psi), sin(psi)
        au, av, ar = abs(u), abs(v), abs(r)
        c13 = -m_v * v - m_r * r
        c23 = m_u * u
        # C(nu) nu + D(nu) nu, row by row
        f0 = c13 * r + (-Xu - Xuu * au - Xuuu * u * u) * u
        f1 = c23 * r + (-Yv - Yvv * av - Yrv * ar) * v + (-Yr - Yvr * av - Yrr * ar) * r
        f2 = -c13 * u - c23 * v + (-Nv - Nvv * av - Nrv * ar) * v + (-Nr - Nvr * av - Nrr * ar) * r
        g0, g1, g2 = tau[0] - f0, tau[1] - f1, tau[2] - f2
        if b is not None:
            g0 += c * b[0] + s * b[1]
            g1 += -s * b[0] + c * b[1]
            g2 += b[2]
        return (c * u - s * v, s * u + c * v, r,
                i00 * g0 + i01 * g1 + i02 * g2, i10 * g0 + i11 * g1 + i12 * g2, i20 * g0 + i21 * g1 + i22 * g2)

    _DERIV_CACHE[id(model)] = (model, f)
    return f


_DERIV_CACHE: dict[int, tuple[VesselModel, object]] = {}


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi
