"""Probe: pivot turns as the random walk's drift instead of a slow reverse (a monkeypatch).

The calibrated motion (``actions.backward_speed = 2``) gives Random Search its forward drift
with a reverse a quarter of forward's speed, which is also an almost stationary action that
meets walls a tenth as often as forward.  This probe asks whether that slow reverse is what
keeps PS from learning: it makes the reverse as fast as forward (``--set
actions.backward_speed=8``) and turns each turn into a pivot about the inner wheel (outer wheel
at ``turn_speed``, inner wheel stopped: ``D,8,0`` / ``D,0,8``), whose centre moves 3.2 mm a
turn, so the walk drifts forward again.  It patches ``khepera_rt.client.action_speeds``, the
one action table the runtime reads, and runs the experiment's loop and seeds.  From the
repository's root (``--arena`` paths are relative to it):

    .venv/bin/python docs/results/ceiling/probes/pivot_turns.py \
        --method random --set actions.backward_speed=8

``--turns spin`` runs the unpatched turns, for comparison.  The route of fact (a) is not
measured here: ``khepera_rt.sim.route`` models turns on the spot.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import msgspec
from _scaffold import add_run_flags, run_specs

import khepera_rt.client as client
from khepera_rt import experiment
from khepera_rt.config import ActionConfig, Config
from khepera_rt.runtime import build_fast_loop

_spin = client.action_speeds


def _pivot(config: ActionConfig) -> tuple[tuple[int, int], ...]:
    f, b, t = config.forward_speed, config.backward_speed, config.turn_speed
    return ((f, f), (-b, -b), (t, 0), (0, t))


async def _go(spec: experiment.RunSpec, turns: str) -> dict[str, Any]:
    client.action_speeds = _pivot if turns == "pivot" else _spin
    config = msgspec.convert(spec.config, Config)
    loop, _ = await build_fast_loop(config)
    detector = loop.detector
    assess = detector.assess
    counts: Counter[str] = Counter()
    was_contact = [False]

    def counted(readings: Any, last_action: Any) -> Any:
        outcome = assess(readings, last_action)
        counts["contact_ticks"] += bool(outcome.collision)
        counts["onsets"] += bool(outcome.collision) and not was_contact[0]
        was_contact[0] = bool(outcome.collision)
        counts["obstacle_penalties"] += outcome.kind == "obstacle"
        counts["turning_penalties"] += outcome.kind == "turning"
        return outcome

    detector.assess = counted  # type: ignore[method-assign]
    await loop.run(steps=spec.steps)
    await loop.shutdown("probe done")
    return {"goals": loop.goals, "total": loop.total_reward, **counts}


def _run(args: tuple[experiment.RunSpec, str]) -> dict[str, Any]:
    return asyncio.run(_go(*args))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--turns", choices=["pivot", "spin"], default="pivot")
    add_run_flags(parser, method="profit_sharing")
    args = parser.parse_args()
    specs = run_specs(args)
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(_run, [(spec, args.turns) for spec in specs]))
    totals = [r["total"] for r in rows]
    half = 1.96 * statistics.stdev(totals) / len(totals) ** 0.5 if len(totals) > 1 else 0.0
    keys = ("goals", "contact_ticks", "onsets", "obstacle_penalties", "turning_penalties")
    means = ", ".join(f"{k} {statistics.mean(r.get(k, 0) for r in rows):.2f}" for k in keys)
    print(
        f"{args.method}, turns {args.turns}, arena {args.arena or 'default'}, sets "
        f"{args.set or 'none'}: total {statistics.mean(totals):+.1f} +- {half:.1f}; {means}"
    )


if __name__ == "__main__":
    main()
