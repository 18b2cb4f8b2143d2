"""Escapability oracle: could our hull have kept every disc apart at all? (issue 10)

A search over the hull's feasible manoeuvres against constant-velocity traffic: from own initial
state (position, heading, speed), turn at a constant rate to a new course (every
``HEADING_STEP_DEG``), change speed at a constant acceleration to one of ``SPEED_FRACTIONS`` of the
top speed, then run straight; each manoeuvre starts at t = 0 or after a delay (``START_DELAYS_S``).
Every target holds its initial velocity. A manoeuvre escapes if the disc separation (eq. 8) to
every target stays >= 0 over the horizon.

The hull is a unicycle (no sway) in two envelopes, both from companion.guidance.risk.hull_envelope:

- *inner* (what the hull certainly can do; the pilot in open water turns 90 deg in ~4 s, i.e. >= 0.4 rad/s,
  and accelerates at 0.065 m/s^2 from rest): a 3 s lag, then turn rate 0.25 rad/s, acceleration half
  the full-force surge acceleration, top speed 0.9 x guidance.max_speed_mps. A test checks the real
  hull under the pilot gets at least as far as the inner unicycle, ahead, abeam and astern.
- *outer* (more than the hull can do): turn rate 1 rad/s, acceleration 1.3 x the full-force surge
  acceleration, top speed 1.1 x max_speed_mps (above the 0.58 m/s terminal speed at 2 N).

Labels: ``escapable`` (an inner manoeuvre escapes: an overlap is our failure), ``unescapable`` (no
outer manoeuvre escapes: physics), ``marginal`` (between; reported apart with the unescapable).
Controlled targets (cooperating vessels) are held at their initial velocity too, so for them the
label is about the worst case where they do not act.

Every controlled vessel gets its own label (:func:`scenario_verdicts`: own against all the others).
A run's label (:func:`run_label`) says whose failure an overlap is: with a disc overlap, "escapable"
if a controlled vessel of an overlapping pair was labelled escapable (it could have kept clear
whatever the other did), else the better of the overlapping vessels' labels; without one, the best
label over the controlled vessels (an overlap would have been ours).

    python -m tools.escapability config/scenarios/encounters_fast      # label every controlled vessel
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from companion.guidance.escape import Envelope, unicycle_tracks   # the pilot's look-ahead drives the same unicycle
from companion.guidance.risk import hull_envelope

HEADING_STEP_DEG = 5.0
SPEED_FRACTIONS = (0.0, 0.5, 1.0)
START_DELAYS_S = (0.0, 5.0, 10.0)
DT_S = 0.25
INNER_LAG_S = 3.0      # the pilot's PD loop takes ~3 s to turn the velocity (tests/unit/tools/test_escapability.py)


@dataclass(frozen=True, slots=True)
class Verdict:
    label: str                    # escapable | marginal | unescapable
    inner_best_m: float           # best worst-case disc separation over the inner manoeuvres (m)
    outer_best_m: float           # ... over the outer ones


def envelopes(settings, vessel) -> tuple[Envelope, Envelope]:
    """(inner, outer) of a hull (VesselConfig) under companion settings (module docstring)."""
    env = hull_envelope(vessel.hydrodynamics, settings.control, settings.guidance.max_speed_mps)
    v = settings.guidance.max_speed_mps
    return (Envelope(0.25, 0.5 * env.surge_accel_mps2, 0.9 * v, INNER_LAG_S),
            Envelope(1.0, 1.3 * env.surge_accel_mps2, 1.1 * v))


def manoeuvre_tracks(pos_ned_m: np.ndarray, heading_rad: float, speed_mps: float, env: Envelope,
                     horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Own positions (M, K, 2) of every manoeuvre at times t (K,) = 0, DT_S, ... horizon_s."""
    t = np.arange(0.0, horizon_s + 1e-9, DT_S)
    dpsi = np.radians(np.arange(-180.0, 180.0, HEADING_STEP_DEG))
    speeds = np.array(SPEED_FRACTIONS) * env.top_speed_mps
    delays = np.array(START_DELAYS_S)
    D, S, P = np.meshgrid(delays, speeds, dpsi, indexing="ij")
    return unicycle_tracks(pos_ned_m, heading_rad, speed_mps, P.ravel(), S.ravel(), D.ravel(), env, t), t


