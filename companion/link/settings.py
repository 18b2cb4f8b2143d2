"""Config section ``[link]``: how the companion talks to the autopilot (no pymavlink here, so the
core's settings can hold it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from companion.config import spec


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkSettings:
    """Rates, fault limits and traffic sizing of the MAVLink node (companion/node/)."""

    output: Literal["guided", "actuators"] = spec("guided", doc="velocity targets in GUIDED, or RC overrides in MANUAL")
    guided_always: bool = spec(False, doc="drive the whole way in GUIDED, not only while avoiding")
    arm: bool = spec(False, doc="arm the autopilot and set the output's mode at start")
    control_rate_hz: float = spec(10.0, unit="Hz", lo=5.0, hi=50.0,
                                  doc="pilot steps per second of autopilot time; every step sends a command")
    telemetry_rate_hz: float = spec(10.0, unit="Hz", lo=1.0, hi=50.0,
                                    doc="rate asked for GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE")
    heartbeat_timeout_s: float = spec(2.0, unit="s", lo=0.1, hi=60.0,
                                      doc="no autopilot HEARTBEAT for this long (wall clock): stop commanding")
    position_timeout_s: float = spec(3.0, unit="s", lo=0.2, hi=60.0,
                                     doc="no GLOBAL_POSITION_INT for this long (wall clock): position lost, stop commanding")
    reopen_goal_m: float = spec(0.0, unit="m", lo=0.0, hi=1000.0,
                                doc="arrived, then this far from the goal (an autopilot that loiters back to it at "
                                    "speed, blind to traffic: ArduRover's boat) with a contact within "
                                    "reopen_separation_m: the goal is open again and the companion avoids; 0: arrived "
                                    "is final")
    reopen_separation_m: float = spec(1.5, unit="m", lo=0.0, hi=1000.0,
                                      doc="with reopen_goal_m: a contact's disc separation this small reopens the goal")
    final_approach_m: float = spec(0.0, unit="m", lo=0.0, hi=1000.0,
                                   doc="guided output: in GUIDED with the goal this close and the pilot's velocity "
                                       "its desired one, send the goal as a position target (the autopilot's own "
                                       "waypoint arrival; companion/node/takeover.final_approach); 0: velocity only")
    command_retry_s: float = spec(1.0, unit="s", lo=0.1, hi=30.0,
                                  doc="mode, arm and mission requests are repeated this often until they take")
    signing_key_file: str | None = spec(None, doc="MAVLink 2 signing key file (chmod 600): sign all sent, refuse "
                                                 "unsigned, wrongly signed and replayed frames (README: signing)")
    allow_unsigned: bool = spec(False, doc="with a signing key, still accept unsigned frames (counted)")
    ais_safety_margin_m: float = spec(1.5, unit="m", lo=0.0, hi=1000.0,
                                      doc="delta added to an AIS contact's hull radius to give its disc R = r + delta")
    ais_default_hull_radius_m: float = spec(10.0, unit="m", lo=0.0, lo_open=True, hi=1000.0,
                                            doc="hull radius r of an AIS contact that reports no dimensions")
    ais_cog_sigma_deg: float = spec(5.0, unit="deg", lo=0.0, lo_open=True, hi=180.0,
                                    doc="1-sigma course error of AIS COG")
    ais_heading_as_course_sigma_deg: float = spec(20.0, unit="deg", lo=0.0, lo_open=True, hi=180.0,
                                                  doc="1-sigma course error when COG is invalid and heading stands in")
    ais_sog_sigma_mps: float = spec(0.2, unit="m/s", lo=0.0, lo_open=True, hi=10.0,
                                    doc="1-sigma error of AIS speed over ground")
    peer_disc_radius_m: float | None = spec(None, unit="m", lo=0.0, lo_open=True,
                                            doc="disc R of peer USVs (GLOBAL_POSITION_INT of other sysids); None: own disc")
    peer_hull_radius_m: float | None = spec(None, unit="m", lo=0.0, lo_open=True,
                                            doc="hull r of peer USVs; None: own hull")
    peer_pos_sigma_m: float = spec(0.5, unit="m", lo=0.0, lo_open=True, hi=100.0,
                                   doc="1-sigma position error of a peer's GNSS fix")
    peer_vel_sigma_mps: float = spec(0.1, unit="m/s", lo=0.0, lo_open=True, hi=10.0,
                                     doc="1-sigma velocity error of a peer's fix")
    ais_low_accuracy_pos_sigma_m: float = spec(5.0, unit="m", lo=0.0, lo_open=True, hi=1000.0,
                                               doc="1-sigma position error of an AIS report flagged low accuracy "
                                                   "(> 10 m; 2 sigma = 10 m); high-accuracy ones take [tracking] "
                                                   "default_pos_sigma_m")
    ais_undo_ap_ais_scale: bool = spec(True, doc="recover the NMEA position from AIS_VESSEL that ArduPilot's AP_AIS "
                                              "scaled in single precision (0.5 m off at 149 deg; README: AIS)")
    ais_starvation_s: float = spec(10.0, unit="s", lo=0.5, hi=600.0,
                                   doc="a tracked ship without AIS_VESSEL for this long, while the autopilot has AIS "
                                       "(AIS_TYPE > 0), is reported as AIS starvation (autopilot time)")
    max_speed_mps: float = spec(60.0, unit="m/s", lo=1.0, hi=1000.0,
                                doc="plausibility limit: a fix or contact faster than this is rejected")
    max_range_m: float = spec(100_000.0, unit="m", lo=10.0,
                              doc="plausibility limit: a contact farther than this from home is rejected")
