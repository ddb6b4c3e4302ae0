"""How many goals, and which, it takes On-line PS to decide a route's states together.

Sections 10 and 14 of ``docs/results/README.md`` found that On-line PS started from a searched
policy in five base states only (a route: in today's default room forward in 0, 81 and 1 and a
right turn in 82 and 84; w0 elsewhere) takes off (+2848.5), while started from it in state 81
alone it does not.  This
measures, in runs of PS from w0 (the experiment's loop and seeds, ``--runs`` x ``--steps``),
whether and when PS itself comes to prefer the route's action in all the route's states at
once, and what the goals do to those states on the way:

* the route is ``--route STATE:ACTION,...`` (the searched policy's choices, read from
  ``policy_search.py --compare``), or ``--states S1,S2`` with ``--load mu.npy`` (each state's
  most likely action in ``softmax(mu)``);
* a state is *decided* while Eq. 1 gives its route action a probability of at least
  ``--threshold`` (default 0.5: more likely than the other three together); the route is
  decided together at the first goal after which every route state is;
* for every goal, which route states its credit reached (the trace held a rule there), and
  whether the largest credit there went to the route's action;
* the goal rate, per 1000 steps, before and after the route is decided together;
* for every goal, the rule that left state 81 (nothing near, the lamp not ahead) for the last
  time, and where it led: the lesson a goal gives 81 (section 15), how often it repeats the
  goal before's, and the runs grouped by their first one;
* state 81 at the end: Eq. 1's probabilities there and, with ``--method partition``, in the
  states parted from it, weighted by the run's ticks in each; and base state 81's weights
  split into the goals' and the penalties' parts.  ``--method random`` reads Random Search's
  exits, a property of the room.

Nothing here is a default of the learner or the room, and nothing is tuned: it reads what PS
does.  From ``tests/benchmarks``:

    ../../.venv/bin/python route_decided.py --arena default \\
        --route 0:forward,81:forward,1:forward,82:turn_right,84:turn_right
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from _machine import cpu_model

from khepera_rt.client import ACTION_NAMES
from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, make_specs
from khepera_rt.experiment.stats import ci_half_width
from khepera_rt.learn.profit_sharing import boltzmann_probabilities

N_BASE = 162
LAMP_NOT_AHEAD = 81
"""Base states from here on have Table 1's y5 = 1: the front light pair reads 400 or more."""
NOTHING_NEAR_DARK = 81
"""The base state y = (0, 0, 0, 0, 1): nothing near, the lamp not ahead (by Table 1's
numbering, the first of the lamp-not-ahead states)."""
GOAL_NUMBERS = (1, 2, 3, 5, 10, 20, 40)
"""The goals after which the route's probabilities are printed."""


@dataclass
class Goal:
    """One goal of a run: its tick, the route's P(action | state) right after its credit,
    and for each route state what its credit there did (None: it did not reach the state;
    True: its largest credit there went to the route's action)."""

    tick: int
    p_route: list[float]
    toward: list[bool | None]
    top: list[float] = field(default_factory=list)
    """For each route state, the largest credit this goal gave a rule there (weight units)."""
    gain: list[float] = field(default_factory=list)
    """For each route state, this goal's :func:`margin` of its credit there."""
    since: list[int | None] = field(default_factory=list)
    """For each route state, the ticks from the robot's last tick there to the goal's action
    (0: the goal was reached from it), None if the episode never went there."""
    lamp_ahead: int = 0
    """The ticks the lamp had been ahead (base states 0-80, Table 1's y5 = 0) without a break
    up to the goal's action; the episode's whole length if it never was not."""
    whole_episode: bool = False
    """The lamp was ahead on every tick of the episode."""
    after_81: tuple[int, int, int] | None = None
    """Between the robot's last tick in state 81 (nothing near, the lamp not ahead) and the
    goal's action: the ticks with the lamp ahead (base states 0-80), the ticks in the other
    lamp-not-ahead states (82-161), and how many times the lamp came into view; None if the
    episode never was in 81."""
    exit_81: tuple[int, int] | None = None
    """The robot's last tick in state 81 before the goal: the action it took there and the
    base state that action led to (-1: it reached the goal); None if the episode never was
    in 81."""
    credit_81: int | None = None
    """The action of the rule in state 81 that this goal's credit raised most, None if it
    reached no rule there."""


