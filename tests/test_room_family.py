"""The room family of ``tests/benchmarks/room_family.py`` keeps the description it documents.

The family is what docs/results/README.md (section 12) measures PS on, so its drawing rules
are checked here: seeded, loadable as arena files, the first obstacle in the robot's way from
the start to the lamp, and the clearances.  The committed rooms load as held-out arenas.
"""

from __future__ import annotations

import math
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import room_family  # noqa: E402
from calibrate_room import to_toml  # noqa: E402

from khepera_rt.sim.arena import load_arena  # noqa: E402

SEEDS = range(30)
DRAWN = [s for s in SEEDS if room_family.draw_room(s) is not None]
"""The seeds whose draw fits (the script reports the others as "no layout fits")."""


def _rect(obstacle: dict) -> tuple[float, float, float, float]:
    xs = [p[0] for p in obstacle["points"]]
    ys = [p[1] for p in obstacle["points"]]
    return min(xs), min(ys), max(xs), max(ys)


def _point_segment(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    t = max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)))
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def _segment_rect_distance(
    a: tuple[float, float], b: tuple[float, float], r: tuple[float, float, float, float]
) -> float:
    """Exact distance from segment a-b to an axis-aligned rectangle (0 if they meet)."""
    x0, y0, x1, y1 = r

    def inside(p: tuple[float, float]) -> bool:
        return x0 <= p[0] <= x1 and y0 <= p[1] <= y1

    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    sides = list(zip(corners, corners[1:] + corners[:1], strict=True))

    def crosses(c: tuple[float, float], d: tuple[float, float]) -> bool:
        def orient(p: tuple[float, float], q: tuple[float, float], s: tuple[float, float]) -> float:
            return (q[0] - p[0]) * (s[1] - p[1]) - (q[1] - p[1]) * (s[0] - p[0])

        return (orient(a, b, c) * orient(a, b, d) <= 0) and (orient(c, d, a) * orient(c, d, b) <= 0)

    if inside(a) or inside(b) or any(crosses(c, d) for c, d in sides):
        return 0.0
    return min(
        [_point_segment(c, a, b) for c in corners]
        + [_point_segment(p, c, d) for p in (a, b) for c, d in sides]
    )


def test_the_same_seed_draws_the_same_room_and_others_differ() -> None:
    rooms = [room_family.draw_room(s) for s in SEEDS]
    assert rooms == [room_family.draw_room(s) for s in SEEDS]
    drawn = [r for r in rooms if r is not None]
    assert len(drawn) >= len(SEEDS) // 2
    assert len({to_toml(r) for r in drawn}) == len(drawn)


@pytest.mark.parametrize("seed", DRAWN)
def test_a_drawn_room_is_an_arena_with_an_obstacle_in_the_way(seed: int, tmp_path: Path) -> None:
    room = room_family.draw_room(seed)
    assert room is not None
    path = tmp_path / "room.toml"
    path.write_text(to_toml(room))
    arena = load_arena(path)
    assert arena.lamp == tuple(room["lamp"]["position"])
    rects = [_rect(o) for o in room["obstacle"] if o["name"] != "lamp stand"]
    assert 2 <= len(rects) <= 3
    (x0, x1), (y0, y1) = room_family.START_BOX
    start = ((x0 + x1) / 2, (y0 + y1) / 2)
    # "in the way": the first obstacle meets the corridor the robot's body sweeps
    assert _segment_rect_distance(start, arena.lamp, rects[0]) < room_family.ROBOT_RADIUS_MM
    (w, h) = room["boundary"]["points"][2]
    stand = _rect(next(o for o in room["obstacle"] if o["name"] == "lamp stand"))
    for i, r in enumerate(rects):
        assert min(r[0], r[1], w - r[2], h - r[3]) >= room_family.CLEARANCE_MM - 0.1
        assert room_family._gap(r, stand) >= room_family.CLEARANCE_MM - 0.1
        for o in rects[i + 1 :]:
            assert room_family._gap(r, o) >= room_family.CLEARANCE_MM - 0.1


def test_the_committed_family_rooms_load_as_held_out_arenas() -> None:
    folder = ROOT / "docs" / "results" / "room_family" / "rooms"
    files = sorted(folder.glob("*.toml"))
    assert len(files) == 16
    for f in files:
        arena = load_arena(f)
        assert arena.start_region is not None
        assert tomllib.loads(f.read_text())["name"] == f.stem
