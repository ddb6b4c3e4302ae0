"""The State Partition Method: when a state must and must not be parted, and revisits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from khepera_rt.config import LearnerConfig
from khepera_rt.learn import TABLE1, make_agent
from khepera_rt.learn.partition import StatePartition

H0 = (0.0,) * 15


def shifted(distance: float) -> tuple[float, ...]:
    """A history at exactly ``distance`` from H0 (all of it in the first component)."""
    return (distance,) + (0.0,) * 14


def visited(part: StatePartition, state: int, times: int) -> StatePartition:
    part.visits[state] = times
    return part


def new_partition(**kw) -> StatePartition:
    args = {"n_base_states": 162, "vigilance": 3.0, "min_visits": 40, "max_states": 4096}
    args.update(kw)
    return StatePartition(**args)


def test_a_partition_that_must_happen():
    part = visited(new_partition(), 87, 41)
    assert part.observe(87, 3, 20, H0) == -1  # first record
    assert part.table[(87, 3)] == (20, H0)
    new = part.observe(87, 3, 155, shifted(3.0))  # contradiction, 41 > N, distance == p
    assert new == 162
    assert part.n_states == 163 and part.n_parted == 1
    assert part.parent[new] == 87
    assert part.patterns[new] == shifted(3.0)
    assert part.children[87] == [new]
    assert part.table[(new, 3)] == (155, shifted(3.0))
    assert part.table[(87, 3)] == (20, H0)  # the old record stays


def test_no_partition_when_visits_are_not_over_n():
    part = visited(new_partition(), 87, 40)
    part.observe(87, 3, 20, H0)
    assert part.observe(87, 3, 155, shifted(5.0)) == -1
    assert part.n_parted == 0
    part.visits[87] = 41
    assert part.observe(87, 3, 155, shifted(5.0)) == 162


def test_no_partition_when_histories_are_closer_than_p():
    part = visited(new_partition(), 87, 1000)
    part.observe(87, 3, 20, H0)
    assert part.observe(87, 3, 155, shifted(math.nextafter(3.0, 0.0))) == -1
    assert part.n_parted == 0
    assert part.table[(87, 3)] == (20, H0)  # s_u = s_t: nothing changes


def test_no_contradiction_when_the_next_base_state_agrees():
    part = visited(new_partition(), 87, 1000)
    part.observe(87, 3, 20, H0)
    assert part.observe(87, 3, 20, shifted(10.0)) == -1
    assert part.n_parted == 0


def test_no_record_without_a_full_history():
    part = visited(new_partition(), 87, 1000)
    assert part.observe(87, 3, 20, None) == -1
    assert part.table == {}


def test_without_the_novelty_check_a_pattern_near_an_existing_one_is_parted():
    # The paper's control is N and Eq. 3 alone: the new history is compared with the
    # record's, not with the patterns already parted off the base state.
    part = visited(new_partition(), 87, 1000)
    part.observe(87, 3, 20, H0)
    assert part.observe(87, 3, 155, shifted(6.0)) == 162
    assert part.observe(87, 3, 81, shifted(4.0)) == 163


def test_a_new_pattern_must_not_resonate_with_an_existing_one():
    part = visited(new_partition(novelty_check=True), 87, 1000)
    part.observe(87, 3, 20, H0)
    first = part.observe(87, 3, 155, shifted(6.0))
    assert first == 162
    # another contradiction with a history within p of the first pattern: no second state
    assert part.observe(87, 3, 81, shifted(4.0)) == -1
    # one far from both H0 and the first pattern: a second state
    assert part.observe(87, 3, 81, shifted(-6.0)) == 163
    assert part.children[87] == [162, 163]


def test_the_state_cap_stops_partitions():
    part = visited(new_partition(max_states=162), 87, 1000)
    part.observe(87, 3, 20, H0)
    assert part.observe(87, 3, 155, shifted(6.0)) == -1


def test_revisit_classification_on_both_sides_of_p():
    part = visited(new_partition(), 87, 1000)
    part.observe(87, 3, 20, H0)
    child = part.observe(87, 3, 155, shifted(6.0))
    pattern = shifted(6.0)
    just_inside = (6.0 - math.nextafter(3.0, 0.0),) + (0.0,) * 14
    at_p = (3.0,) + (0.0,) * 14
    assert math.dist(just_inside, pattern) < 3.0
    assert part.classify(87, just_inside) == child
    assert math.dist(at_p, pattern) == 3.0
    assert part.classify(87, at_p) == 87  # distance == p: not the parted state
    assert part.classify(87, pattern) == child
    assert part.classify(87, None) == 87  # no full history yet: base state
    assert part.classify(20, pattern) == 20  # a state with no parted states


def test_revisit_joins_the_nearest_parted_state():
    part = visited(new_partition(vigilance=3.0), 87, 1000)
    part.observe(87, 3, 20, H0)
    a = part.observe(87, 3, 155, shifted(6.0))
    b = part.observe(87, 3, 81, shifted(10.0))
    assert (a, b) == (162, 163)
    assert part.classify(87, shifted(7.9)) == a
    assert part.classify(87, shifted(8.1)) == b


# --- the same rules through the agent, with readings ------------------------------------------
LEVEL = {0: 100, 1: 600, 2: 900}


def readings(y):
    proximity = [LEVEL[v] for v in y[:4] for _ in range(2)]
    light = [450] * 8
    light[2] = light[3] = 200 if y[4] == 0 else 450
    return proximity, light


A, B, C, D, J = (2, 0, 2, 2, 1), (0, 0, 0, 0, 1), (2, 0, 2, 0, 1), (2, 1, 2, 0, 1), (0, 2, 0, 0, 1)
L, E = (2, 0, 2, 0, 0), (2, 2, 2, 2, 1)


def walk(agent, path):
    decisions = [agent.step(*readings(y), 0.0) for y in path]
    agent.end_episode(0.0)
    return decisions


@pytest.mark.parametrize("child_weights", ["parent", "w0"])
def test_agent_parts_the_aliased_junction_and_classifies_revisits(child_weights):
    config = LearnerConfig(method="partition", child_weights=child_weights)
    agent = make_agent(config, np.random.default_rng(0))
    j = TABLE1.state_of(J)
    parted_at = None
    for episode in range(120):
        # whatever the agent chooses at J, the next place depends on the branch only
        path = [A, C, D, J, L] if episode % 2 == 0 else [B, C, D, J, E]
        decisions = walk(agent, path)
        if any(d.parted for d in decisions):
            parted_at = episode
            break
    assert parted_at is not None
    assert agent.visits[j] > 40  # not before the junction was entered more than N times
    assert agent.n_parted == 1 and agent.n_states == 163
    child = 162
    assert agent.parent[child] == j
    pattern = agent.patterns[child]
    branch = [A, B][parted_at % 2]
    assert pattern == tuple(float(v) for v in D + C + branch)
    expected = agent.weights[j] if child_weights == "parent" else np.full(4, 50.0)
    np.testing.assert_array_equal(agent.weights[child], expected)
    # revisits: the branch of the pattern joins the parted state, the other stays in J
    same = walk(agent, [branch, C, D, J])[-1]
    other = walk(agent, [[B, A][parted_at % 2], C, D, J])[-1]
    assert (same.base_state, same.state) == (j, child)
    assert (other.base_state, other.state) == (j, j)


def test_profit_sharing_never_parts():
    agent = make_agent(LearnerConfig(method="profit_sharing"), np.random.default_rng(0))
    for episode in range(120):
        walk(agent, [A, C, D, J, L] if episode % 2 == 0 else [B, C, D, J, E])
    assert agent.n_parted == 0 and agent.n_states == 162
