"""The vectorised engine: robot i of an engine of R robots is the robot of an engine of one."""

from __future__ import annotations

import numpy as np
import pytest

from khepera_rt.sim import load_arena
from khepera_rt.sim.engine import Engine
from khepera_rt.sim.robot import SimulatedKhepera

SPEEDS = np.array([(8, 8), (-2, -2), (8, -8), (-8, 8), (30, 12), (0, 0)])


@pytest.mark.parametrize("arena_name", ["default", "aliased"])
def test_each_robot_of_a_batch_moves_and_reads_as_a_robot_alone(arena_name: str) -> None:
    arena = load_arena(arena_name)
    seeds = [11, 12, 13, 14, 15, 16, 17]
    batch = Engine(arena, seeds)
    alone = [SimulatedKhepera(arena, seed=s) for s in seeds]
    rng = np.random.default_rng(5)
    starts = [arena.draw_start(rng) for _ in seeds]
    for i, (x, y, th) in enumerate(starts):
        batch.place(i, x, y, th)
        alone[i].place(x, y, th)
    walls_touched = 0
    for tick in range(1, 401):
        # one tick: 0.1 s of physics, a reading, new speeds (a few robots keep theirs)
        batch.advance_to_step(10 * tick)
        readings = batch.read_sensors()
        pick = SPEEDS[rng.integers(0, len(SPEEDS), len(seeds))]
        for i, robot in enumerate(alone):
            robot.advance_to_step(10 * tick)
            prox, light = robot.read_sensors()
            assert readings[i].tolist() == prox + light
            assert (batch.x[i], batch.y[i], batch.theta[i]) == (robot.x, robot.y, robot.theta)
            assert tuple(batch.counter[i]) == (robot.counter_l, robot.counter_r)
            walls_touched += robot.blocked
            robot.set_speeds(int(pick[i, 0]), int(pick[i, 1]))
        batch.set_speeds(pick[:, 0], pick[:, 1])
    # the comparison covered the swept collisions, not only free motion
    assert walls_touched > 0


def test_a_batch_in_position_mode_matches_robots_alone() -> None:
    arena = load_arena("open")
    seeds = [3, 4, 5]
    batch = Engine(arena, seeds)
    alone = [SimulatedKhepera(arena, seed=s) for s in seeds]
    for i, robot in enumerate(alone):
        x, y, th = arena.draw_start(np.random.default_rng(i))
        batch.place(i, x, y, th)
        robot.place(x, y, th)
    # robot 0 in position mode, the others in speed mode: one engine steps both kinds
    batch.set_position_target(0, 400.0, -250.0)
    alone[0].set_position_target(400.0, -250.0)
    batch.set_speeds([5, -7], [9, 7], robots=np.array([1, 2]))
    alone[1].set_speeds(5, 9)
    alone[2].set_speeds(-7, 7)
    for tick in range(1, 60):
        batch.advance_to_step(7 * tick)
        for i, robot in enumerate(alone):
            robot.advance_to_step(7 * tick)
            assert (batch.x[i], batch.y[i], batch.theta[i]) == (robot.x, robot.y, robot.theta)
    assert alone[0].on_target == (True, True)
