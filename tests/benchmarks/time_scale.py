"""PS's time scale, split in two: when a run's first goal comes, and how fast it goes after it.

The paper's On-line PS totals 2930 at 5000 steps, about 15 goals a run.  A run whose first goal
comes at step ``t`` needs about ``14 / (5000 - t)`` goals a step after it to get there.  This
measures both halves over the rooms of a family (``room_family.py``'s ``rooms/*.toml``), with
the experiment's loop and seeds (``--method``, default On-line PS; ``--runs`` x ``--steps``):

* the first goal: its step in each run (``room_family.first_goal_tick``: to within the curve's
  interval), the share of runs with one by steps 1000, 2500 and 5000;
* the rate after it: each run's goals after its first, per 1000 steps, from the first whole
  1000-step block after the first goal to the end of the run (``--steps``; its first 5000
  steps give the rate the paper's figure needs), against the rate the paper's 15 goals in
  5000 steps would need from that run's first goal on;
* what each half would give at 5000 steps: every run at the top quarter's rate from its own
  first goal, and every run's first goal moved to step 500 or 1000 with its own rate after
  it (projections from the measured rates, not runs); then a line a room.

Nothing is tuned here; the figures are predictions of today's defaults.  From the root:

    .venv/bin/python tests/benchmarks/time_scale.py --rooms docs/results/room_family_b1_g150/rooms
    .venv/bin/python tests/benchmarks/time_scale.py --rooms docs/results/room_family/rooms \
        --set actions.backward_speed=2 --set reward.goal_light_max=100   # section 12's
    .venv/bin/python tests/benchmarks/time_scale.py --rooms docs/results/room_family_b1_g150/rooms \
        --method random
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
from _machine import cpu_model
from room_family import first_goal_tick

from khepera_rt import experiment as ex
from khepera_rt.config import Config, with_overrides

PAPER_GOALS_AT_5000 = 15  # 2930 at 5000 steps, with a penalty or two a goal's 200 each
HORIZON = 5000


def rate_after(r: Any, first: int, end: int) -> float | None:
    """Goals a 1000 steps after the first goal: from the first whole 1000-step block after it
    to ``end`` (at most the run's length); None if no whole block fits."""
    at = {a["step"]: a["goals"] for a in r.at}
    start = math.ceil(first / 1000) * 1000
    end = min(end, r.steps)
    if start >= end or start not in at or end not in at:
        return None
    return 1000.0 * (at[end] - at[start]) / (end - start)


def needed_rate(first: int) -> float | None:
    """Goals a 1000 steps after a first goal at ``first`` that reach the paper's 15 by 5000."""
    if first >= HORIZON:
        return None
    return 1000.0 * (PAPER_GOALS_AT_5000 - 1) / (HORIZON - first)


def room_rows(
    path: Path, method: str, runs: int, steps: int, sets: dict[str, Any]
) -> list[dict[str, Any]]:
    cfg = with_overrides(Config(), sets | {"sim.arena": str(path)}, "time_scale")
    spec = ex.ExperimentSpec(methods=(method,), runs=runs, steps=steps, seed=0, config=cfg)
    results = ex.run_all(ex.make_specs(spec), 0, progress=False, engine="batched")
    rows = []
    for r in results:
        first = first_goal_tick(r)
        goals_at_5000 = next(a["goals"] for a in r.at if a["step"] == HORIZON)
        rows.append(
            {
                "room": path.stem,
                "first": first,
                "goals": r.goals,
                "goals_at_5000": goals_at_5000,
                "rate_to_5000": None if first is None else rate_after(r, first, HORIZON),
                "rate_to_end": None if first is None else rate_after(r, first, steps),
                "needed": None if first is None else needed_rate(first),
            }
        )
    return rows


def quartiles(xs: list[float]) -> str:
    if not xs:
        return "-"
    q = np.percentile(xs, [25, 50, 75])
    return f"{q[1]:.2f} [{q[0]:.2f}, {q[2]:.2f}]"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rooms", type=Path, required=True, help="a folder of arena TOML files")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--method", default="profit_sharing", choices=ex.METHODS)
    args = parser.parse_args()
    if args.steps < HORIZON or args.steps % 1000:
        raise SystemExit(f"--steps must be a multiple of 1000 and at least {HORIZON}")
    t0 = time.perf_counter()
    rooms = sorted(args.rooms.glob("*.toml"))
    if not rooms:
        raise SystemExit(f"no *.toml in {args.rooms}")
    sets = dict(ex.parse_override(x) for x in args.set)
    rows = [
        row for path in rooms for row in room_rows(path, args.method, args.runs, args.steps, sets)
    ]
    n = len(rows)
    firsts = [r["first"] for r in rows]
    print(
        f"# {args.method}, {len(rooms)} rooms of {args.rooms} x {args.runs} runs x {args.steps} "
        f"steps, sets {args.set or 'none'} ({n} runs; {time.perf_counter() - t0:.0f} s on "
        f"{cpu_model()})"
    )
    print("\n## The first goal")
    got = [f for f in firsts if f is not None]
    med = statistics.median([f if f is not None else args.steps + 1 for f in firsts])
    print(f"median step {med:g} (a run without one counts as {args.steps + 1})")
    for by in (1000, 2500, HORIZON, args.steps):
        k = sum(1 for f in got if f <= by)
        print(f"runs with a first goal by step {by}: {k} of {n} ({100 * k / n:.0f} %)")
    print("\n## The rate after it, goals a 1000 steps (median [quartiles] over the runs)")
    early = [r for r in rows if r["first"] is not None and r["rate_to_5000"] is not None]
    print(
        f"runs with a first goal by step 4000: {len(early)}; their rate to step 5000 "
        f"{quartiles([r['rate_to_5000'] for r in early])}, the rate the paper's 15 goals by "
        f"5000 would need from their first goal {quartiles([r['needed'] for r in early])}"
    )
    reach = sum(1 for r in early if r["rate_to_5000"] >= r["needed"])
    print(f"runs at or above the rate they need, to step 5000: {reach} of {len(early)}")
    late = [r for r in rows if r["first"] is not None and r["rate_to_end"] is not None]
    print(
        f"runs with a first goal by step {args.steps - 1000}: {len(late)}; their rate to "
        f"step {args.steps} {quartiles([r['rate_to_end'] for r in late])}"
    )
    for level in (2.0, 3.5, 6.0):
        k = sum(1 for r in late if r["rate_to_end"] >= level)
        print(f"  at {level:g} or more a 1000 steps: {k} of {len(late)}")
    print("\n## What each half would give at 5000 steps (goals a run, mean over all runs)")
    actual = statistics.mean(r["goals_at_5000"] for r in rows)
    print(f"measured: {actual:.2f} (the paper: about {PAPER_GOALS_AT_5000})")
    best = float(np.percentile([r["rate_to_end"] for r in late], 75)) if late else 0.0
    at_best = [
        1 + best * (HORIZON - f) / 1000 if f is not None and f <= HORIZON else 0 for f in firsts
    ]
    print(
        f"every run at the top quarter's rate to step {args.steps} ({best:.2f} a 1000 "
        f"steps) from its own first goal: {statistics.mean(at_best):.2f}"
    )
    for first in (500, 1000):
        print(
            f"every run's first goal at step {first}, then its own rate to step {args.steps}: "
            f"{statistics.mean(1 + r['rate_to_end'] * (HORIZON - first) / 1000 for r in late):.2f}"
            f" (the {len(late)} runs that have a rate)"
        )
    print("\n## By room: runs, first goal median, goals at 5000 (mean), rate to the end (median)")
    for path in rooms:
        rs = [r for r in rows if r["room"] == path.stem]
        fm = statistics.median([r["first"] or args.steps + 1 for r in rs])
        rates = [r["rate_to_end"] for r in rs if r["rate_to_end"] is not None]
        at_5000 = statistics.mean(r["goals_at_5000"] for r in rs)
        rate = statistics.median(rates) if rates else float("nan")
        print(f"{path.stem}: {len(rs)}, {fm:g}, {at_5000:.2f}, {rate:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
