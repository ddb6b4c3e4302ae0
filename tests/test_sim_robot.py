"""The simulated robot: kinematics, collisions, the IR and light models, noise and seeds."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from khepera_rt.sim import load_arena, make_firmware
from khepera_rt.sim.arena import BODY_RADIUS_MM, Arena
from khepera_rt.sim.robot import (
    IR_TABLE,
    IR_TABLE_MM,
    LIGHT_TABLE,
    LIGHT_TABLE_MM,
    SENSOR_POSES,
    SimulatedKhepera,
    light_response,
    proximity_response,
)

BOX = """
name = "box"
[boundary]
points = [[0, 0], [1000, 0], [1000, 1000], [0, 1000], [0, 0]]
{extra}
[lamp]
position = [900, 500]
[start]
pose = [500, 500, 0]
[goal]
center = [900, 500]
radius = 100
"""


def box(tmp_path: Path, extra: str = "") -> Arena:
    path = tmp_path / "box.toml"
    path.write_text(BOX.format(extra=extra), encoding="utf-8")
    return load_arena(path)


def run(robot: SimulatedKhepera, left: int, right: int, seconds: float) -> None:
    robot.set_speeds(left, right)
    robot.advance_to_step(robot.step + round(seconds / 0.01))


def test_straight_line_matches_hand_computation(tmp_path: Path) -> None:
    robot = SimulatedKhepera(box(tmp_path), noise=False)
    robot.place(300, 500, 0.0)
    run(robot, 8, 8, 1.0)  # 8 pulses / 10 ms = 64 mm/s
    assert robot.pose == pytest.approx((364.0, 500.0, 0.0), abs=1e-9)
    robot.place(300, 500, math.radians(90))
    run(robot, -10, -10, 0.5)  # backward 80 mm/s for 0.5 s
    x, y, th = robot.pose
    assert (x, y) == pytest.approx((300.0, 460.0), abs=1e-9)
    assert th == pytest.approx(math.pi / 2)
    assert (robot.counter_l, robot.counter_r) == (800 - 500, 800 - 500)


def test_turn_on_the_spot_matches_hand_computation(tmp_path: Path) -> None:
    robot = SimulatedKhepera(box(tmp_path), noise=False)
    robot.place(500, 500, 0.0)
    run(robot, -4, 4, 0.1)  # a 0.1 s turn at speed 4: 2 * 3.2 mm / 53 mm = 0.1208 rad
    x, y, th = robot.pose
    assert (x, y) == pytest.approx((500.0, 500.0), abs=1e-9)
    assert math.degrees(th) == pytest.approx(math.degrees(2 * 0.32 * 10 / 53), abs=1e-9)
    assert 6.5 < math.degrees(th) < 7.5
    run(robot, 4, -4, 0.2)
    assert math.degrees(robot.pose[2]) == pytest.approx(-math.degrees(0.64 / 53 * 10), abs=1e-9)


def test_arc_matches_hand_computation(tmp_path: Path) -> None:
    robot = SimulatedKhepera(box(tmp_path), noise=False)
    robot.place(500, 500, 0.0)
    run(robot, 5, 15, 1.0)  # vl 40, vr 120 mm/s: v 80 mm/s, w 80/53 rad/s
    w = 80 / 53
    radius = 80 / w
    expected = (500 + radius * math.sin(w), 500 + radius * (1 - math.cos(w)), w)
    assert robot.pose == pytest.approx(expected, abs=1e-6)


def test_speed_takes_effect_at_the_next_substep(tmp_path: Path) -> None:
    fw = make_firmware(box(tmp_path), noise=False)
    fw.advance_to(0.1049)  # quantised to 0.10 s
    fw.receive(b"D,10,10\n")
    fw.advance_to(0.2)
    assert fw.robot.pose[0] == pytest.approx(500 + 80 * 0.1)


@pytest.mark.parametrize("speed", [8, 60, 127])
def test_no_tunnelling_through_a_thin_wall_at_any_speed(tmp_path: Path, speed: int) -> None:
    thin = """
