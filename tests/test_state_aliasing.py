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

from khepera_rt.config import Config, with_overrides  # noqa: E402
from khepera_rt.experiment.run import ExperimentSpec, make_specs  # noqa: E402
from khepera_rt.learn.encoding import TABLE1  # noqa: E402
from khepera_rt.sim.arena import parse_arena  # noqa: E402
from khepera_rt.sim.engine import Engine  # noqa: E402
from khepera_rt.sim.route import action_motion  # noqa: E402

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


def test_repeating_an_action_leads_where_the_motion_first_changes_the_state() -> None:
    arena = parse_arena({"boundary": {"points": SQUARE}, "lamp": {"position": [350, 350]},
                         "start": {"pose": [200, 200, 0]},
                         "goal": {"center": [350, 350], "radius": 20}}, "test")  # fmt: skip
    engine = Engine(arena, [0], noise=False)
    motion = action_motion(Config().actions)
    # from the middle, facing +x and -x
    poses = np.array([[200.0, 120.0, 0.0], [200.0, 120.0, math.pi]])
    start = state_aliasing.encode_all(engine, poses[:, 0], poses[:, 1], poses[:, 2])
    got = state_aliasing.next_states(engine, poses, start, 0, motion)
    for pose, s0, s1 in zip(poses, start, got, strict=True):
        assert s1 != state_aliasing.NO_STATE and s1 != s0
        # step by hand: every pose before reads s0, the first that does not reads s1
        x, y, th = pose
        for _ in range(state_aliasing.MAX_REPEATS):
            x, y = x + motion[0] * math.cos(th), y + motion[0] * math.sin(th)
            now = state_aliasing.encode_all(engine, np.array([x]), np.array([y]),
                                            np.array([th]))[0]  # fmt: skip
            if now != s0:
                break
        assert now == s1
    # a turn on the spot: it ends where the heading first changes the state
    # a turn on the spot comes round within 26 turns, so it leaves the state
    turned = state_aliasing.next_states(engine, poses[:1], start[:1], 3, motion)[0]
    assert turned not in (state_aliasing.NO_STATE, start[0])
    # a body that cannot move (against the wall, backing into it) never leaves: no state
    wall = np.array([[200.0, 30.0, math.pi / 2]])  # facing +y, its back 30 mm from y = 0
    at = state_aliasing.encode_all(engine, wall[:, 0], wall[:, 1], wall[:, 2])
    backed = state_aliasing.next_states(engine, wall, at, 1, motion)[0]
    assert backed == state_aliasing.NO_STATE or TABLE1.y_of(int(backed))[3] >= 1


def test_purity_and_eq3_shares_tell_a_key_that_sets_the_next_state_from_one_that_does_not() -> None:
    rng = np.random.default_rng(0)
    labels = np.array([0, 1] * 50)
    by_label = np.array([0, 1] * 50)
    pure, dealt, p = state_aliasing.purity_test(by_label, labels, 100, rng)
    assert pure == 1.0 and dealt < 0.7 and p < 0.02
    mixed = np.arange(100) // 10  # groups of ten, five of each label
    pure, dealt, p = state_aliasing.purity_test(mixed, labels, 100, rng)
    assert math.isclose(pure, 0.5) and p > 0.5
    assert math.isnan(state_aliasing.purity(np.full(4, -1), labels[:4]))
    # histories: label 0 far from label 1, the same label at one history
    stays = [state_aliasing.Stay(0, 81, ((2 * k, 2 * k, 0, 0, 0),) * 3, (0.0, 0.0, 0.0))
             for k in labels]  # fmt: skip
    differ, same = state_aliasing.far_shares(stays, labels, 3, 3.0, rng)
    assert differ == 1.0 and same == 0.0


def test_the_command_prints_the_states_and_the_room() -> None:
    script = ROOT / "tests" / "benchmarks" / "state_aliasing.py"
    out = subprocess.run([sys.executable, str(script), "--runs", "2", "--steps", "1500",
                          "--arena", "open", "--shuffles", "10", "--top", "2",
                          "--min-stays", "10"], cwd=script.parent, capture_output=True,
                         text=True, timeout=120, check=True).stdout  # fmt: skip
    assert "# Random Search, arena open" in out and "the room, over the" in out
    assert len([line for line in out.splitlines() if "forward:" in line]) == 2
    bad = subprocess.run([sys.executable, str(script), "--runs", "1", "--steps", "100",
                          "--min-stays", "1"], cwd=script.parent, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "--min-stays" in bad.stderr
