"""The shortest route to the goal in actions: the paper's "at least about 60 steps", measured.

The paper sizes its room by one fact: "it takes at least about 60 steps to reach the goal".
:func:`shortest_route` measures that for any arena, so a room can be calibrated against it
whatever its layout (nothing here knows a coordinate of a shipped arena).

Method: a breadth-first search over the robot's noise-free motion.  One action moves the body
exactly as the simulator does without noise: ``forward``/``backward`` a straight step of
``speed * 10 sub-steps * 0.08 mm``, a turn ``2 * turn_speed * 0.8 mm / 53 mm`` radians on the
spot.  A pose is kept only if the body is free there (:meth:`Arena.where_blocked`); poses are
merged on a grid of ``cell_mm`` and half a turn's angle, so the search is finite.  A pose is a
goal when the noise-free light readings there satisfy the goal rule of ``RewardConfig`` (the
same combination, sensors and threshold as :class:`khepera_rt.task.RewardDetector`).  The
answer is the number of actions of the shortest sequence found, an upper bound within one
grid cell of the true shortest route.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TypeAlias

from khepera_rt.config import ActionConfig, RewardConfig
from khepera_rt.sim.arena import Arena
from khepera_rt.sim.robot import MM_PER_PULSE, WHEEL_BASE_MM, SimulatedKhepera
from khepera_rt.task import RewardDetector

_SUBSTEPS_PER_ACTION = 10
"""0.1 s of 10 ms sub-steps: one action at the paper's pace."""

_Node: TypeAlias = "tuple[float, float, float, int, int, _Node | None]"
"""A search node: x mm, y mm, heading rad, actions so far, forward actions so far, and the
node it was reached from (``None`` at the start), so a route's poses can be read back."""


@dataclass(frozen=True)
class Route:
    """The shortest route found from one start pose."""

    start: tuple[float, float, float]
    """x mm, y mm, heading deg."""
    actions: int
    """Actions of the shortest route (-1: no route within the search's limit)."""
    forward: int
    """Of which forward (the rest are turns or backward)."""
    poses: tuple[tuple[float, float, float], ...] = ()
    """The pose each action of the route is taken from (x mm, y mm, heading rad), the start
    first: ``len(poses) == actions`` (empty when there is no route)."""


def action_motion(actions: ActionConfig) -> tuple[float, float, float]:
    """(forward step mm, backward step mm, turn angle rad) of one noise-free action."""
    k = MM_PER_PULSE * _SUBSTEPS_PER_ACTION
    return (
        actions.forward_speed * k,
        actions.backward_speed * k,
        2.0 * actions.turn_speed * k / WHEEL_BASE_MM,
    )


def shortest_route(
    arena: Arena,
    start: tuple[float, float, float],
    actions: ActionConfig,
    reward: RewardConfig,
    *,
    cell_mm: float = 3.0,
    max_actions: int = 400,
) -> Route:
    """Breadth-first search from ``start`` (x mm, y mm, heading deg) to the goal rule."""
    fwd, back, turn = action_motion(actions)
    robot = SimulatedKhepera(arena, noise=False)
    goal_light = RewardDetector(reward).goal_light
    limit = reward.goal_light_max
    two_pi = 2.0 * math.pi
    half_turn = turn / 2.0

    # No light sensor farther than this from the lamp can read limit or below (the light
    # model's reading facing the lamp only falls with distance): skip the model there.
    reach = _brightest_reach_mm(limit, arena.lamp_intensity) + 30.0
    lx, ly = arena.lamp

    def is_goal(x: float, y: float, th: float) -> bool:
        if math.hypot(x - lx, y - ly) > reach:
            return False
        _, light = robot._model(x, y, th)
        return bool(goal_light(light.tolist()) <= limit)

    def key(x: float, y: float, th: float) -> tuple[int, int, int]:
        return (round(x / cell_mm), round(y / cell_mm), round((th % two_pi) / half_turn))

    x0, y0, h0 = start
    th0 = math.radians(h0)
    if is_goal(x0, y0, th0):
        return Route(start, 0, 0)
    seen = {key(x0, y0, th0)}
    frontier: deque[_Node] = deque([(x0, y0, th0, 0, 0, None)])

    def poses_to(node: _Node) -> tuple[tuple[float, float, float], ...]:
        out: list[tuple[float, float, float]] = []
        at: _Node | None = node
        while at is not None:
            out.append(at[:3])
            at = at[5]
        return tuple(reversed(out))

    while frontier:
        node = frontier.popleft()
        x, y, th, n, nf, _ = node
        if n >= max_actions:
            break
        c, s = math.cos(th), math.sin(th)
        for nx, ny, nth, is_fwd in (
            (x + fwd * c, y + fwd * s, th, 1),
            (x - back * c, y - back * s, th, 0),
            (x, y, th - turn, 0),
            (x, y, th + turn, 0),
        ):
            k = key(nx, ny, nth)
            if k in seen:
                continue
            seen.add(k)
            if (nx, ny) != (x, y) and arena.where_blocked(nx, ny) is not None:
                continue
            if is_goal(nx, ny, nth):
                return Route(start, n + 1, nf + is_fwd, poses_to(node))
            frontier.append((nx, ny, nth, n + 1, nf + is_fwd, node))
    return Route(start, -1, -1)


def _brightest_reach_mm(limit: float, intensity: float) -> float:
    """The farthest distance from the lamp at which a sensor facing it reads ``limit`` or less."""
    from khepera_rt.sim.robot import light_response

    d = 0.0
    while d < 5000.0 and light_response(d + 1.0, 0.0, intensity) <= limit:
        d += 1.0
    return d + 1.0


def start_poses(arena: Arena) -> list[tuple[float, float, float]]:
    """The poses a route is measured from: the start pose, or the start region's four corners
    and centre, each at both ends and the middle of its heading range."""
    if arena.start_pose is not None:
        return [arena.start_pose]
    region = arena.start_region
    assert region is not None
    (x0, x1), (y0, y1), (h0, h1) = region.x, region.y, region.heading_deg
    points = [(x0, y0), (x0, y1), (x1, y0), (x1, y1), ((x0 + x1) / 2, (y0 + y1) / 2)]
    headings = sorted({h0, (h0 + h1) / 2, h1})
    return [(x, y, h) for x, y in points for h in headings]
