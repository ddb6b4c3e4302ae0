"""A family of Fig. 3-like rooms, calibrated on the paper's facts alone, and what PS does in them.

The default room is one hand-drawn reading of Fig. 3.  Section 11.4 of docs/results/README.md
suggested that the layout decides whether On-line PS learns (the same block moved 80 mm across
the start-lamp line: 0.95 goals a run against 8.30), and the paper tells nothing of its layout
beyond "obstacles in the way" and facts (a) and (b).  So one room answers little.  This script
draws many rooms from one PS-blind description of Fig. 3's character, calibrates each on the
paper's facts about the environment exactly as ``calibrate_room.py`` does, and only then runs
the learners in the rooms that meet the facts.  Their figures are measurements of the family,
never a selection criterion.

The family (every number here was fixed before any PS run in it, and nothing is tuned on the
outcome):

* a rectangular box, width U[420, 560] mm, height U[0.65, 0.85] x width;
* the start box [48, 96] x [48, 96] mm in the bottom-left corner, headings 0-90 degrees (into
  the room), as in every shipped arena;
* the lamp (intensity 1, 100 mm up, on a 30 mm stand that casts no shadow) U[60, 110] mm from
  the right wall and U[60, 100] mm from the top wall; the goal circle (plots only) r = 110
  before the scaling;
* "obstacles in the way": the first obstacle's centre lies on the start-lamp line at a
  fraction U[0.35, 0.65] of the way, moved across the line by an offset drawn uniformly from
  every offset at which the obstacle still meets the corridor the robot's body sweeps along
  that line (its half-extent across the line plus the robot's 28 mm radius);
* one or two more obstacles anywhere in the box;
* each obstacle a block (sides U[40, 110] mm) or a bar (U[50, 120] x 18 mm, lying or
  standing), 50 mm tall, white; every obstacle at least 66 mm (the 56 mm robot plus 10) from
  the walls, from every other obstacle and from the lamp's stand, and at least 60 mm from the
  start box;
* then the whole room is scaled (calibrate_room.scaled) until the median shortest route
  (khepera_rt.sim.route) is in 50-70 actions: fact (a).  Fact (b) is Random Search's mean
  total in [0, 350] with at most 2 goals a run (20 runs x 5000 steps), as calibrate_room.py
  marks it.

Rooms meeting (a) and (b) get On-line PS and the partition method, 20 runs x 5000 steps, the
experiment's seeds and Table 2's parameters (``khepera-rt experiment``'s batched engine, the
same results as ``khepera-rt experiment --arena ROOM.toml``).  Each room's TOML is written to
``OUT/rooms/`` so any row can be rerun that way.

    .venv/bin/python tests/benchmarks/room_family.py --out docs/results/room_family
    .venv/bin/python tests/benchmarks/room_family.py --from docs/results/room_family \
        --steps 20000 --runs 10 --out docs/results/room_family/steps_20000

The second reruns the first's rooms (no drawing, no calibration) with all three methods at
another length.  ``--random-only`` is the calibration alone (Random Search, PS never run), and
``--set FIELD=VALUE`` changes the config of the routes and the runs, e.g. the goal area:

    .venv/bin/python tests/benchmarks/room_family.py --random-only \
        --set reward.goal_light_max=150 --out docs/results/room_family/calibration_goal_light/g150
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np
from _machine import cpu_model
from calibrate_room import scaled, to_toml

from khepera_rt import experiment as ex
from khepera_rt.config import Config, with_overrides
from khepera_rt.sim.arena import load_arena
from khepera_rt.sim.route import shortest_route, start_poses

ROBOT_RADIUS_MM = 28.0
CLEARANCE_MM = 66.0
START_BOX = ((48.0, 96.0), (48.0, 96.0))
STAND_HALF_MM = 15.0
ROUTE_OK = (50, 70)
ROUTE_TARGET = 60.0
CONFIG = Config()
"""The config of every route and run: the defaults plus ``--set`` (set in main, before the
worker processes fork)."""


def _gap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """Euclidean gap between two axis-aligned rectangles (x0, y0, x1, y1); 0 if they overlap."""
    dx = max(0.0, max(a[0], b[0]) - min(a[2], b[2]))
    dy = max(0.0, max(a[1], b[1]) - min(a[3], b[3]))
    return math.hypot(dx, dy)


def _shape(rng: np.random.Generator) -> tuple[float, float, str]:
    """Half-extents (hx, hy) of a block or a bar, and its kind."""
    if rng.random() < 0.5:
        return float(rng.uniform(20, 55)), float(rng.uniform(20, 55)), "block"
    long_half, short_half = float(rng.uniform(25, 60)), 9.0
    if rng.random() < 0.5:
        return long_half, short_half, "bar"
    return short_half, long_half, "bar"


def draw_room(seed: int, tries: int = 500) -> dict[str, Any] | None:
    """One room of the family as an arena mapping (unscaled), or None if no draw fits."""
    rng = np.random.default_rng([7, seed])
    width = float(rng.uniform(420, 560))
    height = width * float(rng.uniform(0.65, 0.85))
    lamp = (width - float(rng.uniform(60, 110)), height - float(rng.uniform(60, 100)))
    stand = (
        lamp[0] - STAND_HALF_MM,
        lamp[1] - STAND_HALF_MM,
        lamp[0] + STAND_HALF_MM,
        lamp[1] + STAND_HALF_MM,
    )
    start = (START_BOX[0][0], START_BOX[1][0], START_BOX[0][1], START_BOX[1][1])
    sx, sy = (start[0] + start[2]) / 2, (start[1] + start[3]) / 2
    length = math.hypot(lamp[0] - sx, lamp[1] - sy)
    ux, uy = (lamp[0] - sx) / length, (lamp[1] - sy) / length
    nx, ny = -uy, ux
    n_more = int(rng.integers(1, 3))
    for _ in range(tries):
        rects: list[tuple[float, float, float, float]] = []
        kinds: list[str] = []
        hx, hy, kind = _shape(rng)
        t = float(rng.uniform(0.35, 0.65))
        across = hx * abs(nx) + hy * abs(ny) + ROBOT_RADIUS_MM
        off = float(rng.uniform(-across, across))
        cx, cy = sx + t * length * ux + off * nx, sy + t * length * uy + off * ny
        rects.append((cx - hx, cy - hy, cx + hx, cy + hy))
        kinds.append(kind)
        for _ in range(n_more):
            hx, hy, kind = _shape(rng)
            cx, cy = float(rng.uniform(hx, width - hx)), float(rng.uniform(hy, height - hy))
            rects.append((cx - hx, cy - hy, cx + hx, cy + hy))
            kinds.append(kind)
        if all(_fits(r, i, rects, width, height, stand, start) for i, r in enumerate(rects)):
            break
    else:
        return None
    names = {"block": 0, "bar": 0}
    obstacles = []
    for r, kind in zip(rects, kinds, strict=True):
        names[kind] += 1
        x0, y0, x1, y1 = (round(v, 1) for v in r)
        obstacles.append(
            {
                "name": f"{kind} {names[kind]}",
                "height": 50,
                "points": [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]],
            }
        )
    x0, y0, x1, y1 = (round(v, 1) for v in stand)
    obstacles.append(
        {"name": "lamp stand", "points": [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]}
    )
    w, h = round(width, 1), round(height, 1)
    return {
        "name": f"family-{seed:03d}",
        "description": "room_family.py: a Fig. 3-like room drawn PS-blind (see its docstring)",
        "boundary": {"points": [[0, 0], [w, 0], [w, h], [0, h], [0, 0]]},
        "obstacle": obstacles,
        "lamp": {
            "position": [round(lamp[0], 1), round(lamp[1], 1)],
            "intensity": 1.0,
            "height": 100,
        },
        "start": {
            "region": {"x": list(START_BOX[0]), "y": list(START_BOX[1]), "heading_deg": [0, 90]}
        },
        "goal": {"center": [round(lamp[0], 1), round(lamp[1], 1)], "radius": 110},
    }


def _fits(
    r: tuple[float, float, float, float],
    i: int,
    rects: list[tuple[float, float, float, float]],
    width: float,
    height: float,
    stand: tuple[float, float, float, float],
    start: tuple[float, float, float, float],
) -> bool:
    walls = min(r[0], r[1], width - r[2], height - r[3])
    return (
        walls >= CLEARANCE_MM
        and _gap(r, stand) >= CLEARANCE_MM
        and _gap(r, start) >= 60.0
        and all(_gap(r, o) >= CLEARANCE_MM for j, o in enumerate(rects) if j != i)
    )


def _route(job: tuple[str, tuple[float, float, float]]) -> int:
    path, pose = job
    cfg = CONFIG
    return shortest_route(load_arena(path), pose, cfg.actions, cfg.reward).actions


def routes(pool: Any, path: str, quick: bool) -> list[int]:
    poses = start_poses(load_arena(path))
    if quick:  # the start box's centre at its three headings
        poses = poses[12:15]
    return list(pool.map(_route, [(path, p) for p in poses]))


def calibrate_scale(pool: Any, room: dict[str, Any], folder: Path) -> tuple[float, list[int]]:
    """Scale the room until its median route is in ROUTE_OK (fact a); at most four rounds."""
    s = 1.0
    for _ in range(4):
        path = folder / f"{room['name']}.toml"
        path.write_text(to_toml(scaled(room, s) | {"name": room["name"]}))
        quick = routes(pool, str(path), quick=True)
        if min(quick) < 0:
            return s, quick
        med = statistics.median(quick)
        if ROUTE_OK[0] + 3 <= med <= ROUTE_OK[1] - 3:
            break
        s *= ROUTE_TARGET / med
    route = routes(pool, str(path), quick=False)
    return s, route


def run_methods(path: str, methods: tuple[str, ...], runs: int, steps: int) -> list[Any]:
    cfg = with_overrides(CONFIG, {"sim.arena": path}, "room_family")
    spec = ex.ExperimentSpec(methods=methods, runs=runs, steps=steps, seed=0, config=cfg)
    return ex.run_all(ex.make_specs(spec), 0, progress=False, engine="batched")


def summarise(results: list[Any]) -> dict[str, Any]:
    by = ex.by_method(results)
    out: dict[str, Any] = {}
    for m, rs in by.items():
        tot = [r.total_reward for r in rs]
        s = ex.Summary.of(tot)
        out[m] = {
            "total": s.mean,
            "ci": [s.ci_low, s.ci_high],
            "goals": float(np.mean([r.goals for r in rs])),
            "obstacle_penalties": float(np.mean([r.obstacle_penalties for r in rs])),
            "turn_penalties": float(np.mean([r.turn_penalties for r in rs])),
            "runs_ge_1500": int(sum(t >= 1500 for t in tot)),
            "goals_first_last_1000": _block_goals(rs),
            "parted_end": float(np.mean([r.parted_states for r in rs])),
            "parted_at": {
                str(a["step"]): float(np.mean([x.at[i]["parted_states"] for x in rs]))
                for i, a in enumerate(rs[0].at)
                if a["step"] % 5000 == 0
            },
        }
        firsts = [first_goal_tick(r) for r in rs]
        out[m]["first_goal_tick_median"] = float(
            np.median(
                [t if t is not None else r.steps + 1 for t, r in zip(firsts, rs, strict=True)]
            )
        )
        out[m]["goals_in_block_after_first_goal"] = _after_first_goal(rs, firsts)
    if "profit_sharing" in by and "partition" in by:
        d = ex.paired_difference(by["profit_sharing"], by["partition"])
        out["partition_minus_ps"] = {"mean": d.mean, "ci": [d.ci_low, d.ci_high]}
    return out


def first_goal_tick(r: Any) -> int | None:
    """The step of a run's first goal, to within ``curve_every`` steps: the end of the first
    curve interval, inside the first 1000-step block with a goal, whose total rose by 100 or
    more (a goal is +200; the penalties of one interval are far less, bar a turning trap, in
    which case the block's first step is taken).  None: no goal."""
    every = r.steps // len(r.curve)
    prev_step, prev_goals = 0, 0
    for a in r.at:
        if a["goals"] > prev_goals:
            curve = [0.0, *r.curve]
            for i in range(prev_step // every, a["step"] // every):
                if curve[i + 1] - curve[i] >= 100:
                    return (i + 1) * every
            return prev_step + 1
        prev_step, prev_goals = a["step"], a["goals"]
    return None


def _after_first_goal(rs: list[Any], firsts: list[int | None]) -> list[float]:
    """Mean goals in the k-th whole 1000-step block after each run's first goal (k = 1, 2, ...),
    over the runs that had a first goal and reach that block."""
    out = []
    for k in range(1, 100):
        g = []
        for r, t in zip(rs, firsts, strict=True):
            if t is None:
                continue
            at = {a["step"]: a["goals"] for a in r.at}
            s0 = math.ceil(t / 1000) * 1000 + (k - 1) * 1000
            if s0 in at and s0 + 1000 in at:
                g.append(at[s0 + 1000] - at[s0])
        if not g:
            break
        out.append(float(np.mean(g)))
    return out


def _block_goals(rs: list[Any]) -> list[float]:
    """Mean goals in the first and in the last 1000 steps."""
    first = [r.at[0]["goals"] for r in rs]
    last = [r.at[-1]["goals"] - r.at[-2]["goals"] for r in rs]
    return [float(np.mean(first)), float(np.mean(last))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rooms", type=int, default=16, help="rooms meeting (a) and (b)")
    parser.add_argument("--max-draws", type=int, default=40)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument(
        "--from",
        dest="source",
        type=Path,
        default=None,
        help="a family's folder: rerun its rooms meeting (a) and (b) at --runs x --steps "
        "(no drawing, no calibration)",
    )
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument(
        "--random-only",
        action="store_true",
        help="a calibration: Random Search only, PS and partition not run",
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    global CONFIG
    CONFIG = with_overrides(Config(), dict(ex.parse_override(x) for x in args.set), "--set")
    t0 = time.perf_counter()
    rows = rerun(args) if args.source else draw_and_calibrate(args)
    seconds = time.perf_counter() - t0
    text = report(rows, args, seconds)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "family.md").write_text(text)
    if not args.random_only:
        plot_rooms(rows, args)
    (args.out / "family.json").write_text(
        json.dumps(
            {"argv": sys.argv, "seconds": seconds, "cpu": cpu_model(), "rows": rows}, indent=1
        )
    )
    return 0


def draw_and_calibrate(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Draw rooms by seed, calibrate each on (a) and (b), run PS and partition in those that
    meet both, until ``args.rooms`` do or ``args.max_draws`` seeds are spent."""
    folder = args.out / "rooms"
    folder.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    with Pool() as pool:  # the route searches, one start pose a process
        for seed in range(args.max_draws):
            if sum(r.get("meets_a", False) and r["meets_b"] for r in rows) >= args.rooms:
                break
            room = draw_room(seed)
            if room is None:
                rows.append({"seed": seed, "drawn": False})
                continue
            scale, route = calibrate_scale(pool, room, folder)
            path = folder / f"{room['name']}.toml"
            med = statistics.median(route)
            row: dict[str, Any] = {
                "seed": seed,
                "drawn": True,
                "room": str(path.relative_to(args.out)),
                "scale": round(scale, 3),
                "obstacles": len(room["obstacle"]) - 1,
                "route_actions": route,
                "route_median": med,
                "meets_a": min(route) >= 0 and ROUTE_OK[0] <= med <= ROUTE_OK[1],
                "meets_b": False,
            }
            if row["meets_a"]:
                rnd = summarise(run_methods(str(path), ("random",), args.runs, args.steps))
                row["random"] = rnd["random"]
                row["meets_b"] = 0 <= rnd["random"]["total"] <= 350 and (
                    rnd["random"]["goals"] <= 2
                )
            if row["meets_a"] and row["meets_b"] and not args.random_only:
                row.update(
                    summarise(
                        run_methods(
                            str(path), ("profit_sharing", "partition"), args.runs, args.steps
                        )
                    )
                )
            elif not (row["meets_a"] and row["meets_b"]):
                path.unlink(missing_ok=True)
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def rerun(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The rooms of an earlier family that met (a) and (b), all three methods again (at 5000
    steps, (b) judged again on this run's Random)."""
    source = json.loads((args.source / "family.json").read_text())["rows"]
    rows = []
    for old in source:
        if not (old.get("meets_a") and old.get("meets_b")):
            continue
        path = args.source / old["room"]
        keep = ("seed", "drawn", "scale", "obstacles", "route_actions", "route_median")
        row = {k: old[k] for k in keep} | {"room": str(path), "meets_a": True, "meets_b": True}
        methods = ("random",) if args.random_only else ("random", "profit_sharing", "partition")
        row.update(summarise(run_methods(str(path), methods, args.runs, args.steps)))
        if args.steps == 5000:
            # fact (b) is Random's at 5000 steps: judge it again under this run's --set (at
            # another length the room keeps its source's mark)
            rnd = row["random"]
            row["meets_b"] = 0 <= rnd["total"] <= 350 and rnd["goals"] <= 2
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def plot_rooms(rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    """rooms.png: the floor plan of every room meeting (a) and (b), PS's mean total above it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from khepera_rt.sim.plot import draw_arena

    ok = [r for r in rows if r.get("meets_a") and r.get("meets_b")]
    if not ok:
        return
    cols = 4
    fig, axes = plt.subplots(
        math.ceil(len(ok) / cols), cols, figsize=(12, 2.6 * math.ceil(len(ok) / cols))
    )
    for ax, r in zip(np.ravel(axes), ok, strict=False):
        path = Path(r["room"]) if args.source else args.out / r["room"]
        draw_arena(ax, load_arena(path))
        ax.set_title(
            f"{Path(r['room']).stem}: PS {r['profit_sharing']['total']:.0f}, "
            f"Random {r['random']['total']:.0f}",
            fontsize=8,
        )
        ax.set_xlabel("")
        ax.set_ylabel("")
        ax.tick_params(labelsize=6)
    for ax in np.ravel(axes)[len(ok) :]:
        ax.set_axis_off()
    fig.suptitle(f"Rooms meeting (a) and (b); mean totals, {args.runs} runs x {args.steps} steps")
    fig.tight_layout()
    fig.savefig(args.out / "rooms.png", dpi=80)
    plt.close(fig)


def _mean_over_rooms(rows: list[dict[str, Any]], method: str) -> list[float]:
    series = [r[method]["goals_in_block_after_first_goal"] for r in rows]
    n = min(len(x) for x in series)
    return [float(np.mean([x[k] for x in series])) for k in range(n)]


def calibration_report(rows: list[dict[str, Any]], args: argparse.Namespace, seconds: float) -> str:
    """--random-only: Random Search in every drawn room meeting (a); PS never run."""
    measured = [r for r in rows if r.get("meets_a") and "random" in r]
    md = [
        f"# Calibration on the room family: Random Search only, {args.runs} runs x "
        f"{args.steps} steps",
        "",
        f"`{' '.join(sys.argv)}` ({seconds:.0f} s on {cpu_model()}). PS and partition are not run.",
        "",
        "| room | scale | route median | Random total [95 % CI] | goals | obstacle penalties "
        "| turning penalties | (b) |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in measured:
        rnd = r["random"]
        md.append(
            f"| {Path(r['room']).stem} | {r['scale']:g} | {r['route_median']:g} "
            f"| {rnd['total']:.1f} [{rnd['ci'][0]:.0f}, {rnd['ci'][1]:.0f}] | {rnd['goals']:.2f} "
            f"| {rnd['obstacle_penalties']:.1f} | {rnd['turn_penalties']:.1f} "
            f"| {'yes' if r['meets_b'] else 'no'} |"
        )
    if measured:
        tot = [r["random"]["total"] for r in measured]
        md += [
            "",
            f"Over the {len(measured)} rooms meeting (a): Random's mean total, median "
            f"{statistics.median(tot):.1f} (range {min(tot):.1f} to {max(tot):.1f}); goals a "
            f"run, median {statistics.median(r['random']['goals'] for r in measured):.2f}; "
            f"(b) met in {sum(r['meets_b'] for r in measured)}.",
        ]
    return "\n".join(md) + "\n"


def report(rows: list[dict[str, Any]], args: argparse.Namespace, seconds: float) -> str:
    if args.random_only:
        return calibration_report(rows, args, seconds)
    ok = [r for r in rows if r.get("meets_a") and r.get("meets_b")]
    md = [
        f"# A family of Fig. 3-like rooms: {len(ok)} meeting facts (a) and (b), "
        f"{args.runs} runs x {args.steps} steps",
        "",
        f"`{' '.join(sys.argv)}` ({seconds:.0f} s on {cpu_model()}). The family and the "
        "calibration are described in the script's docstring; PS and partition are run only "
        "in rooms that meet (a) and (b), and their figures select nothing.",
        "",
        "| room | scale | obstacles | route median | Random total (goals) | PS total [95 % CI] "
        "| PS goals | PS goals, first / last 1000 | PS runs >= 1500 | partition total "
        "| partition - PS [95 % CI] | parted states, every 5000 steps |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in ok:
        ps, pa, d = r["profit_sharing"], r["partition"], r["partition_minus_ps"]
        md.append(
            f"| {Path(r['room']).stem} | {r['scale']:g} | {r['obstacles']} "
            f"| {r['route_median']:g} | {r['random']['total']:.1f} ({r['random']['goals']:.2f}) "
            f"| {ps['total']:.1f} [{ps['ci'][0]:.0f}, {ps['ci'][1]:.0f}] | {ps['goals']:.2f} "
            f"| {ps['goals_first_last_1000'][0]:.2f} / {ps['goals_first_last_1000'][1]:.2f} "
            f"| {ps['runs_ge_1500']} of {args.runs} | {pa['total']:.1f} "
            f"| {d['mean']:.1f} [{d['ci'][0]:.0f}, {d['ci'][1]:.0f}] "
            f"| {' / '.join(f'{v:.1f}' for v in pa['parted_at'].values())} |"
        )
    rejected = [r for r in rows if not (r.get("meets_a") and r.get("meets_b"))]
    md += [
        "",
        f"Draws not meeting the facts ({len(rejected)}): "
        + (
            ", ".join(
                f"{r['seed']} ("
                + (
                    "no layout fits"
                    if not r["drawn"]
                    else f"route median {r['route_median']:g}"
                    if not r["meets_a"]
                    else f"Random {r['random']['total']:.0f}, {r['random']['goals']:.2f} goals"
                )
                + ")"
                for r in rejected
            )
            or "none"
        )
        + ".",
    ]
    if ok:
        ps_tot = [r["profit_sharing"]["total"] for r in ok]
        md += [
            "",
            "## Over the rooms meeting (a) and (b)",
            "",
            f"- PS's mean total: median {statistics.median(ps_tot):.1f}, range "
            f"{min(ps_tot):.1f} to {max(ps_tot):.1f}; rooms with PS >= 1500: "
            f"{sum(t >= 1500 for t in ps_tot)} of {len(ok)}.",
            f"- Rooms where PS's goals per 1000 steps rise from the first block to the last: "
            f"{sum(r['profit_sharing']['goals_first_last_1000'][1] > r['profit_sharing']['goals_first_last_1000'][0] for r in ok)}"  # noqa: E501
            f" of {len(ok)}.",
            f"- Rooms where partition - PS has its 95 % CI above 0: "
            f"{sum(r['partition_minus_ps']['ci'][0] > 0 for r in ok)}; below 0: "
            f"{sum(r['partition_minus_ps']['ci'][1] < 0 for r in ok)}; of {len(ok)}.",
            f"- Rooms where PS's mean total is above Random's: "
            f"{sum(r['profit_sharing']['total'] > r['random']['total'] for r in ok)} of {len(ok)}.",
            f"- The first goal, median step over a room's runs (a run without one counts as "
            f"steps + 1), median over the rooms: Random "
            f"{statistics.median(r['random']['first_goal_tick_median'] for r in ok):g}, PS "
            f"{statistics.median(r['profit_sharing']['first_goal_tick_median'] for r in ok):g}.",
            "- PS's goals in the k-th whole 1000-step block after its first goal, k = 1, 2, "
            "..., the mean over the rooms of each room's mean: "
            + ", ".join(f"{v:.2f}" for v in _mean_over_rooms(ok, "profit_sharing"))
            + "; Random's: "
            + ", ".join(f"{v:.2f}" for v in _mean_over_rooms(ok, "random"))
            + ".",
            f"- Random's mean total: median "
            f"{statistics.median(r['random']['total'] for r in ok):.1f}.",
        ]
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
