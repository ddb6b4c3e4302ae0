"""The control loop over the real in-process simulator, client and learner.

Virtual-clock runs check the loop's logic exactly (counters, messages, goals, faults,
snapshots); real-clock runs check the schedule (absolute deadlines, skipped periods).
"""

from __future__ import annotations

import asyncio
import itertools
import time

import msgspec
import pytest

from khepera_rt import messages, runtime
from khepera_rt.config import Config, with_overrides
from khepera_rt.sim.firmware import FaultPlan


def cfg(**overrides: object) -> Config:
    return with_overrides(Config(), {"runtime.seed": 3, **overrides}, "test")


def of(pub: runtime.ListPublisher, kind: type) -> list:  # type: ignore[type-arg]
    return [m for m in pub.messages if isinstance(m, kind)]


async def test_virtual_clock_jumps_to_deadlines_and_never_goes_back() -> None:
    clock = runtime.VirtualClock(5.0)
    await clock.sleep_until(7.5)
    assert clock.now() == 7.5
    await clock.sleep_until(6.0)
    assert clock.now() == 7.5


async def test_real_clock_sleeps_until_an_absolute_time() -> None:
    clock = runtime.RealClock()
    target = clock.now() + 0.03
    await clock.sleep_until(target)
    assert clock.now() >= target
    before = clock.now()
    await clock.sleep_until(before - 1.0)  # the past: at once (bound loose for loaded machines)
    assert clock.now() - before < 0.5


async def test_fast_run_counts_publishes_every_tick_and_keeps_the_schedule() -> None:
    pub = runtime.ListPublisher()
    config = cfg(**{"runtime.weights_every": 50})
    loop, _fw = await runtime.build_fast_loop(config, publisher=pub)
    await loop.run(200)
    assert loop.steps == 200 and loop.missed_ticks == 0 and loop.link_faults == 0
    states = of(pub, messages.StateSnapshot)
    sensors = of(pub, messages.SensorSnapshot)
    assert [s.step for s in states] == list(range(200)) == [s.step for s in sensors]
    # the virtual clock ticks at exactly t0 + k * period
    assert [s.time for s in states[:3]] == [0.0, 0.1, 0.2]
    assert states[-1].time == pytest.approx(19.9)
    assert all(s.lateness == 0.0 for s in states)
    assert states[-1].total_reward == loop.total_reward
    assert sum(s.reward for s in states) == pytest.approx(loop.total_reward)
    assert all(len(s.proximity) == 8 and len(s.light) == 8 for s in sensors)
    assert all(len(s.group_means) == 5 for s in sensors)
    weights = of(pub, messages.WeightsSnapshot)
    # taken after the tick is counted: "50 ticks done", what a resume continues from
    assert [w.step for w in weights] == [50, 100, 150, 200]
    events = of(pub, messages.Event)
    assert events[0].kind == "start"
    # one collision event a contact, when it begins; the counter counts the ticks in contact
    level = cfg().reward.obstacle_proximity_min
    touching = [max(s.proximity) >= level for s in sensors]
    onsets = sum(
        now and not before for before, now in zip([False, *touching[:-1]], touching, strict=True)
    )
    assert sum(touching) == loop.collisions > onsets > 0
    assert sum(e.kind == "collision" for e in events) == onsets
    assert loop.agent.steps == 200  # type: ignore[attr-defined]


async def test_null_publisher_builds_nothing_and_gives_the_same_run() -> None:
    a, _ = await runtime.build_fast_loop(cfg())
    b, _ = await runtime.build_fast_loop(cfg(), publisher=runtime.ListPublisher())
    await a.run(300)
    await b.run(300)
    assert a.total_reward == b.total_reward
    assert a.snapshot().learner == b.snapshot().learner


