"""Both AIS sources into one set of tracks: a direct NMEA receiver (``--ais URL``, preferred) and AIS_VESSEL.

ArduPilot's AP_AIS::send() keeps one ``last_send_ms`` per vessel for all MAVLink channels, so a
ground station that asks for AIS_VESSEL (or all streams) takes updates the companion then never
gets (README: AIS). A direct feed gives every report. Reports of one ship from both sources go to
one track (ident ``mmsi:N``); while the direct feed hears a ship, AIS_VESSEL of it is a duplicate,
dropped and counted (:class:`companion.tracking.SourcePreference`).

Starvation: the autopilot says whether it has AIS (AIS_TYPE, read with PARAM_REQUEST_READ). While it
does and a ship is tracked, but no AIS_VESSEL of that ship came for ``[link] ais_starvation_s`` of
autopilot time, the AIS_VESSEL feed is starved (or the ship went silent): said once per episode in a
STATUSTEXT, and counted in the stats (events, seconds, the ships). A GCS that asks first from the start
leaves the companion no contact at all: then only "no AIS_VESSEL in 60 s" (AIS_TYPE > 0, none at all
for 6 x ``ais_starvation_s``) can be said, once; it cannot tell that from an empty sea.

Lost contacts: a contact silent past ``[tracking] expiry_s`` while inside the COLREGs band is held
(Tracker.expire ``keep``): its prediction goes on with growing uncertainty, so the pilot stays out
of free navigation and the takeover is not handed back until the contact is reacquired or predicted
clear. Each such episode is said once, and counted.

Report times: the tracker runs on the autopilot's clock. A direct report is stamped with the
newest autopilot time minus its age by its UTC second; UTC comes from the autopilot's SYSTEM_TIME
(``time_unix_usec`` against ``time_boot_ms``), so a sped-up SITL and its traffic agree. Without an
autopilot UTC the age is 0 (counted as undated).
"""

from __future__ import annotations

import math
from typing import Sequence

from companion.link.ais_input import AisInput
from companion.link.ais_nmea import NmeaAisContacts, NmeaAisParser
from companion.link.decode import AisContact, Rejected
from companion.link.settings import LinkSettings
from companion.tracking import SourcePreference, TrackingSettings

DIRECT, AUTOPILOT = "nmea", "mavlink"
QUIET_FACTOR = 6.0   # no AIS_VESSEL at all for 6 x [link] ais_starvation_s (60 s): said once
TRACKED_S_KEPT = 1000   # per-ship tracked time in the stats: the longest this many, the rest summed


