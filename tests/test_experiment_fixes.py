"""What the reproduction of the paper's experiment found wrong, pinned (docs/results/README.md).

* the default arena was about twice the paper's "at least about 60 steps" to the goal;
* a dark obstacle could be touched without the obstacle rule ever firing, so a robot backed
  into it stalled for thousands of steps with no penalty and no change of state;
* at turn speed 4 every turn past 55 degrees, even a right angle, earned the paper's penalty
  for "keep turning at the same place".
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from khepera_rt.client import action_speeds
from khepera_rt.config import ActionConfig, RewardConfig
from khepera_rt.sim.arena import BODY_RADIUS_MM, Arena, load_arena, shipped_arenas
from khepera_rt.sim.robot import MM_PER_PULSE, WHEEL_BASE_MM, SimulatedKhepera

TICK_SUBSTEPS = 10  # a 0.1 s action is ten 10 ms sub-steps


def scripted_route(arena: Arena, start: tuple[float, float, float], via: list[tuple[float, float]],
                   limit: int = 400) -> int | None:  # fmt: skip
    """Actions a turn-then-drive controller needs from ``start`` (x, y, deg) through ``via`` to
    the goal rule (mean of light 2, 3 <= 100), at the default action speeds, noise off."""
    forward, _, right, left = action_speeds(ActionConfig())
    turn_rad = 2 * ActionConfig().turn_speed * MM_PER_PULSE * TICK_SUBSTEPS / WHEEL_BASE_MM
    robot = SimulatedKhepera(arena, seed=0, noise=False)
    robot.place(start[0], start[1], math.radians(start[2]))
    goal_max = RewardConfig().goal_light_max
    targets = [*via, arena.lamp]
    for tick in range(limit):
        _, light = robot.noise_free_readings()
        if (light[2] + light[3]) / 2 <= goal_max:
            return tick
        x, y, th = robot.pose
        if len(targets) > 1 and math.hypot(targets[0][0] - x, targets[0][1] - y) < 6:
            targets.pop(0)
        tx, ty = targets[0]
        err = math.remainder(math.atan2(ty - y, tx - x) - th, math.tau)
        if abs(err) > 0.6 * turn_rad:
            robot.set_speeds(*(left if err > 0 else right))
        else:
            robot.set_speeds(*forward)
        robot.advance_to_step(robot.step + TICK_SUBSTEPS)
    return None


def test_default_arena_takes_about_60_steps_to_the_goal() -> None:
    arena = load_arena("default")
    region = arena.start_region
    assert region is not None
    # past the block's upper-left corner (the block stands between the start and the lamp),
    # 36 mm out from it on both axes
    (block,) = (o for o in arena.obstacles if o.name == "block")
    left = min(x for x, _ in block.points)
    top = max(y for _, y in block.points)
    via = [(left - 36.0, top + 36.0)]
    ticks = [
        scripted_route(arena, (x, y, h), via)
        for x in region.x
        for y in region.y
        for h in region.heading_deg
    ]
    assert all(t is not None for t in ticks), ticks
    assert min(t for t in ticks if t) >= 50 and max(t for t in ticks if t) <= 90, ticks


@pytest.mark.parametrize("name", shipped_arenas())
def test_touching_any_wall_fires_the_obstacle_rule(name: str) -> None:
    """Face each wall segment at contact: the sensors must read >= the obstacle threshold."""
    arena = load_arena(name)
    robot = SimulatedKhepera(arena, seed=0, noise=False)
    threshold = RewardConfig().obstacle_proximity_min
    unfaced = []
    for a, b in zip(arena.seg_a, arena.seg_b, strict=True):
        d = b - a
        normal = np.array([-d[1], d[0]]) / np.hypot(*d)
        faced = 0
        for t in (0.25, 0.5, 0.75):
            point = a + t * d
            for side in (normal, -normal):
                x, y = point + side * (BODY_RADIUS_MM + 0.5)
                if arena.where_blocked(x, y) is not None:
                    continue  # that side is inside a solid or outside the boundary
                robot.place(x, y, math.atan2(-side[1], -side[0]))
                prox, _ = robot.noise_free_readings()
                assert prox.max() >= threshold, (name, point.tolist(), prox.round().tolist())
                faced += 1
        if not faced:
            unfaced.append((a.tolist(), b.tolist()))
    # segments the body cannot reach flat (behind the aliased arena's lamp stand) are skipped
    assert len(unfaced) < arena.n_segments / 3, unfaced


def test_a_right_angle_turn_is_not_keep_turning() -> None:
    turn = ActionConfig().turn_speed
    per_action = math.degrees(2 * turn * MM_PER_PULSE * TICK_SUBSTEPS / WHEEL_BASE_MM)
    actions_for_90 = math.ceil(90 / per_action)
    assert actions_for_90 <= RewardConfig().turn_run_length
    # and a full turn on the spot still is
    assert math.ceil(360 / per_action) > RewardConfig().turn_run_length
