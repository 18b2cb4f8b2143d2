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

Perception-limited (:func:`late_tracks`, :func:`perception_limited`; runs with a perception model, e.g. AIS
loss): the label is about the initial state, but a vessel cannot act on a contact it has no track of.
An overlap episode of controlled vessel x with contact o is *late* when x had no track of o before the
discs overlapped, or when from the true state at the step x first had one (or the end of an earlier
overlap of the pair, whichever is later) no inner manoeuvre against o alone keeps clear. A contact
dropped and found again counts from its first track (a drop is the tracker's doing, ours). The oracle
from the truth at that step is more than the vessel knew, so an overlap called late could not have been
avoided with what it had received; one it could have avoided stays ours. A run is perception-limited
when it has an overlap, and every overlapping pair's escapable controlled vessels were late for it.

    python -m tools.escapability config/scenarios/encounters_fast      # label every controlled vessel
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Collection, Sequence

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


def _cpa_horizon_s(rel_pos_m: np.ndarray, rel_vel_mps: np.ndarray, remaining_s: float) -> float:
    """Until the straight-line CPA of a contact (relative position, velocity) is 30 s past, at most remaining_s."""
    ww = float(rel_vel_mps @ rel_vel_mps)
    t_cpa = 0.0 if ww < 1e-12 else -float(rel_pos_m @ rel_vel_mps) / ww
    return float(min(remaining_s, max(t_cpa, 0.0) + 30.0))


def horizon_of(scenario, own_name: str) -> float:
    """Until every target's straight-line CPA with own's initial line is 30 s past (at most the duration)."""
    own = next(v for v in scenario.vessel if v.name == own_name)
    return max((_cpa_horizon_s(v.pos_ned_m - own.pos_ned_m, v.vel_ned_mps - own.vel_ned_mps, scenario.duration_s)
                for v in scenario.vessel if v.name != own_name), default=min(scenario.duration_s, 30.0))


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


@dataclass(frozen=True, slots=True)
class LateTrack:
    """An overlap of controlled ``vessel`` with ``contact`` it could not act on in time (module docstring)."""

    vessel: str
    contact: str
    overlap_t_s: float                 # start of the pair's first overlap
    first_tracked_t_s: float | None    # the first step the vessel had a track of the contact (None: never)
    inner_best_m: float                # the oracle's inner best from the true state then (-inf: not tracked in time)


def late_tracks(res, settings) -> list[LateTrack]:
    """Every (controlled vessel, contact) of an overlapping pair whose every overlap episode was late
    (module docstring). ``res``: tools.run_scenario.RunResult; empty without a perception model
    (``res.tracked`` empty: every contact known from the start)."""
    if not res.tracked:
        return []
    from companion.vessel import load_vessel
    vessels = {v.name: v for v in res.scenario.vessel}
    t = np.asarray(res.t_s)
    out = []
    for (a, b), sep in res.separations().items():
        if sep.min() >= 0.0:
            continue
        inside = sep < 0.0
        onsets = np.flatnonzero(inside & np.r_[True, ~inside[:-1]])
        ends = np.flatnonzero(~inside & np.r_[False, inside[:-1]])
        for x, o in ((a, b), (b, a)):
            if x not in res.tracked:
                continue
            k_first = next((k for k, ids in enumerate(res.tracked[x]) if o in ids), None)
            inner = envelopes(settings, load_vessel(vessels[x].model))[0]
            best = -math.inf
            for k0 in onsets:
                k_s = None if k_first is None or k_first >= k0 else max([k_first, *ends[ends < k0]])
                if k_s is None:
                    continue
                eta_x, v_x = np.asarray(res.eta[x][k_s]), np.asarray(res.vel_ned[x][k_s])
                p_o, v_o = np.asarray(res.eta[o][k_s])[:2], np.asarray(res.vel_ned[o][k_s])
                horizon = _cpa_horizon_s(p_o - eta_x[:2], v_o - v_x, res.scenario.duration_s - t[k_s])
                best = best_separation_m(eta_x[:2], float(eta_x[2]), float(np.hypot(*v_x)), vessels[x].disc_radius_m,
                                         [(p_o, v_o, vessels[o].disc_radius_m)], inner, horizon)
                if best >= 0.0:
                    break
            if best < 0.0:
                out.append(LateTrack(x, o, float(t[onsets[0]]), None if k_first is None else float(t[k_first]),
                                     best))
    return out


def perception_limited(verdicts: dict[str, Verdict], min_separation_m: dict[tuple[str, str], float],
                       late: Collection[tuple[str, str]]) -> bool:
    """True if the run has an overlap, an escapable controlled vessel of an overlapping pair, and every
    such vessel was late (``late``: its (vessel, contact) pairs, :func:`late_tracks`) for its contact."""
    esc = [(x, o) for (a, b), sep in min_separation_m.items() if sep < 0.0 for x, o in ((a, b), (b, a))
           if x in verdicts and verdicts[x].label == "escapable"]
    return bool(esc) and all(pair in late for pair in esc)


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
