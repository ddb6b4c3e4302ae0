"""Probe: the goal area as a place on the floor, not a noisy reading at its edge (a monkeypatch).

The goal rule reads the light sensors: the brightest of the 8 at or below
``reward.goal_light_max``.  At the area's edge that reading depends on the heading (the
sensors are 8 directions, not a ring) and on the sensor noise, so an almost stationary action
there - the slow reverse moves 1.6 mm - can collect the goal that the noise or the previous
turn brought.  A goal's credit then fixes that action: in the family rooms
(docs/results/room_family/), the PS runs whose only goal was "backward in the lamp-ahead
state" back away from every lamp they see for the rest of the run.

This probe measures the paper's "reaches the goal area" read as a place: the goal fires on a
move that ends with the robot's centre within ``R`` of the lamp, where ``R`` is the distance
at which a sensor facing the lamp reads ``goal_light_max`` (the light rule's own reach,
noise-free: about 100 mm at the defaults), so the area is the light rule's, without its
heading and its noise.  It patches the batched experiment's reward detector to read the
engine's true pose; the rest is the experiment's loop and seeds.  From the repository's root:

    .venv/bin/python docs/results/ceiling/probes/goal_by_pose.py --arena default
    .venv/bin/python docs/results/ceiling/probes/goal_by_pose.py --goal light --arena default

It prints, per method, the total and the goals (mean +- 95 % half-width) and the goals per
1000-step block.
"""

from __future__ import annotations

import argparse
import math
import statistics
from typing import Any

import numpy as np
from _scaffold import add_run_flags, run_specs

import khepera_rt.experiment.batched as batched
from khepera_rt import experiment
from khepera_rt.sim.arena import load_arena
from khepera_rt.sim.route import _brightest_reach_mm
from khepera_rt.task import RewardDetector

_state: dict[str, Any] = {"engine": None, "made": 0, "lamp": (0.0, 0.0), "reach": 0.0}


class _Engine(batched.Engine):  # type: ignore[misc,name-defined]
    def __init__(self, arena: Any, *args: Any, **kwargs: Any) -> None:
        super().__init__(arena, *args, **kwargs)
        _state["engine"], _state["made"], _state["lamp"] = self, 0, arena.lamp


class _PoseGoal(RewardDetector):
    """The goal reading is 0 (bright) inside the circle, 512 outside it."""

    def __init__(self, config: Any) -> None:
        super().__init__(config)
        self.robot = _state["made"]
        _state["made"] += 1
        _state["reach"] = _brightest_reach_mm(config.goal_light_max, 1.0)

    def goal_light(self, light: Any) -> float:
        engine = _state["engine"]
        (lx, ly), i = _state["lamp"], self.robot
        inside = math.hypot(engine.x[i] - lx, engine.y[i] - ly) <= _state["reach"]
        return 0.0 if inside else 512.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_flags(parser)
    parser.add_argument("--methods", default="random,profit_sharing")
    parser.add_argument("--goal", choices=("pose", "light"), default="pose")
    args = parser.parse_args()
    if args.goal == "pose":
        batched.Engine = _Engine
        batched.RewardDetector = _PoseGoal
    arena = load_arena(args.arena or "default")
    if arena.lamp_intensity != 1.0:
        raise SystemExit("the probe's reach assumes lamp intensity 1.0")
    print(f"# goal by {args.goal}, arena {args.arena or 'default'}, {args.runs} x {args.steps}")
    for method in args.methods.split(","):
        args.method = method
        specs = run_specs(args, method)
        res = experiment.run_all(specs, 0, progress=False, engine="batched")
        tot = np.array([r.total_reward for r in res])
        goals = np.array([r.goals for r in res], dtype=float)
        blocks = [
            statistics.mean(r.at[b]["goals"] - (r.at[b - 1]["goals"] if b else 0) for r in res)
            for b in range(len(res[0].at))
        ]
        print(
            f"{method}: total {tot.mean():.1f} +- {float(experiment.ci_half_width(tot)):.1f}, "
            f"goals {goals.mean():.2f} +- {float(experiment.ci_half_width(goals)):.2f}; "
            f"goals per block {' '.join(f'{g:.2f}' for g in blocks)}"
        )
    if args.goal == "pose":
        reach = _brightest_reach_mm(specs[0].config["reward"]["goal_light_max"], 1.0)
        print(f"goal circle: {reach:.0f} mm round the lamp")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
