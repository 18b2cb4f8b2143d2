"""Generate the Imazu encounter suite (config/scenarios/encounters/) at model-ship scale.

    python -m tools.make_imazu [--out config/scenarios/encounters]

Imazu (1987) set 22 encounters of an own ship with one to three target ships. The target
courses used here are those of Sawada et al. (2021, J. Mar. Sci. Technol.) as implemented in
the TUD_RL Imazu environment (see the README in the output folder). Every ship passes the
meeting point M at the same time T (the straight-line CPA of every pair is 0 there); own
ship heads north. Two variants per case:

- ``imazu_NN_traffic.toml``: the targets hold course and speed (``controlled = false``).
- ``imazu_NN_all.toml``: every ship runs the companion, its target on its own straight route
  ``past_m`` beyond M.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

DISC_RADIUS_M = 3.5
HULL_RADIUS_M = 2.0
OWN_SPEED_MPS = 0.4          # the companion's cruise speed
TARGET_SPEED_MPS = 0.3
OVERTAKEN_SPEED_MPS = 0.15   # the slow target of the overtaking cases
T_MEET_S = 80.0              # every ship reaches M at this time on its straight line
PAST_M = 10.0                # the least distance of a controlled ship's target beyond M
DURATION_S = 420.0
OUT_DIR = Path("config/scenarios/encounters")

# Target-ship courses (deg, clockwise from north; own ship steers 000). The first target of the
# overtaking cases (3, 7, 15, 17, 20, 22) is the slow one being overtaken.
IMAZU_COURSES_DEG: dict[int, tuple[float, ...]] = {
    1: (180,), 2: (270,), 3: (0,), 4: (45,),
    5: (180, 270), 6: (350, 315), 7: (0, 315), 8: (180, 270),
    9: (330, 270), 10: (270, 15), 11: (90, 330), 12: (315, 350),
    13: (180, 10, 45), 14: (350, 315, 270), 15: (0, 315, 270), 16: (45, 90, 270),
    17: (0, 10, 315), 18: (225, 345, 330), 19: (15, 345, 225), 20: (0, 345, 270),
    21: (345, 15, 270), 22: (0, 315, 270),
}
OVERTAKING_CASES = frozenset({3, 7, 15, 17, 20, 22})


@dataclass(frozen=True, slots=True)
class Ship:
    """One ship of an encounter: straight course through M at T (local NED, m, deg, m/s)."""

    name: str
    course_deg: float
    speed_mps: float

    def unit(self) -> tuple[float, float]:
        c = math.radians(self.course_deg)
        return math.cos(c), math.sin(c)

    def start_m(self, meet_m: tuple[float, float], t_s: float) -> tuple[float, float]:
        u = self.unit()
        return meet_m[0] - u[0] * self.speed_mps * t_s, meet_m[1] - u[1] * self.speed_mps * t_s

    def target_m(self, meet_m: tuple[float, float], t_s: float, past_m: float) -> tuple[float, float]:
        u = self.unit()
        d = max(self.speed_mps * t_s, past_m)
        return meet_m[0] + u[0] * d, meet_m[1] + u[1] * d


def _fmt(x: float) -> str:
    return f"{x:.2f}"


def vessel_toml(*, name: str, position_m: Sequence[float], heading_deg: float, speed_mps: float,
                controlled: bool, target_m: Sequence[float] | None = None, cruise_speed_mps: float | None = None,
                disc_radius_m: float = DISC_RADIUS_M, hull_radius_m: float = HULL_RADIUS_M) -> str:
    """One ``[[vessel]]`` table of the scenario schema (companion/scenario.py)."""
    lines = ["[[vessel]]", f'name = "{name}"']
    if not controlled:
        lines.append("controlled = false")
    lines += [f"position_m = [{_fmt(position_m[0])}, {_fmt(position_m[1])}]",
              f"heading_deg = {heading_deg % 360.0:.1f}", f"speed_mps = {speed_mps:.3f}"]
    if controlled:
        lines.append(f"target_m = [{_fmt(target_m[0])}, {_fmt(target_m[1])}]")
        if cruise_speed_mps is not None:
            lines.append(f"cruise_speed_mps = {cruise_speed_mps:.3f}")
    lines += [f"disc_radius_m = {disc_radius_m}", f"hull_radius_m = {hull_radius_m}"]
    return "\n".join(lines) + "\n"


def scenario_toml(*, name: str, duration_s: float, description: str, vessels: Sequence[str]) -> str:
    """A whole scenario file from its ``[[vessel]]`` tables."""
    head = f"# {description}\n# Generated; do not edit by hand.\n"
    head += f'name = "{name}"\nduration_s = {duration_s:.1f}\ndescription = "{description}"\n'
    return head + "".join("\n" + v for v in vessels)


def imazu_ships(case: int) -> list[Ship]:
    """Own ship (first) and the targets of one Imazu case."""
    ships = [Ship("own", 0.0, OWN_SPEED_MPS)]
    for i, course in enumerate(IMAZU_COURSES_DEG[case]):
        slow = case in OVERTAKING_CASES and i == 0
        ships.append(Ship(f"ts{i + 1}", float(course), OVERTAKEN_SPEED_MPS if slow else TARGET_SPEED_MPS))
    return ships


def meet_time_s(case: int, *, past_m: float = PAST_M) -> float:
    """T_MEET_S, or the next multiple of 10 s that keeps the starts and targets apart
    (targets on close courses, e.g. case 18's 345 and 330, start too close at 80 s)."""
    t = T_MEET_S
    while True:
        try:
            check_case(case, t_meet_s=t, past_m=past_m)
            return t
        except ValueError:
            if t > 3 * T_MEET_S:
                raise
            t += 10.0


def imazu_toml(case: int, variant: str, *, meet_m: tuple[float, float] = (0.0, 0.0),
               t_meet_s: float | None = None, past_m: float = PAST_M) -> str:
    """The scenario text of one case; variant "traffic" (targets hold on) or "all" (all controlled)."""
    if variant not in ("traffic", "all"):
        raise ValueError(f"variant must be 'traffic' or 'all', got {variant!r}")
    if t_meet_s is None:
        t_meet_s = meet_time_s(case, past_m=past_m)
    ships = imazu_ships(case)
    tables = []
    for k, s in enumerate(ships):
        controlled = k == 0 or variant == "all"
        tables.append(vessel_toml(
            name=s.name, position_m=s.start_m(meet_m, t_meet_s), heading_deg=s.course_deg, speed_mps=s.speed_mps,
            controlled=controlled, target_m=s.target_m(meet_m, t_meet_s, past_m) if controlled else None,
            cruise_speed_mps=s.speed_mps if controlled and k > 0 else None))
    courses = ", ".join(f"{c:03.0f}" for c in IMAZU_COURSES_DEG[case])
    who = "targets hold course and speed" if variant == "traffic" else "every ship runs the companion"
    desc = (f"Imazu case {case} ({len(ships) - 1} target(s), courses {courses}), all at M = "
            f"[{meet_m[0]:.0f}, {meet_m[1]:.0f}] at {t_meet_s:.0f} s; {who}.")
    return scenario_toml(name=f"imazu-{case:02d}-{variant}", duration_s=DURATION_S, description=desc, vessels=tables)


def check_case(case: int, *, t_meet_s: float = T_MEET_S, past_m: float = PAST_M) -> None:
    """Raise if two starts overlap (disc sum + 1 m) or two controlled targets lie within disc sum + 2 m."""
    ships = imazu_ships(case)
    starts = [s.start_m((0.0, 0.0), t_meet_s) for s in ships]
    targets = [s.target_m((0.0, 0.0), t_meet_s, past_m) for s in ships]
    for i in range(len(ships)):
        for j in range(i + 1, len(ships)):
            if math.dist(starts[i], starts[j]) < 2 * DISC_RADIUS_M + 1.0:
                raise ValueError(f"case {case}: {ships[i].name} and {ships[j].name} start too close")
            if math.dist(targets[i], targets[j]) < 2 * DISC_RADIUS_M + 2.0:
                raise ValueError(f"case {case}: targets of {ships[i].name} and {ships[j].name} too close")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.make_imazu", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT_DIR)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for case in IMAZU_COURSES_DEG:
        for variant in ("traffic", "all"):
            (args.out / f"imazu_{case:02d}_{variant}.toml").write_text(imazu_toml(case, variant))
    print(f"wrote {2 * len(IMAZU_COURSES_DEG)} scenarios to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
