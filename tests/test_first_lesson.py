"""``first_lesson.py``: a run's first lesson in state 81, and the pairing it rests on."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import first_lesson  # noqa: E402
from credit_ablation import goals_at  # noqa: E402

from khepera_rt.config import Config, with_overrides  # noqa: E402
from khepera_rt.experiment import batched  # noqa: E402
from khepera_rt.experiment.run import ExperimentSpec, make_specs  # noqa: E402

RUNS, STEPS = 4, 4000


def _specs() -> tuple[Config, list]:  # type: ignore[type-arg]
    config = with_overrides(Config(), {"sim.arena": "open"})
    specs = make_specs(ExperimentSpec(runs=RUNS, steps=STEPS, seed=0, config=config,
                                      methods=("profit_sharing",)))  # fmt: skip
    return config, specs


def test_until_its_first_lesson_a_run_is_the_same_run_under_both_and_then_81_differs() -> None:
    config, specs = _specs()
    ref, ref_route = first_lesson.run("none", specs, config)
    alt, alt_route = first_lesson.run("81:goals", specs, config)
    lessons = [first_lesson.first_lesson(ref_route, i) for i in range(RUNS)]
    assert any(lesson is not None for lesson in lessons), "no run had a goal through 81"
    for i, lesson in enumerate(lessons):
        other = first_lesson.first_lesson(alt_route, i)
        until = STEPS if lesson is None else lesson.tick
        for stop in range(1000, until, 1000):
            assert goals_at(ref[i], stop) == goals_at(alt[i], stop)
        if lesson is None:
            assert other is None
            continue
        # the same lesson under both (the runs are one run up to that goal); only what its
        # credit made of P(. | 81) differs, since the condition undid it
        assert other is not None
        assert (other.tick, other.action, other.led_to) == (lesson.tick, lesson.action,
                                                           lesson.led_to)  # fmt: skip
        assert other.p_81 != lesson.p_81
        assert 0 <= lesson.action < 4 and abs(sum(lesson.p_81) - 1.0) < 1e-9
        # the lesson's goal credited 81 in the run as it is
        gained = ref_route.records[i].goal_credit
        assert gained is not None and gained[81].max() > 0
    ends_81 = [(ref_route.records[i].w_end[81], alt_route.records[i].w_end[81])
               for i, lesson in enumerate(lessons) if lesson is not None]  # fmt: skip
    assert any(not np.array_equal(a, b) for a, b in ends_81)


class WeightsBefore:
    """Hooks mixin: keep each robot's weights as they were before every tick (so a goal's
    change to them can be read in ``after_goal``)."""

    agents: list

    def start(self, agents):  # type: ignore[no-untyped-def]
        super().start(agents)  # type: ignore[misc]
        self.before = [np.array(a.weights) for a in agents]

    def before_tick(self, k: int) -> None:
        super().before_tick(k)  # type: ignore[misc]
        self.before = [np.array(a.weights) for a in self.agents]


class Snapshot81(WeightsBefore, first_lesson.ExitDeafHooks):
    """At a goal, note whether it changed the rows of 81 and of the states parted from it,
    and its exit's kind."""

    def start(self, agents):  # type: ignore[no-untyped-def]
        super().start(agents)
        self.seen: list[tuple[int, bool]] = []  # (exit action or -2 for none, rows changed)

    def after_goal(self, robot: int, k: int) -> None:
        super().after_goal(robot, k)
        agent = self.agents[robot]
        rows = [s for s, b in enumerate(agent.parent) if b == 81]
        old = self.before[robot]
        now = np.array(agent.weights)
        changed = not np.array_equal(now[rows], old[rows])
        left = self.records[robot].goals[-1].exit_81
        self.seen.append((-2 if left is None else left[0], changed))