@dataclass
class RunRecord:
    goals: list[Goal] = field(default_factory=list)
    p_end: list[float] = field(default_factory=list)
    goal_credit: np.ndarray | None = None
    """The sum of the goals' credits to the base states' rules (162 x 4), weight units."""
    w_end: np.ndarray | None = None
    """The base states' weights at the end: ``w_end - w0 - goal_credit`` is what the
    penalties (obstacle and turning) did to them."""
    ticks_81: dict[int, int] = field(default_factory=dict)
    """The ticks the robot spent in state 81, by the learner's state: 81 itself, or one of
    the states the partition method parted from it."""
    p_81: dict[int, list[float]] = field(default_factory=dict)
    """Eq. 1's probabilities at the end in 81 and in each state parted from it."""


def margin(w: np.ndarray, action: int) -> float:
    """``w(s, a) - mean of w(s, b) over the other three b``: linear in ``w``, so the margin at
    the end splits exactly into what the goals and what the penalties gave."""
    others = [b for b in range(len(w)) if b != action]
    return float(w[action] - np.mean(w[others]))


class RouteHooks:
    """:class:`khepera_rt.experiment.batched.LockstepHooks` that read the learners at each
    goal (after its credit, before the robot is put back)."""

    def __init__(self, route: Sequence[tuple[int, int]]) -> None:
        self.route = list(route)
        self.agents: Sequence[Any] = ()
        self.records: list[RunRecord] = []
        # per robot, within the current episode: the last tick in each route state, the last
        # tick with the lamp not ahead, the episode's first tick (-1: none yet)
        self._last_in: list[list[int]] = []
        self._last_dark: list[int] = []
        self._start: list[int] = []
        # per robot, since its last tick in state 81: [lamp-ahead ticks, other dark ticks,
        # times the lamp came into view], None before it was in 81 in this episode
        self._since_81: list[list[int] | None] = []
        self._was_dark: list[bool] = []
        # per robot: [action, next base state or -1 until seen] of its last tick in 81
        self._exit_81: list[list[int] | None] = []

    def start(self, agents: Sequence[Any]) -> None:
        self.agents = agents
        self.records = [RunRecord() for _ in agents]
        self._last_in = [[-1] * len(self.route) for _ in agents]
        self._last_dark = [-1] * len(agents)
        self._start = [-1] * len(agents)
        self._since_81 = [None] * len(agents)
        self._was_dark = [True] * len(agents)
        self._exit_81 = [None] * len(agents)

    def before_tick(self, k: int) -> None:
        """Note where each robot acted on tick ``k - 1``.  The learner's current base state
        is private to :class:`khepera_rt.learn.agent.Agent` (read here, as the diagnosis
        scripts read it); it is -1 right after a goal's reset, where an episode starts.  So
        is the action it took there (``_prev_action``)."""
        states = [s for s, _ in self.route]
        for i, agent in enumerate(self.agents):
            base = agent._cur_base
            if base < 0:
                self._last_in[i] = [-1] * len(states)
                self._last_dark[i] = -1
                self._start[i] = -1
                self._since_81[i] = None
                self._was_dark[i] = True
                self._exit_81[i] = None
                continue
            exit_81 = self._exit_81[i]
            if base == NOTHING_NEAR_DARK:
                self._exit_81[i] = [agent._prev_action, -1]
                ticks = self.records[i].ticks_81
                ticks[agent._cur_state] = ticks.get(agent._cur_state, 0) + 1
            elif exit_81 is not None and exit_81[1] < 0:
                exit_81[1] = base
            if self._start[i] < 0:
                self._start[i] = k - 1
            if base in states:
                self._last_in[i][states.index(base)] = k - 1
            dark = base >= LAMP_NOT_AHEAD
            if dark:
                self._last_dark[i] = k - 1
            tally = self._since_81[i]
            if base == NOTHING_NEAR_DARK:
                self._since_81[i] = [0, 0, 0]
            elif tally is not None:
                if dark:
                    tally[1] += 1
                else:
                    tally[0] += 1
                    tally[2] += self._was_dark[i]
            self._was_dark[i] = dark

    def p_route(self, robot: int) -> list[float]:
        agent = self.agents[robot]
        return [agent.probabilities(s)[a] for s, a in self.route]

    def after_goal(self, robot: int, k: int) -> None:
        credit = self.agents[robot].last_goal_credit
        record = self.records[robot]
        if credit is not None:
            # last_goal_credit holds the base states' rows only (Table 1's 162)
            record.goal_credit = credit.copy() if record.goal_credit is None else (
                record.goal_credit + credit)  # fmt: skip
        toward: list[bool | None] = []
        top, gain = [], []
        for s, a in self.route:
            row = np.zeros(4) if credit is None else credit[s]
            top.append(float(row.max()))
            gain.append(margin(row, a))
            toward.append(None if not np.any(row > 0) else bool(int(np.argmax(row)) == a))
        # the goal's action was taken on tick k - 1 (its reward is read on tick k)
        acted = k - 1
        since = [None if t < 0 else acted - t for t in self._last_in[robot]]
        dark = self._last_dark[robot]
        whole = dark < 0
        ahead = acted - self._start[robot] + 1 if whole else acted - dark
        tally = self._since_81[robot]
        after_81 = None if tally is None else (tally[0], tally[1], tally[2])
        left = self._exit_81[robot]
        exit_81 = None if left is None else (left[0], left[1])
        row_81 = None if credit is None else credit[NOTHING_NEAR_DARK]
        credit_81 = None if row_81 is None or not np.any(row_81 > 0) else int(np.argmax(row_81))
        record.goals.append(
            Goal(k + 1, self.p_route(robot), toward, top, gain, since, ahead, whole, after_81,
                 exit_81, credit_81)
        )  # fmt: skip

    def finish(self) -> None:
        for i, record in enumerate(self.records):
            record.p_end = self.p_route(i)
            record.w_end = np.array(self.agents[i].weights[:N_BASE], dtype=float)
            agent = self.agents[i]
            parent = agent.parent
            record.p_81 = {
                s: agent.probabilities(s)
                for s in range(agent.n_states)
                if s == NOTHING_NEAR_DARK or parent[s] == NOTHING_NEAR_DARK
            }


