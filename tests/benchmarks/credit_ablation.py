"""What the penalties' and the goals' credit in some states costs or gives On-line PS: an ablation.

Section 15 of ``docs/results/README.md`` found the reverse to be the most likely action of state
81 (nothing near, the lamp not ahead) in most PS runs from the first 1000 steps on, before most
runs have had a goal, and the runs where it leads at the end to have fewer goals; whether the
reverse's lead costs PS its goals was left untested.  This tests it by intervention, on the
experiment's loop and seeds: each ``--condition`` runs the same ``--runs`` x ``--steps`` with
some states *deaf* to one kind of credit, and every condition is compared, run by run (the same
seeds), with the first.

A condition is ``none`` or ``STATES:KIND``:

* ``STATES``: ``all``, or base states and ranges ``S1,A-B,...`` (``0-80``: the lamp-ahead
  states of Table 1); a leading ``~`` takes the complement (``~81``: every base state but
  81).  A state parted from a listed base state is listed too.
* ``/base`` or ``/parted`` after ``STATES`` (``81/parted:both``) keeps only the base states'
  own rows, or only the states parted from them (with ``--method partition``).
* ``KIND``: ``penalties`` (a penalty's credit ``w += r e`` of On-line PS is undone in those
  states' rows, so they learn from the goals alone), ``goals`` (the goals' credit is undone:
  they learn from the penalties alone), or ``both`` (they keep their first weights: w0, as
  Random's would; a state parted while its parent learned starts from the parent's, with
  ``child_weights = 'parent'``).
* Clauses joined by ``+`` make one condition: a row is deaf to a credit when any clause makes
  it so (``~0,81:both+81:goals``: every state but 0 and 81 at w0, and 81 learning from the
  penalties alone).

The robot still earns every reward (the totals count them); only what the learner's weights
keep of them changes, and nothing else in the learner does (its trace, selection and the
partition method are the paper's).  This is a measurement, not a learner option: no condition
is a default or a proposal.  It also counts, by the base state and action of the rule that
earned them, the penalties the robot earned: how often a reverse in 81 meets an obstacle,
against forward and the turns.  From ``tests/benchmarks``:

    ../../.venv/bin/python credit_ablation.py --condition none --condition 81:penalties
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from _machine import cpu_model

from khepera_rt.client import ACTION_NAMES
from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, RunResult, make_specs
from khepera_rt.experiment.stats import ci_half_width

N_BASE = 162
NOTHING_NEAR_DARK = 81
"""The base state y = (0, 0, 0, 0, 1): nothing near, the lamp not ahead."""
KINDS = ("penalties", "goals", "both")
ROWS = ("all", "base", "parted")


@dataclass(frozen=True)
class Condition:
    """Which base states are deaf (``states``), and to which credit (``kind``; None: none);
    ``rows``: their own rows and the states parted from them ('all'), or only one of the two."""

    text: str
    states: frozenset[int]
    kind: str | None
    rows: str = "all"
    clauses: tuple[Condition, ...] = ()
    """The clauses of a ``+``-joined condition (then ``states`` is their union and ``kind`` is
    ``"mixed"``); empty for a single clause."""

    def is_deaf(self, state: int, base: int) -> bool:
        """Whether ``state`` (a base state when ``state == base``, else parted from ``base``)
        is one of this condition's deaf rows."""
        if base not in self.states:
            return False
        return self.rows != ("parted" if state == base else "base")

    def deaf_to(self, reward: float) -> bool:
        """Whether a credit of ``reward`` is undone in this condition's states."""
        if self.clauses:
            return any(c.deaf_to(reward) for c in self.clauses)
        if self.kind is None or reward == 0.0:
            return False
        return self.kind == "both" or (self.kind == "penalties") == (reward < 0)

    def deaf_rows(self, reward: float, parent: Sequence[int]) -> list[int]:
        """The rows (``parent``: each state's base state) whose credit of ``reward`` is undone."""
        clauses = [c for c in (self.clauses or (self,)) if c.deaf_to(reward)]
        return [s for s, base in enumerate(parent) if any(c.is_deaf(s, base) for c in clauses)]


def parse_condition(text: str) -> Condition:
    """``"81:penalties"``, ``"~81:penalties"``, ``"all:both"``, ``"82,84:goals"``,
    ``"~0,81:both+81:goals"`` or ``"none"``, with a clear error that names the part that is
    wrong."""
    text = text.strip()
    if "+" in text:
        clauses = tuple(_parse_clause(part) for part in text.split("+"))
        if any(c.kind is None for c in clauses):
            raise SystemExit(f"--condition {text!r}: 'none' cannot be a clause")
        states = frozenset().union(*(c.states for c in clauses))
        return Condition(text, states, "mixed", "all", clauses)
    return _parse_clause(text)


