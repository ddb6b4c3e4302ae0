"""Learning together (issue 13, item 4): what a goal shares, what a receiver refuses, the merge,
and the shared-arena lockstep that measures it.  The bus end to end: test_share_e2e.py."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from test_learn_agent import drive

from khepera_rt import messages
from khepera_rt.config import Config, ConfigError, LearnerConfig, from_mapping, with_overrides
from khepera_rt.experiment.batched import run_batch
from khepera_rt.experiment.run import RunSpec
from khepera_rt.learn import make_agent, restore_agent
from khepera_rt.learn.agent import Agent
from khepera_rt.learn.sharing import (
    INBOX_MAX,
    Merged,
    Receiver,
    Refused,
    ShareInbox,
    check_share,
    increment_bound,
    merge_share,
    share_of,
)
from khepera_rt.learn.toy import AliasedCorridor
from khepera_rt.messages import LearnerState, ShareCredit

CONFIG = Config()
KEY_A = "khepera/a/share/credit"


def learned_agent(seed: int = 11, steps: int = 1500) -> Agent:
    """A partition learner that has reached goals and parted states on the aliased corridor
    (a Table 1 encoding: its readings are Khepera readings)."""
    agent = make_agent(LearnerConfig(min_visits=10), np.random.default_rng(seed))
    env_rng = np.random.default_rng(99)
    env = AliasedCorridor()
    drive(agent, env, env_rng, steps, (env.reset(env_rng), 0.0))
    return agent


def a_goal(agent: Agent) -> ShareCredit:
    """Step ``agent`` to a goal of +200 now; its share."""
    agent.step([100] * 8, [450] * 8, 0.0)
    agent.end_episode(200.0)
    msg = share_of(agent, "a", step=agent.steps, time=1.0, goal=1, run_id="r1")
    assert msg is not None
    return msg


def test_sharing_is_off_by_default_and_its_fraction_is_checked() -> None:
    assert CONFIG.share.enabled is False and CONFIG.share.fraction == 1.0
    for bad in (0, 1.5, math.nan, -0.1):
        with pytest.raises(ConfigError, match=r"share\.fraction"):
            from_mapping({"share": {"fraction": bad}})
    assert from_mapping({"share": {"enabled": True, "fraction": 0.25}}).share.fraction == 0.25


def test_a_goal_shares_exactly_what_its_credit_gave_the_base_states() -> None:
    agent = make_agent(LearnerConfig(min_visits=10), np.random.default_rng(11))
    env_rng = np.random.default_rng(99)
    env = AliasedCorridor()
    (proximity, light), reward = env.reset(env_rng), 0.0
    goals, parted_credit = 0, False
    for _ in range(3000):
        d = agent.step(proximity, light, reward)
        (proximity, light), reward, terminated = env.step(d.action)
        if not terminated:
            continue
        goals += 1
        before = agent.weights.copy()
        agent.end_episode(reward)
        gained = agent.weights - before
        msg = share_of(agent, "a", step=agent.steps, time=2.5, goal=goals, run_id="r1")
        assert msg is not None and msg.n_base_states == 162 and msg.n_actions == 4
        sent = np.zeros((162, 4))
        sent[msg.states] = msg.increments
        # the same floats as the credit added, every base rule
        np.testing.assert_array_equal(before[:162] + sent, agent.weights[:162])
        assert msg.states == sorted(set(msg.states)) and all(0 <= s < 162 for s in msg.states)
        parted_credit |= bool((gained[162:] != 0).any())
        proximity, light = env.reset(env_rng)
        reward = 0.0
    # parted states got credit too, and were not sent
    assert goals >= 5 and agent.n_parted >= 1 and parted_credit
    # no credit, no share: Random Search, or before any goal
    lone = make_agent(LearnerConfig(method="random"), np.random.default_rng(1))
    lone.step([100] * 8, [450] * 8, 0.0)
    lone.end_episode(200.0)
    assert share_of(lone, "b", step=1, time=0.0, goal=1) is None
    assert share_of(make_agent(LearnerConfig(), np.random.default_rng(1)), "c", step=0,
                    time=0.0, goal=1) is None  # fmt: skip


def test_every_malformed_or_forged_share_is_refused_with_its_reason() -> None:
    msg = a_goal(learned_agent())
    me = Receiver.of(make_agent(LearnerConfig(), np.random.default_rng(2)), CONFIG, "b")
    assert check_share(msg, me, KEY_A) is None

    def edit(**fields: object) -> ShareCredit:
        return msgspec.structs.replace(msg, **fields)

    row = list(msg.increments[0])
    cases = [
        (msg, "khepera/z/share/credit", "message of robot 'a' on robot 'z'"),
        (msg, "khepera/a/state", "a ShareCredit on topic 'state'"),
        (edit(robot_id="b"), "khepera/b/share/credit", "this robot's own id 'b'"),
        (edit(encoding="0" * 16), KEY_A, "state encoding '0000000000000000' is not"),
        (edit(n_base_states=163), KEY_A, "163 base states and 4 actions; this robot has 162"),
        (edit(schema_version=3), KEY_A, "schema version 3"),
        (edit(goal=0), KEY_A, "goal 0"),
        (edit(states=[], increments=[]), KEY_A, "0 states"),
        (edit(states=[*msg.states, 0]), KEY_A, "rows of increments for"),
        (edit(states=[5, 5], increments=[row, row]), KEY_A, "a state listed twice"),
        (edit(states=[162], increments=[row]), KEY_A, "outside the base states 0..161"),
        (edit(states=[1], increments=[row[:3]]), KEY_A, "without exactly 4 numbers"),
        (edit(states=[1], increments=[[math.nan, 0, 0, 0]]), KEY_A, "not a finite number"),
        (edit(states=[1], increments=[[math.inf, 0, 0, 0]]), KEY_A, "not a finite number"),
        (edit(states=[1], increments=[[1e9, 0, 0, 0]]), KEY_A, "1e+09 exceeds 200"),
        (edit(states=[1], increments=[[-3.0, 0, 0, 0]]), KEY_A, "against the goal reward"),
    ]
    for bad, key, said in cases:
        why = check_share(bad, me, key)
        assert why is not None and said in why, (said, why)


def test_the_merge_adds_the_fraction_into_base_weights_only_and_still_restores() -> None:
    msg = a_goal(learned_agent())
    receiver = learned_agent(seed=12)
    before = receiver.snapshot()
    merged = merge_share(receiver, msg, 0.5)
    after = receiver.snapshot()
    expected = np.array(before.weights)
    expected[msg.states] += np.asarray(msg.increments) * 0.5
    np.testing.assert_array_equal(np.array(after.weights), expected)
    assert merged == int((np.asarray(msg.increments) != 0).sum()) > 0
    # nothing but the weights changed: trace, partition, rng, counters
    assert msgspec.structs.replace(after, weights=before.weights) == before
    # a checkpoint after the merge restores exactly and goes on alike
    state = msgspec.msgpack.decode(msgspec.msgpack.encode(after), type=LearnerState)
    restored = restore_agent(state)
    np.testing.assert_array_equal(restored.weights, receiver.weights)
    for _ in range(200):
        assert restored.step([100] * 8, [450] * 8, -5.0) == receiver.step([100] * 8, [450] * 8,
                                                                          -5.0)  # fmt: skip
    with pytest.raises(ValueError, match="fraction"):
        merge_share(receiver, msg, 0.0)


def test_the_inbox_merges_once_refuses_replays_and_junk_and_bounds_a_flood() -> None:
    msg = a_goal(learned_agent())
    data = messages.encode(msg)
    agent = make_agent(LearnerConfig(), np.random.default_rng(3))
    inbox = ShareInbox(Receiver.of(agent, CONFIG, "b"), 1.0)
    inbox.offer(KEY_A, data)
    inbox.offer(KEY_A, data)  # the same goal again: a duplicate or a replay
    inbox.offer(KEY_A, b"\x93junk")
    inbox.offer(KEY_A, messages.encode(messages.Event(robot_id="a", step=1, time=0, kind="goal")))
    np.testing.assert_array_equal(agent.weights, 50.0)  # nothing merged off the loop
    out = inbox.drain(agent)
    assert isinstance(out[0], Merged) and (out[0].robot_id, out[0].goal) == ("a", 1)
    assert all(isinstance(o, Refused) for o in out[1:]) and len(out) == 4
    assert "goal 1 of a (run r1) is not after goal 1" in out[1].reason  # type: ignore[union-attr]
    assert "not a share message" in out[2].reason  # type: ignore[union-attr]
    assert "not a share message" in out[3].reason  # type: ignore[union-attr]
    expected = np.full((162, 4), 50.0)
    expected[msg.states] += np.asarray(msg.increments)
    np.testing.assert_array_equal(agent.weights, expected)
    assert inbox.counts() == {"merged": 1, "refused": 3, "dropped": 0}
    # a new run of the same robot counts its goals afresh; the next goal of a run is taken
    inbox.offer(KEY_A, messages.encode(msgspec.structs.replace(msg, run_id="r2")))
    inbox.offer(KEY_A, messages.encode(msgspec.structs.replace(msg, goal=2)))
    assert [type(o) for o in inbox.drain(agent)] == [Merged, Merged]
    for _ in range(INBOX_MAX + 10):
        inbox.offer(KEY_A, b"x")
    assert inbox.dropped == 10 and len(inbox.drain(agent)) == INBOX_MAX


def test_the_bound_is_one_goal_of_this_robot() -> None:
    assert increment_bound(CONFIG) == pytest.approx(200.0)
    accumulating = with_overrides(CONFIG, {"learner.trace": "accumulating"})
    assert increment_bound(accumulating) == pytest.approx(2000.0)


class _Sharing:
    """Lockstep hooks that share every goal between the robots of one engine."""

    def __init__(self) -> None:
        self.ids = ["a", "b"]
        self.goals = [0, 0]
        self.seen: list[tuple[int, ShareCredit, np.ndarray]] = []

    def start(self, agents):  # type: ignore[no-untyped-def]
        self.agents = agents
        self.inboxes = [
            ShareInbox(Receiver.of(a, CONFIG, r), 1.0)
            for a, r in zip(agents, self.ids, strict=True)
        ]

    def before_tick(self, k: int) -> None:
        for inbox, agent in zip(self.inboxes, self.agents, strict=True):
            before = agent.weights[:162].copy()
            out = inbox.drain(agent)
            for item in out:
                assert isinstance(item, Merged)
                sender = self.ids.index(item.robot_id)
                _, msg, _ = next(s for s in self.seen if s[0] == sender and s[1].goal == item.goal)
                gained = np.zeros((162, 4))
                gained[msg.states] = msg.increments
                np.testing.assert_allclose(agent.weights[:162] - before, gained, atol=1e-9)

    def after_goal(self, robot: int, k: int) -> None:
        self.goals[robot] += 1
        msg = share_of(self.agents[robot], self.ids[robot], step=k + 1, time=0.0,
                       goal=self.goals[robot])  # fmt: skip
        if msg is None:
            return
        self.seen.append((robot, msg, np.zeros(0)))
        for j, inbox in enumerate(self.inboxes):
            if j != robot:
                inbox.offer(messages.key(self.ids[robot], "share/credit"), messages.encode(msg))


def test_two_robots_in_one_arena_share_their_goals_in_lockstep() -> None:
    # a generous goal so that goals come within a few hundred ticks
    # (the reward readings and the reverse pinned: a change of their defaults leaves these
    # goals as they are)
    cfg = with_overrides(CONFIG, {"sim.arena": "fleet", "reward.goal_light_max": 350,
                                  "reward.goal_reached_by": "any_action",
                                  "reward.turn_rule": "same_direction",
                                  "actions.backward_speed": 2})  # fmt: skip
    specs = [
        RunSpec("partition", i, i, 500, msgspec.to_builtins(
            with_overrides(cfg, {"runtime.seed": 60 + i})), every=500, curve_every=500)
        for i in range(2)
    ]  # fmt: skip
    hooks = _Sharing()
    results = run_batch(specs, shared=True, hooks=hooks)
    assert sum(r.goals for r in results) == len(hooks.seen) >= 10
    assert {robot for robot, _, _ in hooks.seen} == {0, 1}  # each shared, each merged
    assert all(inbox.merged >= 1 for inbox in hooks.inboxes)


def test_a_replay_never_republishes_shares(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from khepera_rt.records import JsonlRecordWriter
    from services import replay

    msg = a_goal(learned_agent())
    path = tmp_path / "rec.jsonl"
    writer = JsonlRecordWriter(path)
    writer.write_message("khepera/a/events", messages.Event(robot_id="a", step=1, time=0.0,
                                                            kind="goal"))  # fmt: skip
    writer.write_message(KEY_A, msg)
    writer.close()
    found = replay.validate(path)
    assert found.shares == 1 and found.messages == 1 and found.bad == 0
    assert list(found.keys) == ["khepera/a/events"]
    assert [type(m) for _, m in replay._messages(path, None)] == [messages.Event]