def parse_route(text: str, flag: str = "--route") -> list[tuple[int, int]]:
    """``"0:forward,81:turn_right"`` -> ``[(0, 0), (81, 2)]``, with a clear error that names
    ``flag``."""
    route = []
    for item in text.split(","):
        state, sep, action = item.strip().partition(":")
        if not sep or not state.isdigit() or action not in ACTION_NAMES:
            raise SystemExit(
                f"{flag}: {item!r} is not STATE:ACTION with ACTION one of {ACTION_NAMES}"
            )
        if not 0 <= int(state) < N_BASE:
            raise SystemExit(f"{flag}: state {state} is not a base state 0..161")
        route.append((int(state), ACTION_NAMES.index(action)))
    return route


def decided_at(goals: list[Goal], threshold: float) -> int | None:
    """The 1-based goal after which every route state was decided, None if none was."""
    for n, g in enumerate(goals, 1):
        if min(g.p_route) >= threshold:
            return n
    return None


def last_decided(goals: list[Goal], threshold: float) -> int | None:
    """At the route's deciding goal, the route index of the state that was decided last (the
    one still under ``threshold`` after the goal before); None if the route was never
    decided together, or was decided at the first goal."""
    n = decided_at(goals, threshold)
    if n is None or n == 1:
        return None
    before = goals[n - 2].p_route
    under = [j for j, p in enumerate(before) if p < threshold]
    return under[0] if len(under) == 1 else -1


EXIT_KINDS = ("the goal", "the lamp ahead (0-80)", "something near (82-161)")
"""Where the rule that left state 81 can lead (:func:`exit_kind`)."""


def exit_kind(next_base: int) -> str:
    """Where the rule that left state 81 led: the goal, the lamp ahead, or something near."""
    if next_base < 0:
        return EXIT_KINDS[0]
    return EXIT_KINDS[1] if next_base < LAMP_NOT_AHEAD else EXIT_KINDS[2]


