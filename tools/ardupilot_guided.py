"""Measure how real ArduRover follows the companion's GUIDED velocity targets on our hull.

    python -m tools.ardupilot_guided [--out DIR] [--speedup K] [--ardupilot BIN] [--schedule quick|full]

One vessel (config/ardupilot/guided_velocity.toml, no traffic) through tools.sitl's real-firmware driver,
no companion: the bench itself arms, sets GUIDED and sends on SERIAL1 exactly what the companion sends in
guided output: SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, type_mask 3527 (velocity only; built by
``companion.link.encode.velocity_target``), from system 255 / component 196, at 10 Hz of autopilot time.
ArduRover turns that into a heading atan2(v_e, v_n) and a speed |v| (GUIDED's HeadingAndSpeed submode).

The schedule is a few segments of constant velocity within the hull's limits (top speed 0.58 m/s, cruise
0.4 m/s). From sim_bridge's truth (vel_ned, over ground) it reports, per segment: the settling time (from
the segment's start until the velocity error stays within the tolerance), and after ``SETTLE_S`` the
median and worst speed error, course error and velocity-vector error.

Tolerance (``TOLERANCE_MPS``), from the hull as the companion sizes it: its disc (3.5 m) is 1.5 m wider than
the hull (2.0 m), and an emergency manoeuvre holds one velocity for about ``HOLD_S`` = 30 s; a velocity
error e drifts the hull e * 30 s off the companion's prediction, so e <= 0.05 m/s keeps that drift
within the 1.5 m margin. At 0.3 m/s that is a course error of asin(0.05 / 0.3) = 9.6 deg, at 0.2 m/s 14 deg.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.config import CONFIG_DIR

DISC_MARGIN_M = 3.5 - 2.0      # companion disc radius minus hull radius (config/ardupilot/guided_velocity.toml)
HOLD_S = 30.0                  # how long one emergency velocity is held, about (a crossing at these speeds)
TOLERANCE_MPS = DISC_MARGIN_M / HOLD_S   # 0.05 m/s
SETTLE_S = 25.0                # allowed to settle: a 90 deg turn at <= 10 deg/s plus the speed change at 0.1 m/s^2
SEND_PERIOD_S = 0.1            # the companion's control_rate_hz 10, on the autopilot's clock
SCENARIO = CONFIG_DIR / "ardupilot" / "guided_velocity.toml"


@dataclass(frozen=True, slots=True)
class Segment:
    """Hold ``vel_ned_mps`` (north, east) from ``t0_s`` to ``t1_s`` (scenario time, s)."""

    t0_s: float
    t1_s: float
    vel_ned_mps: tuple[float, float]


def schedule(speeds_courses: Sequence[tuple[float, float]], segment_s: float) -> tuple[Segment, ...]:
    """Consecutive segments of ``segment_s`` each, from (speed m/s, course deg clockwise from north)."""
    return tuple(Segment(k * segment_s, (k + 1) * segment_s,
                         (v * math.cos(math.radians(c)), v * math.sin(math.radians(c))))
                 for k, (v, c) in enumerate(speeds_courses))


# 0.3 m/s north, then east (a 90 deg turn), then 0.2 m/s north-east: all below cruise (0.4) and top speed (0.58).
SCHEDULES = {"full": schedule([(0.3, 0.0), (0.3, 90.0), (0.2, 45.0)], 70.0),
             "quick": schedule([(0.3, 0.0), (0.2, 45.0)], 50.0)}


def target_at(segments: Sequence[Segment], t_s: float) -> tuple[float, float]:
    for seg in segments:
        if seg.t0_s <= t_s < seg.t1_s:
            return seg.vel_ned_mps
    return (0.0, 0.0)


def wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def segment_metrics(t_s: np.ndarray, vel_ned: np.ndarray, seg: Segment, settle_s: float = SETTLE_S,
                    tolerance_mps: float = TOLERANCE_MPS) -> dict:
    """Errors of the truth velocity (T, 2) against one segment's target. Speed and course errors are
    signed (measured minus target); ``settling_s`` is when the vector error last came back within the
    tolerance (None if it ends outside)."""
    cmd = np.asarray(seg.vel_ned_mps, float)
    sel = (t_s >= seg.t0_s) & (t_s < seg.t1_s)
    t, v = t_s[sel], vel_ned[sel]
    err = np.hypot(*(v - cmd).T)
    outside = np.flatnonzero(err > tolerance_mps)
    if not len(outside):
        settling = 0.0
    elif outside[-1] == len(t) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1] - seg.t0_s)
    after = t >= seg.t0_s + settle_s
    speed_err = np.hypot(*v[after].T) - np.hypot(*cmd)
    course_err = wrap_deg(np.degrees(np.arctan2(v[after, 1], v[after, 0]) - math.atan2(cmd[1], cmd[0])))
    vec_err = err[after]
    return {"speed_mps": float(np.hypot(*cmd)), "course_deg": float(math.degrees(math.atan2(cmd[1], cmd[0]))),
            "settling_s": settling,
            "speed_err_median_mps": float(np.median(np.abs(speed_err))),
            "speed_err_worst_mps": float(np.max(np.abs(speed_err))),
            "course_err_median_deg": float(np.median(np.abs(course_err))),
            "course_err_worst_deg": float(np.max(np.abs(course_err))),
            "vel_err_median_mps": float(np.median(vec_err)), "vel_err_worst_mps": float(np.max(vec_err)),
            "samples": int(after.sum())}


class VelocitySender:
    """``on_step`` for tools.sitl.run_ardupilot: the companion's velocity targets on the instance's SERIAL1, one
    every ``SEND_PERIOD_S`` of the autopilot's clock, paced as the companion paces its own: by the autopilot's
    GLOBAL_POSITION_INT (asked for at 10 Hz), read in a thread of its own that blocks on the link. The value is the
    schedule's at the newest simulated time the tool's loop has seen. (Paced by the tool's loop itself, which
    polls every instance and reads the truth, a loaded machine starved it to 2.6-4.5 targets per simulated second
    at 10x.)"""

    def __init__(self, port: int, target_system: int, segments: Sequence[Segment]):
        self.port, self.ts, self.segments = port, target_system, tuple(segments)
        self.t_s: float | None = None
        self.sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __call__(self, t_s: float) -> None:
        if t_s >= self.segments[-1].t1_s:   # the end: close before SITL stops (no TIME_WAIT left on SERIAL1)
            self.close()
            return
        self.t_s = t_s
        if self._thread is None and not self._stop.is_set():   # SITL listens on SERIAL1 from its boot
            self._thread = threading.Thread(target=self._run, name="velocity-sender", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        from pymavlink import mavutil

        from companion.link import encode
        from companion.link.connection import MAV_COMP_ID_OBSTACLE_AVOIDANCE

        link = mavutil.mavlink_connection(f"tcp:127.0.0.1:{self.port}", source_system=255,
                                          source_component=MAV_COMP_ID_OBSTACLE_AVOIDANCE, autoreconnect=False)
        try:
            asked, last_boot_s = -math.inf, -math.inf
            while not self._stop.is_set():
                if time.monotonic() - asked > 2.0 and last_boot_s == -math.inf:   # until the first fix
                    link.mav.command_long_send(self.ts, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                               1e6 * SEND_PERIOD_S, 0, 0, 0, 0, 0)
                    asked = time.monotonic()
                msg = link.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.2)
                if msg is None or msg.get_srcSystem() != self.ts:
                    continue
                boot_s = msg.time_boot_ms * 1e-3
                if boot_s - last_boot_s < 0.95 * SEND_PERIOD_S:
                    continue
                last_boot_s = boot_s
                t_s = self.t_s
                vel = np.asarray(target_at(self.segments, t_s), float)
                link.mav.send(encode.velocity_target(link.mav, self.ts, 1, int(t_s * 1000), vel))
                self.sent += 1
        finally:
            link.close()

    def close(self) -> None:
        self._stop.set()   # closed for good
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)


def run(out_dir: Path, *, binary: Path, segments: Sequence[Segment], speedup: float = 10.0,
        first_instance: int = 0, keep_log: bool = False) -> dict:
    """One GUIDED run; writes and returns OUT/guided_metrics.json's object."""
    from tools import ardupilot as ap
    from tools.sitl import run_ardupilot

    sender = VelocitySender(ap.InstancePorts(first_instance).serial1, 1, segments)
    try:
        summary = run_ardupilot(SCENARIO, out_dir, binary=binary, speedup=speedup, companions=False, quiet=True,
                                first_instance=first_instance, start_mode="GUIDED", on_step=sender,
                                duration_s=segments[-1].t1_s, keep_logs=keep_log)
    finally:
        sender.close()
    rows = [json.loads(line) for line in (out_dir / "truth.jsonl").read_text().splitlines()[1:]]
    t = np.array([r["t_s"] for r in rows])
    vel = np.array([next(iter(r["ships"].values()))["vel_ned"] for r in rows])
    out = {"tolerance_mps": TOLERANCE_MPS, "settle_s": SETTLE_S, "sent": sender.sent,
           "sent_per_s": sender.sent / max(segments[-1].t1_s, 1e-9),
           "modes": summary["sitl"]["ardupilot"]["modes"], "failure": summary["sitl"].get("failure"),
           "wall_s": summary["wall_time_s"], "segments": [segment_metrics(t, vel, s) for s in segments]}
    (out_dir / "guided_metrics.json").write_text(json.dumps(out, indent=2) + "\n")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    from tools import ardupilot as ap

    p = argparse.ArgumentParser(prog="python -m tools.ardupilot_guided", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("runs/ardupilot_guided"))
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--ardupilot", default=None, metavar="BIN")
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--schedule", choices=sorted(SCHEDULES), default="full")
    p.add_argument("--keep-log", action="store_true", help="keep ArduRover's dataflash log (OUT/ardurover-boat.BIN)")
    args = p.parse_args(argv)
    binary = ap.find_binary(args.ardupilot)
    if binary is None:
        print(ap.no_binary_message(args.ardupilot), file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    m = run(args.out, binary=binary, segments=SCHEDULES[args.schedule], speedup=args.speedup,
            first_instance=args.instance, keep_log=args.keep_log)
    print(json.dumps(m, indent=2))
    return 0 if m["failure"] is None else 1


if __name__ == "__main__":
    sys.exit(main())