class AisFeeds:
    """The direct inputs, their parser and static data, and which source owns each contact."""

    def __init__(self, link: LinkSettings, tracking: TrackingSettings, inputs: Sequence[AisInput] = ()):
        self.inputs = list(inputs)
        self.parser = NmeaAisParser()
        self.contacts = NmeaAisContacts(link)
        self.preference = SourcePreference(DIRECT, tracking.source_hold_s)
        self.rejected: dict[str, int] = {}
        self._unix_minus_boot_s: float | None = None
        self.starvation_s = link.ais_starvation_s
        self.expiry_s = tracking.expiry_s
        self.ais_type: int | None = None               # the autopilot's AIS_TYPE, once read
        self.ais_type_asks = 0
        self._first_seen_s: dict[str, float] = {}      # when each contact was first tracked
        self._last_ais_vessel_s: dict[str, float] = {}
        self.starved: set[str] = set()
        self.starvation = {"events": 0, "seconds": 0.0, "ships": [], "quiet_events": 0}
        self.tracked_s: dict[str, float] = {}
        self.tracked_s_other = {"ships": 0, "seconds": 0.0}   # ships pushed out of tracked_s (a flood of MMSIs)
        self.lost: dict[str, int] = {}
        self._lost_now: set[str] = set()
        self._last_account_s: float | None = None
        self._first_account_s: float | None = None
        self._last_any_ais_vessel_s = -math.inf
        self._quiet_said = False

    def clock_restarted(self, tracking: TrackingSettings) -> None:
        """The autopilot rebooted: its boot clock and UTC offset are new, and source hold times are void."""
        self.preference = SourcePreference(DIRECT, tracking.source_hold_s)
        self._unix_minus_boot_s = None

    def on_system_time(self, time_unix_usec: int, time_boot_ms: int) -> None:
        """SYSTEM_TIME of the autopilot: UTC against its boot clock (0 until it has a GNSS time)."""
        if time_unix_usec > 0:
            self._unix_minus_boot_s = time_unix_usec * 1e-6 - time_boot_ms * 1e-3

    def utc_s(self, t_boot_s: float | None) -> float | None:
        if t_boot_s is None or self._unix_minus_boot_s is None:
            return None
        return self._unix_minus_boot_s + t_boot_s

    def poll(self, t_boot_s: float | None) -> list[AisContact]:
        """Contacts from every line the direct inputs received, dated against the autopilot's UTC."""
        out = []
        for inp in self.inputs:
            for line in inp.poll():
                out += self.on_line(line, t_boot_s)
        return out

    def on_line(self, line: bytes | str, t_boot_s: float | None) -> list[AisContact]:
        out = []
        utc = self.utc_s(t_boot_s)
        for item in self.parser.feed(line):
            try:
                contact = self.contacts.update(item, utc)
            except Rejected as exc:
                self.rejected[exc.field] = self.rejected.get(exc.field, 0) + 1
                continue
            if contact is not None:
                out.append(contact)
        return out

    def accept(self, ident: str, source: str, t_s: float) -> bool:
        if source == AUTOPILOT:
            self._last_ais_vessel_s[ident] = t_s
            self._last_any_ais_vessel_s = t_s
            self._quiet_said = False
        return self.preference.accept(ident, source, t_s)

    def account(self, t_s: float, last_report_s: dict[str, float], in_band: set[str]) -> list[tuple[int, str]]:
        """One control step at autopilot time t_s over the tracked contacts (ident -> time of their newest
        report): tracked time, lost-and-held contacts, AIS_VESSEL starvation. Returns what to say
        as (MAV_SEVERITY, text): at most one line per change."""
        say: list[tuple[int, str]] = []
        dt = 0.0 if self._last_account_s is None else max(0.0, t_s - self._last_account_s)
        self._last_account_s = t_s
        if self._first_account_s is None:
            self._first_account_s = t_s
        quiet_s = QUIET_FACTOR * self.starvation_s
        if self.ais_type is not None and self.ais_type > 0 and not self._quiet_said \
                and t_s - max(self._last_any_ais_vessel_s, self._first_account_s) > quiet_s:
            # no AIS_VESSEL at all: no ship around, or a GCS takes every update (then the companion
            # never had a contact to miss); it cannot tell which, so it only says it, once
            self._quiet_said = True
            self.starvation["quiet_events"] += 1
            say.append((4, f"COLAV no AIS_VESSEL in {quiet_s:.0f} s, AIS_TYPE {self.ais_type}"))
        for ident in last_report_s:
            self.tracked_s[ident] = self.tracked_s.get(ident, 0.0) + dt
            self._first_seen_s.setdefault(ident, t_s)
        if len(self._first_seen_s) > len(last_report_s):     # only tracked contacts: bounded by the table cap
            self._first_seen_s = {i: v for i, v in self._first_seen_s.items() if i in last_report_s}
        if len(self._last_ais_vessel_s) > 2 * len(last_report_s) + 64:
            self._last_ais_vessel_s = {i: v for i, v in self._last_ais_vessel_s.items() if i in last_report_s}
        if len(self.tracked_s) > 2 * TRACKED_S_KEPT:
            self._fold_tracked_s()
        for ident in sorted(last_report_s):
            silent = t_s - last_report_s[ident]
            if silent > self.expiry_s and ident in in_band and ident not in self._lost_now:
                self._lost_now.add(ident)
                self.lost[ident] = self.lost.get(ident, 0) + 1
                say.append((4, f"COLAV {_name(ident)} lost in band: holding"))
            elif silent <= self.expiry_s and ident in self._lost_now:
                self._lost_now.discard(ident)
                say.append((6, f"COLAV {_name(ident)} reacquired"))
        self._lost_now &= set(last_report_s)
        ships = {i for i in last_report_s if i.startswith("mmsi:")}
        starved = set()
        if self.ais_type is not None and self.ais_type > 0:
            for ident in ships:
                since = max(self._last_ais_vessel_s.get(ident, -math.inf), self._first_seen_s[ident])
                if t_s - since > self.starvation_s:
                    starved.add(ident)
        if starved and not self.starved:
            self.starvation["events"] += 1
            worst = min(starved, key=lambda i: self._last_ais_vessel_s.get(i, -math.inf))
            say.append((4, f"COLAV AIS_VESSEL starved: {_name(worst)}"))
        elif self.starved and not starved:
            say.append((6, "COLAV AIS_VESSEL back"))
        if starved:
            self.starvation["seconds"] += dt
            self.starvation["ships"] = sorted(set(self.starvation["ships"]) | starved)
        self.starved = starved
        return say

    def _fold_tracked_s(self) -> None:
        """Keep the TRACKED_S_KEPT longest-tracked ships (and those tracked now); sum the rest."""
        keep = set(sorted(self.tracked_s, key=self.tracked_s.get, reverse=True)[:TRACKED_S_KEPT]) | set(self._first_seen_s)
        for ident in [i for i in self.tracked_s if i not in keep]:
            self.tracked_s_other["ships"] += 1
            self.tracked_s_other["seconds"] += self.tracked_s.pop(ident)

    def stats(self) -> dict:
        return {
            "inputs": {inp.url: dict(inp.counters) for inp in self.inputs},
            "nmea": dict(sorted(self.parser.counters.items())),
            "contacts": dict(sorted(self.contacts.counters.items())),
            "rejected": dict(sorted(self.rejected.items())),
            "duplicates": dict(sorted(self.preference.duplicates.items())),
            "own_mmsi": self.contacts.own_mmsi,
            "ais_type": self.ais_type,
            "starvation": {**self.starvation, "seconds": round(self.starvation["seconds"], 2),
                           "active": bool(self.starved)},
            "tracked_s": {k: round(v, 2) for k, v in sorted(self.tracked_s.items())},
            "tracked_s_other": {**self.tracked_s_other, "seconds": round(self.tracked_s_other["seconds"], 2)},
            "lost": dict(sorted(self.lost.items())),
        }

    def close(self) -> None:
        for inp in self.inputs:
            inp.close()


def _name(ident: str) -> str:
    """``mmsi:235012345`` -> ``MMSI 235012345`` (fits a STATUSTEXT)."""
    kind, _, rest = ident.partition(":")
    return f"{'MMSI' if kind == 'mmsi' else kind} {rest}" if rest else ident
