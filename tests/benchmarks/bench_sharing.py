"""Learning together, measured (issue 13, item 4): 4 robots in ONE arena, sharing or not.

Each run puts ``--robots`` learners in one shared arena (``Engine(shared=True)``: they see
each other on their IR sensors and stop at each other's bodies) and steps them in lockstep
for ``--steps`` ticks with the batched experiment's loop
(:func:`khepera_rt.experiment.batched.run_batch` with ``shared=True``): the same engine, the
same reward detector (:class:`khepera_rt.task.RewardDetector`), the same Agents as serve, each
robot with its own seeded numpy Generators.  With sharing on, every goal's share
(:func:`khepera_rt.learn.sharing.share_of`) is encoded to MessagePack and offered to every
other robot's :class:`~khepera_rt.learn.sharing.ShareInbox` (the one serve uses, with its
checks), which merges it at the start of the next tick (:func:`~khepera_rt.learn.sharing.
merge_share`), as serve does between ticks; a bus adds milliseconds, less than a tick.

Both conditions of a run use the same robot seeds (so the same start poses and, until the
first share, the same behaviour): the difference is paired by run.  Reported per run as the
mean over its robots, then over runs with 95 % t intervals:

* steps to each robot's first goal (a robot without a goal counts as ``--steps``, and how
  many had none is given);
* goals a robot at the last step; total reward a robot;
* parted states a robot at the last step (method ``partition``).

    .venv/bin/python tests/benchmarks/bench_sharing.py --out docs/results/sharing
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from khepera_rt import messages
from khepera_rt.config import Config, parse_override, with_overrides
from khepera_rt.experiment.batched import run_batch
from khepera_rt.experiment.run import RunSpec, run_seed
from khepera_rt.experiment.stats import t975
from khepera_rt.learn import sharing
from khepera_rt.learn.agent import Agent


class Hooks:
    """Every robot's first goal; with ``fraction``, the shares between the robots."""

    def __init__(self, config: Config, robot_ids: list[str], fraction: float | None) -> None:
        self.config = config
        self.ids = robot_ids
        self.fraction = fraction
        self.first_goal: list[int | None] = [None] * len(robot_ids)
        self.goals = [0] * len(robot_ids)
        self.sent = 0
        self.inboxes: list[sharing.ShareInbox] = []
        self.agents: Sequence[Agent] = ()

    def start(self, agents: Sequence[Agent]) -> None:
        self.agents = agents
        if self.fraction is not None:
            self.inboxes = [
                sharing.ShareInbox(sharing.Receiver.of(a, self.config, rid), self.fraction)
                for a, rid in zip(agents, self.ids, strict=True)
            ]

    def before_tick(self, k: int) -> None:
        if not self.inboxes:
            return
        for inbox, agent in zip(self.inboxes, self.agents, strict=True):
            for item in inbox.drain(agent):
                if isinstance(item, sharing.Refused):  # never: these are honest robots
                    raise AssertionError(f"share refused: {item.reason}")

    def after_goal(self, robot: int, k: int) -> None:
        self.goals[robot] += 1
        if self.first_goal[robot] is None:
            self.first_goal[robot] = k + 1
        if self.fraction is None:
            return
        rid = self.ids[robot]
        msg = sharing.share_of(self.agents[robot], rid, step=k + 1, time=(k + 1) * 0.1,
                               goal=self.goals[robot])  # fmt: skip
        if msg is None:
            return
        data = messages.encode(msg)
        key = messages.key(rid, sharing.TOPIC)
        self.sent += 1
        for j, inbox in enumerate(self.inboxes):
            if j != robot:
                inbox.offer(key, data)