async def test_every_goal_ends_the_episode_and_resets_the_robot() -> None:
    # every reading after any action is a goal: the loop must reset the robot each tick and
    # never step
    pub = runtime.ListPublisher()
    config = cfg(**{"reward.goal_light_max": 512, "reward.goal_reached_by": "any_action"})
    loop, fw = await runtime.build_fast_loop(config, publisher=pub)
    placed = []
    real_reset = loop.reset_robot

    async def counting_reset() -> bool:
        placed.append(await real_reset())
        return placed[-1]

    loop.reset_robot = counting_reset
    await loop.run(20)
    assert loop.goals == 20 and placed == [True] * 20
    assert loop.total_reward == 20 * config.reward.goal_reward
    assert loop.agent.steps == 0 and loop.agent.episodes == 20  # type: ignore[attr-defined]
    assert (fw.robot.speed_l, fw.robot.speed_r) == (0, 0)
    states = of(pub, messages.StateSnapshot)
    assert all(s.action == -1 and s.goals == i + 1 for i, s in enumerate(states))
    assert sum(e.kind == "goal" for e in of(pub, messages.Event)) == 20


async def test_resume_from_a_snapshot_continues_exactly() -> None:
    config = cfg()
    whole, _ = await runtime.build_fast_loop(config)
    await whole.run(600)
    first, _ = await runtime.build_fast_loop(config)
    await first.run(300)
    wire = messages.encode(first.snapshot())  # through MessagePack, as a checkpoint is
    snap = messages.decode_as(wire, messages.WeightsSnapshot)
    assert snap.sim_state and snap.step == 300 and snap.clock_time == pytest.approx(29.9)
    second, _ = await runtime.build_fast_loop(config, resume=snap)
    await second.run(300)
    a, b = whole.snapshot(), second.snapshot()
    assert b.step == 600
    assert a.total_reward == b.total_reward and a.collisions == b.collisions
    assert a.learner == b.learner
    assert a.sim_state == b.sim_state
    assert a.clock_time == b.clock_time


async def test_a_published_weights_snapshot_resumes_exactly() -> None:
    # what the checkpoint service stores is the bus's weights message, not serve's own
    # snapshot: it must continue the run just as exactly
    config = cfg(**{"runtime.weights_every": 100})
    whole, _ = await runtime.build_fast_loop(config)
    await whole.run(500)
    pub = runtime.ListPublisher()
    first, _ = await runtime.build_fast_loop(config, publisher=pub)
    await first.run(250)
    published = of(pub, messages.WeightsSnapshot)
    assert [w.step for w in published] == [100, 200]
    snap = messages.decode_as(messages.encode(published[-1]), messages.WeightsSnapshot)
    assert snap.learner.step == first.agent.steps - 50  # type: ignore[attr-defined]
    second, _ = await runtime.build_fast_loop(config, resume=snap)
    await second.run(300)
    a, b = whole.snapshot(), second.snapshot()
    assert b.step == 500
    assert a.total_reward == b.total_reward
    assert a.learner == b.learner
    assert a.sim_state == b.sim_state


async def test_lost_ticks_are_not_learned_and_the_motors_stop() -> None:
    pub = runtime.ListPublisher()
    config = cfg(**{"runtime.max_missed_ticks": 2})
    loop, fw = await runtime.build_fast_loop(config, publisher=pub)
    await loop.run(30)
    assert loop.link_faults == 0
    answer = fw.receive
    # the robot still obeys every request but none of its replies comes back
    fw.receive = lambda data: answer(data) and b""  # type: ignore[method-assign]
    await loop.run(6)
    assert loop.link_faults >= 6 and not loop.link_ok
    assert loop.agent.steps == 30  # type: ignore[attr-defined]  # nothing learned meanwhile
    # D,0,0 reached the robot even though its acknowledgement was lost
    assert (fw.robot.speed_l, fw.robot.speed_r) == (0, 0)
    kinds = [e.kind for e in of(pub, messages.Event)]
    assert kinds.count("link_lost") == 1 and "motors_stopped" in kinds
    assert kinds.count("link_fault") >= 6
    fw.receive = answer  # type: ignore[method-assign]
    await loop.run(10)
    assert loop.link_ok and "link_regained" in [e.kind for e in of(pub, messages.Event)]
    assert loop.agent.steps == 40  # type: ignore[attr-defined]  # learning went on
    assert loop.steps == 46


