"""Whether a run's first lesson in state 81 sets what the goals' credit there costs, run by run.

Section 18.5 of ``docs/results/README.md`` found that state 81 (nothing near, the lamp not
ahead) kept deaf to the goals' credit gives On-line PS more goals at 5000 steps (+0.42 +- 0.28
over 160 runs), while by then most goals leave 81 by forward into something near, the lesson
worth having (section 15.2).  A goal teaches 81 the rule that left it last (section 15.1).
This reads, run by run, whether the cost comes with the run's *first* such lesson:

* every run is run twice on the experiment's loop and seeds, once as it is (``none``) and once
  under ``--condition`` (default ``81:goals``, as in ``credit_ablation.py``);
* the first lesson is read on the first: the first goal whose episode went through state 81,
  the action the robot took on its last tick there, and where that action led;
* until that goal the two runs are the same run (the condition undoes only credit that reaches
  81, and no goal's credit does before it), so the first lesson is the same in both, a
  property of the run before the two differ.  That is checked: every run whose first lesson
  comes after step S has the same goals at S under both;
* the paired differences (the condition's goals minus the first's) are then grouped by the
  first lesson's action, where it led, and when it came.

With ``--by-exit`` it then tests the lessons by intervention, since after the first lesson
the two runs differ and later lessons are no longer a property of the run: three more
conditions keep state 81 deaf to the goals whose episode left 81 last by forward, by a turn
(either), or by a reverse, and learning from every other goal and every penalty as it is.
Each is paired with ``none`` and with ``--condition``.

With ``--method partition`` the runs are PS with the State Partition Method, and "state 81"
is base state 81 with every state parted from it: a lesson is the rule that left one of them
last, and the conditions undo the credit in all of their rows.  The script then also reads
whether the parted states *separate* the kinds of lesson (forward, a turn, a reverse): for each
run, the lessons are grouped by the learner state they were taken in, and the share of each
state's lessons that are of its most common kind (weighted by lessons, over the states with
two or more) is set against the same share with the kinds dealt to the run's lessons at
random, as many of each (``--shuffles`` times, seeded): over the whole run, and again only
within each :data:`BLOCK_TICKS` stretch of it, since a state parted late gets only late
lessons and would look purer from a drift of the kinds over the run alone.  The share of the
deals at or above the runs' own is the permutation test's p.

Nothing here is a default or a proposal: it reads what PS does.  From ``tests/benchmarks``:

    ../../.venv/bin/python first_lesson.py --runs 160 --steps 20000 --early 5000 --by-exit
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from _machine import cpu_model
from credit_ablation import AblationHooks, goals_at, parse_condition
from route_decided import EXIT_KINDS, NOTHING_NEAR_DARK, RouteHooks, exit_kind

from khepera_rt.client import ACTION_NAMES
from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, RunResult, make_specs
from khepera_rt.experiment.stats import ci_half_width

ROUTE_81 = [(NOTHING_NEAR_DARK, a) for a in range(len(ACTION_NAMES))]
"""All four rules of state 81, so that :class:`RouteHooks` records P(. | 81) after each goal."""


class BothHooks:
    """:class:`khepera_rt.experiment.batched.LockstepHooks` that run the ablation's credit wrap
    and the route reader together (each sees every call, the ablation first)."""

    def __init__(self, ablation: AblationHooks, route: RouteHooks) -> None:
        self.ablation = ablation
        self.route = route

    def start(self, agents: Sequence[Any]) -> None:
        self.ablation.start(agents)
        self.route.start(agents)

    def before_tick(self, k: int) -> None:
        self.ablation.before_tick(k)
        self.route.before_tick(k)

    def after_goal(self, robot: int, k: int) -> None:
        self.ablation.after_goal(robot, k)
        self.route.after_goal(robot, k)


@dataclass(frozen=True)
class Lesson:
    """A run's first goal whose episode went through state 81 (read on the run as it is)."""

    tick: int
    """The goal's tick (its reward read), 1-based as ``RouteHooks`` counts."""
    action: int
    """The action of the robot's last tick in 81 before it."""
    led_to: str
    """Where that action led (:data:`route_decided.EXIT_KINDS`)."""
    p_81: tuple[float, ...]
    """Eq. 1's P(. | 81) right after that goal's credit (in base state 81)."""


