"""The README's demo: the paper's Cases 1 and 2 in-process, then Case 2 over MAVLink.

    ./run demo            (or: python -m tools.demo --out runs/demo)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion.scenario import load_scenario
from companion.settings import load_settings
from tools import run_scenario

SCENARIOS = Path("config/scenarios")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/demo"))
    ap.add_argument("--in-process-only", action="store_true", help="skip the MAVLink run")
    args = ap.parse_args(argv)
    settings = load_settings()
    ok = True
    for case in ("paper_case1", "paper_case2"):
        scenario = load_scenario(SCENARIOS / f"{case}.toml")
        out = args.out / case
        res = run_scenario.run(scenario, settings)
        summary = run_scenario.write_outputs(res, out)
        verdict = "PASS" if run_scenario.passed(summary) else "FAIL"
        ok &= verdict == "PASS"
        print(f"{scenario.name}: {verdict}  min disc separation {summary['min_separation_m']:+.2f} m, "
              f"collisions {summary['collisions']}, sim {summary['sim_time_s']:.0f} s in {res.wall_s:.1f} s")
        print(f"  summary  {out / 'summary.json'}")
        print(f"  figures  {out}/paths.png, separations.png, tau_*.png, thrusters_*.png")
        print(f"  rerun    rerun {out / 'recording.rrd'}")
    sitl = _sitl_demo(args) if not args.in_process_only else True
    return 0 if ok and sitl else 1


def _sitl_demo(args) -> bool:
    try:
        from tools import sitl
    except ImportError:
        return True
    return sitl.demo(args.out / "paper_case2_sitl")


if __name__ == "__main__":
    sys.exit(main())
