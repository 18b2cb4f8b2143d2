"""Measure how real ArduRover sails one leg on our hull: the tuning bench of config/ardupilot/*.parm.

    python -m tools.ardupilot_tune [--out DIR] [--speedup K] [--ardupilot BIN] [--set NAME=VALUE ...]
                                   [--keep-log] [--plot PNG [--baseline DIR]]

Runs config/ardupilot/leg45.toml (one vessel, a 45 m leg, no traffic) through tools.sitl's real-firmware
driver with no companion: ArduRover alone in AUTO. ``--set`` overrides parameters for this run only
(OUT/set.parm, loaded after config/ardupilot's files). Prints, from sim_bridge's truth: the largest cross-track error
from the leg, the closest approach to the waypoint and when it came within WP_RADIUS, the heading
oscillation (peak-to-peak of heading minus the leg's bearing after the first turn), and the mean speed.
``--plot``: the track against the line, the cross-track error and the heading error over time, beside an
earlier run's (``--baseline`` OUT dir of another run, e.g. with the old gains given by ``--set``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from companion.config import CONFIG_DIR
from companion.vessel import wrap_pi
from tools import ardupilot as ap

LEG = CONFIG_DIR / "ardupilot" / "leg45.toml"
SETTLE_S = 30.0   # the first turn onto the leg is not oscillation


def leg_metrics(truth_rows: Sequence[dict], start_m, target_m, radius_m: float) -> dict:
    """XTE, arrival and heading oscillation of one vessel's truth rows (the only ship of the leg)."""
    t = np.array([r["t_s"] for r in truth_rows])
    eta = np.array([next(iter(r["ships"].values()))["eta"] for r in truth_rows])
    start, target = np.asarray(start_m, float), np.asarray(target_m, float)
    d = target - start
    bearing = math.atan2(d[1], d[0])
    rel = eta[:, :2] - start
    xte = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / np.hypot(*d)
    dist = np.hypot(*(eta[:, :2] - target).T)
    k_in = np.flatnonzero(dist <= radius_m)
    k_end = int(k_in[0]) if len(k_in) else len(t) - 1
    sel = (t >= SETTLE_S) & (np.arange(len(t)) <= k_end)
    err = np.degrees([wrap_pi(p - bearing) for p in eta[sel, 2]]) if sel.any() else np.zeros(1)
    return {"max_xte_m": float(xte[:k_end + 1].max()), "closest_m": float(dist.min()),
            "arrival_s": float(t[k_in[0]]) if len(k_in) else None, "radius_m": radius_m,
            "heading_p2p_deg": float(err.max() - err.min()), "heading_rms_deg": float(np.sqrt(np.mean(err ** 2))),
            "mean_speed_mps": float(np.hypot(*d) / t[k_in[0]]) if len(k_in) else None}


def read_truth(out_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (out_dir / "truth.jsonl").read_text().splitlines()[1:]]


