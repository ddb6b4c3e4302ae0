"""Speed of the Gymnasium env (khepera_rt.gym): env steps per second; prints, never asserts.

    .venv/bin/python tests/benchmarks/bench_gym.py [--steps 5000] [--repeats 5] [--arena default]

One env step is one 0.1 s action of the simulated robot (advance 0.1 s of 10 ms sub-steps with
the noise, read the 16 sensors, the reward detector), the actions drawn at random from the
four; an episode that ends (a goal, or the 1000-step TimeLimit) is reset.  Figures: the
unwrapped :class:`~khepera_rt.gym.KheperaEnv`, ``gymnasium.make`` (its wrappers: TimeLimit,
OrderEnforcing, PassiveEnvChecker), ``gymnasium.make_vec`` with 2 and 4 envs, sync (one
process) and async (a process an env), and ``make_vec``'s default, the vector env over the
batched engine (:class:`~khepera_rt.gym.KheperaVectorEnv`: one engine of N robots, one process)
with 4, 16 and 64 envs beside sync vectors of as many single envs; a vector's figure counts
every sub-env's steps.  Each is the median over the repeats of ``--steps`` steps (vector:
``--steps`` steps of every sub-env up to 4 envs, and as many env steps in all beyond).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from _machine import cpu_model

import khepera_rt.gym  # noqa: F401  (registers khepera_rt/Khepera-v0)
from khepera_rt.gym import ENV_ID, KheperaEnv


def single(env: gym.Env, steps: int, seed: int) -> float:
    actions = np.random.default_rng(seed).integers(0, 4, size=steps).tolist()
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - t0)


def vector(make: Callable[[], gym.vector.VectorEnv], steps: int, seed: int) -> float:
    envs = make()
    try:
        n = envs.num_envs
        actions = np.random.default_rng(seed).integers(0, 4, size=(steps, n))
        envs.reset(seed=seed)
        t0 = time.perf_counter()
        for a in actions:
            envs.step(a)  # sub-envs reset themselves on the next step (autoreset)
        return steps * n / (time.perf_counter() - t0)
    finally:
        envs.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--arena", default="default")
    args = parser.parse_args()
    load = os.getloadavg()
    print(
        f"machine: {cpu_model()}; {os.cpu_count()} cores; "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; gymnasium {gym.__version__}"
    )
    print(f"arena {args.arena!r}, {args.steps} steps a repeat, median of {args.repeats} repeats")
    cases: list[tuple[str, Callable[[int], float]]] = [
        ("KheperaEnv (unwrapped)", lambda s: single(KheperaEnv(arena=args.arena), args.steps, s)),
        ("gymnasium.make", lambda s: single(gym.make(ENV_ID, arena=args.arena), args.steps, s)),
    ]
    sizes = [("sync", 2), ("async", 2), ("async", 4)]
    sizes += [(mode, n) for n in (4, 16, 64) for mode in ("vector_entry_point", "sync")]
    for mode, n in sizes:
        # beyond 4 envs, the same env steps in all as at 4 (a sync vector of 64 is slow)
        steps = args.steps if n <= 4 else max(50, args.steps * 4 // n)

        def run(s: int, mode: str = mode, n: int = n, steps: int = steps) -> float:
            return vector(
                lambda: gym.make_vec(ENV_ID, num_envs=n, vectorization_mode=mode, arena=args.arena),
                steps,
                s,
            )

        label = "engine" if mode == "vector_entry_point" else mode
        cases.append((f"make_vec {label}, {n} envs", run))
    medians = {}
    for label, case in cases:
        rates = [case(seed) for seed in range(args.repeats)]
        medians[label] = statistics.median(rates)
        print(
            f"{label:<28} median {medians[label]:>8,.0f} env steps/s "
            f"(min {min(rates):,.0f}, max {max(rates):,.0f})"
        )
    for n in (4, 16, 64):
        engine, sync = medians[f"make_vec engine, {n} envs"], medians[f"make_vec sync, {n} envs"]
        print(f"{n} envs: the engine vector is {engine / sync:.1f}x the sync vector of single envs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