[[obstacle]]
name = "sheet"
points = [[600, 200], [600.5, 200], [600.5, 800], [600, 800], [600, 200]]
"""
    robot = SimulatedKhepera(box(tmp_path, thin), noise=True, seed=speed)
    robot.place(500, 500, math.radians(3))
    run(robot, speed, speed, 3.0)
    x, _, _ = robot.pose
    assert x <= 600 - BODY_RADIUS_MM + 1e-6
    assert x > 600 - BODY_RADIUS_MM - 1.0  # it got to the wall and stopped there
    assert robot.in_contact and robot.blocked
    # It can drive away again.
    run(robot, -speed, -speed, 0.2)
    assert robot.pose[0] < 600 - BODY_RADIUS_MM - 1
    assert not robot.blocked


@pytest.mark.parametrize("name", ["default", "aliased"])
def test_walls_hold_against_random_driving(name: str) -> None:
    arena = load_arena(name)
    robot = SimulatedKhepera(arena, seed=5)
    robot.place(*arena.draw_start(np.random.default_rng(0)))
    rng = np.random.default_rng(1)
    contacts = 0
    for _ in range(400):
        left, right = (int(v) for v in rng.integers(-127, 128, size=2))
        run(robot, left, right, 0.1)
        x, y, _ = robot.pose
        assert arena.where_blocked(x, y, radius=BODY_RADIUS_MM - 1e-3) is None
        contacts += robot.in_contact
    assert contacts > 0  # the test did reach walls


def test_counters_count_wheel_turns_even_against_a_wall(tmp_path: Path) -> None:
    robot = SimulatedKhepera(box(tmp_path), noise=False)
    robot.place(1000 - BODY_RADIUS_MM - 1, 500, 0.0)
    run(robot, 10, 10, 1.0)
    assert robot.in_contact
    assert robot.pose[0] <= 1000 - BODY_RADIUS_MM
    assert robot.counter_l == pytest.approx(1000.0)


def facing_wall(tmp_path: Path, gap: float) -> np.ndarray:
    """Noise-free proximity with sensors 2 and 3 ``gap`` mm from a wall straight ahead."""
    arena = box(tmp_path)
    robot = SimulatedKhepera(arena, noise=False)
    sensor_x = SENSOR_POSES[2][0]
    robot.place(1000 - sensor_x - gap, 500, 0.0)
    return robot.noise_free_readings()[0]


@pytest.mark.parametrize(
    ("gap", "expected"), list(zip(IR_TABLE_MM[2:-1], IR_TABLE[2:-1], strict=True))
)
def test_proximity_follows_the_manual_curve(tmp_path: Path, gap: float, expected: float) -> None:
    if gap + SENSOR_POSES[2][0] < BODY_RADIUS_MM:
        pytest.fail("table point inside the body")  # pragma: no cover
    prox = facing_wall(tmp_path, gap)
    # The side rays (+-10 deg) see the wall 1.5 % farther away: a few per cent lower.
    assert prox[2] == pytest.approx(expected, rel=0.06)
    assert prox[3] == pytest.approx(prox[2])
    assert prox[6] == 0 and prox[7] == 0  # the back sees nothing


def test_proximity_is_monotone_and_saturates(tmp_path: Path) -> None:
    readings = [facing_wall(tmp_path, g)[2] for g in (3, 8, 15, 25, 45, 70, 100, 140, 200)]
    assert readings[0] == pytest.approx(1023)
    assert all(a >= b for a, b in itertools.pairwise(readings))
    assert readings[-1] == 0
    assert proximity_response(10.0) == 1000.0


def test_grey_surfaces_reflect_less(tmp_path: Path) -> None:
    grey = """
