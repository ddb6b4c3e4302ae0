"""Calibrate a simulated room against the paper's facts about its environment, and only those.

The paper tells three things about its room (Section V): (a) "it takes at least about 60 steps
to reach the goal"; (b) Random Search totals about +140 at 5000 steps and "can seldom reach the
goal"; (c) the Khepera's sensor ranges and the 0.1 s action.  On-line PS and the partition
method are never run here: their figures are predictions, not targets.

For a base arena (any file ``khepera-rt experiment --arena`` takes) this scales the whole
layout by each factor in ``--scales`` (every coordinate; heights, headings and the robot stay)
and, for each goal threshold in ``--goal-light`` (``reward.goal_light_max``: the size of the
goal area), measures

* the shortest route in actions from the start poses (``khepera_rt.sim.route``), and
* Random Search's total reward, goals and penalties (``--runs`` x ``--steps``, the
  experiment's seeds), with the reward readings of the config plus ``--set``;

and a readings table: Random in the unscaled room under each of the four reward readings.
It marks the variants that meet (a) (median route 50-70 actions) and (b) (Random's mean total
in [0, 350] with at most 2 goals a run).  Output: ``calibration.md`` and ``calibration.json``.

    .venv/bin/python tests/benchmarks/calibrate_room.py --out docs/results/calibration
    .venv/bin/python tests/benchmarks/calibrate_room.py --arena my_room.toml --scales 1,1.2
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from _machine import cpu_model

from khepera_rt import experiment as ex
from khepera_rt.config import Config, with_overrides
from khepera_rt.sim.arena import arena_path, load_arena
from khepera_rt.sim.route import shortest_route, start_poses

READINGS = [
    {"reward.obstacle_rule": o, "reward.turn_rule": t}
    for o in ("tick", "onset")
    for t in ("either", "same_direction")
]


def scaled(data: dict[str, Any], s: float) -> dict[str, Any]:
    """The arena mapping with every coordinate multiplied by ``s``."""
    d = copy.deepcopy(data)

    def pts(p: list[list[float]]) -> list[list[float]]:
        return [[round(x * s, 3), round(y * s, 3)] for x, y in p]

    d["boundary"]["points"] = pts(d["boundary"]["points"])
    for o in d.get("obstacle", []):
        o["points"] = pts(o["points"])
    d["lamp"]["position"] = [round(v * s, 3) for v in d["lamp"]["position"]]
    d["goal"]["center"] = [round(v * s, 3) for v in d["goal"]["center"]]
    d["goal"]["radius"] = round(d["goal"]["radius"] * s, 3)
    st = d["start"]
    if "pose" in st:
        x, y, h = st["pose"]
        st["pose"] = [round(x * s, 3), round(y * s, 3), h]
    else:
        st["region"]["x"] = [round(v * s, 3) for v in st["region"]["x"]]
        st["region"]["y"] = [round(v * s, 3) for v in st["region"]["y"]]
    for lm in d.get("landmark", []):
        x, y, h = lm["pose"]
        lm["pose"] = [round(x * s, 3), round(y * s, 3), h]
    d["name"] = f"{d.get('name', 'arena')}-x{s:g}"
    return d


def to_toml(d: dict[str, Any]) -> str:
    """A small TOML writer for arena mappings (tables, arrays of tables, numbers, strings)."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        return repr(v)

    lines = [f"{k} = {val(v)}" for k, v in d.items() if not isinstance(v, dict | list)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {val(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {val(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def random_search(arena_file: str, config: Config, runs: int, steps: int) -> dict[str, Any]:
    cfg = with_overrides(config, {"sim.arena": arena_file}, "calibration")
    spec = ex.ExperimentSpec(methods=("random",), runs=runs, steps=steps, seed=0, config=cfg)
    specs = [
        ex.RunSpec(s.method, s.index, s.seed, s.steps, s.config) for s in ex.make_specs(spec)
    ]
    res = ex.run_all(specs, 0, progress=False)
    tot = np.array([r.total_reward for r in res])
    return {
        "total": float(tot.mean()),
        "total_ci": float(ex.ci_half_width(tot)),
        "goals": float(np.mean([r.goals for r in res])),
        "obstacle_penalties": float(np.mean([r.obstacle_penalties for r in res])),
        "turn_penalties": float(np.mean([r.turn_penalties for r in res])),
        "contact_ticks": float(np.mean([r.collisions for r in res])),
    }


def routes(arena_file: str, config: Config) -> list[int]:
    arena = load_arena(arena_file)
    return [
        shortest_route(arena, p, config.actions, config.reward).actions
        for p in start_poses(arena)
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--arena", default="default", help="base arenas (names or TOML files, comma-separated)"
    )
    parser.add_argument("--scales", default="0.8,0.9,1,1.1,1.25")
    parser.add_argument("--goal-light", default="100,150,200", help="goal_light_max values")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument(
        "--vary",
        default="",
        metavar="FIELD=V1,V2",
        help="one more dimension of the variants, e.g. actions.backward_speed=8,4,2",
    )
    parser.add_argument("--no-readings", action="store_true", help="skip the readings table")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    overrides = dict(ex.parse_override(s) for s in args.set)
    config = with_overrides(Config(), overrides, "--set")
    arenas = args.arena.split(",")
    scales = [float(s) for s in args.scales.split(",")]
    goal_lights = [int(g) for g in args.goal_light.split(",")]
    vary_key, vary_values = "", [None]
    if args.vary:
        vary_key, raw = ex.parse_sweep(args.vary)
        vary_values = list(raw)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    readings: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        base_file = str(arena_path(arenas[0]))
        for r in [] if args.no_readings else READINGS:
            cfg = with_overrides(config, r, "reading")
            readings.append({**r, **random_search(base_file, cfg, args.runs, args.steps)})
            print("reading", readings[-1], flush=True)
        for name, s in ((a, s) for a in arenas for s in scales):
            base = tomllib.loads(arena_path(name).read_text())
            f = Path(tmp) / f"{Path(name).stem}-x{s:g}.toml"
            f.write_text(to_toml(scaled(base, s)))
            for g, v in ((g, v) for g in goal_lights for v in vary_values):
                extra: dict[str, Any] = {"reward.goal_light_max": g}
                if vary_key:
                    extra[vary_key] = v
                cfg = with_overrides(config, extra, "calibration")
                route = routes(str(f), cfg)
                row = {
                    "arena": name,
                    "scale": s,
                    "goal_light_max": g,
                    "vary": {vary_key: v} if vary_key else {},
                    "route_actions": route,
                    "route_median": statistics.median(route),
                    **random_search(str(f), cfg, args.runs, args.steps),
                }
                row["meets_a"] = 50 <= row["route_median"] <= 70 and min(route) >= 0
                row["meets_b"] = 0 <= row["total"] <= 350 and row["goals"] <= 2
                rows.append(row)
                print("variant", row, flush=True)
    seconds = time.perf_counter() - t0
    rc = config.reward
    md = [
        f"# Room calibration: {', '.join(f'`{a}`' for a in arenas)} scaled, {args.runs} Random "
        f"runs x {args.steps} steps a variant",
        "",
        f"`{' '.join(sys.argv)}` ({seconds:.0f} s on {cpu_model()}).",
        "",
        "Facts calibrated against (paper, Section V): (a) the shortest route takes about 60 "
        "steps (here: median of the start poses' shortest routes in 50-70 actions); (b) Random "
        "Search totals about +140 at 5000 steps and seldom reaches the goal (here: mean total "
        "in [0, 350], at most 2 goals a run).  PS and partition are not run.",
        "",
        f"## Reward readings, Random Search in the unscaled `{arenas[0]}`",
        "",
        "| obstacle | turning run | total [95 % CI] | goals | obstacle penalties "
        "| turning penalties | contact ticks |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in readings:
        md.append(
            f"| {r['reward.obstacle_rule']} | {r['reward.turn_rule']} | {r['total']:.1f} "
            f"+- {r['total_ci']:.1f} | {r['goals']:.2f} | {r['obstacle_penalties']:.1f} "
            f"| {r['turn_penalties']:.1f} | {r['contact_ticks']:.1f} |"
        )
    md += [
        "",
        f"## Room variants (readings: obstacle per {rc.obstacle_rule}, clear below "
        f"{rc.obstacle_clear_below}; turning runs {rc.turn_rule}; goal: {rc.goal_light_combine} "
        f"of light sensors {list(rc.goal_light_sensors)})",
        "",
        f"| arena | scale | goal_light_max | {vary_key or '-'} | route (actions, per start pose) "
        "| median | Random total [95 % CI] | goals | obstacle pen. | turning pen. | (a) | (b) |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {Path(r['arena']).stem} | {r['scale']:g} | {r['goal_light_max']} "
            f"| {next(iter(r['vary'].values()), '-')} "
            f"| {min(r['route_actions'])}-{max(r['route_actions'])} | {r['route_median']:g} "
            f"| {r['total']:.1f} +- "
            f"{r['total_ci']:.1f} | {r['goals']:.2f} | {r['obstacle_penalties']:.1f} "
            f"| {r['turn_penalties']:.1f} | {'yes' if r['meets_a'] else 'no'} "
            f"| {'yes' if r['meets_b'] else 'no'} |"
        )
    text = "\n".join(md) + "\n"
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "calibration.md").write_text(text)
        (args.out / "calibration.json").write_text(
            json.dumps(
                {
                    "argv": sys.argv,
                    "seconds": seconds,
                    "cpu": cpu_model(),
                    "base_arenas": arenas,
                    "overrides": {k: v for k, v in overrides.items()},
                    "readings": readings,
                    "variants": rows,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
