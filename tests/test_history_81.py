"""``history_81.py``: the pose and the history of every lesson in state 81, and its tests."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import history_81  # noqa: E402

from khepera_rt.config import Config, with_overrides  # noqa: E402
from khepera_rt.experiment.run import ExperimentSpec, make_specs  # noqa: E402
from khepera_rt.learn.encoding import TABLE1  # noqa: E402

Y_81 = (0, 0, 0, 0, 1)


def _run(method: str, sets: dict[str, str], runs: int = 4, steps: int = 4000):  # type: ignore[no-untyped-def]
    config = with_overrides(Config(), {"sim.arena": "open", **sets})
    specs = make_specs(ExperimentSpec(runs=runs, steps=steps, seed=0, config=config,
                                      methods=(method,)))  # fmt: skip
    return history_81.run(specs)


@pytest.mark.parametrize("lost", [False, True], ids=["every tick", "with lost ticks"])
def test_each_lesson_is_read_at_the_pose_of_its_last_tick_in_81_with_the_learners_history(
    lost: bool,
) -> None:
    # without noise the readings at a pose are the model's: a pose read one tick late (after
    # the action that left 81, or on a lost tick after it) would encode to another state.
    # A reading check that flags every 1 % fall of a light reading loses many ticks.
    sets = {"sim.noise": "false"}
    if lost:
        sets["serial.reread_light_fall"] = "0.01"
    hooks = _run("profit_sharing", sets)
    through_81 = sum(g.exit_81 is not None for r in hooks.records for g in r.goals)
    assert through_81 > 0 and len(hooks.lessons) == through_81
    assert hooks.mismatches == 0
    poses = np.array([le.pose for le in hooks.lessons])
    prox, light = hooks.engine.model(poses[:, 0], poses[:, 1], poses[:, 2])
    for lesson, p, li in zip(hooks.lessons, prox, light, strict=True):
        base, _, _ = TABLE1.encode([round(v) for v in p], [round(v) for v in li])
        assert base == 81, lesson
        h = lesson.history
        # empty when the episode started in 81; else the state before 81 is another, and
        # so is each next one
        assert len(h) <= history_81.HISTORY_MAX
        assert not h or h[0] != Y_81
        assert all(a != b for a, b in itertools.pairwise(h))
        assert lesson.state == 81 and (0 <= lesson.kind < 3 or lost)
    if lost:
        assert any(lesson.kind < 0 for lesson in hooks.lessons)  # an exit after a lost tick
    assert any(len(le.history) == history_81.HISTORY_MAX for le in hooks.lessons)


def test_every_state_parted_from_81_is_noted_with_the_contradiction_that_made_it() -> None:
    # partitions made frequent (no visits needed, a small vigilance)
    hooks = _run("partition", {"learner.min_visits": "0", "learner.vigilance": "0.5"})
    for i, agent in enumerate(hooks.agents):
        made = [p for p in hooks.partings if p.run == i]
        assert len(made) == sum(b == 81 for b in agent.parent[agent.n_base_states:])
    assert hooks.partings
    for p in hooks.partings:
        # Eq. 3 passed, and the two transitions led to different base states
        assert p.distance >= 0.5 - 1e-12 and 0 <= p.action < 4
        assert p.recorded in history_81.EXIT_KINDS[1:] and p.now in history_81.EXIT_KINDS[1:]
    # a lesson in a parted state is filed under it
    assert any(le.state != 81 for le in hooks.lessons)
    assert all(le.state == 81 or hooks.agents[le.run].parent[le.state] == 81
               for le in hooks.lessons)  # fmt: skip


def _lesson(run: int, tick: int, kind: int, place: float) -> history_81.Lesson:
    return history_81.Lesson(run, tick, kind, "the goal", 81, ((kind, 0, 0, 0, 0),),
                             (place, 10.0, 0.0))  # fmt: skip


def test_the_purity_test_tells_a_key_that_separates_the_kinds_from_one_that_does_not() -> None:
    rng = np.random.default_rng(0)
    lessons = []
    for run in range(12):
        for j in range(8):
            kind = j % 2
            # the place goes with the kind; the tick does not
            lessons.append(_lesson(run, 100 * j, kind, 25.0 + 200.0 * kind + 10 * (j % 4)))
    by_place = history_81.place_key((0.0, 0.0), 100.0, 4)
    seen, n, groups, dealt, p = history_81.purity_test(lessons, by_place, 200, rng)
    assert (seen, n) == (1.0, len(lessons)) and groups == 2
    assert dealt < 0.7 and p < 0.01
    # a key that is the run: its kinds are the run's own mix, as every deal keeps
    seen, n, groups, dealt, p = history_81.purity_test(lessons, lambda le: le.run, 200, rng)
    assert math.isclose(seen, 0.5) and math.isclose(dealt, 0.5) and p == 1.0
    # no lesson has a key: nothing to compare, p too
    seen, n, _, dealt, p = history_81.purity_test(lessons, lambda le: None, 5, rng)
    assert n == 0 and math.isnan(seen) and math.isnan(dealt) and math.isnan(p)


def test_the_history_key_is_the_last_c_states_and_none_when_shorter() -> None:
    lesson = history_81.Lesson(0, 1, 0, "the goal", 81, ((1, 0, 0, 0, 0), (2, 0, 0, 0, 1)),
                               (0.0, 0.0, 0.0))  # fmt: skip
    assert history_81.history_key(1)(lesson) == ((1, 0, 0, 0, 0),)
    assert history_81.history_key(2)(lesson) == lesson.history
    assert history_81.history_key(3)(lesson) is None
    assert history_81.flat(lesson.history, 2) == (1.0, 0, 0, 0, 0, 2.0, 0, 0, 0, 1.0)
    # headings wrap: -pi/4 is the last of 8 sectors, 2 pi the first
    key = history_81.place_key((-10.0, -10.0), 50.0, 8)
    turned = history_81.Lesson(0, 1, 0, "the goal", 81, (), (39.0, 41.0, -math.pi / 4))
    assert key(turned) == (0, 1, 7)
    assert key(history_81.Lesson(0, 1, 0, "the goal", 81, (), (40.0, 40.0, 2 * math.pi)))[2] == 0


def test_the_command_prints_every_key_and_refuses_what_it_cannot_read() -> None:
    script = ROOT / "tests" / "benchmarks" / "history_81.py"
    out = subprocess.run([sys.executable, str(script), "--runs", "3", "--steps", "3000",
                          "--arena", "open", "--shuffles", "20", "--method", "partition"],
                         cwd=script.parent, capture_output=True, text=True, timeout=120,
                         check=True).stdout  # fmt: skip
    assert "ticks in 81 where the history kept here differs from the learner's: 0" in out
    for key in ("the place: 100 mm squares x 4 headings", "the history of c = 3 states (Table 2)",
                "the history of c = 6 states", "the learner state (81 or parted from it)",
                "Eq. 3's view", "states parted from 81"):  # fmt: skip
        assert key in out
    refusals = ((["--set", "learner.history=steps"], "history 'transitions'"),
                (["--shuffles", "0"], "--shuffles 0"),
                (["--set", "learner.reset_trace_on_goal=false"], "trace cleared"))  # fmt: skip
    for flags, said in refusals:
        bad = subprocess.run([sys.executable, str(script), "--runs", "2", "--steps", "1000",
                              *flags], cwd=script.parent, capture_output=True, text=True,
                             timeout=60)  # fmt: skip
        assert bad.returncode == 2 and said in bad.stderr
