"""``route_decided.py``: when On-line PS decides a route's states together, read from real runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import route_decided  # noqa: E402
from route_decided import Goal  # noqa: E402

from khepera_rt.config import Config, with_overrides  # noqa: E402
from khepera_rt.experiment import batched  # noqa: E402
from khepera_rt.experiment.run import ExperimentSpec, make_specs  # noqa: E402


def test_a_route_is_parsed_and_a_bad_one_is_refused_by_name() -> None:
    assert route_decided.parse_route("0:forward, 81:turn_right") == [(0, 0), (81, 2)]
    with pytest.raises(SystemExit, match="'0:fwd' is not STATE:ACTION"):
        route_decided.parse_route("0:fwd")
    with pytest.raises(SystemExit, match="state 162 is not a base state"):
        route_decided.parse_route("162:forward")
    with pytest.raises(SystemExit, match="--states: state 999 is not a base state"):
        route_decided.parse_route("999:forward", "--states")


def test_the_route_is_decided_at_the_first_goal_that_decides_every_state() -> None:
    goals = [
        Goal(100, [0.9, 0.2], [True, None]),
        Goal(200, [0.9, 0.4], [True, False]),
        Goal(300, [0.8, 0.6], [True, True]),
        Goal(400, [0.3, 0.6], [False, True]),
    ]
    assert route_decided.decided_at(goals, 0.5) == 3
    # the second state was the one still under the threshold after goal 2
    assert route_decided.last_decided(goals, 0.5) == 1
    assert route_decided.decided_at(goals, 0.95) is None
    assert route_decided.last_decided(goals, 0.95) is None
    both = [Goal(100, [0.1, 0.1], [None, None]), Goal(200, [0.7, 0.7], [True, True])]
    assert route_decided.last_decided(both, 0.5) == -1
    assert route_decided.last_decided([Goal(9, [0.6], [True])], 0.5) is None


def test_the_margin_is_the_route_action_against_the_others_mean() -> None:
    w = np.array([60.0, 50.0, 40.0, 30.0])
    assert route_decided.margin(w, 0) == pytest.approx(20.0)
    assert route_decided.margin(w, 3) == pytest.approx(-20.0)
    # linear: the margins of two parts add up to the margin of their sum
    g, p = np.array([30.0, 0.0, 10.0, 5.0]), np.array([-4.0, -1.0, 0.0, -9.0])
    assert route_decided.margin(g + p, 2) == pytest.approx(
        route_decided.margin(g, 2) + route_decided.margin(p, 2)
    )


def test_the_hooks_read_each_goals_credit_and_the_learners_probabilities(near_lamp: str) -> None:
    config = with_overrides(Config(), {"sim.arena": near_lamp})
    specs = make_specs(ExperimentSpec(runs=2, steps=400, seed=0, config=config,
                                      methods=("profit_sharing",)))  # fmt: skip
    route = [(0, 0), (81, 0)]
    hooks = route_decided.RouteHooks(route)
    results = batched.run_batch(specs, hooks=hooks)
    hooks.finish()
    assert [len(r.goals) for r in hooks.records] == [r.goals for r in results]
    assert sum(r.goals for r in results) > 0, "near the lamp the runs reach goals"
    for record, agent in zip(hooks.records, hooks.agents, strict=True):
        ticks = [g.tick for g in record.goals]
        assert ticks == sorted(ticks) and all(1 <= t <= 400 for t in ticks)
        for goal in record.goals:
            assert all(0.0 <= p <= 1.0 for p in goal.p_route)
            # the counted ticks agree with the credit: under the default trace (replacing,
            # decayed every tick, cleared at a goal) a rule's credit is 200 * 0.9^k, k the
            # ticks since it was last taken, so the largest one in a state is the last
            # visit's
            for since, top in zip(goal.since, goal.top, strict=True):
                if since is None:
                    assert top == 0.0
                else:
                    assert top == pytest.approx(200.0 * 0.9**since, rel=1e-9)
            assert goal.lamp_ahead >= 0
            # the ticks after the last one in state 81 (route index 1), counted by kind, add
            # up to the ticks since it, counted apart
            if goal.since[1] is None:
                assert goal.after_81 is None
            else:
                assert goal.after_81 is not None
                ahead, dark, views = goal.after_81
                assert ahead + dark == goal.since[1] and 0 <= views <= ahead
        # at the end the probabilities are the learner's own (Eq. 1 of its weights)
        assert record.p_end == pytest.approx([agent.probabilities(s)[a] for s, a in route])
        # the goals' credits, summed at each goal, are all that raised a weight: what is left
        # of the change since w0 is the penalties', which only lower weights
        assert record.w_end is not None and record.w_end.shape == (162, 4)
        if record.goals:
            assert record.goal_credit is not None and record.goal_credit.min() >= 0.0
            rest = record.w_end - config.learner.w0 - record.goal_credit
            assert rest.max() <= 1e-9 and record.goal_credit.max() > 0.0
    assert any(t is not None for r in hooks.records for g in r.goals for t in g.since)
    # a goal's credit moves the route's probabilities off Eq. 1's uniform start
    ps = [p for r in hooks.records for g in r.goals for p in g.p_route]
    assert any(abs(p - 0.25) > 0.05 for p in ps)
    first = hooks.records[0].goals[0] if hooks.records[0].goals else hooks.records[1].goals[0]
    # a goal is collected in state 0 near the lamp, and its credit reached state 0
    assert first.toward[0] is not None


def test_the_script_runs_and_refuses_a_missing_route(near_lamp: str) -> None:
    script = ROOT / "tests" / "benchmarks" / "route_decided.py"
    out = subprocess.run(
        [sys.executable, str(script), "--runs", "2", "--steps", "300", "--arena", near_lamp,
         "--route", "0:forward,81:turn_right"],
        capture_output=True, text=True, timeout=120, cwd=script.parent,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert "the route: 0:forward, 81:turn_right" in out.stdout
    assert "runs in which the route was decided together" in out.stdout
    missing = subprocess.run(
        [sys.executable, str(script), "--runs", "2", "--steps", "300"],
        capture_output=True, text=True, timeout=60, cwd=script.parent,
    )  # fmt: skip
    assert missing.returncode != 0 and "give --route, or --states with --load" in missing.stderr
