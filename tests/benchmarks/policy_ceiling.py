"""Can Table 1's state space solve a room at all, can PS hold a good policy, and what does the
first goal's timing allow?  (A diagnosis of the learning issue: it changes nothing it measures.)

Three measurements per arena, on the experiment's fast loop, seeds and config:

* **fixed**: a memoryless policy over Table 1's interval vector ``y = [y1..y5]`` (no learning,
  the same policy in every run), written by hand from the task's words, not fitted to any
  score.  Two variants:

  - ``reactive``: a front obstacle (``y2 > 0``): back off (0.2) or turn away from the nearer
    side (0.8, either way 0.4/0.4 when the sides are equal); an obstacle on one side only
    (``y1`` or ``y3``): forward 0.7, turn away 0.3; nothing near and the lamp ahead (state 0):
    forward; nothing near, lamp not ahead (state 81): forward 0.7, turn left 0.3.  The rear
    pair is ignored.
  - ``turny``: the same, with forward 0.4 / turn left 0.6 in state 81.

  If a fixed policy gets many goals, the room and the state space allow the task, and what a
  learner fails at is finding that policy.
* **hold**: On-line PS (the default learner, learning on) whose weights start at the
  ``reactive`` policy instead of w0: ``w(s, a) = w0 + tau * ln(p(a|s) / max_b p(b|s))`` with
  ``p`` floored at 0.01, which is Eq. 1's inverse.  Whether PS keeps a good policy or unlearns
  it.
* **bound**: the most that a learner can get if it explores like Random Search until its first
  goal and then acts like the ``reactive`` policy at once: per run ``1 + (steps - T1) / g``
  goals, with ``T1`` the tick of Random's first goal in that run (seeds shared) and ``g`` the
  fixed policy's ticks per goal; runs where Random never reaches the goal give 0.  The total is
  that times the goal reward, with no penalty.  A learner must find its first goal sooner than
  Random to beat it.

    cd tests/benchmarks && ../../.venv/bin/python policy_ceiling.py --arena default,open
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import msgspec
import numpy as np
from _machine import cpu_model

from khepera_rt import experiment
from khepera_rt.config import Config
from khepera_rt.learn.agent import Decision
from khepera_rt.runtime import build_fast_loop

FORWARD, BACKWARD, RIGHT, LEFT = range(4)
P_FLOOR = 0.01
"""Smallest probability written into the hold test's weights (ln 0 has no weight)."""


def policy_row(y: tuple[int, ...], variant: str) -> list[float]:
    """The fixed policy's probabilities of (forward, backward, turn right, turn left)."""
    y1, y2, y3, _y4, y5 = y
    if y2 > 0:
        if y1 == y3:
            return [0.0, 0.2, 0.4, 0.4]
        # turn away from the nearer side: left side nearer (y1 > y3) -> turn right
        return [0.0, 0.2, 0.8, 0.0] if y1 > y3 else [0.0, 0.2, 0.0, 0.8]
    if y1 > 0 and y3 == 0:
        return [0.7, 0.0, 0.3, 0.0]
    if y3 > 0 and y1 == 0:
        return [0.7, 0.0, 0.0, 0.3]
    if y1 > 0 and y3 > 0:
        return [0.7, 0.2, 0.05, 0.05]
    if y5 == 0:
        return [1.0, 0.0, 0.0, 0.0]
    return [0.7, 0.0, 0.0, 0.3] if variant == "reactive" else [0.4, 0.0, 0.0, 0.6]


def y_of_state(state: int) -> tuple[int, ...]:
    """Table 1's interval vector of a base state (place values 3^0 .. 3^3, then the light bit)."""
    y = []
    for n in (3, 3, 3, 3, 2):
        y.append(state % n)
        state //= n
    return tuple(y)


def policy_table(variant: str) -> np.ndarray:
    """(162, 4) probabilities of the fixed policy, by base state."""
    return np.array([policy_row(y_of_state(s), variant) for s in range(162)])


