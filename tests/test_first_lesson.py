"""``first_lesson.py``: a run's first lesson in state 81, and the pairing it rests on."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import first_lesson  # noqa: E402
from credit_ablation import goals_at  # noqa: E402

from khepera_rt.config import Config, with_overrides  # noqa: E402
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
    _, turn_hooks = first_lesson.run_exit_deaf(first_lesson.EXIT_GROUPS["a turn"], specs)
    for i in range(RUNS):
        # exactly the goals whose episode left 81 last by a turn were undone
        turned = [g for g in turn_hooks.records[i].goals
                  if g.exit_81 is not None and g.exit_81[0] in (2, 3)]  # fmt: skip
        assert turn_hooks.undone[i] == len(turned)
    assert sum(turn_hooks.undone) > 0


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
    # run 1: state 81 got two forward lessons and a turn, a parted state 200 two reverses
    run_1 = [(81, 0, 100), (81, 0, 2500), (81, 1, 2600), (200, 2, 3000), (200, 2, 3100)]
    run_2 = [(81, 1, 500)]  # one lesson only: no state with two, it does not count
    seen, n = first_lesson.purity([run_1, run_2])
    assert n == 5 and seen == (2 + 2) / 5
    assert first_lesson.purity([[(81, 0, 1), (82, 1, 2)]]) == (pytest.approx(float("nan"),
                                                                nan_ok=True), 0)  # fmt: skip
    rng = np.random.default_rng(0)
    for block in (None, 2000):
        dealt = first_lesson.deal(run_1, rng, block)
        assert [(s, t) for s, _, t in dealt] == [(s, t) for s, _, t in run_1]
        assert sorted(k for _, k, _ in dealt) == sorted(k for _, k, _ in run_1)
    # within 2000-tick blocks the first lesson (block 0) keeps its kind, and so do the
    # kinds of blocks 1 (ticks 2500-3100: forward, reverse, turn, turn) as a multiset
    for _ in range(20):
        dealt = first_lesson.deal(run_1, rng, 2000)
        assert dealt[0][1] == 0
        assert sorted(k for _, k, _ in dealt[1:]) == [0, 1, 2, 2]


def test_under_partition_the_lessons_are_read_in_81_and_the_states_parted_from_it() -> None:
    config = with_overrides(Config(), {"sim.arena": "open"})
    specs = make_specs(ExperimentSpec(runs=3, steps=4000, seed=0, config=config,
                                      methods=("partition",)))  # fmt: skip
    _, route = first_lesson.run("none", specs, config)
    assert any(route.exit_states)
    for i, record in enumerate(route.records):
        assert len(route.exit_states[i]) == len(record.goals)
        parent = route.agents[i]._part.parent
        for g, state in zip(record.goals, route.exit_states[i], strict=True):
            # a goal through 81 was left from 81 or a state parted from it, and only then
            assert (g.exit_81 is None) == (state < 0)
            assert state < 0 or parent[state] == 81
