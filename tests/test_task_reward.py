"""Reward detection: goal, obstacle, turning in place, how they combine, state round trip."""

from __future__ import annotations

import json

import pytest

from khepera_rt.client import Readings
from khepera_rt.config import RewardConfig
from khepera_rt.task import TURN_ACTIONS, Outcome, RewardDetector

FORWARD, BACKWARD, RIGHT, LEFT = 0, 1, 2, 3
CFG = RewardConfig(
    obstacle_rule="tick", turn_rule="either", goal_light_combine="mean", goal_light_sensors=(2, 3)
)
"""The other reading of every rule: per tick, turns in either direction, the front pair's mean."""
DEFAULT = RewardConfig()


def readings(*, prox: int = 0, light_front: int = 500, near_sensor: int = 0) -> Readings:
    proximity = [0] * 8
    proximity[near_sensor] = prox
    light = [500] * 8
    light[2] = light[3] = light_front
    return Readings(tuple(proximity), tuple(light))


def test_nothing_happening_is_zero() -> None:
    out = RewardDetector(CFG).assess(readings(), FORWARD)
    assert out == Outcome(reward=0.0, goal=False, collision=False, turning=False)


def test_goal_when_the_mean_of_the_front_light_sensors_is_bright_enough() -> None:
    det = RewardDetector(CFG)
    at = det.assess(readings(light_front=CFG.goal_light_max), FORWARD)
    assert at.goal and at.reward == CFG.goal_reward == 200.0
    just_off = det.assess(readings(light_front=CFG.goal_light_max + 1), FORWARD)
    assert not just_off.goal and just_off.reward == 0.0
    # the mean decides: one sensor very bright, the other dark, mean 300 -> no goal
    light = [500] * 8
    light[2], light[3] = 100, 500
    assert not det.assess(Readings((0,) * 8, tuple(light)), FORWARD).goal
    light[3] = 100 + 2 * (CFG.goal_light_max - 100)
    assert det.assess(Readings((0,) * 8, tuple(light)), FORWARD).goal


def test_other_light_sensors_do_not_decide_the_goal() -> None:
    light = [0] * 8
    light[2] = light[3] = 500
    out = RewardDetector(CFG).assess(Readings((0,) * 8, tuple(light)), FORWARD)
    assert not out.goal


@pytest.mark.parametrize("sensor", range(8))
def test_obstacle_on_any_proximity_sensor_at_or_above_the_threshold(sensor: int) -> None:
    det = RewardDetector(CFG)
    hit = det.assess(readings(prox=CFG.obstacle_proximity_min, near_sensor=sensor), BACKWARD)
    assert hit.collision and hit.reward == CFG.obstacle_penalty == -5.0
    near = det.assess(readings(prox=CFG.obstacle_proximity_min - 1, near_sensor=sensor), FORWARD)
    assert not near.collision and near.reward == 0.0


def test_default_readings_are_the_calibrated_ones() -> None:
    assert DEFAULT.obstacle_rule == "onset" and DEFAULT.turn_rule == "place"
    assert DEFAULT.turn_run_length == 12  # calibrated on Random under "place" (section 18)
    assert DEFAULT.goal_reached_by == "move"
    assert DEFAULT.goal_light_combine == "min" and DEFAULT.goal_light_sensors == tuple(range(8))


def test_onset_reading_penalises_a_contact_once_until_the_robot_is_clear() -> None:
    det = RewardDetector(DEFAULT)
    hit, clear = DEFAULT.obstacle_proximity_min, DEFAULT.obstacle_clear_below
    outs = [
        det.assess(readings(prox=p), FORWARD)
        for p in (0, hit, hit + 5, hit - 50, hit, clear, clear - 1, hit, 1023)
    ]
    assert [o.collision for o in outs] == [False, True, True, False, True, False, False, True, True]
    # jitter at the threshold and a reading not yet below clear_below are the same contact
    assert [o.reward for o in outs] == [0.0, -5.0, 0.0, 0.0, 0.0, 0.0, 0.0, -5.0, 0.0]
    assert [o.kind for o in outs] == ["", "obstacle", "", "", "", "", "", "obstacle", ""]
    det.reset()  # a new episode starts clear
    assert det.assess(readings(prox=hit), FORWARD).reward == -5.0