def exit_81_lines(records: Sequence[RunRecord], tau: float) -> list[str]:
    """The rule that left state 81 for the last time before each goal, and what it taught.

    The replacing and loop-free traces (whether decayed every tick or at a rule change) give
    the rule last taken in a state the largest credit there, so a goal teaches state 81 the
    action that left it last (an accumulating trace need not); this counts which action that
    was, whether the goal's credit agreed, and how a run's first such lesson goes with the
    run."""
    names = ACTION_NAMES
    goals = [g for r in records for g in r.goals if g.exit_81 is not None]
    if not goals:
        return ["the episodes of the goals never went through state 81"]
    table = Counter((g.exit_81[0], exit_kind(g.exit_81[1])) for g in goals if g.exit_81)
    lines = [f"the rule that left state 81 for the last time before a goal, over {len(goals)} "
             f"goals whose episode went there: the action -> where it led (goals)"]  # fmt: skip
    lines.append("  " + " " * 11 + " | ".join(f"{k:>23}" for k in EXIT_KINDS))
    for a, name in enumerate(names):
        lines.append(f"  {name:>10} " + " | ".join(f"{table[(a, k)]:23d}" for k in EXIT_KINDS))
    credited = [g for g in goals if g.credit_81 is not None]
    agree = sum(g.exit_81 is not None and g.credit_81 == g.exit_81[0] for g in credited)
    lines.append(f"the goal's largest credit in state 81 went to that action in {agree} of "
                 f"{len(credited)} goals")  # fmt: skip
    pairs = same = 0
    per_run = []
    for r in records:
        exits = [g.exit_81[0] for g in r.goals if g.exit_81 is not None]
        n_pairs = max(len(exits) - 1, 0)
        n_same = sum(x == y for x, y in itertools.pairwise(exits))
        pairs += n_pairs
        same += n_same
        if n_pairs >= 2:
            per_run.append(n_same / n_pairs)
    lines.append(f"a goal left 81 by the same action as the run's goal before it (both through "
                 f"81) in {same} of {pairs} pairs")  # fmt: skip
    if per_run:
        lines.append(f"  per run, over the {len(per_run)} runs with 2 such pairs or more: the "
                     f"share of repeats median {statistics.median(per_run):.2f} "
                     f"[{min(per_run):.2f}, {max(per_run):.2f}]")  # fmt: skip
    by_first: dict[str, list[RunRecord]] = {}
    for r in records:
        first = next((g for g in r.goals if g.exit_81 is not None), None)
        if first is not None and first.exit_81 is not None:
            by_first.setdefault(names[first.exit_81[0]], []).append(r)
    lines.append("runs by the action that left 81 before their first goal through it: runs | "
                 "goals a run, median [range] | P(forward | 81) at the end, median; runs >= 0.5")
    for name in names:
        runs = by_first.get(name, [])
        if not runs:
            continue
        got = [len(r.goals) for r in runs]
        p81 = [boltzmann_probabilities(list(r.w_end[NOTHING_NEAR_DARK]), tau)[0]
               for r in runs if r.w_end is not None]
        lines.append(f"  {name:>10}: {len(runs):3d} | {statistics.median(got):.1f} "
                     f"[{min(got)}, {max(got)}] | {statistics.median(p81):.2f}; "
                     f"{sum(p >= 0.5 for p in p81)}")  # fmt: skip
    return lines


def weighted_p_81(record: RunRecord) -> np.ndarray | None:
    """Eq. 1's probabilities at the end in state 81 and the states parted from it, weighted by
    the run's ticks in each; None if the run was never in 81."""
    total = sum(record.ticks_81.values())
    if total == 0:
        return None
    p = np.zeros(len(ACTION_NAMES))
    for s, n in record.ticks_81.items():
        p += n * np.asarray(record.p_81[s])  # every state the robot was in, read at the end
    return p / total


def leading_action(p: np.ndarray) -> int | None:
    """The most likely action, None when all are equally likely (Random Search, or w0)."""
    return None if float(p.max() - p.min()) < 1e-9 else int(np.argmax(p))