[[obstacle]]
name = "grey"
points = [[600, 300], [650, 300], [650, 700], [600, 700], [600, 300]]
reflectance = 0.5
"""
    robot = SimulatedKhepera(box(tmp_path, grey), noise=False)
    robot.place(600 - 25 - 20, 500, 0.0)
    assert robot.noise_free_readings()[0][2] == pytest.approx(0.5 * 450, rel=0.06)


def test_light_against_distance_and_angle(tmp_path: Path) -> None:
    arena = box(tmp_path)
    robot = SimulatedKhepera(arena, noise=False)
    lx, ly = arena.lamp
    front = SENSOR_POSES[2][0]
    for dist, expected in zip(LIGHT_TABLE_MM[1:7], LIGHT_TABLE[1:7], strict=True):
        if dist + front > 850:
            continue
        robot.place(lx - dist - front, ly, 0.0)
        light = robot.noise_free_readings()[1]
        # Sensors 2 and 3 are 6 mm off the axis: under 1 % farther.
        assert (light[2] + light[3]) / 2 == pytest.approx(expected, rel=0.03, abs=2)
        assert light[6] == 500 and light[7] == 500  # facing away: dark
    # Angle: turning away raises the reading, beyond 90 degrees it is dark.
    robot.place(lx - 200, ly, 0.0)
    by_angle = []
    for deg in (0, 30, 60, 85, 120):
        robot.place(lx - 200, ly, math.radians(deg))
        by_angle.append(robot.noise_free_readings()[1][2])
    assert all(a < b for a, b in itertools.pairwise(by_angle[:4]))
    assert by_angle[-1] == 500
    assert light_response(200, math.radians(60)) == pytest.approx(500 - 250 * 0.5)


def test_walls_cast_shadows(tmp_path: Path) -> None:
    wall = """
[[obstacle]]
name = "screen"
points = [[700, 450], [710, 450], [710, 550], [700, 550], [700, 450]]
"""
    arena = box(tmp_path, wall)
    robot = SimulatedKhepera(arena, noise=False)
    robot.place(500, 500, 0.0)
    assert list(robot.noise_free_readings()[1][2:4]) == [500, 500]
    robot.place(500, 700, math.atan2(500 - 700, 900 - 500))  # beside the screen: lit
    assert max(robot.noise_free_readings()[1][2:4]) < 450


def test_noise_is_seeded_and_plausible() -> None:
    def readings(seed: int) -> list[list[int]]:
        fw = make_firmware("default", seed=seed)
        out = []
        for k in range(60):
            fw.advance_to(0.1 * k)
            out.append(fw.robot.read_sensors()[0] + fw.robot.read_sensors()[1])
            fw.receive(b"D,8,6\n")
        return out

    a, b, c = readings(1), readings(1), readings(2)
    assert a == b
    assert a != c
    light = np.asarray(a)[:, 8:]
    assert light.std(axis=0).max() > 1  # there is noise
    assert 400 < light.mean() < 512


def test_readings_hold_within_a_refresh_period() -> None:
    fw = make_firmware("default", seed=4)
    fw.receive(b"D,20,-20\n")
    fw.advance_to(0.10)
    first = fw.receive(b"N\nO\n")
    fw.advance_to(0.1099)  # same 10 ms sub-step
    assert fw.receive(b"N\nO\n") == first
    fw.advance_to(0.12)
    assert fw.receive(b"N\nO\n") != first


def test_wheel_noise_moves_differently_per_seed() -> None:
    def end_pose(seed: int) -> tuple[float, float, float]:
        fw = make_firmware("default", seed=seed)
        fw.robot.place(40, 290, 0.0)  # a free lane above the block
        fw.receive(b"D,8,8\n")
        fw.advance_to(3.0)
        return fw.robot.pose

    p1, p2 = end_pose(1), end_pose(2)
    assert p1 == end_pose(1)
    assert p1 != p2
    assert p1[0] == pytest.approx(40 + 64 * 3, rel=0.05)  # on average the commanded speed
