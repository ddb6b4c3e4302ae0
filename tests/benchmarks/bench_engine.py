"""The simulator engine's speed and the experiment's two paths, side by side in one run.

Prints, on the machine it runs on:

* engine robot-steps a second on one core at R = 1, 20, 60, 200 robots (median of
  ``--repeats``; per second of wall time, and per second of the process's CPU time): a
  robot-step is one 0.1 s control step, 10 sub-steps of 10 ms physics with the swept
  collisions, then a read of the 8 IR and 8 light sensors and new wheel speeds (one of the
  paper's four actions at random, so the robots spend time against walls);
* the paper's experiment (``--runs`` x 3 methods x ``--steps``; learner included, plots and
  reports excluded) with the batched path and with the reference path (``--engine serve``),
  each over ``--jobs`` processes, their wall times and the ratio, and whether every run gave
  the same result on both.

Not a test: it asserts nothing.

    .venv/bin/python tests/benchmarks/bench_engine.py                    # everything
    .venv/bin/python tests/benchmarks/bench_engine.py --no-reference     # engine + batched
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import time

import numpy as np
from _machine import cpu_model

from khepera_rt.client import ACTION_SPEEDS
from khepera_rt.config import Config
from khepera_rt.experiment.run import ExperimentSpec, make_specs, run_all
from khepera_rt.sim import load_arena
from khepera_rt.sim.engine import Engine, warm_up

SPEEDS = np.array(ACTION_SPEEDS)


def engine_rate(robots: int, ticks: int, seed: int = 0) -> tuple[float, float]:
    """Robot-steps a second of an engine of ``robots`` over ``ticks`` control steps: per
    second of wall time and per second of this process's CPU time (the engine is one
    thread; on a machine shared with other work the CPU figure is the steadier one)."""
    arena = load_arena("default")
    rng = np.random.default_rng(seed)
    engine = Engine(arena, [int(s) for s in rng.integers(0, 2**32, robots)])
    for i in range(robots):
        engine.place(i, *arena.draw_start(rng))
    actions = rng.integers(0, 4, (ticks, robots))
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(ticks):
        engine.advance_to_step(10 * (k + 1))
        engine.read_sensors()
        pick = SPEEDS[actions[k]]
        engine.set_speeds(pick[:, 0], pick[:, 1])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return robots * ticks / wall, robots * ticks / cpu


def experiment(engine: str, runs: int, steps: int, jobs: int) -> tuple[float, list[dict]]:
    specs = make_specs(ExperimentSpec(runs=runs, steps=steps, seed=0, config=Config()))
    t0 = time.perf_counter()
    results = run_all(specs, jobs, progress=False, engine=engine)
    seconds = time.perf_counter() - t0
    out = []
    for r in results:
        row = dataclasses.asdict(r)
        row.pop("seconds")
        out.append(row)
    return seconds, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robot-steps", type=int, default=60_000,
                        help="robot-steps per engine measurement (default: %(default)s)")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--jobs", type=int, default=0, help="0: one per core")
    parser.add_argument("--no-reference", action="store_true")
    args = parser.parse_args()
    jobs = args.jobs or os.cpu_count() or 1
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.2f} at the start")
    warm_up()
    print("engine, one core (robot-steps/s: 0.1 s of 10 ms physics + 16 readings + speeds):")
    for robots in (1, 20, 60, 200):
        ticks = max(50, args.robot_steps // robots)
        engine_rate(robots, 20)  # a first pass: numba's cache, arrays, the noise caches
        pairs = [engine_rate(robots, ticks, seed) for seed in range(args.repeats)]
        rates = [wall for wall, _ in pairs]
        cpu = statistics.median(c for _, c in pairs)
        print(f"  R = {robots:4d}: {statistics.median(rates):10,.0f}  "
              f"(min {min(rates):,.0f}, max {max(rates):,.0f}, {ticks} ticks; "
              f"{cpu:,.0f} per CPU second)")
    n = args.runs * 3 * args.steps
    print(f"experiment: 3 methods x {args.runs} runs x {args.steps} steps = {n:,} steps, "
          f"{jobs} processes, learner included, no reports or plots:")
    batched_s, batched = experiment("batched", args.runs, args.steps, jobs)
    print(f"  batched path:   {batched_s:7.2f} s  ({n / batched_s:,.0f} steps/s)")
    if not args.no_reference:
        serve_s, serve = experiment("serve", args.runs, args.steps, jobs)
        print(f"  reference path: {serve_s:7.2f} s  ({n / serve_s:,.0f} steps/s)")
        print(f"  ratio: {serve_s / batched_s:.1f}x; every run identical on both paths: "
              f"{'yes' if batched == serve else 'NO'}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