def reverse_led_lines(records: Sequence[RunRecord]) -> list[str]:
    """The runs whose state 81 leads with the reverse at the end (tick-weighted), against the
    others: their goals."""
    led: list[int] = []
    other: list[int] = []
    for r in records:
        w = weighted_p_81(r)
        top = None if w is None else leading_action(w)
        if top is not None:
            (led if top == ACTION_NAMES.index("backward") else other).append(len(r.goals))
    parts = []
    for label, goals in (("the reverse leads in 81", led), ("another action leads", other)):
        if goals:
            parts.append(f"{label}: {len(goals)} runs, goals a run median "
                         f"{statistics.median(goals):.1f} [{min(goals)}, {max(goals)}], "
                         f"{sum(g == 0 for g in goals)} without a goal")  # fmt: skip
    return ["  runs by state 81's most likely action at the end (tick-weighted): "
            + "; ".join(parts)] if parts else []


def state_81_lines(records: Sequence[RunRecord], w0: float) -> list[str]:
    """State 81 at the end with the states parted from it, weighted by the ticks in each:
    what the robot does in 81 when its learner has parted it; and base state 81's own weights
    at the end, split into what the goals and what the penalties did to each action."""
    weighted = [w for r in records if (w := weighted_p_81(r)) is not None]
    parted = [len(r.p_81) - 1 for r in records]
    share = [
        sum(n for s, n in r.ticks_81.items() if s != NOTHING_NEAR_DARK) / t
        for r in records
        if (t := sum(r.ticks_81.values())) > 0
    ]
    in_parted = statistics.median(share or [0.0])
    lines = [f"state 81 and the states parted from it, at the end: parted states of 81 a run "
             f"median {statistics.median(parted)} [{min(parted)}, {max(parted)}]; the share of "
             f"the ticks in 81 spent in them median {in_parted:.2f}"]  # fmt: skip
    if weighted:
        cols = np.array(weighted)
        top = Counter(leading_action(w) for w in weighted)
        lines.append("  P(action) at the end in 81 and its parted states, weighted by the run's "
                     "ticks in each, median of "
                     f"{len(weighted)} runs: " + ", ".join(
                         f"{name} {statistics.median(cols[:, a]):.2f}"
                         for a, name in enumerate(ACTION_NAMES)))  # fmt: skip
        lines.append("  the most likely action so weighted, runs: " + ", ".join(
            f"{ACTION_NAMES[a]} {top[a]}" for a in range(len(ACTION_NAMES)))
            + (f", none (all equally likely) {top[None]}" if top[None] else ""))  # fmt: skip
        lines.extend(reverse_led_lines(records))
    ended = [r for r in records if r.w_end is not None]
    if ended:
        goals = [np.zeros(len(ACTION_NAMES)) if r.goal_credit is None
                 else r.goal_credit[NOTHING_NEAR_DARK] for r in ended]  # fmt: skip
        penalties = [np.asarray(r.w_end)[NOTHING_NEAR_DARK] - w0 - g
                     for r, g in zip(ended, goals, strict=True)]  # fmt: skip
        for label, parts in (("the goals", goals), ("the penalties", penalties)):
            cols = np.array(parts)
            lines.append(f"  base state 81's weights at the end, what {label} did to each, "
                         f"median of {len(ended)} runs: " + ", ".join(
                             f"{name} {statistics.median(cols[:, a]):+.1f}"
                             for a, name in enumerate(ACTION_NAMES)))  # fmt: skip
        least = Counter(int(np.argmax(pen)) for pen in penalties)
        lines.append("  runs in which the penalties took the least from each action there: "
                     + ", ".join(f"{name} {least[a]}" for a, name in enumerate(ACTION_NAMES)))
    return lines