EXIT_GROUPS = {"forward": frozenset({0}), "a turn": frozenset({2, 3}), "a reverse": frozenset({1})}
"""The kinds of lesson (``--by-exit``, and the purity test): the action(s) by which a goal's
episode left state 81 last."""
GOALS_81 = parse_condition("81:goals")


class LessonHooks(RouteHooks):
    """:class:`RouteHooks` that also note, for every goal, the learner state whose rule the
    robot's last tick in state 81 was (81 itself, or with partition a state parted from it; -1
    if the episode never was there).

    With partition the step that leaves 81 may part the state just left: the rule just taken
    there then becomes the new state's, trace entry and all (``ProfitSharing.relabel``), so a
    later goal credits it in the new state, and that is the state noted."""

    def __init__(self) -> None:
        super().__init__(ROUTE_81)
        self.exit_states: list[list[int]] = []
        self._state_81: list[int] = []
        self._was_81: list[bool] = []
        self._n_states: list[int] = []

    def start(self, agents: Sequence[Any]) -> None:
        super().start(agents)
        self.exit_states = [[] for _ in agents]
        self._state_81 = [-1] * len(agents)
        self._was_81 = [False] * len(agents)
        self._n_states = [agent.n_states for agent in agents]

    def before_tick(self, k: int) -> None:
        super().before_tick(k)
        for i, agent in enumerate(self.agents):
            base, n = agent._cur_base, agent.n_states
            if base < 0:
                self._state_81[i] = -1  # a new episode
            elif base == NOTHING_NEAR_DARK:
                self._state_81[i] = agent._cur_state
            elif (self._was_81[i] and n > self._n_states[i]
                  and agent.parent[n - 1] == NOTHING_NEAR_DARK):  # fmt: skip
                # the step that left 81 parted the state it left: its rule is the new state's
                self._state_81[i] = n - 1
            self._was_81[i] = base == NOTHING_NEAR_DARK
            self._n_states[i] = n

    def after_goal(self, robot: int, k: int) -> None:
        super().after_goal(robot, k)
        self.exit_states[robot].append(self._state_81[robot])


class ExitDeafHooks(LessonHooks):
    """:class:`LessonHooks` that also undo, in the rows of base state 81 and of every state
    parted from it, the credit of every goal whose episode left 81 last by one of ``actions``
    (the lessons of that kind); every other goal's credit and every penalty's is kept.  The
    exit is read as ``RouteHooks`` reads it (``before_tick`` has seen the goal's action when the
    learner credits the goal).  A last tick in 81 whose action is unknown (-1: the tick after
    a lost one) is no kind's, and its goal is never undone."""

    def __init__(self, actions: frozenset[int]) -> None:
        super().__init__()
        self.actions = actions
        self.undone: list[int] = []
        """Per robot, the goals whose credit to 81 was undone."""

    def start(self, agents: Sequence[Any]) -> None:
        super().start(agents)
        self.undone = [0] * len(agents)
        for i, agent in enumerate(agents):
            ps = agent._ps
            ps.credit = self._wrap(i, ps, ps.credit)

    def _wrap(self, robot: int, ps: Any, credit: Any) -> Any:
        part = self.agents[robot]._part

        def deaf_credit(reward: float) -> None:
            left = self._exit_81[robot]
            if reward <= 0 or left is None or left[0] not in self.actions:
                credit(reward)
                return
            # base 81 and every state parted from it, as credit_ablation's '81:goals' has them
            rows = GOALS_81.deaf_rows(reward, part.parent[: part.n_states])
            kept = ps._w[rows].copy()
            credit(reward)
            ps._w[rows] = kept
            self.undone[robot] += 1

        return deaf_credit


def run_exit_deaf(
    actions: frozenset[int], specs: Sequence[Any]
) -> tuple[list[RunResult], ExitDeafHooks]:
    hooks = ExitDeafHooks(actions)
    results = batched.run_batch(specs, hooks=hooks)
    hooks.finish()
    return results, hooks


