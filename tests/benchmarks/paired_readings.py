"""One method under two or more configs, paired run by run on the same seeds.

``khepera-rt experiment --sweep`` gives each value's mean and its own interval; this pairs the
runs instead (the experiment's seeds: run ``i`` starts from the same seed under every config),
so a difference between two readings of the reward is read with the paired interval.  The
first ``--config`` is the reference; each is a ``;``-separated list of ``FIELD=VALUE``
(``default`` for none).  From ``tests/benchmarks``:

    ../../.venv/bin/python paired_readings.py --runs 40 --config default \\
        --config "reward.turn_rule=place;reward.turn_run_length=12"
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

from _machine import cpu_model
from credit_ablation import goals_at, mean_ci

from khepera_rt import experiment as ex
from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, RunResult, make_specs


def parse_config(text: str) -> dict[str, Any]:
    """``"a.b=1;c.d=x"`` -> ``{"a.b": 1, "c.d": "x"}`` (values read as ``--set`` reads them);
    ``"default"`` -> ``{}``."""
    if text.strip() == "default":
        return {}
    return dict(ex.parse_override(part) for part in text.split(";") if part.strip())


def run(method: str, arena: str, sets: dict[str, Any], runs: int, steps: int, seed: int
        ) -> list[RunResult]:  # fmt: skip
    config = with_overrides(Config(), {"sim.arena": arena, **sets}, "--config")
    specs = make_specs(ExperimentSpec(runs=runs, steps=steps, seed=seed, config=config,
                                      methods=(method,)))  # fmt: skip
    return batched.run_batch(specs)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--arena", default="default")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--early", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default="profit_sharing",
                        choices=("random", "profit_sharing", "partition"))  # fmt: skip
    parser.add_argument("--config", action="append", default=[], metavar="FIELD=VALUE;...")
    args = parser.parse_args(argv)
    if len(args.config) < 2:
        parser.error("give at least two --config (the first is the reference)")
    if args.runs < 2:
        parser.error(f"--runs {args.runs}: at least 2, for the intervals")
    if args.early % 1000 or not 0 < args.early <= args.steps:
        parser.error(f"--early {args.early}: a multiple of 1000 in 1000..--steps")
    started = time.perf_counter()
    outcomes = [(text, run(args.method, args.arena, parse_config(text), args.runs, args.steps,
                           args.seed)) for text in args.config]  # fmt: skip
    seconds = time.perf_counter() - started
    print(f"# {args.method}, arena {args.arena}, {args.runs} x {args.steps} steps a config, "
          f"seed {args.seed} ({cpu_model()}, {seconds:.0f} s)")  # fmt: skip
    first = outcomes[0][1]
    print(f"config | goals a run at {args.early} | at {args.steps} | total at {args.steps} | "
          f"paired difference from the first in goals at {args.early} | at {args.steps} | in "
          "total (95 % t intervals; the same seeds)")  # fmt: skip
    for text, results in outcomes:
        early = [goals_at(r, args.early) for r in results]
        end = [float(r.goals) for r in results]
        total = [r.total_reward for r in results]
        if results is first:
            diff = "- | - | -"
        else:
            pairs = list(zip(results, first, strict=True))
            diff = " | ".join(
                mean_ci([f(a) - f(b) for a, b in pairs], True)
                for f in (
                    lambda r: goals_at(r, args.early),
                    lambda r: float(r.goals),
                    lambda r: r.total_reward,
                )
            )
        print(f"{text} | {mean_ci(early)} | {mean_ci(end)} | {mean_ci(total)} | {diff}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