def test_deaf_to_every_lesson_is_deaf_to_every_goal_and_one_kind_undoes_only_its_own() -> None:
    config, specs = _specs()
    alt, alt_route = first_lesson.run("81:goals", specs, config)
    every, every_hooks = first_lesson.run_exit_deaf(frozenset(range(4)), specs)
    # a goal whose episode never went through 81 gives 81 no credit: undoing the credit of
    # every goal that left 81 by any action is undoing every goal's credit there
    assert [r.goals for r in every] == [r.goals for r in alt]
    for i in range(RUNS):
        assert np.array_equal(every_hooks.records[i].w_end[81], alt_route.records[i].w_end[81])
    assert sum(every_hooks.undone) > 0
    # one kind: at each goal, 81's rows stay as they were exactly when it left 81 by a turn,
    # and take the goal's credit when it left by forward or a reverse
    hooks = Snapshot81(first_lesson.EXIT_GROUPS["a turn"])
    batched.run_batch(specs, hooks=hooks)
    turned = [changed for action, changed in hooks.seen if action in (2, 3)]
    kept = [changed for action, changed in hooks.seen if action in (0, 1)]
    never = [changed for action, changed in hooks.seen if action == -2]
    assert turned and kept, "the runs need goals of both kinds"
    assert not any(turned) and all(kept) and not any(never)
    assert sum(hooks.undone) == len(turned)