def test_access_or_crush_reading_also_penalises_driving_into_the_contact() -> None:
    det = RewardDetector(RewardConfig(obstacle_rule="access_or_crush"))
    hit = 1000
    assert det.assess(readings(prox=hit, near_sensor=2), FORWARD).reward == -5.0  # access
    assert det.assess(readings(prox=hit, near_sensor=2), FORWARD).reward == -5.0  # crush
    assert det.assess(readings(prox=hit, near_sensor=2), LEFT).reward == 0.0  # turning away
    assert det.assess(readings(prox=hit, near_sensor=2), BACKWARD).reward == 0.0  # backing off
    assert det.assess(readings(prox=hit, near_sensor=6), BACKWARD).reward == -5.0  # rear crush
    assert det.assess(readings(prox=hit, near_sensor=0), FORWARD).reward == 0.0  # side: sliding


def test_same_direction_reading_restarts_the_run_when_the_turn_changes_sense() -> None:
    cfg = RewardConfig(turn_rule="same_direction")
    det = RewardDetector(cfg)
    n = cfg.turn_run_length
    alternating = [det.assess(readings(), RIGHT if i % 2 else LEFT) for i in range(3 * n)]
    assert not any(o.turning for o in alternating) and det.turn_run == 1
    outs = [det.assess(readings(), LEFT) for _ in range(n + 2)]
    # the alternation ended with a RIGHT: the first LEFT starts a new run
    assert [o.turning for o in outs] == [False] * n + [True] * 2
    assert outs[-1].kind == "turning" and outs[-1].reward == DEFAULT.turn_penalty


@pytest.mark.parametrize("rule", ["either", "place"])
def test_either_and_place_readings_penalise_turning_right_and_left_by_turns(rule: str) -> None:
    cfg = RewardConfig(turn_rule=rule)  # type: ignore[arg-type]
    det = RewardDetector(cfg)
    n = cfg.turn_run_length
    outs = [det.assess(readings(), RIGHT if i % 2 else LEFT) for i in range(n + 3)]
    assert [o.turning for o in outs] == [False] * n + [True] * 3
    assert outs[-1].reward == cfg.turn_penalty and det.turn_run == n + 3
    assert not det.assess(readings(), FORWARD).turning and det.turn_run == 0


def test_place_reading_lets_a_reverse_neither_end_nor_lengthen_the_run() -> None:
    cfg = RewardConfig(turn_rule="place")
    n = cfg.turn_run_length
    # turns broken by reverses: the run counts the turns alone, across the reverses
    det = RewardDetector(cfg)
    outs = [det.assess(readings(), BACKWARD if i % 2 else RIGHT) for i in range(2 * n + 3)]
    turns = [o for i, o in enumerate(outs) if i % 2 == 0]
    assert [o.turning for o in turns] == [False] * n + [True] * 2
    assert not any(o.turning for i, o in enumerate(outs) if i % 2)  # a reverse is no turn
    assert det.turn_run == n + 2
    # under the "either" reading the same actions never make a run past 1
    either = RewardDetector(RewardConfig(turn_rule="either"))
    assert not any(
        either.assess(readings(), BACKWARD if i % 2 else RIGHT).turning for i in range(2 * n + 3)
    )
    # forward ends the run, and so does a tick without an action
    assert not det.assess(readings(), FORWARD).turning and det.turn_run == 0
    det.assess(readings(), LEFT)
    det.assess(readings(), None)
    assert det.turn_run == 0


def test_min_reading_takes_the_brightest_light_sensor_whatever_the_heading() -> None:
    det = RewardDetector(DEFAULT)
    for sensor in range(8):
        light = [500] * 8
        light[sensor] = DEFAULT.goal_light_max
        assert det.assess(Readings((0,) * 8, tuple(light)), FORWARD).goal
        light[sensor] = DEFAULT.goal_light_max + 1
        assert not det.assess(Readings((0,) * 8, tuple(light)), FORWARD).goal


def test_move_reading_lets_only_forward_or_backward_reach_the_goal() -> None:
    det = RewardDetector(RewardConfig(goal_reached_by="move"))
    bright = readings(light_front=DEFAULT.goal_light_max)
    # a turn on the spot brings the reading under the threshold: no goal, no reward
    for turn in (RIGHT, LEFT):
        out = det.assess(bright, turn)
        assert not out.goal and out.kind != "goal"
    assert not det.assess(bright, None).goal
    # the next move with the reading still holding reaches it
    for move in (FORWARD, BACKWARD):
        out = det.assess(bright, move)
        assert out.goal and out.reward == DEFAULT.goal_reward and out.kind == "goal"
    # the other reading: a turn that brings the lamp into view is a goal
    assert RewardDetector(RewardConfig(goal_reached_by="any_action")).assess(bright, LEFT).goal
    assert not RewardDetector(DEFAULT).assess(bright, LEFT).goal