def _parse_clause(text: str) -> Condition:
    """One ``STATES:KIND`` clause, or ``none`` (see :func:`parse_condition`); an error names
    the clause."""
    text = text.strip()
    if text == "none":
        return Condition(text, frozenset(), None)
    where, sep, kind = text.rpartition(":")
    if not sep or kind not in KINDS:
        raise SystemExit(
            f"--condition {text!r}: not 'none' or STATES:KIND with KIND one of {', '.join(KINDS)}"
        )
    where, slash, rows = where.partition("/")
    if slash and rows not in ROWS[1:]:
        raise SystemExit(f"--condition {text!r}: after '/', 'base' or 'parted', not {rows!r}")
    complement = where.startswith("~")
    listed = where[1:] if complement else where
    if listed == "all":
        states = set(range(N_BASE))
    else:
        states = set()
        for part in listed.split(","):
            first, dash, last = part.partition("-")
            try:
                lo, hi = int(first), int(last if dash else first)
            except ValueError:
                raise SystemExit(
                    f"--condition {text!r}: {part!r} is not a base state or a range A-B"
                ) from None
            for s in (lo, hi):
                if not 0 <= s < N_BASE:
                    raise SystemExit(f"--condition {text!r}: state {s} is not a base state 0-161")
            if hi < lo:
                raise SystemExit(f"--condition {text!r}: the range {part!r} is empty")
            states.update(range(lo, hi + 1))
    if complement:
        states = set(range(N_BASE)) - states
    if not states:
        raise SystemExit(f"--condition {text!r}: no state is left deaf")
    return Condition(text, frozenset(states), kind, rows if slash else "all")


@dataclass
class Tally:
    """One run's counts, by the base state and action of the rule that earned them."""

    uses: np.ndarray = field(default_factory=lambda: np.zeros((N_BASE, 4), dtype=np.int64))
    """Ticks on which the rule's action was taken (the rule a tick's reward is credited to)."""
    uses_parted: np.ndarray = field(default_factory=lambda: np.zeros((N_BASE, 4), dtype=np.int64))
    """Of ``uses``, those taken in a state parted from the base state (``--method partition``)."""
    obstacle: np.ndarray = field(default_factory=lambda: np.zeros((N_BASE, 4), dtype=np.int64))
    turning: np.ndarray = field(default_factory=lambda: np.zeros((N_BASE, 4), dtype=np.int64))


class AblationHooks:
    """:class:`khepera_rt.experiment.batched.LockstepHooks` that wrap each learner's On-line PS
    credit (``w += r e``) so that the condition's states keep their rows as they were, and
    count the penalties by the rule that earned them.

    The learner's privates are read here, as the other diagnosis scripts read them: the
    credit of a tick's reward runs in :meth:`khepera_rt.learn.agent.Agent.step` before the
    agent moves on, so at that moment ``_cur_base`` and ``_prev_action`` are the base state
    and the action of the rule that earned it."""

    def __init__(self, condition: Condition, obstacle_penalty: float, turn_penalty: float):
        self.condition = condition
        self.obstacle_penalty = obstacle_penalty
        self.turn_penalty = turn_penalty
        self.agents: Sequence[Any] = ()
        self.tallies: list[Tally] = []

    def start(self, agents: Sequence[Any]) -> None:
        self.agents = agents
        self.tallies = [Tally() for _ in agents]
        for agent, tally in zip(agents, self.tallies, strict=True):
            ps = agent._ps
            ps.credit = self._wrap(agent, ps, ps.credit, tally)

    def _wrap(
        self, agent: Any, ps: Any, credit: Callable[[float], None], tally: Tally
    ) -> Callable[[float], None]:
        condition = self.condition
        part = agent._part

        def deaf_credit(reward: float) -> None:
            base, action = agent._cur_base, agent._prev_action
            if reward < 0 and base >= 0 and action >= 0:
                if reward == self.obstacle_penalty:
                    tally.obstacle[base, action] += 1
                elif reward == self.turn_penalty:
                    tally.turning[base, action] += 1
            if not condition.deaf_to(reward):
                credit(reward)
                return
            rows = condition.deaf_rows(reward, part.parent[: part.n_states])
            kept = ps._w[rows].copy()
            credit(reward)
            ps._w[rows] = kept

        return deaf_credit

    def before_tick(self, k: int) -> None:
        """Count the rule each robot took on tick ``k - 1`` (-1 right after a goal's reset)."""
        for agent, tally in zip(self.agents, self.tallies, strict=True):
            base, action = agent._cur_base, agent._prev_action
            if base >= 0 and action >= 0:
                tally.uses[base, action] += 1
                if agent._prev_state != base:  # the rule's state was parted from ``base``
                    tally.uses_parted[base, action] += 1

    def after_goal(self, robot: int, k: int) -> None:
        pass


