"""``state_aliasing.py``: where a state's rules lead from each of its stays, and the tests on it."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import state_aliasing  # noqa: E402

from khepera_rt.client import action_speeds  # noqa: E402
from khepera_rt.config import Config, with_overrides  # noqa: E402
from khepera_rt.experiment.run import ExperimentSpec, make_specs  # noqa: E402
from khepera_rt.learn.encoding import TABLE1  # noqa: E402
from khepera_rt.sim.arena import parse_arena  # noqa: E402
from khepera_rt.sim.engine import Engine  # noqa: E402

SQUARE = [[0, 0], [400, 0], [400, 400], [0, 400], [0, 0]]


def _stays(runs: int = 3, steps: int = 2000):  # type: ignore[no-untyped-def]
    config = with_overrides(Config(), {"sim.arena": "open"})
    specs = make_specs(ExperimentSpec(runs=runs, steps=steps, seed=0, config=config,
                                      methods=("random",)))  # fmt: skip
    return state_aliasing.stays_of(specs)


def test_each_stay_is_an_arrival_whose_history_starts_with_the_stay_before() -> None:
    stays, engine = _stays()
    assert len(stays) > 100
    followed = pairs = 0
    for run in range(3):
        mine = [s for s in stays if s.run == run]  # the stays are noted robot by robot
        for before, after in itertools.pairwise(mine):
            if not after.history:
                continue  # an episode's start (after a goal)
            pairs += 1
            assert after.state != before.state
            # the learner pushes the y of the state it leaves: the stay before's
            followed += after.history[0] == TABLE1.y_of(before.state)
            assert after.history[1:] == before.history[: len(after.history) - 1]
    assert pairs > 100 and followed == pairs
    # a stay is noted at its first tick, where the readings put the robot in its state: the
    # noise-free readings there mostly agree (noise can move a reading across an edge)
    poses = np.array([s.pose for s in stays])
    states = state_aliasing.encode_all(engine, poses[:, 0], poses[:, 1], poses[:, 2])
    agree = float(np.mean(states == np.array([s.state for s in stays])))
    assert agree > 0.8


def test_repeating_an_action_leads_where_the_simulators_motion_first_changes_the_state() -> None:
    arena = parse_arena({"boundary": {"points": SQUARE}, "lamp": {"position": [350, 350]},
                         "start": {"pose": [200, 200, 0]},
                         "goal": {"center": [350, 350], "radius": 20}}, "test")  # fmt: skip
    speeds = action_speeds(Config().actions)
    # from the middle facing +x and -x, and backing towards a wall 30 mm behind
    poses = np.array([[200.0, 120.0, 0.0], [200.0, 120.0, math.pi], [200.0, 30.0, math.pi / 2]])
    probe = Engine(arena, [0] * len(poses), noise=False)
    start = state_aliasing.encode_all(probe, poses[:, 0], poses[:, 1], poses[:, 2])
    for action in range(4):
        got = state_aliasing.next_states(arena, poses, start, speeds[action])
        for pose, s0, s1 in zip(poses.tolist(), start.tolist(), got.tolist(), strict=True):
            # one robot, stepped by hand: the first reading of another state is the answer
            engine = Engine(arena, [0], noise=False)
            engine.place(0, *pose)
            engine.set_speeds(*speeds[action])
            want = state_aliasing.NO_STATE
            for repeat in range(1, state_aliasing.MAX_REPEATS + 1):
                engine.advance_to_step(repeat * state_aliasing.SUBSTEPS)
                now = int(state_aliasing.encode_all(engine, engine.x, engine.y, engine.theta)[0])
                if now != s0:
                    want = now
                    break
            assert s1 == want, (action, pose)
        if action in (2, 3):
            # a turn on the spot comes round within 26 turns, so it leaves the state
            assert state_aliasing.NO_STATE not in got.tolist()
    # "turn right" (action 2) turns clockwise: the heading falls
    engine = Engine(arena, [0], noise=False)
    engine.place(0, 200.0, 200.0, 1.0)
    engine.set_speeds(*speeds[2])
    engine.advance_to_step(state_aliasing.SUBSTEPS)
    assert float(engine.theta[0]) < 1.0


def test_the_deals_and_eq3_shares_tell_a_key_that_sets_the_next_state_from_one_that_does_not(
) -> None:  # fmt: skip
    rng = np.random.default_rng(0)
    labels = np.array([0, 1] * 50)
    blocks = np.zeros(100, dtype=np.int64)
    pure, n, groups, dealt, p = state_aliasing.deal_test(labels.copy(), labels, blocks, 100, rng)
    assert (pure, n, groups) == (1.0, 100, 2) and dealt < 0.7 and p < 0.02
    mixed = np.arange(100) // 10  # groups of ten, five of each label
    pure, _, _, dealt, p = state_aliasing.deal_test(mixed, labels, blocks, 100, rng)
    assert math.isclose(pure, 0.5) and p > 0.5
    # within blocks that each hold one label, no deal can mix them: the key's share is the
    # deals' own, and p is 1
    pure, _, _, dealt, p = state_aliasing.deal_test(labels.copy(), labels, labels.copy(), 50, rng)
    assert pure == 1.0 and dealt == 1.0 and p == 1.0
    # no key: nothing to compare, p too
    out = state_aliasing.deal_test(np.full(4, -1), labels[:4], blocks[:4], 5, rng)
    assert out[1] == 0 and all(math.isnan(v) for v in (out[0], out[3], out[4]))
    # histories: label 0 far from label 1, one label at one history; pairs within a run only
    stays = [state_aliasing.Stay(j // 50, j, 81, ((2 * k, 2 * k, 0, 0, 0),) * 3, (0.0, 0.0, 0.0))
             for j, k in enumerate(labels.tolist())]  # fmt: skip
    differ, same = state_aliasing.far_shares(stays, labels, 3, 3.0, rng)
    assert differ == 1.0 and same == 0.0
    # runs 0 and 1 hold one label each: no pair of one run leads to two states
    stays = [state_aliasing.Stay(k, j, 81, ((2 * k, 0, 0, 0, 0),) * 3, (0.0, 0.0, 0.0))
             for j, k in enumerate(labels.tolist())]  # fmt: skip
    differ, same = state_aliasing.far_shares(stays, labels, 3, 3.0, rng)
    assert math.isnan(differ) and same == 0.0
    # drawn pairs when there are too many: still only pairs of two stays
    differ, same = state_aliasing.far_shares(stays, labels, 3, 3.0, rng, max_pairs=10)
    assert same == 0.0


def test_the_command_prints_the_states_and_the_room() -> None:
    script = ROOT / "tests" / "benchmarks" / "state_aliasing.py"
    out = subprocess.run([sys.executable, str(script), "--runs", "2", "--steps", "1500",
                          "--arena", "open", "--shuffles", "10", "--top", "2",
                          "--min-stays", "10"], cwd=script.parent, capture_output=True,
                         text=True, timeout=120, check=True).stdout  # fmt: skip
    assert "# Random Search, arena open" in out and "the room, over the" in out
    assert "of them left out (the noise-free readings" in out and "time alone" in out
    assert len([line for line in out.splitlines() if "forward:" in line]) == 2
    bad = subprocess.run([sys.executable, str(script), "--runs", "1", "--steps", "100",
                          "--min-stays", "1"], cwd=script.parent, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "--min-stays" in bad.stderr


def test_the_states_of_many_poses_at_once_are_table_1s_one_by_one() -> None:
    engine = Engine(parse_arena({"boundary": {"points": SQUARE},
                                 "lamp": {"position": [350, 350]},
                                 "start": {"pose": [200, 200, 0]},
                                 "goal": {"center": [350, 350], "radius": 20}}, "test"),
                    [0], noise=False)  # fmt: skip
    rng = np.random.default_rng(1)
    n = 400
    x, y = rng.uniform(40, 360, n), rng.uniform(40, 360, n)
    th = rng.uniform(-math.pi, math.pi, n)
    got = state_aliasing.encode_all(engine, x, y, th)
    prox, light = engine.model(x, y, th)
    want = [TABLE1.encode([min(1023, round(v)) for v in p], [min(512, round(v)) for v in li])[0]
            for p, li in zip(prox.tolist(), light.tolist(), strict=True)]  # fmt: skip
    assert got.tolist() == want
    assert len(set(want)) > 5  # the poses are in many states, near walls and not
