"""The simulated world: every vessel of a scenario, stepped by the shared vessel model.

Pure: :func:`step_world` returns a new :class:`WorldState` and never mutates its input.
Controlled vessels follow the Fossen model (companion.vessel, RK4) under the generalized
force they are given; traffic moves at constant velocity along its initial heading.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from operator import is_not
from typing import Mapping

import numpy as np

from companion.scenario import Scenario, ScenarioVessel
from companion.geometry import body_to_ned, rotate
from companion.records import fast_init, fast_new
from companion.vessel import VesselConfig, VesselModel, load_vessel, rk4_many_into, rk4_step


@fast_init   # (built for every vessel at every world step: half the constructor's cost)
@dataclass(frozen=True, slots=True, eq=False)
class ShipState:
    """One vessel: eta = [north_m, east_m, heading_rad] (3,), nu = [u_mps, v_mps, r_radps] (3,)."""

    name: str
    eta: np.ndarray
    nu: np.ndarray
    controlled: bool
    disc_radius_m: float
    hull_radius_m: float

    @property
    def pos_ned_m(self) -> np.ndarray:
        return self.eta[:2]

    @property
    def vel_ned_mps(self) -> np.ndarray:
        """Velocity over ground in NED (R(psi) applied to [u, v])."""
        return body_to_ned(self.nu, float(self.eta[2]))


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class WorldState:
    t_s: float
    ships: tuple[ShipState, ...]

    def ship(self, name: str) -> ShipState:
        for s in self.ships:
            if s.name == name:
                return s
        raise KeyError(name)


_ZERO3 = np.zeros(3)   # a missing tau or b (only read: copied into the stacked arrays)
_new_ship = fast_new(ShipState)   # (every vessel at every world step: records.fast_new)


def initial_world(scenario: Scenario) -> WorldState:
    """The scenario's vessels at t = 0, moving at their initial surge speed."""
    return WorldState(0.0, tuple(_initial_ship(v) for v in scenario.vessel))


def _initial_ship(v: ScenarioVessel) -> ShipState:
    eta = np.array([v.position_m[0], v.position_m[1], v.heading_rad], dtype=float)
    nu = np.array([v.speed_mps, 0.0, 0.0])
    return ShipState(v.name, eta, nu, v.controlled, v.disc_radius_m, v.hull_radius_m)


def models_for(scenario: Scenario, hulls: Mapping[str, VesselConfig] | None = None) -> dict[str, VesselModel]:
    """One VesselModel per controlled vessel, loaded from config/vessels/<model>.toml (cached per model), or
    taken from ``hulls`` (model name -> its loaded config) where the caller has read it already."""
    cache: dict[str, VesselModel] = {}
    out = {}
    for v in scenario.controlled:
        if v.model not in cache:
            hull = hulls.get(v.model) if hulls is not None else None
            cache[v.model] = VesselModel.from_config(load_vessel(v.model) if hull is None else hull)
        out[v.name] = cache[v.model]
    return out