def best_separation_m(pos_ned_m: np.ndarray, heading_rad: float, speed_mps: float, own_disc_radius_m: float,
                      targets: Sequence[tuple[np.ndarray, np.ndarray, float]], env: Envelope,
                      horizon_s: float) -> float:
    """max over manoeuvres of min over time and targets of the disc separation (m).

    targets: (pos_ned_m (2,), vel_ned_mps (2,), disc_radius_m) at t = 0, constant velocity.
    """
    own, t = manoeuvre_tracks(np.asarray(pos_ned_m, float), heading_rad, speed_mps, env, horizon_s)
    worst = np.full(own.shape[0], np.inf)
    for p, v, r in targets:
        traj = np.asarray(p, float) + np.asarray(v, float) * t[:, None]       # (K, 2)
        d = np.hypot(*(own - traj[None]).transpose(2, 0, 1)) - (own_disc_radius_m + r)
        worst = np.minimum(worst, d.min(axis=1))
    return float(worst.max()) if len(targets) else math.inf


def label(inner_best_m: float, outer_best_m: float) -> str:
    if inner_best_m >= 0.0:
        return "escapable"
    return "unescapable" if outer_best_m < 0.0 else "marginal"


def horizon_of(scenario, own_name: str) -> float:
    """Until every target's straight-line CPA with own's initial line is 30 s past (at most the duration)."""
    own = next(v for v in scenario.vessel if v.name == own_name)
    t_end = 0.0
    for v in scenario.vessel:
        if v.name == own_name:
            continue
        r, w = v.pos_ned_m - own.pos_ned_m, v.vel_ned_mps - own.vel_ned_mps
        ww = float(w @ w)
        t_end = max(t_end, 0.0 if ww < 1e-12 else -float(r @ w) / ww)
    return float(min(scenario.duration_s, max(t_end, 0.0) + 30.0))


def scenario_verdict(scenario, settings, own_name: str | None = None) -> Verdict:
    """The label of one scenario for controlled vessel ``own_name`` (default: the first controlled)."""
    from companion.vessel import load_vessel
    own = next(v for v in scenario.vessel if v.name == (own_name or scenario.controlled[0].name))
    if not own.controlled:
        raise ValueError(f"{scenario.name}: {own.name} is traffic, only a controlled vessel has a label")
    inner, outer = envelopes(settings, load_vessel(own.model))
    targets = [(v.pos_ned_m, v.vel_ned_mps, v.disc_radius_m) for v in scenario.vessel if v.name != own.name]
    horizon = horizon_of(scenario, own.name)
    args = (own.pos_ned_m, own.heading_rad, own.speed_mps, own.disc_radius_m, targets)
    ib = best_separation_m(*args, inner, horizon)
    ob = ib if ib >= 0.0 else best_separation_m(*args, outer, horizon)
    return Verdict(label(ib, ob), ib, ob)


def scenario_verdicts(scenario, settings) -> dict[str, Verdict]:
    """{controlled vessel name: its Verdict} (each against every other vessel held at its initial velocity)."""
    return {v.name: scenario_verdict(scenario, settings, v.name) for v in scenario.controlled}


LABEL_ORDER = ("escapable", "marginal", "unescapable")   # best first


def run_label(verdicts: dict[str, Verdict], min_separation_m: dict[tuple[str, str], float]) -> tuple[str, str]:
    """(label, deciding vessel) of a run (module docstring) from the per-vessel ``verdicts`` and each
    pair's least disc separation (m) over the run; pairs without a controlled vessel are ignored."""
    overlapping = {n for pair, sep in min_separation_m.items() if sep < 0.0 for n in pair if n in verdicts}
    pool = overlapping or set(verdicts)
    best = min(sorted(pool), key=lambda n: LABEL_ORDER.index(verdicts[n].label))
    return verdicts[best].label, best


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.escapability", description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", type=Path, nargs="+", help="scenario files or folders")
    ap.add_argument("--config", type=Path, default=None, help="companion settings (default config/companion.toml)")
    args = ap.parse_args(argv)
    from companion.config import ConfigError
    from companion.scenario import load_scenario
    from companion.settings import load_settings
    try:
        settings = load_settings(args.config) if args.config else load_settings()
        paths = [q for p in args.scenarios for q in (sorted(p.glob("*.toml")) if p.is_dir() else [p])]
        scenarios = [load_scenario(p) for p in paths]
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    counts: dict[str, int] = {}
    for p, sc in zip(paths, scenarios):
        for name, v in scenario_verdicts(sc, settings).items():
            counts[v.label] = counts.get(v.label, 0) + 1
            print(f"{p.stem:32s} {name:8s} {v.label:12s} inner {v.inner_best_m:+7.2f} m  outer {v.outer_best_m:+7.2f} m")
    print(", ".join(f"{k} {n}" for k, n in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
