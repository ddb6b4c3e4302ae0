"""``credit_ablation.py``: states deaf to one kind of On-line PS credit, checked on real runs."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import credit_ablation  # noqa: E402
from credit_ablation import AblationHooks, parse_condition  # noqa: E402

from khepera_rt.config import Config, with_overrides  # noqa: E402
from khepera_rt.experiment import batched  # noqa: E402
from khepera_rt.experiment.run import ExperimentSpec, make_specs  # noqa: E402

W0 = Config().learner.w0


class GoalCreditHooks(AblationHooks):
    """Also sum what each goal's credit would give base state 81 (``last_goal_credit``)."""

    def start(self, agents):  # type: ignore[no-untyped-def]
        super().start(agents)
        self.goal_81 = [np.zeros(4) for _ in agents]
        # per robot: each parted state's first weights, as the learner made it
        self.first: list[dict[int, np.ndarray]] = [{} for _ in agents]
        for agent, first in zip(agents, self.first, strict=True):
            ps = agent._ps
            add_state = ps.add_state

            def recording(initial=None, _add=add_state, _ps=ps, _first=first):  # type: ignore[no-untyped-def]
                s = _add(initial)
                _first[s] = _ps.weights[s].copy()
                return s

            ps.add_state = recording

    def after_goal(self, robot: int, k: int) -> None:
        credit = self.agents[robot].last_goal_credit
        if credit is not None:
            self.goal_81[robot] += credit[81]


def _run(condition: str, method: str = "profit_sharing", arena: str = "open", steps: int = 3000,
         runs: int = 3):  # type: ignore[no-untyped-def]  # fmt: skip
    config = with_overrides(Config(), {"sim.arena": arena})
    specs = make_specs(ExperimentSpec(runs=runs, steps=steps, seed=0, config=config,
                                      methods=(method,)))  # fmt: skip
    hooks = GoalCreditHooks(parse_condition(condition), config.reward.obstacle_penalty,
                            config.reward.turn_penalty)  # fmt: skip
    results = batched.run_batch(specs, hooks=hooks)
    return specs, results, hooks


def test_a_condition_is_parsed_and_a_bad_one_is_refused_by_name() -> None:
    assert parse_condition("none").kind is None
    c = parse_condition("81:penalties")
    assert (c.states, c.kind) == (frozenset({81}), "penalties")
    assert c.deaf_to(-5.0) and not c.deaf_to(200.0) and not c.deaf_to(0.0)
    g = parse_condition("82,84:goals")
    assert g.states == frozenset({82, 84}) and g.deaf_to(200.0) and not g.deaf_to(-4.0)
    both = parse_condition("~81:both")
    assert 81 not in both.states and len(both.states) == 161
    assert both.deaf_to(-5.0) and both.deaf_to(200.0)
    assert len(parse_condition("all:both").states) == 162
    with pytest.raises(SystemExit, match="KIND one of penalties, goals, both"):
        parse_condition("81:rewards")
    assert parse_condition("0-80,84:both").states == frozenset([*range(81), 84])
    assert parse_condition("~0-80:both").states == frozenset(range(81, 162))
    parted = parse_condition("81/parted:both")
    assert parted.rows == "parted" and parted.is_deaf(170, 81) and not parted.is_deaf(81, 81)
    base = parse_condition("81/base:goals")
    assert base.is_deaf(81, 81) and not base.is_deaf(170, 81) and not base.is_deaf(82, 82)
    whole = parse_condition("81:both")
    assert whole.is_deaf(170, 81) and whole.is_deaf(81, 81)
    with pytest.raises(SystemExit, match="after '/', 'base' or 'parted', not 'kids'"):
        parse_condition("81/kids:both")
    with pytest.raises(SystemExit, match="the range '9-3' is empty"):
        parse_condition("9-3:goals")
    with pytest.raises(SystemExit, match="'x' is not a base state or a range A-B"):
        parse_condition("81,x:goals")
    with pytest.raises(SystemExit, match="state 162 is not a base state 0-161"):
        parse_condition("162:goals")
    with pytest.raises(SystemExit, match="no state is left deaf"):
        parse_condition("~all:both")


