"""How much of the shortest route a Khepera takes with the lamp ahead, in Table 1's terms.

Section 16 of docs/results/README.md found that in the default room the learning shown to get
PS its goals is that of the lamp-ahead states (Table 1's light interval 0: the front light
pair's mean under 400), and left a hypothesis: the share of a route on which the lamp reads
ahead bounds what PS can learn in 5000 steps.  This script measures that share, on the shortest
route of :func:`khepera_rt.sim.route.shortest_route` (noise-free motion and readings), from
each start pose of each room:

* ``actions``: the route's length (fact (a)'s "about 60 steps");
* ``lamp ahead``: of which taken from a pose whose Table 1 state has the lamp ahead (light
  interval 0), and ``in state 0``: from state 0 itself (the lamp ahead, nothing near);
* ``last stretch``: the actions at the route's end taken with the lamp ahead without a break
  (what a learner that has only learned "go on towards the lamp" covers).

With ``--family DIR`` it also reads DIR/family.json (``room_family.py``'s output) and ranks the
rooms' median lamp-ahead share against PS's goals a run there, and against PS's minus
Random's (Spearman, with a two-sided permutation p).  That is a test of the hypothesis's
direction on the rooms measured, not a fit: nothing here changes a room or the learner.

    .venv/bin/python tests/benchmarks/route_light.py --arena default --arena aliased \\
        --family docs/results/room_family_b1_g150 > docs/results/route_light/route_light.txt
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Sequence
from multiprocessing import Pool
from pathlib import Path

import numpy as np
from _machine import cpu_model
from exit_81_table import permutation_p, spearman

from khepera_rt.config import Config
from khepera_rt.learn.encoding import TABLE1
from khepera_rt.sim.arena import load_arena
from khepera_rt.sim.robot import SimulatedKhepera
from khepera_rt.sim.route import shortest_route, start_poses

CONFIG = Config()
LIGHT_GROUP = next(i for i, g in enumerate(TABLE1.groups) if g.sensor == "light")
"""Table 1's light row (the front pair, light 2+3): interval 0 is the lamp ahead."""


def route_light(job: tuple[str, tuple[float, float, float]]) -> tuple[int, int, int, int]:
    """(actions, of which lamp ahead, of which in state 0, the lamp-ahead last stretch) of the
    shortest route from one start pose; (-1, 0, 0, 0) if there is none."""
    room, pose = job
    arena = load_arena(room)
    route = shortest_route(arena, pose, CONFIG.actions, CONFIG.reward)
    if route.actions < 0:
        return -1, 0, 0, 0
    robot = SimulatedKhepera(arena, noise=False)
    ahead: list[bool] = []
    zero = 0
    for x, y, th in route.poses:
        robot.place(x, y, th)
        # the readings the robot itself would send there (noise-free: rounded and clipped)
        state, intervals, _ = TABLE1.encode(*robot.read_sensors())
        ahead.append(intervals[LIGHT_GROUP] == 0)
        zero += state == 0
    stretch = 0
    for a in reversed(ahead):
        if not a:
            break
        stretch += 1
    return route.actions, sum(ahead), zero, stretch


def rooms_of(family: Path) -> dict[str, dict[str, object]]:
    """family.json's rows that met facts (a) and (b), by room file (absolute)."""
    data = json.loads((family / "family.json").read_text())
    return {
        str((family / r["room"]).resolve()): r
        for r in data["rows"]
        if r.get("meets_a") and r.get("meets_b") and "profit_sharing" in r
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--arena", action="append", default=[], help="a room (repeatable)")
    parser.add_argument(
        "--family", type=Path, help="a room_family.py output: its rooms, and its PS figures"
    )
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    family = rooms_of(args.family) if args.family else {}
    rooms = [*args.arena, *family]
    if not rooms:
        parser.error("give --arena or --family")
    started = time.perf_counter()
    jobs = [(room, pose) for room in rooms for pose in start_poses(load_arena(room))]
    with Pool(args.workers) as pool:
        results = pool.map(route_light, jobs)
    by_room: dict[str, list[tuple[int, int, int, int]]] = {r: [] for r in rooms}
    for (room, _), result in zip(jobs, results, strict=True):
        by_room[room].append(result)
    seconds = time.perf_counter() - started

    print(
        f"# shortest routes (noise-free), Table 1's light row {TABLE1.groups[LIGHT_GROUP].name}"
        f" < {TABLE1.groups[LIGHT_GROUP].edges[0]:.0f} = the lamp ahead; goal rule"
        f" {CONFIG.reward.goal_light_combine} <= {CONFIG.reward.goal_light_max:g}"
        f" ({cpu_model()}, {seconds:.0f} s)"
    )
    print("# medians over each room's start poses (15 unless it has a start pose)")
    print(
        "room | poses | actions | lamp ahead | share | in state 0 | last stretch"
        + (" | PS goals a run at 5000 | Random's" if family else "")
    )
    share_of: dict[str, float] = {}
    for room in rooms:
        rows = [r for r in by_room[room] if r[0] > 0]
        name = Path(room).stem if room in family else room
        if not rows:
            print(f"{name} | {len(by_room[room])} | no route")
            continue
        med = [statistics.median(r[i] for r in rows) for i in range(4)]
        share = statistics.median(r[1] / r[0] for r in rows)
        share_of[room] = share
        line = (
            f"{name} | {len(rows)} | {med[0]:g} | {med[1]:g} | {100 * share:.0f} % | {med[2]:g}"
            f" | {med[3]:g}"
        )
        if room in family:
            row = family[room]
            ps = row["profit_sharing"]["goals"]  # type: ignore[index]
            rnd = row["random"]["goals"]  # type: ignore[index]
            line += f" | {ps:.2f} | {rnd:.2f}"
        print(line)
    ranked = [r for r in family if r in share_of]
    if len(ranked) >= 4:
        rng = np.random.default_rng(0)
        share = [share_of[r] for r in ranked]
        ps = [float(family[r]["profit_sharing"]["goals"]) for r in ranked]  # type: ignore[index]
        gain = [
            p - float(family[r]["random"]["goals"])  # type: ignore[index]
            for p, r in zip(ps, ranked, strict=True)
        ]
        print()
        print(f"# across the {len(ranked)} family rooms (Spearman; permutation p, 20000 draws)")
        for label, goals in (("PS's goals", ps), ("PS's minus Random's goals", gain)):
            rho = spearman(share, goals)
            rho = 0.0 if math.isnan(rho) else rho
            print(
                f"lamp-ahead share against {label}: rho {rho:+.2f},"
                f" p {permutation_p(share, goals, rng):.3f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
