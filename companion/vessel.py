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

import numba
import numpy as np

from companion import config
from companion.actuators import Actuator, AllocationSettings, PwmChannel
from companion.config import spec
from companion.geometry import wrap_pi  # noqa: F401  (re-exported: the one wrap lives there)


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
    """Precomputed matrices of one hull; pass it to the pure functions below.

    ``coeffs`` (18,) packs the hydrodynamic coefficients in the order of _COEFFS, for the
    compiled kernels.
    """

    hydro: Hydrodynamics
    M: np.ndarray = field(repr=False)
    M_inv: np.ndarray = field(repr=False)
    coeffs: np.ndarray = field(repr=False)

    @classmethod
    def from_hydro(cls, h: Hydrodynamics) -> "VesselModel":
        M = mass_matrix(h)
        return cls(h, M, np.linalg.inv(M), _pack(h))

    @classmethod
    def from_config(cls, vc: VesselConfig) -> "VesselModel":
        return cls.from_hydro(vc.hydrodynamics)


def rotation(heading_rad: float) -> np.ndarray:
    """R(psi) of eq. 2, (3, 3): body velocity to NED velocity (companion.geometry.rotate in the plane)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def mass_matrix(h: Hydrodynamics) -> np.ndarray:
    """Inertia matrix M including added mass, (3, 3)."""
    return np.array([
        [h.m_kg - h.X_udot_kg, 0.0, 0.0],
        [0.0, h.m_kg - h.Y_vdot_kg, h.m_kg * h.x_g_m - h.Y_rdot_kgm],
        [0.0, h.m_kg * h.x_g_m - h.N_vdot_kgm, h.I_z_kgm2 - h.N_rdot_kgm2],
    ])


#: The packed coefficient vector: (m - X_udot, m - Y_vdot, m x_g - Y_rdot), then the damping
#: coefficients of Hydrodynamics in this order.
_COEFFS = ("X_u_kgps", "X_uu_kgpm", "X_uuu_kgspm2", "Y_v_kgps", "Y_vv_kgpm", "Y_rv_kg", "Y_r_kgmps", "Y_vr_kg",
           "Y_rr_kgm", "N_v_kgmps", "N_vv_kg", "N_rv_kgm", "N_r_kgm2ps", "N_vr_kgm", "N_rr_kgm2")


def _pack(h: Hydrodynamics) -> np.ndarray:
    return np.array([h.m_kg - h.X_udot_kg, h.m_kg - h.Y_vdot_kg, h.m_kg * h.x_g_m - h.Y_rdot_kgm]
                    + [getattr(h, name) for name in _COEFFS])


# --- eq. 1, written once: C(nu) and D(nu) entries, then everything built on them -----------------
@numba.njit(cache=True)
def _coriolis_entries(k, u, v, r):
    """(c13, c23) of C(nu); C = [[0, 0, c13], [0, 0, c23], [-c13, -c23, 0]] (skew-symmetric)."""
    return -k[1] * v - k[2] * r, k[0] * u


@numba.njit(cache=True)
def _damping_entries(k, u, v, r):
    """(d11, d22, d23, d32, d33) of D(nu) = [[d11, 0, 0], [0, d22, d23], [0, d32, d33]]."""
    au, av, ar = abs(u), abs(v), abs(r)
    d11 = -k[3] - k[4] * au - k[5] * u * u
    d22 = -k[6] - k[7] * av - k[8] * ar
    d23 = -k[9] - k[10] * av - k[11] * ar
    d32 = -k[12] - k[13] * av - k[14] * ar
    d33 = -k[15] - k[16] * av - k[17] * ar
    return d11, d22, d23, d32, d33


@numba.njit(cache=True)
def _cd_force(k, u, v, r):
    """C(nu) nu + D(nu) nu (N, N, N m)."""
    c13, c23 = _coriolis_entries(k, u, v, r)
    d11, d22, d23, d32, d33 = _damping_entries(k, u, v, r)
    return (c13 * r + d11 * u,
            c23 * r + d22 * v + d23 * r,
            -c13 * u - c23 * v + d32 * v + d33 * r)


@numba.njit(cache=True)
def _derivative(k, M_inv, x, tau, b, out):
    """eq. 1 for x = [eta (3), nu (3)]: out = [R(psi) nu, M^-1 (tau + R' b - C nu - D nu)]; b (3,) NED."""
    psi, u, v, r = x[2], x[3], x[4], x[5]
    c, s = math.cos(psi), math.sin(psi)
    f0, f1, f2 = _cd_force(k, u, v, r)
    g0 = tau[0] - f0 + c * b[0] + s * b[1]
    g1 = tau[1] - f1 - s * b[0] + c * b[1]
    g2 = tau[2] - f2 + b[2]
    out[0] = c * u - s * v
    out[1] = s * u + c * v
    out[2] = r
    for i in range(3):
        out[3 + i] = M_inv[i, 0] * g0 + M_inv[i, 1] * g1 + M_inv[i, 2] * g2


@numba.njit(cache=True)
def _rk4(k, M_inv, eta, nu, tau, b, dt, eta_out, nu_out):
    """One classical RK4 step of eq. 1, tau and b held; heading wrapped to (-pi, pi]."""
    x = np.empty(6)
    for i in range(3):
        x[i], x[3 + i] = eta[i], nu[i]
    k1, k2, k3, k4, y = np.empty(6), np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    _derivative(k, M_inv, x, tau, b, k1)
    for i in range(6):
        y[i] = x[i] + 0.5 * dt * k1[i]
    _derivative(k, M_inv, y, tau, b, k2)
    for i in range(6):
        y[i] = x[i] + 0.5 * dt * k2[i]
    _derivative(k, M_inv, y, tau, b, k3)
    for i in range(6):
        y[i] = x[i] + dt * k3[i]
    _derivative(k, M_inv, y, tau, b, k4)
    for i in range(6):
        y[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    a = (y[2] + math.pi) % (2.0 * math.pi)          # wrap_pi, (-pi, pi]
    if a <= 0.0:
        a += 2.0 * math.pi
    y[2] = a - math.pi
    for i in range(3):
        eta_out[i], nu_out[i] = y[i], y[3 + i]


@numba.njit(cache=True)
def rk4_many(coeffs, M_inv, eta, nu, tau, b, dt):
    """RK4 of eq. 1 for N vessels at once: coeffs (N, 18), M_inv (N, 3, 3), eta, nu, tau, b (N, 3).

    Returns new (eta, nu) arrays (N, 3); the inputs are not mutated.
    """
    n = eta.shape[0]
    eta_out, nu_out = np.empty((n, 3)), np.empty((n, 3))
    rk4_many_into(coeffs, M_inv, eta, nu, tau, b, dt, eta_out, nu_out)
    return eta_out, nu_out


@numba.njit(cache=True)
def rk4_many_into(coeffs, M_inv, eta, nu, tau, b, dt, eta_out, nu_out):
    """:func:`rk4_many` into eta_out, nu_out (N, 3), which may be eta and nu themselves (each vessel's state is read
    whole before its new one is written): numba boxing the returned arrays costs ~1 us a call."""
    for i in range(eta.shape[0]):
        _rk4(coeffs[i], M_inv[i], eta[i], nu[i], tau[i], b[i], dt, eta_out[i], nu_out[i])


def coriolis_matrix(h: Hydrodynamics, nu: np.ndarray) -> np.ndarray:
    """C(nu), (3, 3), skew-symmetric: last row is [-c13, -c23, 0]."""
    c13, c23 = _coriolis_entries(_pack(h), float(nu[0]), float(nu[1]), float(nu[2]))
    return np.array([[0.0, 0.0, c13], [0.0, 0.0, c23], [-c13, -c23, 0.0]])


def damping_matrix(h: Hydrodynamics, nu: np.ndarray) -> np.ndarray:
    """D(nu), (3, 3), nonlinear hydrodynamic damping (positive where it dissipates)."""
    d11, d22, d23, d32, d33 = _damping_entries(_pack(h), float(nu[0]), float(nu[1]), float(nu[2]))
    return np.array([[d11, 0.0, 0.0], [0.0, d22, d23], [0.0, d32, d33]])


def coriolis_damping_force(model: VesselModel, nu: np.ndarray) -> np.ndarray:
    """C(nu) nu + D(nu) nu, (3,), in N, N, N m."""
    return np.array(_cd_force(model.coeffs, float(nu[0]), float(nu[1]), float(nu[2])))


_ZERO3 = np.zeros(3)


def state_derivative(model: VesselModel, eta: np.ndarray, nu: np.ndarray, tau_body: np.ndarray,
                     b_ned: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(eta_dot, nu_dot) of eq. 1 for generalized force ``tau_body`` (3,) and disturbance ``b_ned`` (3,)."""
    out = np.empty(6)
    x = np.concatenate([np.asarray(eta, float), np.asarray(nu, float)])
    _derivative(model.coeffs, model.M_inv, x, np.asarray(tau_body, float),
                _ZERO3 if b_ned is None else np.asarray(b_ned, float), out)
    return out[:3], out[3:]


def rk4_step(model: VesselModel, eta: np.ndarray, nu: np.ndarray, tau_body: np.ndarray, dt_s: float,
             b_ned: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One classical Runge-Kutta step with tau and b held over ``dt_s``; inputs are not mutated.

    The returned heading is wrapped to (-pi, pi] (`companion.geometry.wrap_pi`).
    """
    eta_out, nu_out = np.empty(3), np.empty(3)
    _rk4(model.coeffs, model.M_inv, np.asarray(eta, float), np.asarray(nu, float), np.asarray(tau_body, float),
         _ZERO3 if b_ned is None else np.asarray(b_ned, float), float(dt_s), eta_out, nu_out)
    return eta_out, nu_out