@dataclass
class Outcome:
    """One condition's runs."""

    condition: Condition
    results: list[RunResult]
    tallies: list[Tally]
    p_81: list[list[float]]
    """Eq. 1's probabilities in base state 81 at the end, run by run."""
    ticks_81: list[float]
    """The share of a run's ticks taken in base state 81."""
    seconds: float


def goals_at(result: RunResult, step: int) -> float:
    """The run's goals at ``step`` (its counters every 1000 steps), or at its end."""
    for row in result.at:
        if int(row["step"]) == step:
            return float(row["goals"])
    return float(result.goals)


def mean_ci(xs: Sequence[float], signed: bool = False) -> str:
    """Mean +- the 95 % t half-width (``signed``: the mean with its sign, for a difference)."""
    a = np.asarray(xs, dtype=float)
    half = float(ci_half_width(a)) if len(a) > 1 else float("nan")
    return f"{a.mean():+.2f} +- {half:.2f}" if signed else f"{a.mean():.2f} +- {half:.2f}"


def leading(p: Sequence[float]) -> str:
    """The most likely action's name, or 'none' when all four are equal (w0)."""
    if max(p) - min(p) < 1e-9:
        return "none"
    return ACTION_NAMES[int(np.argmax(p))]


def run_condition(condition: Condition, specs: Sequence[Any], config: Config) -> Outcome:
    hooks = AblationHooks(condition, config.reward.obstacle_penalty, config.reward.turn_penalty)
    t0 = time.perf_counter()
    results = batched.run_batch(specs, hooks=hooks)
    seconds = time.perf_counter() - t0
    p_81 = [list(agent.probabilities(NOTHING_NEAR_DARK)) for agent in hooks.agents]
    ticks = [float(t.uses[NOTHING_NEAR_DARK].sum()) / max(int(t.uses.sum()), 1)
             for t in hooks.tallies]  # fmt: skip
    return Outcome(condition, results, hooks.tallies, p_81, ticks, seconds)


def outcome_lines(outcomes: Sequence[Outcome], steps: int, early: int) -> list[str]:
    """The table of the conditions, each against the first run by run."""
    first = outcomes[0]
    lines = [
        f"condition | goals a run at {early} | at {steps} | total at {steps} | paired "
        f"difference from '{first.condition.text}' in goals at {early} | at {steps} (95 % t "
        "intervals; the same seeds)"
    ]
    base_early = [goals_at(r, early) for r in first.results]
    base_end = [float(r.goals) for r in first.results]
    for o in outcomes:
        early_goals = [goals_at(r, early) for r in o.results]
        end_goals = [float(r.goals) for r in o.results]
        totals = [r.total_reward for r in o.results]
        if o is first:
            diff = "- | -"
        else:
            d_early = [a - b for a, b in zip(early_goals, base_early, strict=True)]
            d_end = [a - b for a, b in zip(end_goals, base_end, strict=True)]
            diff = f"{mean_ci(d_early, True)} | {mean_ci(d_end, True)}"
        a = np.asarray(totals)
        half = float(ci_half_width(a)) if len(a) > 1 else float("nan")
        lines.append(f"  {o.condition.text:>16} | {mean_ci(early_goals)} | {mean_ci(end_goals)} "
                     f"| {a.mean():+.1f} +- {half:.1f} | {diff}")  # fmt: skip
    return lines


def pooled_81(outcome: Outcome, counts: str) -> np.ndarray:
    """One of the :class:`Tally` counts (``"uses"``, ``"obstacle"``, ...) in base state 81,
    by action, summed over the condition's runs."""
    return np.sum([getattr(t, counts)[NOTHING_NEAR_DARK] for t in outcome.tallies], axis=0)


def state_81_lines(outcomes: Sequence[Outcome]) -> list[str]:
    """State 81 at the end, and the penalties earned there, by action."""
    lines = [
        "\nstate 81 at the end: its most likely action (runs) | P(backward | 81), median | the "
        "share of ticks in 81, median"
    ]
    for o in outcomes:
        counts: dict[str, int] = {}
        for p in o.p_81:
            name = leading(p)
            counts[name] = counts.get(name, 0) + 1
        lead = ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
        back = statistics.median(p[1] for p in o.p_81)
        lines.append(f"  {o.condition.text:>16} | {lead} | {back:.2f} | "
                     f"{100 * statistics.median(o.ticks_81):.0f} %")  # fmt: skip
    lines.append(
        "\npenalties earned by a rule in state 81, per 1000 ticks it was taken (all runs pooled): "
        "obstacle, turning; and the rule's share of 81's ticks"
    )
    header = " | ".join(f"{name:>22}" for name in ACTION_NAMES)
    lines.append(f"  {'condition':>16} | {header}")
    for o in outcomes:
        uses, obstacle, turning = (pooled_81(o, c) for c in ("uses", "obstacle", "turning"))
        total = max(int(uses.sum()), 1)
        cells = []
        for a in range(len(ACTION_NAMES)):
            n = max(int(uses[a]), 1)
            cells.append(f"{1000 * obstacle[a] / n:5.1f}, {1000 * turning[a] / n:5.1f} "
                         f"({100 * uses[a] / total:3.0f} %)")  # fmt: skip
        lines.append(f"  {o.condition.text:>16} | " + " | ".join(f"{c:>22}" for c in cells))
    if any(pooled_81(o, "uses_parted").sum() for o in outcomes):
        lines.extend(parted_81_lines(outcomes))
    return lines


