"""Probe: which states the State Partition Method parts, and how much the robot uses them.

For the partition method in one arena (the experiment's loop and seeds, nothing changed), at
the end of each run: the parted states a run, the share of ticks spent in a parted state, how
many parted states have a different most likely action (Eq. 1) from the base state they were
parted from, their median number of entries, the base states parted most often, and the share
of parted states whose base state has a sensor group at 800 or more (Table 1's y = 2: near
contact).  From the repository's root (``--arena`` paths are relative to it):

    .venv/bin/python docs/results/ceiling/probes/parted_states.py --arena open
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import msgspec
import numpy as np
from _scaffold import add_run_flags, run_specs

from khepera_rt import experiment
from khepera_rt.config import Config
from khepera_rt.runtime import build_fast_loop

PROXIMITY_GROUPS = 4
"""Table 1's proximity groups y(1)..y(4), the base-3 digits of a state below 81."""


def near_contact(base_state: int) -> bool:
    """Whether a Table 1 state has a proximity group in [800, 1023] (y = 2)."""
    return any((base_state // 3**i) % 3 == 2 for i in range(PROXIMITY_GROUPS))


async def _go(spec: experiment.RunSpec) -> dict[str, Any]:
    config = msgspec.convert(spec.config, Config)
    loop, _ = await build_fast_loop(config)
    agent = loop.agent
    step_agent = agent.step
    ticks = Counter[str]()

    def step(*args: Any) -> Any:
        decision = step_agent(*args)
        ticks["all"] += 1
        ticks["parted"] += decision.state != decision.base_state
        return decision

    agent.step = step  # type: ignore[method-assign]
    await loop.run(steps=spec.steps)
    await loop.shutdown("probe done")
    n_base = agent.n_base_states
    parents = agent.parent[n_base:]
    visits = agent.visits[n_base:]
    prob = [agent.probabilities(s) for s in range(len(parents) + n_base)]
    differs = sum(
        int(np.argmax(prob[n_base + i]) != np.argmax(prob[p])) for i, p in enumerate(parents)
    )
    return {
        "parents": [int(p) for p in parents],
        "visits": [int(v) for v in visits],
        "differs": differs,
        "share": ticks["parted"] / max(ticks["all"], 1),
    }


def _run(spec: experiment.RunSpec) -> dict[str, Any]:
    return asyncio.run(_go(spec))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_flags(parser)
    args = parser.parse_args()
    specs = run_specs(args, method="partition")
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(_run, specs))
    parents = Counter[int]()
    for r in rows:
        parents.update(r["parents"])
    n = sum(parents.values())
    visits = [v for r in rows for v in r["visits"]]
    near = sum(v for k, v in parents.items() if near_contact(k))
    print(
        f"partition, arena {args.arena or 'default'}, {args.runs} x {args.steps} steps: "
        f"parted states a run {n / len(rows):.1f}; ticks in a parted state "
        f"{statistics.mean(r['share'] for r in rows):.1%}; parted states whose most likely "
        f"action differs from their base state's {sum(r['differs'] for r in rows)} of {n}; "
        f"entries into a parted state, median {statistics.median(visits) if visits else '-'}; "
        f"parted off a near-contact state (a group at >= 800) {near / max(n, 1):.0%}; "
        f"base states parted most: {parents.most_common(6)}"
    )


if __name__ == "__main__":
    main()