@pytest.mark.parametrize(
    "plan",
    [
        FaultPlan(junk_rate=0.2),
        FaultPlan(truncate_rate=0.1),
        FaultPlan(drop_rate=0.1),
        FaultPlan(banner_every=2.0),
    ],
    ids=["junk", "truncated", "missing", "banner"],
)
async def test_each_reply_fault_is_counted_and_never_learned(plan: FaultPlan) -> None:
    pub = runtime.ListPublisher()
    loop, _ = await runtime.build_fast_loop(cfg(), publisher=pub, faults=plan)
    await loop.run(200)
    faults = [e for e in of(pub, messages.Event) if e.kind == "link_fault"]
    assert loop.link_faults == len(faults) > 0
    states = of(pub, messages.StateSnapshot)
    # the learner saw exactly the ticks whose readings arrived; a tick is published only
    # when its D was acknowledged too
    assert 0 < loop.readings_lost <= loop.link_faults
    assert loop.agent.steps == 200 - loop.readings_lost  # type: ignore[attr-defined]
    assert len(states) == 200 - loop.link_faults


async def test_out_of_range_and_error_replies_fail_the_tick() -> None:
    # Real firmware answering something else: a sim command the robot does not know
    pub = runtime.ListPublisher()
    loop, fw = await runtime.build_fast_loop(cfg(), publisher=pub)
    await loop.run(5)
    original = fw.receive
    fw.receive = lambda data: b"n,1,2,3,4,5,6,7,2000\r\no,1,1,1,1,1,1,1,1\r\n"  # type: ignore[method-assign]
    await loop.run(1)
    fw.receive = lambda data: b"z,Protocol error\r\n"  # type: ignore[method-assign]
    await loop.run(1)
    fw.receive = lambda data: b"Command not found\r\n"  # type: ignore[method-assign]
    await loop.run(1)
    fw.receive = original  # type: ignore[method-assign]
    await loop.run(3)
    details = [e.detail for e in of(pub, messages.Event) if e.kind == "link_fault"]
    assert [d.split(":")[0] for d in details] == [
        "out_of_range",
        "protocol_error",
        "command_not_found",
    ]
    assert loop.agent.steps == 8 and loop.link_ok  # type: ignore[attr-defined]


async def test_a_vanished_port_is_reopened_with_backoff_and_learning_resumes() -> None:
    pub = runtime.ListPublisher()
    loop, fw = await runtime.build_fast_loop(
        cfg(), publisher=pub, faults=FaultPlan(vanish_after=3.0)
    )
    stop = asyncio.Event()

    async def replug() -> None:
        for _ in range(100_000):
            if loop.reopens >= 4:
                fw.reappear()
                return
            await asyncio.sleep(0)

    helper = asyncio.create_task(replug())
    await asyncio.wait_for(loop.run(100, stop), 30)
    await helper
    assert loop.reopens >= 4 and loop.link_ok
    kinds = [e.kind for e in of(pub, messages.Event)]
    assert kinds.index("link_lost") < kinds.index("link_regained")
    # the reopen attempts waited on the (virtual) clock: 4 jittered delays, at least
    # half the first one each (0.05 s) and growing
    assert loop.clock.now() > 100 * 0.1 + 4 * 0.05
    assert loop.missed_ticks >= 2
    assert loop.agent.steps == loop.steps - loop.readings_lost  # type: ignore[attr-defined]


async def test_overrun_skips_whole_periods_and_never_runs_back_to_back() -> None:
    pub = runtime.ListPublisher()
    config = cfg(**{"runtime.tick_period": 0.02})
    loop, fw = await runtime.build_fast_loop(config, publisher=pub)
    clock = runtime.RealClock()
    loop.clock = clock
    loop.client.transport.clock = clock.now  # type: ignore[attr-defined]
    fw.robot.advance_to_step(0)

    async def hog() -> None:
        await asyncio.sleep(0.1)
        time.sleep(0.15)  # the event loop blocked, as by a CPU hog: >= 7 periods lost

    hogger = asyncio.create_task(hog())
    await asyncio.wait_for(loop.run(40), 30)
    await hogger
    states = of(pub, messages.StateSnapshot)
    assert loop.missed_ticks >= 6
    overruns = [e for e in of(pub, messages.Event) if e.kind == "overrun"]
    assert overruns and states[-1].missed_ticks == loop.missed_ticks
    d0 = states[0].time - states[0].lateness
    for s in states:
        # every tick's deadline is d0 + k * period exactly (k counting the skipped periods):
        # no drift; and it starts less than a period after it: no catch-up burst
        k = s.step + s.missed_ticks
        assert s.time - s.lateness == pytest.approx(d0 + k * 0.02, abs=1e-6)
        assert 0 <= s.lateness < 0.02
    # and the hog really hit: one tick waited for it far beyond a period
    gaps = [b.time - a.time for a, b in itertools.pairwise(states)]
    assert max(gaps) > 0.14


