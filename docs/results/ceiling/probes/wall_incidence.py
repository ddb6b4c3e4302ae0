"""Probe: at what angle a moving robot drives into the wall it touches (a measurement).

The engine stops a move at the first contact and does not slide the body along the wall
(``khepera_rt.sim.engine``: the translation is cut, rotation is never blocked).  This asks how
often that matters: on every tick whose action was a move (forward or backward) and whose body
is within 1 mm of a wall, the angle between the direction of the move and the wall's inward
normal at the nearest point (0 = head-on, 90 = along the wall), or "away or along" when the
move does not drive into the wall at all.  It runs the experiment's loop and seeds and
changes nothing.  From the repository's root:

    .venv/bin/python docs/results/ceiling/probes/wall_incidence.py --method random
"""

from __future__ import annotations

import argparse
import asyncio
import math
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import msgspec
import numpy as np
from _scaffold import add_run_flags, run_specs

from khepera_rt import experiment
from khepera_rt.config import Config
from khepera_rt.runtime import build_fast_loop
from khepera_rt.sim.arena import BODY_RADIUS_MM

BIN_DEG = 15
TOUCH_MM = 1.0


async def _go(spec: experiment.RunSpec) -> Counter[str]:
    config = msgspec.convert(spec.config, Config)
    loop, firmware = await build_fast_loop(config)
    robot = firmware.robot
    arena = robot.arena
    a, d, len2 = arena.seg_a, arena.seg_d, arena.seg_len2
    bins: Counter[str] = Counter()
    agent = loop.agent
    step_agent = agent.step
    last: list[int | None] = [None]

    def step(*args: Any) -> Any:
        decision = step_agent(*args)
        last[0] = decision.action
        return decision

    agent.step = step  # type: ignore[method-assign]

    def on_step(_: int) -> None:
        if last[0] not in (0, 1):
            return
        p = np.array([robot.x, robot.y])
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / len2, 0.0, 1.0)
        nearest = a + t[:, None] * d
        dist = np.hypot(*(p - nearest).T)
        k = int(dist.argmin())
        if dist[k] > BODY_RADIUS_MM + TOUCH_MM:
            return
        inward = (nearest[k] - p) / max(float(dist[k]), 1e-9)
        sign = 1.0 if last[0] == 0 else -1.0
        motion = sign * np.array([math.cos(robot.theta), math.sin(robot.theta)])
        into = float(motion @ inward)
        if into <= 0.0:
            bins["away or along"] += 1
            return
        angle = math.degrees(math.acos(min(1.0, into)))
        low = int(angle // BIN_DEG) * BIN_DEG
        bins[f"{low:02d}-{low + BIN_DEG} deg"] += 1

    loop.on_step = on_step
    await loop.run(steps=spec.steps)
    await loop.shutdown("probe done")
    return bins


def _run(spec: experiment.RunSpec) -> Counter[str]:
    return asyncio.run(_go(spec))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_flags(parser, method="random")
    args = parser.parse_args()
    specs = run_specs(args)
    total: Counter[str] = Counter()
    with ProcessPoolExecutor(2) as pool:
        for bins in pool.map(_run, specs):
            total.update(bins)
    n = sum(total.values())
    shares = ", ".join(f"{k} {v / n:.0%}" for k, v in sorted(total.items()))
    print(
        f"{args.method}, arena {args.arena or 'default'}: move ticks touching a wall "
        f"{n / args.runs:.1f} a run; {shares}"
    )


if __name__ == "__main__":
    main()
