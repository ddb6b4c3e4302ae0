"""How long the robot stays at the same place turning, and how much of it the turning penalty sees.

Section 17.4 of ``docs/results/README.md`` found that state 81's learning costs PS goals, and
that learning from the penalties there makes the reverse lead.  The reverse at 1 pulse / 10 ms
moves the robot 0.8 mm an action, and under the turning penalty's reading (``turn_rule``) any
action that is not a turn ends a run of turns.  So a robot that turns, reverses a hair, and
turns again stays at the same place without paying for "keep turning at the same place".  This
script measures how often that happens, on the experiment's loop and seeds, with the
conditions of ``credit_ablation.py`` (``none`` is PS as it is, ``all:both`` the robot that
never learns, as Random's):

* a *spell* is a maximal run of actions that are not forward (turns and reverses): the robot
  ends it where it began, give or take 0.8 mm a reverse;
* ``turns past the run length``: in each spell, the turns after its ``turn_run_length``-th
  turn (8 by default), counted whatever reverses lie between them; ``paid``: the share of
  those that earned the turning penalty.  Under ``turn_rule = "either"`` a reverse starts the
  count again, so the rest are turns at the same place that the penalty does not see;
* the same for the spells that begin in base state 81 (nothing near, the lamp not ahead).

Nothing here changes the learner or the reward; it counts.  From ``tests/benchmarks``:

    ../../.venv/bin/python still_spells.py --runs 40 --condition none --condition 81:both \\
        --condition all:both > ../../docs/results/still_spells/default.txt
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from _machine import cpu_model
from credit_ablation import NOTHING_NEAR_DARK, AblationHooks, Condition, parse_condition

from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, make_specs
from khepera_rt.task import BACKWARD_ACTION, TURN_ACTIONS


@dataclass
class Spells:
    """One run's spells, pooled; ``[all, those begun in 81]`` in each pair."""

    spells: list[int] = field(default_factory=lambda: [0, 0])
    ticks: list[int] = field(default_factory=lambda: [0, 0])
    """Ticks in spells with more than ``turn_run_length`` turns."""
    past: list[int] = field(default_factory=lambda: [0, 0])
    """Turns past the run length within their spell."""
    paid: list[int] = field(default_factory=lambda: [0, 0])
    """Turning penalties earned within spells (each one on a turn past a run length)."""
    lengths: list[int] = field(default_factory=list)
    """Each long spell's ticks (spells with more than ``turn_run_length`` turns)."""


class SpellHooks(AblationHooks):
    """:class:`credit_ablation.AblationHooks` that also follow each robot's spells."""

    def __init__(self, condition: Condition, config: Config) -> None:
        super().__init__(condition, config.reward.obstacle_penalty, config.reward.turn_penalty)
        self.run_length = config.reward.turn_run_length
        self.spells: list[Spells] = []

    def start(self, agents: Sequence[Any]) -> None:
        super().start(agents)
        n = len(agents)
        self.spells = [Spells() for _ in range(n)]
        self._ticks = [0] * n
        self._turns = [0] * n
        self._in_81 = [False] * n
        self._paid_before = [0] * n

    def before_tick(self, k: int) -> None:
        super().before_tick(k)
        for i, agent in enumerate(self.agents):
            action = agent._prev_action
            if action in TURN_ACTIONS or action == BACKWARD_ACTION:
                if self._ticks[i] == 0:
                    self._in_81[i] = agent._cur_base == NOTHING_NEAR_DARK
                    # the tally holds every reward up to the spell's first action, whose own
                    # is credited on the next step (a forward before it earns no turning one)
                    self._paid_before[i] = self._paid(i)
                self._ticks[i] += 1
                self._turns[i] += action in TURN_ACTIONS
            elif self._ticks[i]:
                self._close(i)

    def _paid(self, i: int) -> int:
        """Robot ``i``'s turning penalties so far, credited."""
        return int(self.tallies[i].turning.sum())

    def _close(self, i: int) -> None:
        """End robot ``i``'s spell (a forward, or a goal's reset) and count it."""
        ticks, turns = self._ticks[i], self._turns[i]
        if ticks:
            s = self.spells[i]
            paid = self._paid(i) - self._paid_before[i]
            for j in (0, 1) if self._in_81[i] else (0,):
                s.spells[j] += 1
                s.paid[j] += paid
                if turns > self.run_length:
                    s.ticks[j] += ticks
                    s.past[j] += turns - self.run_length
            if turns > self.run_length:
                s.lengths.append(ticks)
        self._ticks[i] = self._turns[i] = 0


def share(a: int, b: int) -> str:
    return f"{100 * a / b:.0f} %" if b else "-"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--arena", default="default")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--condition", action="append", default=[], metavar="none|STATES:KIND")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args(argv)
    if not args.condition:
        parser.error("give at least one --condition")
    sets = dict(s.split("=", 1) for s in args.set)
    config = with_overrides(Config(), {"sim.arena": args.arena, **sets})
    specs = make_specs(ExperimentSpec(runs=args.runs, steps=args.steps, seed=args.seed,
                                      config=config, methods=("profit_sharing",)))  # fmt: skip
    rows = []
    started = time.perf_counter()
    for text in args.condition:
        hooks = SpellHooks(parse_condition(text), config)
        results = batched.run_batch(specs, hooks=hooks)
        rows.append((text, results, hooks.spells))
    seconds = time.perf_counter() - started
    n = config.reward.turn_run_length
    print(f"# profit_sharing, arena {args.arena}, {args.runs} x {args.steps} steps a condition,"
          f" seed {args.seed}, sets {sets or 'none'}, turn_rule {config.reward.turn_rule},"
          f" turn_run_length {n} ({cpu_model()}, {seconds:.0f} s)")  # fmt: skip
    print(f"# a spell: consecutive actions that are not forward; long: more than {n} turns in it")
    print(
        "condition | goals a run | spells a run | long spells a run | ticks in long spells a run"
        f" | their median length | turns past the {n}th of a spell, a run | paid"
        " | of those, in spells begun in 81: turns past, a run | paid"
    )
    for text, results, spells in rows:
        runs = len(results)
        goals = statistics.mean(r.goals for r in results)
        count = sum(s.spells[0] for s in spells) / runs
        long_ = sum(len(s.lengths) for s in spells) / runs
        ticks = sum(s.ticks[0] for s in spells) / runs
        lengths = [t for s in spells for t in s.lengths]
        med = statistics.median(lengths) if lengths else 0
        past = [sum(s.past[j] for s in spells) for j in (0, 1)]
        paid = [sum(s.paid[j] for s in spells) for j in (0, 1)]
        print(
            f"{text} | {goals:.2f} | {count:.0f} | {long_:.1f} | {ticks:.0f} | {med:g}"
            f" | {past[0] / runs:.1f} | {share(paid[0], past[0])}"
            f" | {past[1] / runs:.1f} | {share(paid[1], past[1])}"
        )
    # every turning penalty falls in a spell (a turn is never forward): a check on the count
    for text, results, spells in rows:
        paid_all = sum(s.paid[0] for s in spells)
        earned = sum(r.turn_penalties for r in results)
        if paid_all > earned:
            raise SystemExit(f"{text}: {paid_all} penalties in spells, {earned} earned")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
