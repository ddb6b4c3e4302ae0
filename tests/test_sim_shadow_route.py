"""Shadows by height (a wall shadows the lamp only where it is taller than the line of sight)
and the shortest-route measure that calibrates a room against the paper's "about 60 steps"."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from _arenas import CORRIDOR

from khepera_rt.config import ActionConfig, RewardConfig
from khepera_rt.sim import ArenaError, load_arena
from khepera_rt.sim.arena import SENSOR_HEIGHT_MM
from khepera_rt.sim.robot import SimulatedKhepera
from khepera_rt.sim.route import action_motion, shortest_route, start_poses
from khepera_rt.task import RewardDetector

ROOM = """
name = "wall in front"
[boundary]
points = [[0, 0], [900, 0], [900, 300], [0, 300], [0, 0]]
[[obstacle]]
name = "low wall"
points = [[300, 50], [320, 50], [320, 250], [300, 250], [300, 50]]
{wall_height}
[lamp]
position = [800, 150]
{lamp_height}
[start]
pose = [100, 150, 0]
[goal]
center = [800, 150]
radius = 100
"""


def front_light(tmp_path: Path, wall_height: str, lamp_height: str, x: float) -> float:
    path = tmp_path / "room.toml"
    path.write_text(ROOM.format(wall_height=wall_height, lamp_height=lamp_height))
    robot = SimulatedKhepera(load_arena(path), noise=False)
    robot.place(x, 150.0, 0.0)
    light = robot.noise_free_readings()[1]
    return float(light[2] + light[3]) / 2


def test_without_heights_a_wall_in_the_way_shadows_as_before(tmp_path: Path) -> None:
    assert front_light(tmp_path, "", "", 100.0) == 500.0  # dark level: shadowed
    assert front_light(tmp_path, "", "", 400.0) < 400.0  # past the wall: the lamp is seen


def test_a_low_wall_shadows_only_the_sensors_close_behind_it(tmp_path: Path) -> None:
    # Lamp 100 mm high, wall 50 mm: the line of sight is below the wall's top edge only for
    # the first (50 - 20) / (100 - 20) = 37.5 % of the way from the sensor to the lamp.
    walls = ("height = 50", "height = 100")
    near = 320.0 - 25.0 - 0.2 * (800.0 - 295.0)  # the wall is 20 % of the way: shadowed
    far = 100.0  # the wall is ~32 % of the way from the sensor at 125 mm: still shadowed
    assert front_light(tmp_path, walls[0], walls[1], near) == 500.0
    assert front_light(tmp_path, walls[0], walls[1], far) == 500.0
    # with a 30 mm wall the line clears it from (30 - 20) / 80 = 12.5 % of the way on
    assert front_light(tmp_path, "height = 30", walls[1], far) < 450.0
    # a wall lower than the sensors never shadows, whatever the lamp's height
    assert front_light(tmp_path, "height = 10", "", far) < 450.0
    assert SENSOR_HEIGHT_MM == 20.0


def test_the_shadow_edge_is_where_the_line_of_sight_clears_the_wall(tmp_path: Path) -> None:
    # Lamp at 100 mm, wall 40 mm tall with its near face at x = 300: a front sensor at x = s
    # (25 mm ahead of the centre) is shadowed when the face is within (40 - 20) / 80 = 25 % of
    # the way to the lamp, (300 - s) / (800 - s) < 0.25, i.e. s > 133.3 mm.
    def lit(x: float) -> bool:
        return front_light(tmp_path, "height = 40", "height = 100", x) < 500.0

    assert lit(60.0)
    edge = next(x for x in range(60, 290) if not lit(float(x)))
    assert 133.3 - 2 <= edge + 25.0 <= 133.3 + 2, edge
    assert not lit(250.0)


@pytest.mark.parametrize(
    ("text", "field"),
    [("height = -1", "obstacle[0].height"), ("height = 1e9", "obstacle[0].height")],
)
def test_bad_heights_are_refused_by_name(tmp_path: Path, text: str, field: str) -> None:
    path = tmp_path / "room.toml"
    path.write_text(ROOM.format(wall_height=text, lamp_height=""))
    with pytest.raises(ArenaError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_arena(path)
    path.write_text(ROOM.format(wall_height="", lamp_height='height = "high"'))
    with pytest.raises(ArenaError, match=r"lamp\.height"):
        load_arena(path)




@pytest.mark.parametrize(("heading", "backward"), [(0, 2), (180, 2), (180, 8)])
def test_shortest_route_drives_straight_at_the_lamp(
    tmp_path: Path, heading: int, backward: int
) -> None:
    path = tmp_path / "corridor.toml"
    path.write_text(CORRIDOR.format(heading=heading))
    arena = load_arena(path)
    actions, reward = ActionConfig(backward_speed=backward), RewardConfig()
    step, back, turn = action_motion(actions)
    assert step == pytest.approx(6.4) and back == pytest.approx(0.8 * backward)
    assert math.degrees(turn) == pytest.approx(13.84, abs=0.01)
    route = shortest_route(arena, arena.start_pose, actions, reward)  # type: ignore[arg-type]
    # Find by hand where the goal rule first holds driving straight at the lamp.
    robot = SimulatedKhepera(arena, noise=False)
    x, n = 200.0, 0
    while True:
        robot.place(x, 100.0, 0.0)
        if min(robot.noise_free_readings()[1]) <= reward.goal_light_max:
            break
        x += step
        n += 1
    assert len(route.poses) == route.actions
    assert route.poses[0] == pytest.approx((200.0, 100.0, math.radians(heading)))
    if heading == 0:
        assert route.forward == route.actions == n
        # every pose is one straight step on from the last, along the corridor's axis
        assert [p[0] for p in route.poses] == pytest.approx([200.0 + i * step for i in range(n)])
    elif backward == 8:
        # facing away, backing up is as fast, and the rear sensors read the lamp as well
        assert route.forward == 0 and n - 1 <= route.actions <= n + 1
    else:
        # facing away with a slow reverse: turn round (180 degrees), then drive
        turns = math.ceil(math.pi / turn - 1e-9)
        assert route.forward == n and n + turns - 1 <= route.actions <= n + turns + 1
    # the start poses of a region: corners and centre at three headings
    assert len(start_poses(load_arena("default"))) == 15


def test_shortest_route_of_a_closed_off_goal_is_minus_one(tmp_path: Path) -> None:
    text = CORRIDOR.format(heading=0).replace(
        "[lamp]",
        '[[obstacle]]\nname = "wall"\npoints = [[500, 0], [520, 0], [520, 200], [500, 200], '
        "[500, 0]]\n[lamp]",
    )
    path = tmp_path / "closed.toml"
    path.write_text(text)
    arena = load_arena(path)
    route = shortest_route(arena, (200.0, 100.0, 0.0), ActionConfig(), RewardConfig())
    assert route.actions == -1 and route.poses == ()


def test_a_route_s_poses_follow_one_action_apart_and_end_one_action_from_the_goal() -> None:
    arena = load_arena("default")
    actions, reward = ActionConfig(), RewardConfig()
    step, back, turn = action_motion(actions)
    route = shortest_route(arena, start_poses(arena)[12], actions, reward)
    assert route.actions > 10 and len(route.poses) == route.actions
    moves = list(zip(route.poses, [*route.poses[1:]], strict=False))
    for (x0, y0, t0), (x1, y1, t1) in moves:
        moved = math.hypot(x1 - x0, y1 - y0)
        if moved == 0.0:  # a turn on the spot
            assert abs(t1 - t0) == pytest.approx(turn)
        else:  # a straight step, forward or back, heading kept
            assert t1 == t0 and moved == pytest.approx(step if moved > back + 1e-9 else back)
        assert arena.where_blocked(x1, y1) is None
    forward = sum(
        1
        for (x0, y0, _), (x1, y1, t) in moves
        if (x1 - x0) * math.cos(t) + (y1 - y0) * math.sin(t) > 0
    )
    # the forward steps between poses, plus possibly the last action into the goal
    assert forward <= route.forward <= forward + 1
    # the route ends where one action reaches the goal rule, and no pose on it is a goal
    robot = SimulatedKhepera(arena, noise=False)
    goal_light = RewardDetector(reward).goal_light

    def at_goal(x: float, y: float, t: float) -> bool:
        robot.place(x, y, t)
        return goal_light(robot.noise_free_readings()[1]) <= reward.goal_light_max

    assert not any(at_goal(*p) for p in route.poses)
    x, y, t = route.poses[-1]
    ends = [
        (x + step * math.cos(t), y + step * math.sin(t), t),
        (x - back * math.cos(t), y - back * math.sin(t), t),
        (x, y, t - turn),
        (x, y, t + turn),
    ]
    assert any(arena.where_blocked(e[0], e[1]) is None and at_goal(*e) for e in ends)
