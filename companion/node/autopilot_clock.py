"""The autopilot's clock (``time_boot_ms``) as the node's time base, and the control schedule on it.

Dynamics and tracks run on this clock, so a sped-up simulator just runs faster. A step is due
when the clock has advanced one control period (within 5 %) since the last one.

Discontinuities need corroboration. One frame can claim any time_boot_ms (on an unsigned link
anyone can send one as the autopilot), and taking it as a reboot wipes the tracks, the pilot's
memory and the mission. So a time more than ``REBOOT_JUMP_S`` back (a reboot) or more than
``JUMP_AHEAD_S`` ahead (telemetry back after an outage) only starts a *candidate* series; it
becomes the clock when ``CONFIRM_FRAMES`` frames in a row continue it (each later than the last
and at most ``JUMP_AHEAD_S`` after it) with no frame of the current series in between. A frame
that continues the current series refutes the candidate: a rebooted autopilot no longer sends its
old clock. A rebooted autopilot costs ``CONFIRM_FRAMES`` fixes (0.5 s at 10 Hz) with no step; a
forged frame, or a burst of them with inconsistent times, changes nothing. Frames not taken are
counted in :attr:`AutopilotClock.counters`.

The first clock needs corroboration as well: before there is one, every frame joins the start series it
continues (up to ``START_SERIES`` kept at once), and the first series to reach ``CONFIRM_FRAMES`` frames
becomes the clock (``start_series_dropped`` counts the others). One forged frame at start-up therefore
no longer sets the clock; the real autopilot at 10 Hz wins unless a forger sends a consistent series
of its own faster than that (only signing stops that, as it stops a forger who copies the real time).
"""

from __future__ import annotations

from dataclasses import dataclass

REBOOT_JUMP_S = 1.0      # smaller steps back are reordering and are ignored (time never goes back)
JUMP_AHEAD_S = 10.0      # a larger step ahead (e.g. after a link outage) needs corroboration too
CONFIRM_FRAMES = 5       # consecutive frames of a new series that make it the clock
START_SERIES = 4         # competing series kept before the first clock is confirmed


@dataclass(frozen=True, slots=True)
class ClockStep:
    """What one telemetry time did: ``accepted`` (on the clock's series; False: held as a candidate
    or refused), ``rebooted`` (a confirmed series that went back), ``jumped`` (a confirmed series
    ahead), ``due`` (a control step is due now)."""

    accepted: bool
    rebooted: bool = False
    jumped: bool = False
    due: bool = False


class AutopilotClock:
    def __init__(self, control_rate_hz: float):
        self.period_s = 1.0 / control_rate_hz
        self.t_s: float | None = None             # newest own-ship time seen
        self.last_control_s: float | None = None
        self._candidate: list[float] = []         # times of an unconfirmed new series
        self._start: list[list[float]] = []       # before the first clock: competing series
        self.counters = {"candidate_frames": 0, "candidates_refuted": 0, "jumps_ahead": 0,
                         "start_frames": 0, "start_series_dropped": 0}

    def _starting(self, t_boot_s: float) -> ClockStep:
        """No clock yet: the frame joins the start series it continues; the first with CONFIRM_FRAMES wins."""
        self.counters["start_frames"] += 1
        series = next((s for s in self._start if s[-1] - REBOOT_JUMP_S <= t_boot_s <= s[-1] + JUMP_AHEAD_S), None)
        if series is None:
            if len(self._start) >= START_SERIES:   # the one heard from least recently makes room
                self._start.remove(min(self._start, key=lambda s: s[-1]))
                self.counters["start_series_dropped"] += 1
            series = [t_boot_s]
            self._start.append(series)
        else:
            series.append(max(series[-1], t_boot_s))
        if len(series) < CONFIRM_FRAMES:
            return ClockStep(False)
        self.counters["start_series_dropped"] += len(self._start) - 1
        self._start = []
        self.t_s = series[-1]
        return ClockStep(True, due=self._due())

    def advance(self, t_boot_s: float) -> ClockStep:
        """Take a telemetry time (s)."""
        if self.t_s is None:
            return self._starting(t_boot_s)
        if self.t_s - REBOOT_JUMP_S <= t_boot_s <= self.t_s + JUMP_AHEAD_S:
            if self._candidate:
                self._candidate = []
                self.counters["candidates_refuted"] += 1
            self.t_s = max(self.t_s, t_boot_s)
            return ClockStep(True, due=self._due())
        cand = self._candidate
        if cand and cand[-1] < t_boot_s <= cand[-1] + JUMP_AHEAD_S:
            cand.append(t_boot_s)
        else:
            if cand:
                self.counters["candidates_refuted"] += 1
            self._candidate = cand = [t_boot_s]
        self.counters["candidate_frames"] += 1
        if len(cand) < CONFIRM_FRAMES:
            return ClockStep(False)
        back = t_boot_s < self.t_s
        self._candidate = []
        self.t_s = t_boot_s
        if back:
            self.last_control_s = None
        else:
            self.counters["jumps_ahead"] += 1
        return ClockStep(True, rebooted=back, jumped=not back, due=self._due())

    def _due(self) -> bool:
        due = self.last_control_s is None or self.t_s - self.last_control_s >= 0.95 * self.period_s
        if due:
            self.last_control_s = self.t_s
        return due