def test_the_command_prints_its_groups_and_the_pairing_check() -> None:
    out = subprocess.run(
        [sys.executable, "first_lesson.py", "--arena", "open", "--runs", "3", "--steps", "3000",
         "--early", "2000", "--by-exit"],
        cwd=ROOT / "tests" / "benchmarks", capture_output=True, text=True, timeout=120,
        check=True,
    ).stdout  # fmt: skip
    assert "it holds at every S" in out
    assert re.search(r"by the first lesson's action: runs \| paired difference in goals at 2000",
                     out)  # fmt: skip
    assert re.search(r"all runs: paired difference in goals at 2000 [+-]\d", out)
    for name in first_lesson.EXIT_GROUPS:
        assert re.search(rf"^ +{name}: +\d+\.\d\d \|", out, re.MULTILINE), name
    bad = subprocess.run(
        [sys.executable, "first_lesson.py", "--condition", "none", "--runs", "3"],
        cwd=ROOT / "tests" / "benchmarks", capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode != 0 and "give a deaf condition" in bad.stderr


def test_the_purity_of_lessons_by_state_and_the_random_deals_that_keep_the_kinds() -> None:
    # run 1: state 81 got two forward lessons and a turn, a parted state 200 two reverses;
    # run 2: one lesson only, in no state with two, so it does not count
    runs = [[(81, 0, 100), (81, 0, 2500), (81, 1, 2600), (200, 2, 3000), (200, 2, 3100)],
            [(81, 1, 500)]]  # fmt: skip
    seen, n, _ = first_lesson.purity_test(runs, 5, 0)
    assert n == 5 and seen == (2 + 2) / 5
    # a learner state is one run's own: 81 of run 2 is not 81 of run 1
    seen, n, tests = first_lesson.purity_test([[(81, 0, 1)], [(81, 1, 2)]], 5, 0)
    assert n == 0 and math.isnan(seen) and all(math.isnan(p) for _, _, p in tests)
    groups = np.array([0, 0, 0, 1, 1, -1])
    kinds = np.array([0, 0, 1, 2, 2, 1])
    assert first_lesson.purity(groups, kinds) == (0.8, 5)
    # deals within blocks: block 0 holds one lesson, which keeps its kind; the others are
    # dealt among themselves only, and the unkeyed one (-1) is never dealt
    rng = np.random.default_rng(0)
    blocks = np.array([0, 1, 1, 1, 1, 1])
    moved = False
    for _ in range(30):
        mixed = first_lesson.deal_once(groups, kinds, blocks, rng)
        assert mixed[0] == 0 and mixed[5] == 1
        assert sorted(mixed[1:5].tolist()) == [0, 1, 2, 2]
        moved |= mixed[1:5].tolist() != kinds[1:5].tolist()
    assert moved  # the kinds are really dealt


def test_the_permutation_test_tells_separated_lessons_from_mixed_ones() -> None:
    # state 81 gets only forward lessons and state 200 only turns, interleaved in time, so
    # neither a drift over the run nor the stretches can make that up
    separated = [[(81 if j % 2 else 200, j % 2, 100 * j) for j in range(40)] for _ in range(3)]
    seen, n, tests = first_lesson.purity_test(separated, 200, 0)
    assert (seen, n) == (1.0, 120)
    assert [label for label, _, _ in tests] == ["over the run", "within 2000-tick blocks"]
    for _, mean, p in tests:
        assert mean < 0.8 and p == 1 / 201  # no deal is as pure
    # the same kinds with the states alternating in pairs, so that states and kinds are
    # independent: the runs' own purity is what a deal gives, and p is not small
    mixed = [[(81 if (j // 2) % 2 else 200, j % 2, 100 * j) for j in range(40)] for _ in range(3)]
    seen, _, tests = first_lesson.purity_test(mixed, 200, 0)
    assert seen == 0.5
    for _, _, p in tests:
        assert p > 0.5


class CreditAtGoal(WeightsBefore, first_lesson.LessonHooks):
    """At each goal, the learner state and action of the largest credit the goal gave a rule
    of 81 or a state parted from it."""

    def start(self, agents):  # type: ignore[no-untyped-def]
        super().start(agents)
        self.top: list[list[tuple[int, int] | None]] = [[] for _ in agents]
        self.last_in_81 = [-1] * len(agents)  # the learner state of the last tick in 81
        self.moved = 0  # lessons noted in a state parted on the step that left 81

    def before_tick(self, k: int) -> None:
        super().before_tick(k)
        for i, agent in enumerate(self.agents):
            if agent._cur_base < 0:
                self.last_in_81[i] = -1
            elif agent._cur_base == 81:
                self.last_in_81[i] = agent._cur_state

    def after_goal(self, robot: int, k: int) -> None:
        super().after_goal(robot, k)
        agent = self.agents[robot]
        rows = [s for s, b in enumerate(agent.parent) if b == 81]
        now = np.array(agent.weights)
        old = np.zeros_like(now)
        old[: len(self.before[robot])] = self.before[robot]
        gain = now[rows] - old[rows]
        self.moved += 0 <= self.last_in_81[robot] != self.exit_states[robot][-1]
        if gain.max() <= 0:
            self.top[robot].append(None)
        else:
            j, a = np.unravel_index(int(np.argmax(gain)), gain.shape)
            self.top[robot].append((rows[int(j)], int(a)))


def test_under_partition_a_lesson_is_noted_in_the_state_its_goal_credited() -> None:
    # partitions made frequent (no visits needed, a small vigilance), so that the step that
    # leaves 81 sometimes parts the state it left and the exit's rule moves to the new state
    config = with_overrides(Config(), {"sim.arena": "default", "learner.min_visits": 0,
                                       "learner.vigilance": 0.5})  # fmt: skip
    specs = make_specs(ExperimentSpec(runs=4, steps=6000, seed=0, config=config,
                                      methods=("partition",)))  # fmt: skip
    hooks = CreditAtGoal()
    batched.run_batch(specs, hooks=hooks)
    lessons = parted = 0
    for i, record in enumerate(hooks.records):
        assert len(hooks.exit_states[i]) == len(record.goals) == len(hooks.top[i])
        for g, state, top in zip(record.goals, hooks.exit_states[i], hooks.top[i], strict=True):
            # a goal through 81 was left from 81 or a state parted from it, and only then
            assert (g.exit_81 is None) == (state < 0)
            if g.exit_81 is None:
                assert top is None
                continue
            # the replacing trace credits the rule last taken most: the noted state's, for
            # the exit's action (after a partition on the step that left 81, the new state's)
            assert top == (state, g.exit_81[0])
            lessons += 1
            parted += state != 81
    assert lessons > 0 and parted > 0
    assert hooks.moved > 0, "no step that left 81 parted the state it left"
