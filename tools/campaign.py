"""Monte Carlo campaigns: many scenarios through the in-process runner, on a Dask cluster.

    python -m tools.campaign config/scenarios/encounters --out runs/imazu --jobs 2
    python -m tools.campaign --random 200 --seed 1 --out runs/random200 --jobs 2 [--noise]
    python -m tools.campaign --random 10000 --family fast --method paper --variant default --out runs/p10k \
        --address tcp://HEAD:8786
    python -m tools.campaign --out runs/p10k --resume             # after a crash or Ctrl-C

DIR_OR_GLOB is a folder (its *.toml), one file or a glob; a file's text travels with its run.
``--random N --seed S`` adds N random encounters of ``--family`` (tools.campaign_random): run i is
built on the worker from (S, i) alone, and its scenario file is written to OUT/scenarios/ so a
failure can be re-run alone with tools.run_scenario. ``--noise`` runs every vessel on
tools.perception (AIS noise, loss and latency); ``--ais-warmup S`` with it gives every receiver the
last S seconds of reports before the start (tools.perception: a contact is then tracked at t = 0, as
real traffic heard from afar is). ``--variant LABEL[:KEY=VALUE,...]`` (repeatable)
runs every scenario once per variant of the companion settings, side by side in one table
(``--variant default``: the settings as they are); ``--method NAME`` is ``--variant
NAME:guidance.method=NAME``. ``--set KEY=VALUE`` overrides a key for every variant (e.g.
``--set guidance.d_cr_m=12``).

Engine: Dask. Without ``--address`` a local cluster of ``--jobs`` worker processes (``--jobs 1``:
in this process, no cluster); with ``--address`` the client joins a running scheduler
(``dask scheduler`` + ``dask worker tcp://...``) and the cluster's workers do the runs.

Writes, as each run finishes (tools.campaign_store: atomic appends, repaired on --resume):
OUT/runs.csv (one row per run), OUT/encounters.csv (one row per encounter), OUT/runs/<run>/summary.json;
at the end OUT/campaign.json (totals over every stored run, and per variant) and a table.
Exit codes: 0 every run passed (tools.summary.passed), 1 some did not, 2 bad input (nothing ran),
130 interrupted (what finished is stored; --resume continues).
"""

from __future__ import annotations

import argparse
import copy
import glob
import json
import logging
import math
import os
import signal
import socket
import sys
import tempfile
import time
import tomllib
import uuid
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from companion.config import ConfigError, from_mapping, read_toml
from tools import campaign_random
from tools.campaign_store import ResultStore, StoreError, read_rows
from tools.encounters import JUDGED_ROLES, aggregate

RUN_FIELDS = ("run_id", "method", "scenario", "source", "passed", "error", "min_separation_m", "min_hull_gap_m",
              "collisions", "arrived", "controlled", "judged", "compliant", "qp_fallbacks", "time_colregs_s",
              "time_emergency_s", "sim_time_s", "wall_s", "cpu_s", "worker",
              # issue 10 (tools.encounters.colav_summary): the run's escapability label (per vessel:
              # tools.escapability.run_label), whether its escapable overlaps all came before a track
              # of the contact (perception-limited, tools.escapability.perception_limited), the first
              # controlled vessel's route metrics, Rule 8
              "escapability", "perception_limited", "path_ratio", "delay_s", "max_course_change_deg",
              "rule8_judged", "rule8_ok", "no_safe_velocity_msgs")
ENCOUNTER_FIELDS = ("run_id", "vessel", "contact", "contact_controlled", "first_role", "cpa_separation_m",
                    "cpa_distance_m", "cpa_time_s", "passed", "manoeuvre_start_s", "max_course_change_deg",
                    "passing_side", "own_astern", "compliant", "rule_8", "rules")
SPEC_FILE = "campaign_spec.json"
CONFIDENCE = 0.95


# -- what to run ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RunSpec:
    """Everything a worker needs to build and run one run; no file of the client's is read there."""

    run_id: str
    method: str
    settings: Mapping[str, Any]      # parsed companion TOML, overrides applied
    source: str                      # a file's path, or "family:seed:index"
    scenario_toml: str | None = None  # a file's text; None: random, built from source
    noise_seed: int | None = None
    figures_dir: str | None = None
    ais_warmup_s: float = 0.0        # with noise_seed: reports before the start (tools.perception)