def step_world(models: Mapping[str, VesselModel], state: WorldState, tau_body: Mapping[str, np.ndarray],
               dt_s: float, b_ned: Mapping[str, np.ndarray] | None = None, *, substeps: int = 1) -> WorldState:
    """Advance every vessel by ``dt_s``, ``substeps`` times (tau and b held); ``tau_body[name]`` (3,) for each
    controlled vessel (zero if absent).

    All controlled vessels take one compiled RK4 call together (companion.vessel.rk4_many_into). ``substeps``
    n gives the same numbers as n calls in a row (the same operations in the same order), for less
    Python per step.
    """
    ships = list(state.ships)
    ctrl = [i for i, s in enumerate(ships) if s.controlled]
    if ctrl:
        zero = _ZERO3
        names = [ships[i].name for i in ctrl]
        coeffs, M_inv = _stacked(models, names)
        eta = np.array([ships[i].eta for i in ctrl], dtype=float)   # fresh float arrays, stepped in place below
        nu = np.array([ships[i].nu for i in ctrl], dtype=float)
        tau = np.array([tau_body.get(n, zero) for n in names], dtype=float)
        b = np.zeros((len(names), 3)) if b_ned is None else np.array([b_ned.get(n, zero) for n in names], dtype=float)
        for _ in range(substeps):   # in place: the new states are these arrays' rows
            rk4_many_into(coeffs, M_inv, eta, nu, tau, b, float(dt_s), eta, nu)
        for j, i in enumerate(ctrl):
            s = ships[i]
            ships[i] = _new_ship(s.name, eta[j], nu[j], s.controlled, s.disc_radius_m, s.hull_radius_m)
    for i, s in enumerate(ships):
        if not s.controlled:
            vn, ve = rotate(float(s.nu[0]), float(s.nu[1]), float(s.eta[2]))   # = s.vel_ned_mps
            eta = s.eta.copy()
            for _ in range(substeps):
                eta[0] += vn * dt_s
                eta[1] += ve * dt_s
            ships[i] = _new_ship(s.name, eta, s.nu, s.controlled, s.disc_radius_m, s.hull_radius_m)
    t_s = state.t_s
    for _ in range(substeps):
        t_s += dt_s
    return WorldState(t_s, tuple(ships))


_STACKS: dict[tuple[str, ...], tuple[tuple[VesselModel, ...], np.ndarray, np.ndarray]] = {}


def _stacked(models: Mapping[str, VesselModel], names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(coeffs (N, 18), M_inv (N, 3, 3)) of the named models, stacked once per set of models (not per step)."""
    key = tuple(names)
    ms = tuple([models[n] for n in names])   # (lists and map, not generators: this runs every world step)
    hit = _STACKS.get(key)
    if hit is None or any(map(is_not, hit[0], ms)):
        if len(_STACKS) > 64:
            _STACKS.clear()
        hit = _STACKS[key] = (ms, np.array([m.coeffs for m in ms]), np.array([m.M_inv for m in ms]))
    return hit[1], hit[2]


def step_world_previous(models: Mapping[str, VesselModel], state: WorldState, tau_body: Mapping[str, np.ndarray],
                        dt_s: float, b_ned: Mapping[str, np.ndarray] | None = None, *, substeps: int = 1) -> WorldState:
    """:func:`step_world` one vessel at a time, as the previous code did: for tools.bench's side-by-side
    figures and the test that the two agree."""
    for _ in range(substeps - 1):
        state = step_world_previous(models, state, tau_body, dt_s, b_ned)
    ships = []
    zero = np.zeros(3)
    for s in state.ships:
        if s.controlled:
            b = None if b_ned is None else b_ned.get(s.name)
            eta, nu = rk4_step(models[s.name], s.eta, s.nu, tau_body.get(s.name, zero), dt_s, b)
            ships.append(replace(s, eta=eta, nu=nu))
        else:
            eta = s.eta.copy()
            eta[:2] += s.vel_ned_mps * dt_s
            ships.append(replace(s, eta=eta))
    return WorldState(state.t_s + dt_s, tuple(ships))


def ground_ships(state: WorldState, zones, aground: Mapping[str, np.ndarray]) -> tuple[WorldState, dict[str, np.ndarray]]:
    """Stop every vessel whose hull touches a zone's forbidden side, and hold it there (a grounding).

    ``zones``: companion.zones.Zone; ``aground``: {name: eta (3,) where it touched} so far. Returns
    the new state (aground vessels at rest at that pose) and the updated mapping.
    """
    from companion.zones import min_clearance_m

    if not zones:
        return state, dict(aground)
    ships, now = [], dict(aground)
    for s in state.ships:
        if s.name not in now and min_clearance_m(zones, s.eta[:2]) < s.hull_radius_m:
            now[s.name] = s.eta.copy()
        if s.name in now:
            s = replace(s, eta=now[s.name].copy(), nu=np.zeros(3))
        ships.append(s)
    return WorldState(state.t_s, tuple(ships)), now