def parted_81_lines(outcomes: Sequence[Outcome]) -> list[str]:
    """With partition: each action's share of the ticks in base 81 itself and in the states
    parted from it, apart (all runs pooled)."""
    lines = [
        "\nstate 81's ticks apart (all runs pooled): in base 81 itself | in the states parted "
        "from it, each action's share; and the parted states' share of 81's ticks"
    ]
    header = " ".join(f"{name[:8]:>8}" for name in ACTION_NAMES)
    lines.append(f"  {'condition':>16} | {header} | {header} | parted")
    for o in outcomes:
        uses, parted = pooled_81(o, "uses"), pooled_81(o, "uses_parted")
        own = uses - parted
        cells = []
        for counts in (own, parted):
            n = max(int(counts.sum()), 1)
            cells.append(" ".join(f"{100 * c / n:6.0f} %" for c in counts))
        share = 100 * int(parted.sum()) / max(int(uses.sum()), 1)
        lines.append(f"  {o.condition.text:>16} | {cells[0]} | {cells[1]} | {share:4.0f} %")
    return lines


def top_state_lines(outcome: Outcome, n: int) -> list[str]:
    """The ``n`` base states with the most ticks under ``outcome`` (all runs pooled): each
    one's share of the ticks and of its ticks each action's."""
    uses = np.sum([t.uses for t in outcome.tallies], axis=0)
    total = max(int(uses.sum()), 1)
    lines = [f"\nthe {n} base states with the most ticks under '{outcome.condition.text}' (all "
             f"runs pooled): the share of the ticks | each action's share of the state's "
             f"({', '.join(ACTION_NAMES)})"]  # fmt: skip
    for s in np.argsort(-uses.sum(axis=1), kind="stable")[:n]:
        here = max(int(uses[s].sum()), 1)
        shares = " ".join(f"{100 * u / here:3.0f} %" for u in uses[s])
        lines.append(f"  {int(s):3d}: {100 * uses[s].sum() / total:5.1f} % | {shares}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="default")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--early", type=int, default=5000,
                        help="also read the goals at this step (a multiple of 1000)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default="profit_sharing",
                        choices=("profit_sharing", "partition"))  # fmt: skip
    parser.add_argument("--condition", action="append", default=[], metavar="none|STATES:KIND")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--top-states", type=int, default=0, metavar="N",
                        help="also list the first condition's N busiest base states")  # fmt: skip
    args = parser.parse_args(argv)
    if not 0 <= args.top_states <= N_BASE:
        parser.error(f"--top-states {args.top_states}: 0..{N_BASE}")
    if not args.condition:
        parser.error("give at least one --condition (the first is the reference)")
    if args.runs < 2:
        parser.error(f"--runs {args.runs}: at least 2, for the intervals")
    if args.early % 1000 or not 0 < args.early <= args.steps:
        parser.error(f"--early {args.early}: a multiple of 1000 in 1000..--steps")
    conditions = [parse_condition(c) for c in args.condition]
    sets = dict(s.split("=", 1) for s in args.set)
    config = with_overrides(Config(), {"sim.arena": args.arena, **sets})
    specs = make_specs(ExperimentSpec(runs=args.runs, steps=args.steps, seed=args.seed,
                                      config=config, methods=(args.method,)))  # fmt: skip
    outcomes = [run_condition(c, specs, config) for c in conditions]
    seconds = sum(o.seconds for o in outcomes)
    print(f"# {args.method}, arena {args.arena}, {args.runs} x {args.steps} steps a condition, "
          f"seed {args.seed}, sets {sets or 'none'} ({cpu_model()}, {seconds:.0f} s)")  # fmt: skip
    print("# a deaf state's rows undo one kind of On-line PS's credit; the robot still earns "
          "every reward")  # fmt: skip
    print("\n".join(outcome_lines(outcomes, args.steps, args.early)))
    print("\n".join(state_81_lines(outcomes)))
    if args.top_states:
        print("\n".join(top_state_lines(outcomes[0], args.top_states)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