def rate(goals: int, ticks: int) -> float:
    return 1000.0 * goals / ticks if ticks > 0 else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="default")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default="profit_sharing",
                        choices=("profit_sharing", "partition", "random"))  # fmt: skip
    parser.add_argument("--route", default="", metavar="STATE:ACTION,...")
    parser.add_argument("--states", default="", metavar="S1,S2,...",
                        help="with --load: the route's states, their actions from mu")  # fmt: skip
    parser.add_argument("--load", default=None, help="mu (162 x 4) .npy of policy_search.py")
    parser.add_argument("--threshold", type=float, default=0.5)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args(argv)
    if args.route:
        route = parse_route(args.route)
    elif args.states and args.load:
        mu = np.load(args.load)
        if mu.shape != (N_BASE, len(ACTION_NAMES)):
            parser.error(f"--load {args.load}: mu has shape {mu.shape}, not (162, 4)")
        states = parse_route(
            ",".join(f"{s.strip()}:forward" for s in args.states.split(",")), "--states"
        )
        route = [(s, int(np.argmax(mu[s]))) for s, _ in states]
    else:
        parser.error("give --route, or --states with --load")
    if not 0 < args.threshold < 1:
        parser.error(f"--threshold {args.threshold} is not in (0, 1)")
    sets = dict(s.split("=", 1) for s in args.set)
    config = with_overrides(Config(), {"sim.arena": args.arena, **sets})
    specs = make_specs(ExperimentSpec(runs=args.runs, steps=args.steps, seed=args.seed,
                                      config=config, methods=(args.method,)))  # fmt: skip
    hooks = RouteHooks(route)
    t0 = time.perf_counter()
    results = batched.run_batch(specs, hooks=hooks)
    hooks.finish()
    seconds = time.perf_counter() - t0
    names = [f"{s}:{ACTION_NAMES[a]}" for s, a in route]
    th = args.threshold
    print(f"# {args.method} from w0, arena {args.arena}, {args.runs} x {args.steps} steps, "
          f"seed {args.seed}, sets {sets or 'none'} ({cpu_model()}, {seconds:.0f} s)")  # fmt: skip
    print(f"# the route: {', '.join(names)}; a state is decided while P(route action) >= {th}")
    records = hooks.records
    all_goals = [g for r in records for g in r.goals]
    per_run = np.array([r.goals for r in results], dtype=float)
    half = float(ci_half_width(per_run)) if len(per_run) > 1 else float("nan")
    print(f"\ngoals a run {per_run.mean():.2f} +- {half:.2f} (95 % t interval; "
          f"{len(all_goals)} goals in all)")  # fmt: skip
    print("\nper route state: goals whose credit reached it | of those, the largest credit "
          "to the route action | a goal's largest credit there, median (tau ln 10, which "
          "makes a rule ten times as likely) | a goal's margin there (the route action "
          "against the others' mean), median [quartiles] | P(route action) at the end: "
          "median, runs >= threshold")  # fmt: skip
    for j, name in enumerate(names):
        reached = [g for g in all_goals if g.toward[j] is not None]
        ends = [r.p_end[j] for r in records]
        tops = [g.top[j] for g in reached] or [0.0]
        q1, q2, q3 = np.percentile([g.gain[j] for g in reached] or [0.0], [25, 50, 75])
        print(f"  {name:>15}: {len(reached):4d} of {len(all_goals)} | "
              f"{sum(bool(g.toward[j]) for g in reached):4d} | "
              f"{statistics.median(tops):6.1f} ({config.learner.tau * math.log(10):.1f}) | "
              f"{q2:+6.1f} [{q1:+.1f}, {q3:+.1f}] | {statistics.median(ends):.2f}, "
              f"{sum(p >= th for p in ends)} of {len(records)}")  # fmt: skip
    print("ticks from the robot's last tick in the state to the goal's action (counted), "
          "median [quartiles] over the goals whose episode went there:")  # fmt: skip
    counted = []
    for j, name in enumerate(names):
        ago = [t for g in all_goals if (t := g.since[j]) is not None]
        if ago:
            q1, q2, q3 = np.percentile(ago, [25, 50, 75])
            counted.append(f"{name} {q2:.0f} [{q1:.0f}, {q3:.0f}] ({len(ago)} goals)")
        else:
            counted.append(f"{name} -")
    print("  " + "; ".join(counted))
    if all_goals:
        ahead = [g.lamp_ahead for g in all_goals]
        q1, q2, q3 = np.percentile(ahead, [25, 50, 75])
        whole = sum(g.whole_episode for g in all_goals)
        print(f"the lamp ahead without a break up to the goal's action (base states 0-80): "
              f"median {q2:.0f} ticks [{q1:.0f}, {q3:.0f}]; on the whole episode in {whole} "
              f"of {len(all_goals)} goals")  # fmt: skip
        tallies = [g.after_81 for g in all_goals if g.after_81 is not None]
        if tallies:
            cols = [np.percentile([t[c] for t in tallies], [25, 50, 75]) for c in range(3)]
            parts = [f"{q[1]:.0f} [{q[0]:.0f}, {q[2]:.0f}]" for q in cols]
            print(f"from the robot's last tick in state 81 to the goal's action, median "
                  f"[quartiles] over {len(tallies)} goals: ticks with the lamp ahead "
                  f"{parts[0]}, ticks in the other lamp-not-ahead states (82-161) {parts[1]}, "
                  f"times the lamp came into view {parts[2]}")  # fmt: skip
    print()
    print("\n".join(exit_81_lines(records, config.learner.tau)))
    print("\n".join(state_81_lines(records, config.learner.w0)))
    w0 = config.learner.w0
    print("\nthe margin w(s, route action) - mean w(s, other actions) at the end, median of the "
          "runs: all | what the goals gave | what the penalties gave (weight units; tau = "
          f"{config.learner.tau:g})")  # fmt: skip
    for name, (s, a) in zip(names, route, strict=True):
        total, goals, penalties = [], [], []
        for r in records:
            assert r.w_end is not None
            g = np.zeros(4) if r.goal_credit is None else r.goal_credit[s]
            total.append(margin(r.w_end[s], a))
            goals.append(margin(g, a))
            penalties.append(margin(r.w_end[s] - w0 - g, a))
        medians = [statistics.median(xs) for xs in (total, goals, penalties)]
        print(f"  {name:>15}: " + " | ".join(f"{m:+8.1f}" for m in medians))
    print("\nP(route action) right after goal n, median over the runs with n goals or more:")
    print("   n runs | " + " ".join(f"{name:>15}" for name in names))
    for n in GOAL_NUMBERS:
        rows = [r.goals[n - 1].p_route for r in records if len(r.goals) >= n]
        if rows:
            cells = " ".join(f"{statistics.median(col):15.2f}" for col in zip(*rows, strict=True))
            print(f"{n:4d} {len(rows):4d} | {cells}")
    # run index -> the goal number at which its route was decided together
    decided = {i: m for i, r in enumerate(records) if (m := decided_at(r.goals, th)) is not None}
    print(f"\nruns in which the route was decided together at some goal: {len(decided)} of "
          f"{len(records)}")  # fmt: skip
    if decided:
        ns = list(decided.values())
        ticks = [records[i].goals[n - 1].tick for i, n in decided.items()]
        print(f"  at goal number: median {statistics.median(ns)}, range {min(ns)}-{max(ns)}; "
              f"at tick: median {statistics.median(ticks):.0f}")  # fmt: skip
        last = Counter(last_decided(records[i].goals, th) for i in decided)
        label = {None: "all at the first goal", -1: "several at once"}
        print("  the state decided last: " + ", ".join(
            f"{label[k] if k is None or k < 0 else names[k]}: {v}"
            for k, v in last.most_common()))  # fmt: skip
        still = sum(min(records[i].p_end) >= th for i in decided)
        print(f"  still decided together at the end: {still} of {len(decided)}")
    print("\ngoal rate a 1000 steps (per run, then the median): before the route was decided | "
          "after it; runs never decided: the whole run")  # fmt: skip
    before, after = [], []
    for i, n in decided.items():
        tick = records[i].goals[n - 1].tick
        before.append(rate(n, tick))
        after.append(rate(len(records[i].goals) - n, args.steps - tick))
    never = [rate(len(r.goals), args.steps) for i, r in enumerate(records) if i not in decided]
    if decided:
        print(f"  decided runs: {statistics.median(before):.2f} | {statistics.median(after):.2f}")
    if never:
        print(f"  never decided: {statistics.median(never):.2f} ({len(never)} runs)")
    print("\nrun goals | goal at which the route was decided (tick) | P(route action) at the end")
    for i, (r, res) in enumerate(zip(records, results, strict=True)):
        got = decided.get(i)
        at = "-" if got is None else f"{got} ({r.goals[got - 1].tick})"
        print(f"{i:3d} {res.goals:5d} | {at:>14} | " + " ".join(f"{p:.2f}" for p in r.p_end))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