async def test_snapshot_round_trips_through_the_schema_struct() -> None:
    loop, _ = await runtime.build_fast_loop(cfg())
    await loop.run(10)
    snap = loop.snapshot()
    again = msgspec.msgpack.decode(msgspec.msgpack.encode(snap), type=messages.WeightsSnapshot)
    assert again == snap and snap.schema_version == messages.SCHEMA_VERSION
    assert snap.last_action in range(4)


async def test_an_unhandled_error_stops_the_motors_before_it_propagates() -> None:
    pub = runtime.ListPublisher()
    loop, fw = await runtime.build_fast_loop(cfg(), publisher=pub)
    await loop.run(20)
    assert (fw.robot.speed_l, fw.robot.speed_r) != (0, 0)  # every action drives the wheels

    def broken(*args: object) -> object:
        raise ZeroDivisionError("learner bug")

    loop.agent.step = broken  # type: ignore[method-assign]
    with pytest.raises(ZeroDivisionError):
        await loop.run(5)
    assert (fw.robot.speed_l, fw.robot.speed_r) == (0, 0)
    stop = of(pub, messages.Event)[-1]
    assert stop.kind == "stop" and "learner bug" in stop.detail


async def test_a_real_robot_goal_stops_the_motors_and_waits_for_the_operator() -> None:
    # every tick is a goal
    config = cfg(**{"reward.goal_light_max": 512, "reward.goal_reached_by": "any_action"})
    loop, fw = await runtime.build_fast_loop(config)
    loop.clock = runtime.RealClock()  # the operator works in real time
    loop.client.transport.clock = loop.clock.now  # type: ignore[attr-defined]
    fw.robot.advance_to_step(0)
    stop = asyncio.Event()
    operator = runtime.OperatorReset(loop.client, stop)
    loop.reset_robot = operator
    fw.robot.set_speeds(8, 8)  # moving when the goal is seen
    task = asyncio.create_task(loop.run(None, stop))
    for _ in range(500):
        if operator.waiting:
            break
        await asyncio.sleep(0.01)
    assert operator.waiting and loop.goals == 1
    assert (fw.robot.speed_l, fw.robot.speed_r) == (0, 0)
    await asyncio.sleep(0.3)  # ticks do not run while the operator carries the robot
    assert loop.steps == 0 and loop.missed_ticks == 0
    operator.release()
    for _ in range(500):
        if loop.goals >= 2:
            break
        await asyncio.sleep(0.01)
    # the schedule restarted from now: the 0.3 s spent waiting (3 periods) is not counted as
    # missed; one late tick on a loaded machine may be
    assert loop.goals >= 2 and loop.missed_ticks < 3
    stop.set()
    await asyncio.wait_for(task, 10)


async def test_last_episode_length_is_the_ticks_between_goals() -> None:
    # a goal rule loose enough that several episodes end within the run
    config = with_overrides(
        Config(), {"runtime.seed": 3, "reward.goal_light_max": 420}, "test"
    )
    loop, _fw = await runtime.build_fast_loop(config)
    goal_steps: list[int] = []
    lengths: list[int | None] = []

    def on_step(step: int) -> None:
        if loop.goals != len(goal_steps):
            goal_steps.append(step)
            lengths.append(loop.last_episode_steps)
        assert loop.episode_steps >= 0

    loop.on_step = on_step
    await loop.run(steps=800)
    await loop.shutdown("test done")
    assert len(goal_steps) >= 3
    # an episode counts its ticks, the goal's included: the first from step 1
    assert lengths[0] == goal_steps[0]
    assert lengths[1:] == [b - a for a, b in itertools.pairwise(goal_steps)]
    assert loop.episode_steps == 800 - goal_steps[-1]