def first_lesson(route: RouteHooks, robot: int) -> Lesson | None:
    for g in route.records[robot].goals:
        if g.exit_81 is not None:
            return Lesson(g.tick, g.exit_81[0], exit_kind(g.exit_81[1]), tuple(g.p_route))
    return None


def run(
    condition: str, specs: Sequence[Any], config: Config
) -> tuple[list[RunResult], LessonHooks]:
    ablation = AblationHooks(parse_condition(condition), config.reward.obstacle_penalty,
                             config.reward.turn_penalty)  # fmt: skip
    route = LessonHooks()
    results = batched.run_batch(specs, hooks=BothHooks(ablation, route))
    route.finish()
    return results, route


def total_at(result: RunResult, step: int) -> float:
    """The run's total reward at ``step`` (its counters every 1000 steps), or at its end."""
    for row in result.at:
        if int(row["step"]) == step:
            return float(row["total_reward"])
    return float(result.total_reward)


def mean_ci(xs: Sequence[float]) -> str:
    """Mean with its sign +- the 95 % t half-width ('-' for fewer than 2)."""
    if len(xs) < 2:
        return f"{xs[0]:+.2f} (1 run)" if xs else "-"
    a = np.asarray(xs, dtype=float)
    return f"{a.mean():+.2f} +- {float(ci_half_width(a)):.2f}"


KINDS = tuple(EXIT_GROUPS)
UNKNOWN = "unknown (a lost tick)"
"""A lesson whose action is -1: the robot's last tick in 81 followed a lost tick."""


def lesson_kind(action: int) -> int:
    """The index in :data:`KINDS` of a lesson's action (-1 for an unknown action)."""
    return next((j for j, group in enumerate(EXIT_GROUPS.values()) if action in group), -1)


def action_name(action: int) -> str:
    return ACTION_NAMES[action] if action >= 0 else UNKNOWN


BLOCK_TICKS = 2000
"""The time-matched deal shuffles the kinds only among a run's lessons of one such block."""


def run_lessons(route: LessonHooks, robot: int) -> list[tuple[int, int, int]]:
    """A run's lessons in 81 of a known kind: (the learner state it was taken in, its
    :func:`lesson_kind`, the goal's tick)."""
    return [(state, lesson_kind(g.exit_81[0]), g.tick)
            for g, state in zip(route.records[robot].goals, route.exit_states[robot], strict=True)
            if g.exit_81 is not None and g.exit_81[0] >= 0]  # fmt: skip


def trace_not_cleared(config: Config) -> str | None:
    """Why a reading of which goal taught 81 what cannot be made under ``config`` (None: it
    can): an earlier episode's trace would carry credit to 81 into a goal that never went
    there, so which goal is whose lesson, and the pairing, would no longer hold."""
    if not config.learner.reset_trace_on_goal and config.learner.trace_cut == "goal":
        return ("the reading needs the trace cleared at a goal: learner.reset_trace_on_goal "
                "is false and learner.trace_cut is 'goal'")  # fmt: skip
    return None


def purity(groups: np.ndarray, labels: np.ndarray) -> tuple[float, int]:
    """The share of the items whose label (a small non-negative int) is their group's most
    common, over the groups with two items or more, and how many items that is (``groups``
    -1: in no group; nan and 0 if no group has two)."""
    keep = groups >= 0
    g, lab = groups[keep], labels[keep]
    if not len(g):
        return float("nan"), 0
    width = int(lab.max()) + 1
    counts = np.bincount(g * width + lab, minlength=(int(g.max()) + 1) * width)
    counts = counts.reshape(-1, width)
    sizes = counts.sum(axis=1)
    big = sizes >= 2
    total = int(sizes[big].sum())
    return (float(counts[big].max(axis=1).sum()) / total if total else float("nan")), total