async def _measure(spec: experiment.RunSpec, mode: str) -> dict[str, Any]:
    config = msgspec.convert(spec.config, Config)
    loop, _ = await build_fast_loop(config)
    agent = loop.agent
    if mode in ("reactive", "turny"):
        table = np.cumsum(policy_table(mode), axis=1)
        # the policy's own stream, from the run's seed (the learner's stream is left alone)
        rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 7]))
        encode = agent.encoding.encode

        def step(proximity: Any, light: Any, reward: float) -> Decision:
            base, y, means = encode(proximity, light)
            row = table[base]
            action = int(np.searchsorted(row, rng.random() * row[-1], side="right"))
            return Decision(base, base, action, False, y, means)

        agent.step = step  # type: ignore[method-assign]
    elif mode == "hold":
        tau, w0 = config.learner.tau, config.learner.w0
        p = np.maximum(policy_table("reactive"), P_FLOOR)
        agent._ps._w[:162] = w0 + tau * np.log(p / p.max(axis=1, keepdims=True))
    first = [-1]

    def on_step(step: int) -> None:
        if first[0] < 0 and loop.goals:
            first[0] = step

    loop.on_step = on_step
    await loop.run(steps=spec.steps)
    await loop.shutdown("ceiling done")
    return {"goals": loop.goals, "total": loop.total_reward, "first": first[0]}


def _run(args: tuple[experiment.RunSpec, str]) -> dict[str, Any]:
    return asyncio.run(_measure(*args))


def _ci(xs: list[float]) -> str:
    m = statistics.mean(xs)
    h = 1.96 * statistics.stdev(xs) / math.sqrt(len(xs)) if len(xs) > 1 else 0.0
    return f"{m:+.1f} [{m - h:+.1f}, {m + h:+.1f}]"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="default", help="comma-separated arenas or files")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    print(f"# policy ceiling, {args.runs} runs x {args.steps} steps, sets {args.set or 'none'} "
          f"({cpu_model()})")  # fmt: skip
    print("arena | fixed reactive: total (goals) | fixed turny | PS holding reactive | "
          "Random: total (goals), first goal median | bound: goals, total")  # fmt: skip
    for arena in args.arena.split(","):
        exp_parser = argparse.ArgumentParser()
        experiment.add_arguments(exp_parser)
        exp_argv = ["--steps", str(args.steps), "--runs", str(args.runs), "--arena", arena]
        for item in args.set:
            exp_argv += ["--set", item]
        specs = experiment.make_specs(experiment.build_spec(exp_parser.parse_args(
            [*exp_argv, "--methods", "random"])))  # fmt: skip
        ps_specs = experiment.make_specs(experiment.build_spec(exp_parser.parse_args(
            [*exp_argv, "--methods", "profit_sharing"])))  # fmt: skip
        jobs = [(s, m) for m in ("reactive", "turny") for s in specs]
        jobs += [(s, "hold") for s in ps_specs] + [(s, "random") for s in specs]
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(_run, jobs))
        n = len(specs)
        by = {m: rows[i * n:(i + 1) * n] for i, m in enumerate(("reactive", "turny", "hold",
                                                                 "random"))}  # fmt: skip

        def cell(mode: str, by: dict[str, list[dict[str, Any]]] = by) -> str:
            r = by[mode]
            goals = statistics.mean(x["goals"] for x in r)
            return f"{_ci([x['total'] for x in r])} ({goals:.2f})"

        reactive_goals = statistics.mean(x["goals"] for x in by["reactive"])
        per_goal = args.steps / reactive_goals if reactive_goals else math.inf
        firsts = [x["first"] for x in by["random"]]
        bound = [0.0 if t < 0 else 1 + (args.steps - t) / per_goal for t in firsts]
        goal_reward = msgspec.convert(specs[0].config, Config).reward.goal_reward
        median_first = statistics.median(t if t >= 0 else args.steps + 1 for t in firsts)
        print(
            f"{arena} | {cell('reactive')} | {cell('turny')} | {cell('hold')} | "
            f"{cell('random')}, {median_first:.0f} | {statistics.mean(bound):.2f}, "
            f"{statistics.mean(bound) * goal_reward:+.0f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