def test_no_deaf_state_changes_nothing_and_the_penalties_are_all_tallied() -> None:
    specs, results, hooks = _run("none")
    plain = batched.run_batch(specs)
    assert [(r.goals, r.total_reward) for r in results] == [
        (r.goals, r.total_reward) for r in plain
    ]
    assert sum(r.goals for r in results) > 0
    for r, t in zip(results, hooks.tallies, strict=True):
        # every penalty the robot earned is credited to a rule, and counted by it
        assert int(t.obstacle.sum()) == r.obstacle_penalties
        assert int(t.turning.sum()) == r.turn_penalties
        assert int(t.uses.sum()) > 0.9 * r.steps
        assert int(t.uses_parted.sum()) == 0  # PS parts no state
    assert sum(int(t.turning.sum()) for t in hooks.tallies) > 0


def test_state_81_deaf_to_penalties_keeps_exactly_the_goals_credit() -> None:
    _, _, hooks = _run("81:penalties")
    reached = 0
    for agent, goal_81 in zip(hooks.agents, hooks.goal_81, strict=True):
        np.testing.assert_allclose(agent.weights[81], W0 + goal_81, rtol=0, atol=1e-9)
        reached += bool(np.any(goal_81 > 0))
    assert reached > 0, "no goal's credit reached state 81: the test would prove nothing"
    # the robot still earned penalties in 81, which its weights there did not keep
    assert sum(int(t.turning[81].sum() + t.obstacle[81].sum()) for t in hooks.tallies) > 0


def test_state_81_deaf_to_goals_keeps_only_what_the_penalties_took() -> None:
    _, _, hooks = _run("81:goals")
    took = 0
    for agent in hooks.agents:
        assert np.all(agent.weights[81] <= W0)
        took += bool(np.any(agent.weights[81] < W0))
    assert took > 0
    assert any(np.any(g > 0) for g in hooks.goal_81), "no goal reached 81: nothing was undone"


def test_with_partition_the_states_parted_from_81_stay_at_w0_too() -> None:
    _, _, hooks = _run("81:both", method="partition", arena="default", steps=5000, runs=4)
    rows_81 = 0
    for agent in hooks.agents:
        parent = agent.parent
        for s in range(agent.n_states):
            if s == 81 or (s >= 162 and parent[s] == 81):
                np.testing.assert_array_equal(agent.weights[s], np.full(4, W0))
                rows_81 += s >= 162
        # the other states did learn
        assert np.any(agent.weights[:162] != W0)
    assert rows_81 > 0, "no state was parted from 81: the test would prove nothing"
    # the ticks taken in parted states are counted under their base state, apart
    for agent, t in zip(hooks.agents, hooks.tallies, strict=True):
        assert np.all(t.uses_parted <= t.uses)
        parted_bases = {agent.parent[s] for s in range(162, agent.n_states)}
        assert all(int(t.uses_parted[b].sum()) == 0 for b in range(162) if b not in parted_bases)
    in_parted = sum(int(t.uses_parted[81].sum()) for t in hooks.tallies)
    assert 0 < in_parted < sum(int(t.uses[81].sum()) for t in hooks.tallies)
    outcome = credit_ablation.Outcome(
        parse_condition("81:both"), [], hooks.tallies, [[0.25] * 4] * 4, [0.5] * 4, 0.0
    )
    lines = credit_ablation.state_81_lines([outcome])
    share = 100 * in_parted / sum(int(t.uses[81].sum()) for t in hooks.tallies)
    assert lines[-1].split("|")[-1].strip() == f"{share:.0f} %"
    # at w0 in 81 and its parted states, each part takes each action about a quarter of the time
    own = lines[-1].split("|")[1].split()
    assert all(15 <= float(v) <= 35 for v in own[::2])