def deal_once(groups: np.ndarray, labels: np.ndarray, blocks: np.ndarray,
              rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """``labels`` dealt at random among the keyed items (``groups`` >= 0) of one block
    (``blocks``: an id per item), as many of each; the unkeyed items keep theirs."""
    keyed = np.flatnonzero(groups >= 0)
    in_block = blocks[keyed]
    # in one step: the keyed items sorted by block, against the same sorted by block and
    # then at random
    slots = keyed[np.argsort(in_block, kind="stable")]
    drawn = keyed[np.lexsort((rng.random(len(keyed)), in_block))]
    mixed = labels.copy()
    mixed[slots] = labels[drawn]
    return mixed


def deal_test(
    groups: np.ndarray, labels: np.ndarray, blocks: np.ndarray, shuffles: int,
    rng: np.random.Generator,
) -> tuple[float, int, int, float, float]:  # fmt: skip
    """:func:`purity` of ``labels`` by ``groups``, the items counted, the groups of two or
    more, and against ``shuffles`` :func:`deal_once` deals, the deals' mean and the one-sided
    p (the share of deals at or above, counting the items' own).  All nan if no group has
    two items."""
    seen, n = purity(groups, labels)
    if not n:
        return float("nan"), 0, 0, float("nan"), float("nan")
    dealt = np.array([purity(groups, deal_once(groups, labels, blocks, rng))[0]
                      for _ in range(shuffles)])  # fmt: skip
    p = (1 + int((dealt >= seen - 1e-12).sum())) / (1 + shuffles)
    keyed = groups[groups >= 0]
    return seen, n, int((np.bincount(keyed) >= 2).sum()), float(dealt.mean()), p


def group_ids(items: Sequence[Any], key: Callable[[Any], Any]) -> np.ndarray:
    """An int per item for its ``key`` (-1 where the key is None)."""
    ids: dict[Any, int] = {}
    return np.array([-1 if (v := key(it)) is None else ids.setdefault(v, len(ids))
                     for it in items], dtype=np.int64)  # fmt: skip


def purity_lines(route: LessonHooks, shuffles: int, seed: int) -> list[str]:
    """Whether the learner states of 81 separate the kinds of lesson: :func:`purity` against
    the run's lessons dealt to its states at random, as many to each (a permutation test)."""
    runs = [run_lessons(route, i) for i in range(len(route.records))]
    seen, n, tests = purity_test(runs, shuffles, seed)
    states = [len({s for s, _, _ in lessons}) for lessons in runs if lessons]
    parted = sum(s != NOTHING_NEAR_DARK for lessons in runs for s, _, _ in lessons)
    lessons_all = sum(len(lessons) for lessons in runs)
    lines = [f"\nthe lessons by the learner state they were taken in: {lessons_all} lessons, "
             f"{parted} of them in states parted from 81; learner states with a lesson, a run: "
             f"median {statistics.median(states) if states else 0:.0f}, "
             f"max {max(states) if states else 0}"]  # fmt: skip
    if not n:
        lines.append("  no learner state got two lessons or more: nothing to compare")
        return lines
    lines.append(f"  the share of a state's lessons of its most common kind, over the {n} lessons "
                 f"in states with 2 or more: {seen:.3f}")  # fmt: skip
    for label, mean, p in tests:
        lines.append(f"  the kinds dealt at random {label} ({shuffles} times): mean "
                     f"{mean:.3f}; p = {p:.3f}")  # fmt: skip
    return lines


def purity_test(
    runs: Sequence[Sequence[tuple[int, int, int]]], shuffles: int, seed: int
) -> tuple[float, int, list[tuple[str, float, float]]]:
    """:func:`purity` of the runs' lessons by their learner state (one run's own), and for
    each way of dealing the kinds at random (among a run's lessons; among those of one
    :data:`BLOCK_TICKS` stretch of it, :func:`deal_test`) the deals' mean purity and the
    one-sided p (so p >= 1 / (1 + shuffles))."""
    flat = [(i, state, kind, tick) for i, lessons in enumerate(runs)
            for state, kind, tick in lessons]  # fmt: skip
    groups = group_ids(flat, lambda le: (le[0], le[1]))
    kinds = np.array([le[2] for le in flat], dtype=np.int64)
    seen, n = purity(groups, kinds)
    rng = np.random.default_rng(seed)
    out = []
    for label, block in (
        ("over the run", None),
        (f"within {BLOCK_TICKS}-tick blocks", BLOCK_TICKS),
    ):
        blocks = np.array([i * 1_000_000 + (0 if block is None else tick // block)
                           for i, _, _, tick in flat], dtype=np.int64)  # fmt: skip
        _, _, _, mean, p = deal_test(groups, kinds, blocks, shuffles, rng)
        out.append((label, mean, p))
    return seen, n, out


def group_lines(
    title: str,
    groups: dict[str, list[int]],
    diffs: tuple[list[float], list[float]],
    ref_goals: list[float],
    early: int,
    steps: int,
) -> list[str]:
    lines = [f"\nby {title}: runs | paired difference in goals at {early} | at {steps} | the "
             f"first's goals at {steps}, median"]  # fmt: skip
    for name, idx in groups.items():
        if not idx:
            continue
        d_early = [diffs[0][i] for i in idx]
        d_end = [diffs[1][i] for i in idx]
        got = statistics.median(ref_goals[i] for i in idx)
        lines.append(f"  {name:>28}: {len(idx):4d} | {mean_ci(d_early):>15} | "
                     f"{mean_ci(d_end):>15} | {got:.1f}")  # fmt: skip
    return lines


def by_exit_lines(
    specs: Sequence[Any],
    ref: Sequence[RunResult],
    alt: Sequence[RunResult],
    condition: str,
    early: int,
    steps: int,
) -> list[str]:
    """The ``--by-exit`` interventions, each paired with ``none`` and with ``condition``."""
    lines = [f"\nby intervention: 81 deaf to the goals whose episode left it last by ... : goals "
             f"undone a run | paired difference from 'none' in goals at {early} | at {steps} | "
             f"from '{condition}' at {early} | at {steps}"]  # fmt: skip
    for name, actions in EXIT_GROUPS.items():
        results, hooks = run_exit_deaf(actions, specs)
        undone = statistics.mean(hooks.undone)
        cells = []
        for base in (ref, alt):
            for stop in (early, steps):
                cells.append(mean_ci([goals_at(r, stop) - goals_at(b, stop)
                                      for r, b in zip(results, base, strict=True)]))  # fmt: skip
        lines.append(f"  {name:>10}: {undone:5.2f} | " + " | ".join(f"{c:>15}" for c in cells))
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="default")
    parser.add_argument("--runs", type=int, default=160)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--early", type=int, default=5000,
                        help="also read the goals at this step (a multiple of 1000)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--condition", default="81:goals", metavar="STATES:KIND")
    parser.add_argument("--method", default="profit_sharing",
                        choices=("profit_sharing", "partition"))  # fmt: skip
    parser.add_argument("--shuffles", type=int, default=1000,
                        help="with partition: the permutation test's random deals")  # fmt: skip
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--by-exit", action="store_true",
                        help="also keep 81 deaf to one kind of lesson at a time")  # fmt: skip
    args = parser.parse_args(argv)
    if args.runs < 2:
        parser.error(f"--runs {args.runs}: at least 2, for the intervals")
    if args.early % 1000 or not 0 < args.early <= args.steps:
        parser.error(f"--early {args.early}: a multiple of 1000 in 1000..--steps")
    condition = parse_condition(args.condition)
    if not 1 <= args.shuffles <= 100_000:
        parser.error(f"--shuffles {args.shuffles}: 1..100000")
    if condition.kind is None:
        parser.error("--condition: give a deaf condition, not 'none' (the first is 'none')")
    sets = dict(s.split("=", 1) for s in args.set)
    config = with_overrides(Config(), {"sim.arena": args.arena, **sets})
    if (why := trace_not_cleared(config)) is not None:
        parser.error(why)
    specs = make_specs(ExperimentSpec(runs=args.runs, steps=args.steps, seed=args.seed,
                                      config=config, methods=(args.method,)))  # fmt: skip
    t0 = time.perf_counter()
    ref, ref_route = run("none", specs, config)
    alt, _ = run(args.condition, specs, config)
    seconds = time.perf_counter() - t0
    lessons = [first_lesson(ref_route, i) for i in range(args.runs)]
    early, steps = args.early, args.steps
    diffs = (
        [goals_at(b, early) - goals_at(a, early) for a, b in zip(ref, alt, strict=True)],
        [float(b.goals - a.goals) for a, b in zip(ref, alt, strict=True)],
    )
    ref_goals = [float(r.goals) for r in ref]
    print(f"# {args.method}, arena {args.arena}, {args.runs} x {steps} steps, seed {args.seed}, "
          f"'{args.condition}' against 'none', sets {sets or 'none'} ({cpu_model()}, "
          f"{seconds:.0f} s)")  # fmt: skip
    print(f"all runs: paired difference in goals at {early} {mean_ci(diffs[0])}, at {steps} "
          f"{mean_ci(diffs[1])}")  # fmt: skip
    # the pairing: until its first lesson a run is the same run under both
    checks = []
    for stop in range(1000, steps + 1, 1000):
        later = [i for i, lesson in enumerate(lessons) if lesson is None or lesson.tick > stop]
        same = sum(goals_at(ref[i], stop) == goals_at(alt[i], stop)
                   and total_at(ref[i], stop) == total_at(alt[i], stop) for i in later)  # fmt: skip
        checks.append((stop, same, len(later)))
    broken = [c for c in checks if c[1] != c[2]]
    shown = ", ".join(f"{s}: {a} of {b}" for s, a, b in checks[:5])
    verdict = "it holds at every S" if not broken else f"BROKEN at {broken[0][0]}"
    print("the pairing: runs whose first lesson came after step S (or never) with the same goals "
          f"and total reward at S under both: {shown}{' ...' if len(checks) > 5 else ''}; "
          f"{verdict}")  # fmt: skip
    unknown = sum(g.exit_81 is not None and g.exit_81[0] < 0
                  for r in ref_route.records for g in r.goals)  # fmt: skip
    if unknown:
        print(f"lessons whose action is unknown (the tick after a lost one), grouped apart and "
              f"never undone: {unknown}")  # fmt: skip
    ticks = [lesson.tick for lesson in lessons if lesson is not None]
    if ticks:
        q1, q2, q3 = np.percentile(ticks, [25, 50, 75])
        print(f"the first lesson's tick: median {q2:.0f} [{q1:.0f}, {q3:.0f}] ({len(ticks)} runs "
              f"of {args.runs} had one)")  # fmt: skip
    names = ACTION_NAMES
    by_action: dict[str, list[int]] = {n: [] for n in (*names, UNKNOWN, f"none by {steps}")}
    by_place: dict[str, list[int]] = {k: [] for k in EXIT_KINDS}
    by_when: dict[str, list[int]] = {f"by {early}": [], f"after {early}": [], "never": []}
    by_both: dict[str, list[int]] = {}
    for i, lesson in enumerate(lessons):
        if lesson is None:
            by_action[f"none by {steps}"].append(i)
            by_when["never"].append(i)
            continue
        by_action[action_name(lesson.action)].append(i)
        by_place[lesson.led_to].append(i)
        by_when[f"by {early}" if lesson.tick <= early else f"after {early}"].append(i)
        if lesson.tick <= early:
            kind = "turn" if lesson.action in (2, 3) else action_name(lesson.action)
            key = f"{kind} -> {lesson.led_to.split(' (')[0]}"
            by_both.setdefault(key, []).append(i)
    for title, groups in (
        ("the first lesson's action", by_action),
        ("where it led", by_place),
        ("when it came", by_when),
        (f"the first lessons by {early}: the action (turns together) -> where it led",
         dict(sorted(by_both.items()))),
    ):  # fmt: skip
        print("\n".join(group_lines(title, groups, diffs, ref_goals, early, steps)))
    if args.method == "partition":
        print("\n".join(purity_lines(ref_route, args.shuffles, args.seed)))
    if args.by_exit:
        print("\n".join(by_exit_lines(specs, ref, alt, args.condition, early, steps)))
    print(f"\nP(. | base state 81) right after the first lesson ({', '.join(names)}), median, "
          "on the first, by its action:")  # fmt: skip
    for a, name in enumerate(names):
        ps = [lesson.p_81 for lesson in lessons if lesson is not None and lesson.action == a]
        if ps:
            cells = " ".join(f"{statistics.median(col):.2f}" for col in zip(*ps, strict=True))
            print(f"  {name:>10} ({len(ps):3d} runs): {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