def one_run(
    method: str, index: int, seed: int, steps: int, robots: int, arena: str,
    fraction: float | None, overrides: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """One run of ``robots`` robots in one arena; ``fraction`` None: no sharing;
    ``overrides``: ``--set`` fields (dotted) for every robot."""
    base = with_overrides(Config(), {**overrides, "learner.method": method, "sim.arena": arena})
    ids = [f"khepera-{i + 1:02d}" for i in range(robots)]
    specs = []
    for i in range(robots):
        robot_seed = run_seed(seed, i)
        cfg = with_overrides(base, {"runtime.seed": robot_seed, "bus.robot_id": ids[i]})
        specs.append(RunSpec(method, i, robot_seed, steps, msgspec.to_builtins(cfg),
                             every=steps, curve_every=steps))  # fmt: skip
    hooks = Hooks(base, ids, fraction)
    t0 = time.perf_counter()
    results = run_batch(specs, shared=True, hooks=hooks)
    merged = sum(inbox.merged for inbox in hooks.inboxes)
    return {
        "method": method, "index": index, "seed": seed,
        "sharing": fraction is not None, "fraction": fraction,
        "first_goal": hooks.first_goal, "goals": [r.goals for r in results],
        "total_reward": [r.total_reward for r in results],
        "parted_states": [r.parted_states for r in results],
        "collisions": [r.collisions for r in results],
        "shares_sent": hooks.sent, "shares_merged": merged,
        "seconds": round(time.perf_counter() - t0, 2),
    }  # fmt: skip


def _job(args: tuple[Any, ...]) -> dict[str, Any]:
    return one_run(*args)


def per_run(run: dict[str, Any], metric: str, steps: int) -> float:
    """A run's value of ``metric``: the mean over its robots."""
    if metric == "first_goal":
        return float(np.mean([steps if g is None else g for g in run["first_goal"]]))
    return float(np.mean(run[metric]))


def interval(values: Sequence[float]) -> str:
    arr = np.asarray(values, dtype=float)
    half = t975(len(arr) - 1) * arr.std(ddof=1) / math.sqrt(len(arr))
    return f"{arr.mean():.1f} [{arr.mean() - half:.1f}, {arr.mean() + half:.1f}]"


METRICS = (
    ("first_goal", "steps to a robot's first goal"),
    ("goals", "goals a robot at the last step"),
    ("total_reward", "total reward a robot"),
    ("parted_states", "parted states a robot at the last step"),
    ("collisions", "ticks in contact a robot"),
)


def report(runs: list[dict[str, Any]], args: argparse.Namespace, seconds: float) -> str:
    lines = [
        f"# Learning together: {args.robots} robots in one arena ({args.arena}), sharing "
        "against not sharing",
        "",
        f"{args.runs} runs a condition, {args.steps} steps, Table 2 defaults (every other field "
        f"the config's default{', with ' + ', '.join(args.set) if args.set else ''}), "
        f"share.fraction {args.fraction:g}; seed {args.seed}.  Each value "
        "is the mean over a run's robots, then over runs, with its 95 % t interval; the "
        "difference is paired by run (same robot seeds).",
        "",
        f"`{' '.join(sys.argv)}` ({seconds:.0f} s on {os.cpu_count()} CPUs, "
        f"{args.jobs} jobs)",
        "",
    ]
    for method in args.methods:
        off = sorted((r for r in runs if r["method"] == method and not r["sharing"]),
                     key=lambda r: r["index"])  # fmt: skip
        on = sorted((r for r in runs if r["method"] == method and r["sharing"]),
                    key=lambda r: r["index"])  # fmt: skip
        lines += [f"## {method}", "",
                  "| | not sharing | sharing | sharing - not sharing (paired) |",
                  "|---|---|---|---|"]  # fmt: skip
        for metric, name in METRICS:
            if metric == "parted_states" and method != "partition":
                continue
            a = [per_run(r, metric, args.steps) for r in off]
            b = [per_run(r, metric, args.steps) for r in on]
            diff = [y - x for x, y in zip(a, b, strict=True)]
            lines.append(f"| {name} | {interval(a)} | {interval(b)} | {interval(diff)} |")
        never = [sum(g is None for r in rs for g in r["first_goal"]) for rs in (off, on)]
        robots = args.runs * args.robots
        sent = sum(r["shares_sent"] for r in on)
        merged = sum(r["shares_merged"] for r in on)
        lines += [
            "",
            f"Robots without a goal in {args.steps} steps (counted as {args.steps} above): "
            f"{never[0]} of {robots} not sharing, {never[1]} of {robots} sharing.  Shares sent "
            f"{sent}, merged {merged} (each goes to the {args.robots - 1} others).",
            "",
        ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--arena", default="fleet")
    p.add_argument("--methods", default="partition,profit_sharing")
    p.add_argument("--fraction", type=float, default=Config().share.fraction,
                   help="share.fraction when sharing (default: the config's)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="a config field for every robot (repeatable), e.g. reward.turn_rule=either")
    p.add_argument("--out", type=Path, help="write results.md and runs.json here")
    args = p.parse_args(argv)
    args.methods = [m for m in args.methods.split(",") if m]
    overrides = dict(parse_override(text) for text in args.set)
    with_overrides(Config(), overrides, "--set")  # a bad field is refused before any run
    jobs = [
        (method, index, run_seed(args.seed, index), args.steps, args.robots, args.arena, frac,
         overrides)
        for index in range(args.runs)
        for method in args.methods
        for frac in (None, args.fraction)
    ]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        runs = []
        for n, run in enumerate(pool.map(_job, jobs), 1):
            runs.append(run)
            print(f"{n}/{len(jobs)} {run['method']} run {run['index']} "
                  f"{'sharing' if run['sharing'] else 'alone'}: goals {run['goals']}, "
                  f"first goal {run['first_goal']}, {run['seconds']} s",
                  file=sys.stderr, flush=True)  # fmt: skip
    text = report(runs, args, time.perf_counter() - t0)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.md").write_text(text + "\n", encoding="utf-8")
        (args.out / "runs.json").write_text(json.dumps(runs, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