def test_only_the_states_parted_from_81_or_only_its_own_row_can_stay_at_w0() -> None:
    for text in ("81/parted:both", "81/base:both"):
        _, _, hooks = _run(text, method="partition", arena="default", steps=5000, runs=4)
        parted_rows = learned = 0
        for agent, first in zip(hooks.agents, hooks.first, strict=True):
            parent = agent.parent
            # the base row stays at w0 only when it is the deaf one
            assert bool(np.all(agent.weights[81] == W0)) == (text == "81/base:both")
            for s in range(162, agent.n_states):
                if parent[s] == 81:
                    parted_rows += 1
                    kept = bool(np.all(agent.weights[s] == first[s]))
                    if text == "81/parted:both":
                        assert kept, f"state {s}, parted from 81, learned"
                    learned += not kept
        assert parted_rows > 0, "no state was parted from 81: the test would prove nothing"
        if text == "81/base:both":
            assert learned > 0, "no state parted from 81 learned: the test would prove nothing"


def test_the_table_reads_the_goals_at_the_early_step_and_pairs_the_conditions() -> None:
    _, none, hooks_none = _run("none")
    _, deaf, hooks_deaf = _run("all:both")
    outcomes = [
        credit_ablation.Outcome(parse_condition(text), results, hooks.tallies,
                                [list(a.probabilities(81)) for a in hooks.agents], [0.5] * 3, 0.0)
        for text, results, hooks in (("none", none, hooks_none), ("all:both", deaf, hooks_deaf))
    ]  # fmt: skip
    lines = credit_ablation.outcome_lines(outcomes, 3000, 1000)
    assert lines[1].split("|")[0].strip() == "none"
    diff = np.mean([d.goals - n.goals for d, n in zip(deaf, none, strict=True)])
    assert f"{diff:+.2f} +- " in lines[2].split("|")[-1]
    assert credit_ablation.goals_at(none[0], 1000) <= none[0].goals
    # every state at w0 is Random Search: no action leads in 81
    assert "none 3" in "\n".join(credit_ablation.state_81_lines(outcomes))


def test_clauses_joined_by_plus_make_one_condition() -> None:
    c = parse_condition("~0,81:both+81:goals")
    parent = list(range(162))
    # a penalty's credit: every state but 0 and 81 keeps its row; 81 learns from it
    assert c.deaf_rows(-5.0, parent) == [s for s in range(162) if s not in (0, 81)]
    # a goal's credit: 81 is deaf to it as well, so only state 0 learns from the goals
    assert c.deaf_rows(200.0, parent) == list(range(1, 162))
    assert c.deaf_rows(0.0, parent) == []
    with pytest.raises(SystemExit, match="'none' cannot be a clause"):
        parse_condition("none+81:goals")
    with pytest.raises(SystemExit, match="KIND one of"):
        parse_condition("81:both+82:rewards")
    # on a real run: 81 took only what the penalties took, state 0 learned, the rest kept w0
    _, _, hooks = _run("~0,81:both+81:goals")
    took = 0
    for agent in hooks.agents:
        assert np.all(agent.weights[81] <= W0)
        took += bool(np.any(agent.weights[81] < W0))
        rest = [s for s in range(162) if s not in (0, 81)]
        np.testing.assert_array_equal(agent.weights[rest], np.full((len(rest), 4), W0))
    assert took > 0
    assert any(np.any(agent.weights[0] != W0) for agent in hooks.agents)
    assert any(np.any(g > 0) for g in hooks.goal_81), "no goal reached 81: nothing was undone"


def test_the_busiest_states_are_listed_by_their_ticks() -> None:
    config = with_overrides(Config(), {"sim.arena": "open"})
    specs = make_specs(ExperimentSpec(runs=2, steps=2000, seed=0, config=config,
                                      methods=("profit_sharing",)))  # fmt: skip
    outcome = credit_ablation.run_condition(parse_condition("none"), specs, config)
    lines = credit_ablation.top_state_lines(outcome, 3)
    assert len(lines) == 4 and "the 3 base states with the most ticks under 'none'" in lines[0]
    uses = np.sum([t.uses for t in outcome.tallies], axis=0).sum(axis=1)
    listed = [int(line.split(":")[0]) for line in lines[1:]]
    assert listed == sorted(listed, key=lambda s: -uses[s])[:3]
    assert uses[listed[-1]] >= np.sort(uses)[-3]
    for line in lines[1:]:
        shares = [int(x) for x in line.split("|")[1].replace("%", "").split()]
        assert abs(sum(shares) - 100) <= 2  # four rounded shares of one state's ticks