def test_old_detector_state_without_the_readings_still_restores() -> None:
    det = RewardDetector(DEFAULT)
    det.set_state({"turn_run": 3})
    assert det.turn_run == 3 and det.get_state() == {
        "turn_run": 3, "turn_action": -1, "in_contact": False
    }
    with pytest.raises(ValueError, match="turn_action"):
        det.set_state({"turn_run": 1, "turn_action": FORWARD})
    with pytest.raises(ValueError, match="in_contact"):
        det.set_state({"turn_run": 1, "in_contact": 1})


def test_clear_level_above_the_contact_level_is_refused() -> None:
    with pytest.raises(ValueError, match="obstacle_clear_below"):
        RewardDetector(RewardConfig(obstacle_clear_below=1001, obstacle_proximity_min=1000))


def test_turning_in_place_is_penalised_once_the_run_exceeds_its_length() -> None:
    det = RewardDetector(CFG)
    n = CFG.turn_run_length
    outs = [det.assess(readings(), RIGHT if i % 2 else LEFT) for i in range(n + 3)]
    assert [o.turning for o in outs] == [False] * n + [True] * 3
    assert [o.reward for o in outs] == [0.0] * n + [CFG.turn_penalty] * 3
    assert det.turn_run == n + 3
    # any other action ends the run
    assert det.assess(readings(), FORWARD).reward == 0.0
    assert det.turn_run == 0
    assert not det.assess(readings(), RIGHT).turning


def test_a_tick_without_an_action_breaks_the_turn_run() -> None:
    det = RewardDetector(RewardConfig(turn_run_length=2))
    for _ in range(2):
        det.assess(readings(), LEFT)
    det.assess(readings(), None)
    assert not det.assess(readings(), LEFT).turning
    assert not det.assess(readings(), LEFT).turning
    assert det.assess(readings(), LEFT).turning


def test_rewards_do_not_add_goal_then_obstacle_then_turning() -> None:
    # any_action: so that a turn can reach the goal and all three cases hold at once
    det = RewardDetector(RewardConfig(turn_run_length=1, goal_reached_by="any_action"))
    det.assess(readings(), RIGHT)
    both = det.assess(readings(prox=1023), RIGHT)
    assert both.collision and both.turning
    assert both.reward == CFG.obstacle_penalty  # -5, not -9
    everything = det.assess(readings(prox=1023, light_front=50), RIGHT)
    assert everything.goal and everything.collision and everything.turning
    assert everything.reward == CFG.goal_reward


def test_reset_starts_a_new_episode() -> None:
    det = RewardDetector(RewardConfig(turn_run_length=1))
    det.assess(readings(), RIGHT)
    det.reset()
    assert det.turn_run == 0
    assert not det.assess(readings(), RIGHT).turning


@pytest.mark.parametrize("cfg", [CFG, DEFAULT])
def test_state_round_trips_through_json(cfg: RewardConfig) -> None:
    det = RewardDetector(cfg)
    det.assess(readings(prox=1023), FORWARD)
    for _ in range(cfg.turn_run_length):
        det.assess(readings(prox=900), LEFT)
    restored = RewardDetector(cfg)
    restored.set_state(json.loads(json.dumps(det.get_state())))
    for p in (900, 1023, 0, 1023):
        assert restored.assess(readings(prox=p), LEFT) == det.assess(readings(prox=p), LEFT)
    assert restored.turn_run == det.turn_run == cfg.turn_run_length + 4


@pytest.mark.parametrize(
    "state",
    [{}, {"turn_run": -1}, {"turn_run": "3"}, {"turn_run": True}, {"turn_run": 1, "x": 2}, [1],
     {"turn_run": 1, "turn_action": 7}],
)
def test_bad_state_is_refused(state: object) -> None:
    with pytest.raises(ValueError, match="reward detector state"):
        RewardDetector(CFG).set_state(state)  # type: ignore[arg-type]


def test_bad_config_and_actions_are_refused() -> None:
    with pytest.raises(ValueError, match=r"goal_light_sensors: index 8"):
        RewardDetector(RewardConfig(goal_light_sensors=(2, 8)))
    with pytest.raises(ValueError, match="at least one"):
        RewardDetector(RewardConfig(goal_light_sensors=()))
    with pytest.raises(ValueError, match="last_action: 4"):
        RewardDetector(CFG).assess(readings(), 4)


def test_turn_actions_are_the_two_turns() -> None:
    from khepera_rt.client import ACTION_NAMES

    assert {ACTION_NAMES[a] for a in TURN_ACTIONS} == {"turn_right", "turn_left"}