def build_scenario(spec: RunSpec):
    """(Scenario, its TOML text) of a spec; deterministic."""
    from companion.scenario import Scenario, check_starts
    if spec.scenario_toml is not None:
        text = spec.scenario_toml
    else:
        family, seed, index = spec.source.split(":")
        text = campaign_random.encounter_toml(family, int(seed), int(index))
    return check_starts(from_mapping(Scenario, tomllib.loads(text), source=spec.source), spec.source), text


def run_one(spec: RunSpec) -> dict:
    """Run one spec (on a worker): {"row", "encounters", "summary", "scenario_toml"}. An exception
    becomes a failed row naming it, so one bad run does not stop a campaign."""
    from companion.settings import CompanionSettings
    from tools import run_scenario as rs
    from tools.perception import NoisyAis, campaign_noise
    from tools.summary import passed

    cpu0, t0 = time.process_time(), time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    base = {"run_id": spec.run_id, "method": spec.method, "source": spec.source, "worker": worker}
    try:
        scenario, text = build_scenario(spec)
        settings = from_mapping(CompanionSettings, spec.settings, source=f"settings of {spec.method}")
        g = settings.guidance   # a contact lost inside the COLREGs band is held, as the node holds it
        perception = None if spec.noise_seed is None else NoisyAis(campaign_noise(spec.noise_seed, spec.ais_warmup_s), settings.tracking,
                                                                    hold_band_m=g.d_cr_m + g.hysteresis_m)
        res = rs.run(scenario, settings, perception=perception)
        summary = rs.write_outputs(res, Path(spec.figures_dir), figures=True, recording=False) \
            if spec.figures_dir else summarize_result(res)
    except Exception as exc:   # noqa: BLE001 - reported in the row, the campaign goes on
        row = {**base, "scenario": spec.run_id, "passed": False, "error": f"{type(exc).__name__}: {exc}",
               "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}
        return {"row": row, "encounters": [], "summary": None, "scenario_toml": None}
    ctrl = [v for v in summary["vessels"].values() if v["controlled"]]
    agg = summary["colregs"]["all"]
    row = {
        **base, "scenario": scenario.name, "passed": passed(summary), "error": "",
        "min_separation_m": summary["min_separation_m"], "min_hull_gap_m": summary["min_hull_gap_m"],
        "collisions": summary["collisions"], "arrived": sum(bool(v["arrived"]) for v in ctrl),
        "controlled": len(ctrl), "judged": agg["judged"], "compliant": agg["compliant"],
        "qp_fallbacks": summary["qp"]["fallbacks"],
        "time_colregs_s": sum(v["time_in_mode_s"]["colregs"] for v in ctrl),
        "time_emergency_s": sum(v["time_in_mode_s"]["emergency"] for v in ctrl),
        "sim_time_s": summary["sim_time_s"], "wall_s": res.wall_s, "cpu_s": time.process_time() - cpu0,
        **_colav_row(summary),
    }
    encounters = [{k: _cell(e.get(k)) for k in ENCOUNTER_FIELDS if k != "run_id"} for e in summary["encounters"]]
    return {"row": row, "encounters": encounters, "summary": summary,
            "scenario_toml": text if spec.scenario_toml is None else None}


def _cell(x):
    """A CSV cell: lists (roles, rules) joined by ';'."""
    return ";".join(map(str, x)) if isinstance(x, (list, tuple)) else x


def _colav_row(summary: Mapping) -> dict:
    """The issue-10 columns of a run row: the run's escapability (decided by the vessels of its overlaps,
    tools.escapability.run_label), and the first controlled vessel's route metrics."""
    colav = summary.get("colav") or {}
    route = next(iter((colav.get("routes") or {}).values()), {})
    r8 = colav.get("rule_8") or {"judged": 0, "compliant": 0}
    esc = summary.get("escapability") or {}
    return {"escapability": esc.get("label", ""), "perception_limited": bool(esc.get("perception_limited")),
            "path_ratio": route.get("path_ratio"), "delay_s": route.get("delay_s"),
            "max_course_change_deg": route.get("max_course_change_deg"),
            "rule8_judged": r8["judged"], "rule8_ok": r8["compliant"],
            "no_safe_velocity_msgs": len(colav.get("messages") or ())}


def summarize_result(res) -> dict:
    """The summary.json object (tools.summary) of an in-process RunResult."""
    from tools.run_scenario import summarize
    return summarize(res)


def collect(spec: str) -> list[Path]:
    """Scenario files of a folder (*.toml), a file, or a glob; sorted."""
    p = Path(spec)
    if p.is_dir():
        return sorted(p.glob("*.toml"))
    if p.is_file():
        return [p]
    return sorted(Path(x) for x in glob.glob(spec, recursive=True) if x.endswith(".toml"))


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b=VALUE`` -> (["a", "b"], value); VALUE is a TOML value, or else a bare string."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--set expects KEY=VALUE, got {text!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip().split("."), value


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``LABEL[:KEY=VALUE,KEY=VALUE]`` -> (label, ["KEY=VALUE", ...])."""
    label, _, rest = text.partition(":")
    if not label.strip() or "/" in label:
        raise ValueError(f"--variant expects LABEL[:KEY=VALUE,...] with a label without '/', got {text!r}")
    return label.strip(), [o for o in rest.split(",") if o.strip()]


def variants_of(args) -> list[tuple[str | None, list[str]]]:
    """(label, overrides) per variant: the --method ones, then the --variant ones; [(None, [])] if none."""
    out = [(m, [f"guidance.method={m}"]) for m in args.method or []] + [parse_variant(v) for v in args.variant or []]
    labels = [label for label, _ in out]
    if len(set(labels)) != len(labels):
        raise ValueError(f"variant labels must be unique, got {labels}")
    return out or [(None, [])]


def settings_for(config: Path | None, overrides: Sequence[str], label: str | None = None) -> dict:
    """The companion settings mapping of one variant, validated (ConfigError names the key)."""
    from companion.settings import DEFAULT_PATH, CompanionSettings
    path = config or DEFAULT_PATH
    data = copy.deepcopy(read_toml(path))
    pairs = [parse_override(o) for o in overrides]
    for keys, value in pairs:
        table = data
        for k in keys[:-1]:
            table = table.setdefault(k, {})
            if not isinstance(table, dict):
                raise ConfigError(path, ".".join(keys), "a key inside a table")
        table[keys[-1]] = value
    where = f"{path} with {' '.join(overrides) or 'no'} overrides" + (f" (variant {label})" if label else "")
    from_mapping(CompanionSettings, data, source=where)
    return data


def plan(args) -> list[RunSpec]:
    """The runs of a campaign, scenario-major (every variant of a scenario next to one another)."""
    variants = variants_of(args)
    settings = {m: settings_for(args.config, [*args.set, *o], m) for m, o in variants}
    methods = [m for m, _ in variants]
    items: list[tuple[str, str, str | None]] = []   # (stem, source, text)
    names: set[str] = set()
    for p in collect(args.scenarios) if args.scenarios else []:
        stem = p.stem if p.stem not in names else f"{p.stem}_{len(names)}"
        names.add(stem)
        items.append((stem, str(p), p.read_text()))
    for i in range(args.random):
        items.append((campaign_random.scenario_name(args.family, args.seed, i), f"{args.family}:{args.seed}:{i}", None))
    specs = []
    for stem, source, text in items:
        noise = (args.seed ^ zlib.crc32(stem.encode())) if args.noise else None
        for m in methods:
            run_id = stem if m is None else f"{m}/{stem}"
            fig = str(args.out / "runs" / run_id) if args.figures else None
            specs.append(RunSpec(run_id, m or "default", settings[m], source, text, noise, fig, args.ais_warmup))
    return specs


# -- where to run it --------------------------------------------------------------------------
def execute(specs: Sequence[RunSpec], on_result: Callable[[dict], None], *, jobs: int, address: str | None) -> None:
    """Run ``specs``, calling ``on_result`` in this process as each finishes (in any order)."""
    if not specs:
        return
    if address is None and jobs == 1:
        for spec in specs:
            on_result(run_one(spec))
        return
    from distributed import Client, LocalCluster, as_completed
    cluster, scratch = None, None
    if address is None:
        # A scratch folder of our own: in the shared default (/tmp/dask-scratch-space) another Dask
        # process's clean-up can remove what our workers still use.
        scratch = tempfile.TemporaryDirectory(prefix="campaign-dask-")
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,   # no fixed port
                               local_directory=scratch.name)
    client = Client(address or cluster, timeout="30s")
    token = uuid.uuid4().hex[:8]   # this session's keys: a dead client's leftovers never answer for us
    futures = client.map(run_one, list(specs), key=[f"campaign-{token}-{i}" for i in range(len(specs))],
                         pure=False, retries=1)
    try:
        for fut in as_completed(futures):
            on_result(fut.result())
            fut.release()
    finally:
        client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()
            scratch.cleanup()


# -- totals -----------------------------------------------------------------------------------
def upper_bound(k: int, n: int, confidence: float = CONFIDENCE) -> float | None:
    """One-sided Clopper-Pearson upper bound on a rate of k events in n trials: the p with
    P(X <= k | n, p) = 1 - confidence; 1 - (1 - confidence)^(1/n) for k = 0."""
    if n == 0:
        return None
    if k >= n:
        return 1.0
    from scipy.stats import beta
    return float(beta.ppf(confidence, k + 1, n - k))


def _num(x: str) -> float | None:
    return None if x in ("", None) else float(x)


def _bool(x: str) -> bool | None:
    return {"True": True, "False": False}.get(x)


def totals(rows: Sequence[Mapping[str, str]], encounters: Sequence[Mapping[str, str]]) -> dict:
    """The totals of stored rows (strings, as read from runs.csv / encounters.csv)."""
    ok_rows = [r for r in rows if not r["error"]]
    n = len(rows)
    hit = sum(int(r["collisions"]) > 0 for r in ok_rows)
    n_ctrl = sum(int(r["controlled"]) for r in ok_rows)
    encs = [{"first_role": e["first_role"] or None, "compliant": _bool(e["compliant"])} for e in encounters]
    seps = [float(r["min_separation_m"]) for r in ok_rows]
    esc = [r for r in ok_rows if r.get("escapability") == "escapable"]
    late = [r for r in esc if _bool(r.get("perception_limited", "")) is True]   # apart: no track in time
    ours = [r for r in esc if _bool(r.get("perception_limited", "")) is not True]
    inesc = [r for r in ok_rows if r.get("escapability") in ("marginal", "unescapable")]
    ratios = [v for v in (_num(r.get("path_ratio", "")) for r in ok_rows) if v is not None]
    delays = [v for v in (_num(r.get("delay_s", "")) for r in ok_rows) if v is not None]
    turns = [v for v in (_num(r.get("max_course_change_deg", "")) for r in ok_rows) if v is not None]
    gaps = [float(r["min_hull_gap_m"]) for r in ok_rows]
    return {
        "runs": n,
        "passed": sum(_bool(r["passed"]) is True for r in rows),
        "failed": sorted(r["run_id"] for r in rows if _bool(r["passed"]) is not True),
        "errors": sorted(r["run_id"] for r in rows if r["error"]),
        "collisions": sum(int(r["collisions"]) for r in ok_rows),
        "runs_with_collision": hit,
        "collision_rate": hit / n if n else None,
        "collision_rate_upper_95": upper_bound(hit, n),
        "runs_with_disc_overlap": sum(s < 0.0 for s in seps),
        "min_separation_m": min(seps, default=math.inf),
        "min_hull_gap_m": min(gaps, default=math.inf),
        "arrived_fraction": sum(int(r["arrived"]) for r in ok_rows) / n_ctrl if n_ctrl else None,
        "compliance": aggregate(encs),
        "escapable_runs": len(esc),
        "overlaps_escapable": sum(float(r["min_separation_m"]) < 0.0 for r in ours),
        "overlaps_perception": sum(float(r["min_separation_m"]) < 0.0 for r in late),
        "collisions_perception": sum(int(r["collisions"]) > 0 for r in late),
        "overlaps_unescapable": sum(float(r["min_separation_m"]) < 0.0 for r in inesc),
        "unescapable_runs": len(inesc),
        "collisions_escapable": sum(int(r["collisions"]) > 0 for r in ours),
        "path_ratio_median": float(np.median(ratios)) if ratios else None,
        "path_ratio_max": max(ratios, default=None),
        "delay_median_s": float(np.median(delays)) if delays else None,
        "delay_max_s": max(delays, default=None),
        "max_course_change_median_deg": float(np.median(turns)) if turns else None,
        "rule_8": {"judged": sum(int(r.get("rule8_judged") or 0) for r in ok_rows),
                   "compliant": sum(int(r.get("rule8_ok") or 0) for r in ok_rows)},
        "no_safe_velocity_msgs": sum(int(r.get("no_safe_velocity_msgs") or 0) for r in ok_rows),
        "qp_fallbacks": sum(int(r["qp_fallbacks"]) for r in ok_rows),
        "time_colregs_s": sum(float(r["time_colregs_s"]) for r in ok_rows),
        "time_emergency_s": sum(float(r["time_emergency_s"]) for r in ok_rows),
        "cpu_time_s": sum(float(r["cpu_s"]) for r in rows),
        "sim_time_s": sum(_num(r["sim_time_s"]) or 0.0 for r in rows),
    }


def campaign_totals(rows: Sequence[Mapping[str, str]], encounters: Sequence[Mapping[str, str]]) -> dict:
    """campaign.json: totals over every stored run, and per method ("methods")."""
    by_run = {r["run_id"]: r["method"] for r in rows}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    out = totals(rows, encounters)
    out["methods"] = {m: totals([r for r in rows if r["method"] == m],
                                [e for e in encounters if by_run.get(e["run_id"]) == m]) for m in methods}
    return out


# -- output -----------------------------------------------------------------------------------
def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.3g} %"


def _f(x: float | None, digits: int) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _rate(entry: Mapping) -> str:
    return f"{entry['compliant']}/{entry['judged']}"


TABLE_ROWS: tuple[tuple[str, Callable[[Mapping], str]], ...] = (
    ("runs", lambda t: str(t["runs"])),
    ("passed", lambda t: str(t["passed"])),
    ("runs with a collision", lambda t: str(t["runs_with_collision"])),
    ("  of them escapable (ours)", lambda t: str(t["collisions_escapable"])),
    ("collision rate, 95 % upper bound", lambda t: f"{_pct(t['collision_rate'])} (<= {_pct(t['collision_rate_upper_95'])})"),
    ("runs with a disc overlap", lambda t: str(t["runs_with_disc_overlap"])),
    ("  of them escapable / not (tools.escapability)",
     lambda t: f"{t['overlaps_escapable']} of {t['escapable_runs']} / {t['overlaps_unescapable']} of {t['unescapable_runs']}"),
    ("  escapable, contact untracked in time (perception): overlaps / collisions",
     lambda t: f"{t['overlaps_perception']} / {t['collisions_perception']}"),
    ("min separation Δ (m)", lambda t: f"{t['min_separation_m']:+.3f}"),
    ("min hull gap (m)", lambda t: f"{t['min_hull_gap_m']:+.3f}"),
    ("controlled vessels arrived", lambda t: _pct(t["arrived_fraction"])),
    *((f"rule side: {role.replace('_', '-')}", (lambda role: lambda t: _rate(t["compliance"][role]))(role))
      for role in JUDGED_ROLES),
    ("rule 8: readily apparent and early", lambda t: _rate(t["rule_8"])),
    ("path-length ratio, median / max", lambda t: f"{_f(t['path_ratio_median'], 3)} / {_f(t['path_ratio_max'], 3)}"),
    ("delay (s), median / max", lambda t: f"{_f(t['delay_median_s'], 1)} / {_f(t['delay_max_s'], 1)}"),
    ("largest course change (deg), median", lambda t: _f(t["max_course_change_median_deg"], 0)),
    ("no-safe-velocity messages", lambda t: str(t["no_safe_velocity_msgs"])),
    ("QP fallbacks", lambda t: str(t["qp_fallbacks"])),
    ("time in COLREGs / emergency band (s)", lambda t: f"{t['time_colregs_s']:.0f} / {t['time_emergency_s']:.0f}"),
    ("errors", lambda t: str(len(t["errors"]))),
)


def table(tot: Mapping) -> str:
    """The campaign table: one column per method, side by side."""
    methods = tot["methods"]
    cells = [[label, *(fmt(methods[m]) for m in methods)] for label, fmt in TABLE_ROWS]
    head = ["", *methods]
    widths = [max(len(r[i]) for r in [head, *cells]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([line(head), *(line(r) for r in cells)])


def run_table(rows: Sequence[Mapping[str, str]]) -> str:
    """One line per run: verdict, min separation, collisions, arrived, compliance."""
    w = max([len("run")] + [len(r["run_id"]) for r in rows])
    lines = [f"{'run':<{w}}  verdict  min_sep_m  hull_gap_m  collisions  arrived  compliance"]
    for r in sorted(rows, key=lambda r: r["run_id"]):
        if r["error"]:
            lines.append(f"{r['run_id']:<{w}}  ERROR    {r['error']}")
            continue
        verdict = "PASS" if _bool(r["passed"]) else "FAIL"
        lines.append(f"{r['run_id']:<{w}}  {verdict:<7}  {float(r['min_separation_m']):>9.3f}  "
                     f"{float(r['min_hull_gap_m']):>10.3f}  {int(r['collisions']):>10d}  "
                     f"{r['arrived']:>3}/{r['controlled']:<3}  {r['compliant'] + '/' + r['judged']:>10}")
    return "\n".join(lines)


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _spec_of(args) -> dict:
    return {"scenarios": args.scenarios, "random": args.random, "family": args.family, "seed": args.seed,
            "noise": args.noise, "method": args.method, "variant": args.variant, "set": args.set,
            "config": None if args.config is None else str(args.config), "figures": args.figures,
            "ais_warmup": args.ais_warmup}


# -- the command ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m tools.campaign", description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="?", default=None, help="DIR_OR_GLOB of scenario files")
    ap.add_argument("--out", type=Path, required=True, help="output directory")
    ap.add_argument("--resume", action="store_true",
                    help="continue the campaign in OUT: skip its finished runs (same arguments, or none)")
    ap.add_argument("--retry-errors", action="store_true",
                    help="with --resume: run again the runs whose row names an error (a machine failure)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="local worker processes (default: all cores; 1: in this process)")
    ap.add_argument("--address", default=None, metavar="ADDR",
                    help="join a running Dask scheduler (tcp://HOST:PORT) instead of starting a local cluster")
    ap.add_argument("--noise", action="store_true", help="AIS perception: 2 m, 3 deg, 20%% loss, 1 s latency")
    ap.add_argument("--ais-warmup", type=float, default=0.0, metavar="S",
                    help="with --noise: S seconds of AIS reports heard before the start (default 0: none)")
    ap.add_argument("--random", type=int, default=0, metavar="N", help="add N random encounters")
    ap.add_argument("--family", choices=campaign_random.FAMILIES, default="meet", help="of --random (default meet)")
    ap.add_argument("--seed", type=int, default=0, help="seed of --random and of --noise")
    ap.add_argument("--method", action="append", default=None, metavar="NAME",
                    help="a variant with guidance.method = NAME; repeat for a side-by-side comparison")
    ap.add_argument("--variant", action="append", default=None, metavar="LABEL[:KEY=VALUE,...]",
                    help="a variant of the settings (default: as they are), e.g. "
                         "new:guidance.method=velocity_obstacle,guidance.trigger=risk; repeatable")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a companion setting, e.g. guidance.d_cr_m=12 (repeatable)")
    ap.add_argument("--config", type=Path, default=None, help="companion settings (default config/companion.toml)")
    ap.add_argument("--figures", action="store_true", help="also write each run's figures (disk!; local only)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--report", action="store_true",
                    help="only print the table of the runs stored in OUT (a running or interrupted campaign too); "
                         "with several variants, of the scenarios every variant has finished")
    return ap


def _resolve_resume(args) -> str | None:
    """With --resume, take the campaign's arguments from OUT (or check that the given ones match)."""
    path = args.out / SPEC_FILE
    if not path.exists():
        return None if not args.resume else f"{args.out}: no campaign to resume ({SPEC_FILE} missing)"
    if not args.resume:
        return None
    stored = {"ais_warmup": 0.0, **json.loads(path.read_text())}   # campaigns stored before --ais-warmup had none
    given = args.scenarios is not None or args.random > 0
    if given and _spec_of(args) != stored:
        return f"{path}: --resume with other arguments than the campaign's ({stored})"
    for k, v in stored.items():
        setattr(args, k, Path(v) if k == "config" and v is not None else v)
    return None


def main(argv: Sequence[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.report:
        return report(args.out)
    problem = _resolve_resume(args)
    if problem is None and args.scenarios is None and args.random <= 0:
        problem = "give DIR_OR_GLOB, --random N, or both (or --resume of an existing OUT)"
    if problem is None and (args.jobs < 1 or args.random < 0):
        problem = "--jobs must be >= 1 and --random >= 0"
    if problem is None and args.retry_errors and not args.resume:
        problem = "--retry-errors continues a campaign: it needs --resume"
    if problem is None and (args.ais_warmup < 0.0 or (args.ais_warmup > 0.0 and not args.noise)):
        problem = f"--ais-warmup must be >= 0 s and needs --noise (got {args.ais_warmup:g})"
    if problem is None and args.figures and args.address:
        problem = "--figures writes on the workers' disks: not with --address"
    if problem is None and args.scenarios is not None and not collect(args.scenarios):
        problem = f"no scenario files match {args.scenarios!r}"
    specs: list[RunSpec] = []
    if problem is None:
        try:
            specs = plan(args)
            for s in specs[:: len(variants_of(args))]:
                if s.scenario_toml is not None:
                    build_scenario(s)
        except (ConfigError, OSError, ValueError) as exc:
            problem = str(exc)
    store = ResultStore(args.out, RUN_FIELDS, ENCOUNTER_FIELDS)
    if problem is None:
        try:
            store.open(resume=args.resume, retry_errors=args.retry_errors)
        except StoreError as exc:
            problem = str(exc)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    _write_atomic(args.out / SPEC_FILE, json.dumps(_spec_of(args), indent=2) + "\n")
    todo = [s for s in specs if s.run_id not in store.done]
    if args.resume:
        errors = len(store.errored)
        print(f"resuming: {len(specs) - len(todo)} of {len(specs)} runs stored"
              + (f" (repaired: {store.repaired})" if any(store.repaired.values()) else "")
              + (f"; {errors} of them name an error (--retry-errors runs them again)" if errors else ""),
              file=sys.stderr)

    from tqdm import tqdm
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit="run", disable=args.quiet, file=sys.stderr,
               smoothing=0.05)

    def on_result(result: dict) -> None:
        row = result["row"]
        run_dir = args.out / "runs" / row["run_id"]
        if result["summary"] is not None:
            _write_atomic(run_dir / "summary.json", json.dumps(result["summary"], indent=2) + "\n")
        if result["scenario_toml"] is not None:
            _write_atomic(args.out / "scenarios" / f"{row['scenario']}.toml", result["scenario_toml"])
        store.append(row, result["encounters"])
        bar.update()

    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    t0 = time.perf_counter()
    interrupted = False
    try:
        execute(todo, on_result, jobs=args.jobs, address=args.address)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous)
        bar.close()
        store.close()
    wall = time.perf_counter() - t0
    rows, encounters = read_rows(store.runs_path), read_rows(store.encounters_path)
    if interrupted:
        print(f"interrupted: {len(rows)} of {len(specs)} runs stored in {store.runs_path}; "
              f"continue with: python -m tools.campaign --out {args.out} --resume", file=sys.stderr)
        return 130
    tot = campaign_totals(rows, encounters)
    tot.update({"wall_time_s": wall, "noise": args.noise, "ais_warmup_s": args.ais_warmup, "seed": args.seed, "jobs": args.jobs,
                "address": args.address, "runs_this_session": len(todo)})
    _write_atomic(args.out / "campaign.json", json.dumps(tot, indent=2) + "\n")
    if len(rows) <= 60:
        print(run_table(rows))
    elif tot["failed"]:
        print("failed: " + ", ".join(tot["failed"][:50]) + (" ..." if len(tot["failed"]) > 50 else ""))
    print(table(tot))
    print(f"{tot['runs']} runs, {tot['passed']} passed; {len(todo)} this session in {wall:.1f} s "
          f"({args.jobs if args.address is None else 'cluster'} jobs), CPU {tot['cpu_time_s']:.1f} s "
          f"-> {args.out / 'campaign.json'}")
    return 0 if tot["passed"] == tot["runs"] else 1


def paired(rows: Sequence[Mapping[str, str]]) -> list[Mapping[str, str]]:
    """The rows of the scenarios that every variant has finished (all rows with one variant)."""
    methods = {r["method"] for r in rows}
    by_scenario: dict[str, set[str]] = {}
    for r in rows:
        by_scenario.setdefault(r["source"], set()).add(r["method"])
    return [r for r in rows if by_scenario[r["source"]] == methods]


def report(out: Path) -> int:
    """--report: the table of what OUT holds now; reads complete lines only, never writes."""
    if not (out / "runs.csv").exists():
        print(f"error: {out}: no campaign (runs.csv missing)", file=sys.stderr)
        return 2
    rows = [r for r in read_rows(out / "runs.csv") if None not in r.values()]   # a line being written is skipped
    both = paired(rows)
    keep = {r["run_id"] for r in both}
    encounters = [e for e in read_rows(out / "encounters.csv") if e["run_id"] in keep and None not in e.values()]
    tot = campaign_totals(both, encounters)
    print(table(tot))
    print(f"{len(rows)} runs stored in {out}; the table has the {len(both)} of scenarios every variant finished")
    return 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
