"""Robots sharing one arena (``Engine(shared=True)``): they see each other and collide."""

from __future__ import annotations

import math

import numpy as np
import pytest

from khepera_rt.sim.arena import BODY_RADIUS_MM, Arena, parse_arena
from khepera_rt.sim.engine import (
    IR_NOISE_SD,
    IR_RAY_OFFSETS_DEG,
    IR_RAY_WEIGHTS,
    SENSOR_POSES,
    Engine,
    proximity_response,
)

CONTACT = 2 * BODY_RADIUS_MM
FRONT = [2, 3]
CENTRE = (500.0, 500.0)


def _big_box() -> Arena:
    # 1 m square: from its centre no IR ray reaches a wall, so every reading is another robot
    square = [[0, 0], [1000, 0], [1000, 1000], [0, 1000], [0, 0]]
    return parse_arena({"boundary": {"points": square}, "lamp": {"position": [900, 900]},
                        "start": {"pose": [100, 100, 0]},
                        "goal": {"center": [900, 900], "radius": 20}}, "big box")  # fmt: skip


def _predicted(pose: tuple[float, float, float], other: tuple[float, float]) -> np.ndarray:
    """The IR model against one white disc, written out: each sensor's three rays, the first
    hit on the circle, the manual's response, the ray weights."""
    x, y, th = pose
    out = np.zeros(8)
    for k, (sx, sy, sh) in enumerate(SENSOR_POSES):
        ox = x + sx * math.cos(th) - sy * math.sin(th)
        oy = y + sx * math.sin(th) + sy * math.cos(th)
        for off, w in zip(IR_RAY_OFFSETS_DEG, IR_RAY_WEIGHTS, strict=True):
            a = th + math.radians(sh + off)
            dx, dy = math.cos(a), math.sin(a)
            fx, fy = ox - other[0], oy - other[1]
            b = fx * dx + fy * dy
            disc = b * b - (fx * fx + fy * fy - BODY_RADIUS_MM**2)
            t = -b - math.sqrt(disc) if disc >= 0 else math.inf
            if t > 0 and math.isfinite(t):
                out[k] += w * float(proximity_response(t))
    return out


def _face_to_face(engine: Engine, gap_centres: float) -> None:
    cx, cy = CENTRE
    engine.place(0, cx - gap_centres / 2, cy, 0.0)
    engine.place(1, cx + gap_centres / 2, cy, math.pi)


@pytest.mark.parametrize("centres_mm", [CONTACT + 1e-6, 70.0, 100.0, 140.0])
def test_robots_face_to_face_read_each_other_as_the_model_predicts(centres_mm: float) -> None:
    engine = Engine(_big_box(), [1, 2], noise=False, shared=True)
    _face_to_face(engine, centres_mm)
    readings = engine.read_sensors()
    poses = [(engine.x[i], engine.y[i], engine.theta[i]) for i in (0, 1)]
    for i, j in ((0, 1), (1, 0)):
        want = _predicted(poses[i], (engine.x[j], engine.y[j]))
        # integers rounded from the model's values
        assert np.abs(readings[i, :8] - want).max() <= 0.5 + 1e-9, (readings[i, :8], want)
        assert (readings[i, FRONT] > 0).all()
        assert (readings[i, [0, 5, 6, 7]] == 0).all()  # the other robot is straight ahead
    # apart (robots in arenas of their own) the same poses read nothing: it was the other robot
    alone = Engine(_big_box(), [1, 2], noise=False)
    _face_to_face(alone, centres_mm)
    assert (alone.read_sensors()[:, :8] == 0).all()
    if centres_mm == CONTACT + 1e-6:
        assert (readings[:, FRONT] >= 1000).all()  # a contact reads as a wall contact does


def test_robots_far_apart_read_nothing_of_each_other() -> None:
    engine = Engine(_big_box(), [1, 2], noise=False, shared=True)
    # sensor to body 400 - 2 * 28 - 25 = 319 mm: beyond the IR's 150 mm
    _face_to_face(engine, 400.0)
    assert (engine.read_sensors()[:, :8] == 0).all()


def test_robots_driven_towards_each_other_stop_at_contact_never_overlapping() -> None:
    engine = Engine(_big_box(), [7, 8], shared=True)  # wheel and sensor noise on
    _face_to_face(engine, 150.0)
    engine.set_speeds(20, 20)  # 16 mm/s each: 94 mm of gap closes in about 3 s
    gaps = []
    for tick in range(1, 81):  # 8 s of simulated time, bounded
        engine.advance_to_step(10 * tick)
        gaps.append(math.hypot(engine.x[0] - engine.x[1], engine.y[0] - engine.y[1]))
    assert min(gaps) >= CONTACT - 1e-6  # never overlapping
    assert gaps[-1] - CONTACT < 0.5  # stopped at contact, not short of it
    assert gaps[-1] == gaps[-20]  # and stay stopped, the wheels still turning (they slip)
    assert engine.blocked.all()
    readings = engine.read_sensors()
    for i, j in ((0, 1), (1, 0)):
        want = _predicted((engine.x[i], engine.y[i], engine.theta[i]), (engine.x[j], engine.y[j]))
        sd = IR_NOISE_SD[0] + IR_NOISE_SD[1] * want
        assert (np.abs(readings[i, FRONT] - np.minimum(want[FRONT], 1023)) <= 5 * sd[FRONT]).all()
        assert (readings[i, FRONT] >= 900).all()  # the contact level (1023 noise-free)


def test_touching_robots_still_turn_and_back_away() -> None:
    engine = Engine(_big_box(), [1, 2], noise=False, shared=True)
    _face_to_face(engine, CONTACT + 1e-6)
    engine.set_speeds([8, 0], [-8, 0])  # robot 0 turns on the spot, robot 1 stands
    engine.advance_to_step(20)
    assert engine.theta[0] != 0.0 and engine.x[0] == CENTRE[0] - (CONTACT + 1e-6) / 2
    engine.place(0, CENTRE[0] - (CONTACT + 1e-6) / 2, CENTRE[1], 0.0)
    engine.set_speeds([-10, 0], [-10, 0])  # robot 0 backs off: a move away is never blocked
    engine.advance_to_step(40)
    assert engine.x[0] < CENTRE[0] - CONTACT / 2 - 10.0
    assert not engine.blocked[0]


def test_a_robot_reset_when_the_start_is_full_is_put_down_clear_never_left_in_the_goal() -> None:
    from khepera_rt.sim.arena import load_arena
    from khepera_rt.sim.shared import shared_firmwares

    arena = load_arena("fleet")
    fws = shared_firmwares(arena, 4, seed=7, noise=False)
    engine = fws[0].robot.engine
    # three robots stand across the start strip; the fourth is in the goal area
    for k, (x, y) in enumerate([(60.0, 70.0), (105.0, 70.0), (150.0, 70.0)]):
        engine.place(k, x, y, 0.0)
    gx, gy = arena.goal_center
    engine.place(3, gx - 60.0, gy - 60.0, 0.0)
    assert arena.in_goal(engine.x[3], engine.y[3])
    for _ in range(20):
        fws[3].reset_episode()
        x, y = engine.x[3], engine.y[3]
        assert not arena.in_goal(x, y) and arena.where_blocked(x, y) is None
        assert min(math.hypot(x - engine.x[k], y - engine.y[k]) for k in range(3)) >= CONTACT
        engine.place(3, gx - 60.0, gy - 60.0, 0.0)
