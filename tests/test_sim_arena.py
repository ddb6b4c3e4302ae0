"""Arena files: the shipped arenas, their documented properties, and clear errors."""

from __future__ import annotations

import heapq
import math
from pathlib import Path

import numpy as np
import pytest

from khepera_rt.config import RewardConfig
from khepera_rt.sim import Arena, ArenaError, load_arena, make_firmware, shipped_arenas
from khepera_rt.sim.arena import BODY_RADIUS_MM
from khepera_rt.sim.robot import SimulatedKhepera

GOOD = """
name = "box"
[boundary]
points = [[0, 0], [400, 0], [400, 300], [0, 300], [0, 0]]
[[obstacle]]
name = "post"
points = [[190, 140], [210, 140], [210, 160], [190, 160], [190, 140]]
[lamp]
position = [350, 250]
[start]
pose = [60, 60, 0]
[goal]
center = [350, 250]
radius = 100
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "arena.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_shipped_arenas_load() -> None:
    names = shipped_arenas()
    assert {"default", "aliased"} <= set(names)
    for name in names:
        arena = load_arena(name)
        assert arena.n_segments >= 4
        assert arena.description


def test_good_file_loads(tmp_path: Path) -> None:
    arena = load_arena(write(tmp_path, GOOD))
    assert arena.name == "box"
    assert arena.start_pose == (60.0, 60.0, 0.0)
    assert arena.n_segments == 8
    assert arena.in_goal(340, 240) and not arena.in_goal(60, 60)


@pytest.mark.parametrize(
    ("edit", "field", "what"),
    [
        (lambda t: t.replace('[lamp]\nposition = [350, 250]\n', ""), "lamp", "missing"),
        (lambda t: t.replace("[0, 300], [0, 0]]", "[0, 300]]"), "boundary.points", "open"),
        (lambda t: t.replace("pose = [60, 60, 0]", "pose = [200, 150, 0]"), "start.pose",
         "inside obstacle[0] 'post'"),
        (lambda t: t.replace("pose = [60, 60, 0]", "pose = [10, 60, 0]"), "start.pose",
         "closer than the body radius"),
        (lambda t: t.replace('name = "post"', 'name = "post"\ncolour = "red"'),
         "obstacle[0].colour", "unknown key"),
        (lambda t: "wind = 3\n" + t, "wind", "unknown key"),
        (lambda t: t.replace("radius = 100", "radius = -1"), "goal.radius", "must be > 0"),
        (lambda t: t.replace("position = [350, 250]", "position = [350]"), "lamp.position",
         "list of 2 numbers"),
        (lambda t: t.replace("[[0, 0], [400, 0], [400, 300], [0, 300], [0, 0]]",
                             "[[0, 0], [400, 300], [400, 0], [0, 300], [0, 0]]"),
         "boundary.points", "crosses itself"),
        (lambda t: t.replace("pose = [60, 60, 0]", 'pose = [60, "a", 0]'), "start.pose[1]",
         "expected a number"),
    ],
)
def test_malformed_files_name_file_field_and_problem(
    tmp_path: Path, edit: object, field: str, what: str
) -> None:
    path = write(tmp_path, edit(GOOD))  # type: ignore[operator]
    with pytest.raises(ArenaError) as info:
        load_arena(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {field}"), message
    assert what in message, message


def test_missing_file_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(ArenaError, match="no such arena file"):
        load_arena(tmp_path / "nope.toml")
    with pytest.raises(ArenaError, match="no such shipped arena"):
        load_arena("nope")


def test_bad_toml_is_named(tmp_path: Path) -> None:
    path = write(tmp_path, "name = \n")
    with pytest.raises(ArenaError, match=f"^{path}: not valid TOML"):
        load_arena(path)


def test_start_region_draws_free_poses_reproducibly() -> None:
    arena = load_arena("default")
    assert arena.start_region is not None
    poses = [arena.draw_start(np.random.default_rng(7)) for _ in range(2)]
    assert poses[0] == poses[1]
    rng = np.random.default_rng(1)
    for _ in range(50):
        x, y, h = arena.draw_start(rng)
        assert arena.where_blocked(x, y) is None
        assert arena.start_region.x[0] <= x <= arena.start_region.x[1]
        assert math.radians(-1e-9) <= h <= math.radians(90) + 1e-9


def geodesic_mm(arena: Arena, start: tuple[float, float], cell: float = 10.0) -> float:
    """Shortest free path (body centre, 8-connected grid) from start to the goal circle, mm."""
    pts = np.asarray(arena.boundary.points)
    x0, y0 = pts.min(axis=0)
    nx, ny = (np.ceil((pts.max(axis=0) - pts.min(axis=0)) / cell)).astype(int) + 1
    def centre(i: int, j: int) -> tuple[float, float]:
        return x0 + i * cell, y0 + j * cell
    free = {
        (i, j)
        for i in range(nx)
        for j in range(ny)
        if arena.where_blocked(*centre(i, j)) is None
    }
    si, sj = round((start[0] - x0) / cell), round((start[1] - y0) / cell)
    assert (si, sj) in free
    best = {(si, sj): 0.0}
    heap = [(0.0, si, sj)]
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > best[(i, j)]:
            continue
        if arena.in_goal(*centre(i, j)):
            return d
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            n = (i + di, j + dj)
            if n in free:
                nd = d + cell * math.hypot(di, dj)
                if nd < best.get(n, math.inf):
                    best[n] = nd
                    heapq.heappush(heap, (nd, *n))
    raise AssertionError("goal unreachable")


@pytest.mark.parametrize(("name", "low", "high"), [("default", 40, 75), ("aliased", 40, 75)])
def test_shortest_route_length(name: str, low: float, high: float) -> None:
    # Forward actions on the shortest route, no turns counted: the grid path (its 8-connected
    # length over-estimates the true shortest path by at most 8.3 %, so divide that off) at
    # 6.4 mm a forward action.  The paper's room takes "at least about 60 steps" to the goal;
    # with the 10-20 turn actions a route needs on top, 40..75 forward actions is about 60
    # steps (an 800 x 600 mm version of the default took 103-131; see default.toml).  Both
    # shipped rooms are scaled for that (docs/results/calibration/pass7-*); the T-maze's
    # 84 mm corridors need the 5 mm grid to hold the start region's corners.
    arena = load_arena(name)
    r = arena.start_region
    assert r is not None
    shortest = min(geodesic_mm(arena, (x, y), cell=5.0) for x in r.x for y in r.y)
    actions = shortest / 1.083 / 6.4
    assert low <= actions <= high, actions


@pytest.mark.parametrize("name", ["default", "aliased"])
def test_goal_area_agrees_with_the_goal_rule(name: str) -> None:
    """In the goal area facing the lamp sensors 2, 3 read within the goal rule's threshold
    (noise on); far off, far more."""
    limit = RewardConfig().goal_light_max
    arena = load_arena(name)
    fw = make_firmware(arena, seed=3)
    robot = fw.robot
    lx, ly = arena.lamp
    inside = 0
    for k in range(72):
        ang = 2 * math.pi * k / 72
        for dist in (arena.goal_radius - 2, arena.goal_radius - 30, arena.goal_radius - 60):
            x, y = lx + dist * math.cos(ang), ly + dist * math.sin(ang)
            if arena.where_blocked(x, y) is not None:
                continue
            robot.place(x, y, ang + math.pi)  # facing the lamp
            fw.advance_to(fw.time + 0.02)
            light = robot.read_sensors()[1]
            assert robot.in_goal
            assert (light[2] + light[3]) / 2 <= limit, (x, y, light)
            inside += 1
    assert inside >= 6
    # At the start, far from the lamp: far above the goal threshold and the 400 split.
    fw.reset_episode()
    fw.advance_to(fw.time + 0.02)
    light = robot.read_sensors()[1]
    assert (light[2] + light[3]) / 2 > 400


OPEN_ARENA = """
name = "open"
[boundary]
points = [[0, 0], [1200, 0], [1200, 200], [0, 200], [0, 0]]
[lamp]
position = [1150, 100]
[start]
pose = [100, 100, 0]
[goal]
center = [1150, 100]
radius = 100
"""
"""A long open box, for light against distance without walls in the way."""


def test_light_split_at_400_is_about_550_mm_from_the_lamp(tmp_path: Path) -> None:
    arena = load_arena(write(tmp_path, OPEN_ARENA))
    robot = SimulatedKhepera(arena, noise=False)
    lx, ly = arena.lamp
    # The front sensors sit 25 mm ahead of the centre.
    for dist, lo, hi in ((550 + 25, 395, 405), (300 + 25, 300, 380), (900 + 25, 440, 460)):
        robot.place(lx - dist, ly, 0.0)
        light = robot.noise_free_readings()[1]
        assert lo <= (light[2] + light[3]) / 2 <= hi, (dist, light)


def test_aliased_landmarks_look_alike_but_differ_in_place() -> None:
    """The aliased pair gives the same Table-1 state (proximity 400/800, light 400 splits)."""
    arena = load_arena("aliased")
    assert len(arena.landmarks) == 2
    robot = SimulatedKhepera(arena, noise=False)
    states = []
    for lm in arena.landmarks:
        robot.place(lm.pose[0], lm.pose[1], math.radians(lm.pose[2]))
        prox, light = robot.noise_free_readings()
        groups = [(prox[0] + prox[1]) / 2, (prox[2] + prox[3]) / 2,
                  (prox[4] + prox[5]) / 2, (prox[6] + prox[7]) / 2]  # fmt: skip
        y = [0 if g < 400 else 1 if g < 800 else 2 for g in groups]
        y.append(0 if (light[2] + light[3]) / 2 < 400 else 1)
        states.append(y)
    assert states[0] == states[1]
    assert states[0][4] == 1  # dark in both: the lamp is hidden
    a, b = arena.landmarks
    assert math.hypot(a.pose[0] - b.pose[0], a.pose[1] - b.pose[1]) > 200
    assert BODY_RADIUS_MM < 30
