"""AIS_VESSEL reports of the scenario's traffic (controlled = false), as ArduRover would relay them.

Each traffic vessel is reported every ``interval_s`` of sim time (vessel i first at
``0.1 i`` s, so reports do not bunch), with optional Gaussian position noise of
``noise_m`` per axis and a drop-out probability ``dropout`` per report. The randomness of
report k of vessel i comes from ``numpy.random.default_rng((seed, i, k))``: the same seed
gives the same reports whatever else the bridge does.

MMSI: the scenario's ``mmsi``, else :func:`sim_bridge.ais_nmea.derived_mmsi` of the name
(200000000 + CRC-32(name) mod 575000000), the same number the NMEA feed uses, so one
vessel has one identity on both paths.

Fields and units are AIS_VESSEL's as ArduRover fills them from a decoded !AIVDM type 1
report (AP_AIS::decode_position_report): lat/lon in degE7 quantised to the AIS
1/10000 minute grid, COG in cdeg on a 0.1 deg grid, heading in cdeg on a 1 deg grid,
velocity in cm/s, turn_rate in cdeg/s, tslc 0 (fresh). Dimensions are the hull radius
rounded up, on all four sides, as in the NMEA static report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import spec
from companion.geodesy import DEFAULT_HOME, Home, ned_to_geodetic
from companion.scenario import Scenario
from sim_bridge import ais_nmea
from sim_bridge.world import WorldState

# AIS_FLAGS bits
POSITION_ACCURACY = 1
VALID_COG = 2
VALID_VELOCITY = 4
VALID_TURN_RATE = 16
VALID_DIMENSIONS = 64
VALID_NAME = 4096
REPORT_FLAGS = POSITION_ACCURACY | VALID_COG | VALID_VELOCITY | VALID_TURN_RATE | VALID_DIMENSIONS | VALID_NAME

_STOPPED_MPS = 0.05  # below this the COG of a report is the heading


@dataclass(frozen=True, slots=True, kw_only=True)
class AisSettings:
    interval_s: float = spec(2.0, unit="s", lo=0.0, lo_open=True, doc="report period per vessel (capture: 2.0)")
    noise_m: float = spec(0.0, unit="m", lo=0.0, doc="1-sigma position noise per axis")
    dropout: float = spec(0.0, lo=0.0, hi=1.0, doc="probability that a report is lost")
    seed: int = 0


@dataclass(frozen=True, slots=True)
class AisReport:
    """One AIS_VESSEL, in the message's own units; ``name`` is the scenario vessel it describes."""

    vessel: str
    t_s: float
    MMSI: int
    lat: int
    lon: int
    COG: int
    heading: int
    velocity: int
    turn_rate: int
    dimension_bow: int
    dimension_stern: int
    dimension_port: int
    dimension_starboard: int
    name: str
    flags: int = REPORT_FLAGS
    navigational_status: int = 0  # under way using engine
    type: int = 0  # not available, as in the NMEA static report
    callsign: str = ""
    tslc: int = 0


@dataclass(frozen=True, slots=True)
class AisSchedule:
    """Per traffic vessel (scenario order): the sim time its next report is due and how many were due so far."""

    names: tuple[str, ...]
    next_t_s: tuple[float, ...]
    count: tuple[int, ...]


def traffic_mmsis(scenario: Scenario) -> dict[str, int]:
    """MMSI of every traffic vessel (controlled = false), identical to the NMEA feed's."""
    all_mmsis = ais_nmea.traffic_mmsis(scenario, own_vessel="")
    return {v.name: all_mmsis[v.name] for v in scenario.vessel if not v.controlled}


def initial_schedule(scenario: Scenario) -> AisSchedule:
    names = tuple(v.name for v in scenario.vessel if not v.controlled)
    return AisSchedule(names, tuple(0.1 * i for i in range(len(names))), (0,) * len(names))


def due_reports(settings: AisSettings, sched: AisSchedule, world: WorldState, mmsis: dict[str, int],
                home: Home = DEFAULT_HOME) -> tuple[AisSchedule, list[AisReport]]:
    """The reports due at ``world.t_s`` (after drop-out), and the advanced schedule."""
    reports = []
    next_t = list(sched.next_t_s)
    count = list(sched.count)
    for i, name in enumerate(sched.names):
        if world.t_s + 1e-9 < next_t[i]:
            continue
        rng = np.random.default_rng((settings.seed, i, count[i]))
        noise = rng.normal(0.0, settings.noise_m, 2) if settings.noise_m > 0.0 else np.zeros(2)
        lost = settings.dropout > 0.0 and rng.random() < settings.dropout
        count[i] += 1
        next_t[i] += settings.interval_s * max(1, math.ceil((world.t_s + 1e-9 - next_t[i]) / settings.interval_s))
        if not lost:
            reports.append(report_for(world, name, mmsis[name], home, noise))
    return AisSchedule(sched.names, tuple(next_t), tuple(count)), reports


def report_for(world: WorldState, name: str, mmsi: int, home: Home = DEFAULT_HOME,
               noise_ned_m: np.ndarray | None = None) -> AisReport:
    """AIS_VESSEL content for ship ``name`` of ``world``, its position offset by ``noise_ned_m`` (2,)."""
    ship = world.ship(name)
    pos = ship.pos_ned_m if noise_ned_m is None else ship.pos_ned_m + noise_ned_m
    lat, lon = ned_to_geodetic(pos[0], pos[1], home)
    vel = ship.vel_ned_mps
    sog = float(math.hypot(vel[0], vel[1]))
    cog = float(ship.eta[2]) if sog < _STOPPED_MPS else math.atan2(vel[1], vel[0])
    d = max(1, math.ceil(ship.hull_radius_m))
    return AisReport(
        vessel=name, t_s=world.t_s, MMSI=mmsi,
        lat=_ais_degE7(lat), lon=_ais_degE7(lon),
        COG=(int(round(math.degrees(cog) * 10.0)) % 3600) * 10,
        heading=(int(round(math.degrees(float(ship.eta[2])))) % 360) * 100,
        velocity=int(round(sog * 100.0)),
        turn_rate=max(-127, min(127, int(round(math.degrees(float(ship.nu[2])) * 100.0)))),
        dimension_bow=d, dimension_stern=d, dimension_port=d, dimension_starboard=d,
        name=name.upper()[:20],
    )


def _ais_degE7(deg: float) -> int:
    """AIS carries 1/10000 minute; ArduPilot scales that to degE7 and truncates (AP_AIS)."""
    return int(round(deg * 600_000.0) * (1e7 / 600_000.0))