def plot_legs(runs: Sequence[tuple[str, Sequence[dict]]], start_m, target_m, radius_m: float, path: Path) -> None:
    """PNG: track (east, north) against the leg, and cross-track / heading error against time, one line per run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    start, target = np.asarray(start_m, float), np.asarray(target_m, float)
    d = target - start
    bearing = math.atan2(d[1], d[0])
    fig, (ax0, ax1, ax2) = plt.subplots(1, 3, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1.2, 1, 1]})
    ax0.plot([start[1], target[1]], [start[0], target[0]], "k--", lw=0.8, label="leg")
    ax0.add_patch(plt.Circle((target[1], target[0]), radius_m, fill=False, color="k", lw=0.8))
    for (label, rows), color in zip(runs, ("tab:gray", "tab:blue", "tab:orange")):
        t = np.array([r["t_s"] for r in rows])
        eta = np.array([next(iter(r["ships"].values()))["eta"] for r in rows])
        m = leg_metrics(rows, start, target, radius_m)
        end = t <= (m["arrival_s"] if m["arrival_s"] is not None else t[-1])
        rel = eta[:, :2] - start
        xte = (rel[:, 0] * d[1] - rel[:, 1] * d[0]) / np.hypot(*d)          # + = left of the leg
        head = np.degrees([wrap_pi(p - bearing) for p in eta[:, 2]])
        text = f"{label}: max XTE {m['max_xte_m']:.2f} m"
        ax0.plot(eta[end, 1], eta[end, 0], color=color, lw=1.2, label=text)
        ax1.plot(t[end], xte[end], color=color, lw=1.2)
        ax2.plot(t[end], head[end], color=color, lw=1.2)
    ax0.set(xlabel="east (m)", ylabel="north (m)", title="track, to arrival within WP_RADIUS", aspect="equal")
    fig.legend(*ax0.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8)
    for lim in (1.0, -1.0):
        ax1.axhline(lim, color="r", lw=0.6, ls=":")
    ax1.set(xlabel="t (s)", ylabel="cross-track error (m, + left)", title="cross-track error (goal |XTE| <= 1 m)")
    ax2.set(xlabel="t (s)", ylabel="heading - leg bearing (deg)", title="heading about the leg")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.suptitle("Real ArduRover V4.7 SITL on cybership2_damped, 45 m AUTO leg (tools.ardupilot_tune)", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parm_value(path: Path, name: str) -> float | None:
    for line in path.read_text().splitlines():
        f = line.split("#")[0].split()
        if len(f) == 2 and f[0] == name:
            return float(f[1])
    return None


def main(argv: Sequence[str] | None = None) -> int:
    from tools.sitl import run_ardupilot

    p = argparse.ArgumentParser(prog="python -m tools.ardupilot_tune", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("runs/ardupilot_tune"))
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--ardupilot", default=None, metavar="BIN")
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a parameter")
    p.add_argument("--keep-log", action="store_true", help="keep ArduRover's dataflash log (OUT/ardurover-boat.BIN)")
    p.add_argument("--plot", type=Path, metavar="PNG", help="plot the leg (track, cross-track and heading error)")
    p.add_argument("--baseline", type=Path, metavar="DIR", help="with --plot: an earlier run's OUT dir, drawn too")
    args = p.parse_args(argv)
    binary = ap.find_binary(args.ardupilot)
    if binary is None:
        print(ap.no_binary_message(args.ardupilot), file=sys.stderr)
        return 2
    layout = ap.PARM_DIR / ap.LAYOUT_PARMS["guided"]
    args.out.mkdir(parents=True, exist_ok=True)
    extra = []
    if args.set:   # a file of its own, loaded last: config/ardupilot/ stays as it is (parallel runs are safe)
        extra.append(args.out.resolve() / "set.parm")
        extra[0].write_text("".join(" ".join(kv.split("=", 1)) + "\n" for kv in args.set))
    summary = run_ardupilot(LEG, args.out, binary=binary, speedup=args.speedup, companions=False,
                            first_instance=args.instance, quiet=True, extra_parms=extra, keep_logs=args.keep_log)
    rows = read_truth(args.out)
    from companion.scenario import load_scenario
    v = load_scenario(LEG).vessel[0]
    radius = next((r for r in (parm_value(f, "WP_RADIUS") for f in [*extra, layout]) if r is not None), 0.5)
    m = leg_metrics(rows, v.position_m, v.target_m, radius)
    m["wall_s"] = summary["wall_time_s"]
    print(json.dumps(m, indent=2))
    (args.out / "leg_metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    if args.plot:
        runs = []
        if args.baseline:   # labelled with its --set overrides, if it had any
            sets = args.baseline / "set.parm"
            label = ", ".join(sets.read_text().split("\n")).strip(", ") if sets.exists() else "baseline"
            runs.append((label, read_truth(args.baseline)))
        plot_legs([*runs, ("this run" if args.set else "config/ardupilot as shipped", rows)], v.position_m, v.target_m, radius, args.plot)
        print(f"plot: {args.plot}")
    return 0 if summary["sitl"].get("failure") is None else 1


if __name__ == "__main__":
    sys.exit(main())
