"""``route_light.py``: how much of the shortest route is taken with the lamp ahead (Table 1)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import route_light  # noqa: E402
from _arenas import CORRIDOR  # noqa: E402

from khepera_rt.learn.encoding import TABLE1  # noqa: E402
from khepera_rt.sim import load_arena  # noqa: E402
from khepera_rt.sim.robot import SimulatedKhepera  # noqa: E402
from khepera_rt.sim.route import action_motion  # noqa: E402


def lamp_ahead_at(room: str, x: float, heading_rad: float) -> bool:
    robot = SimulatedKhepera(load_arena(room), noise=False)
    robot.place(x, 100.0, heading_rad)
    _, y, _ = TABLE1.encode(*robot.read_sensors())
    return y[route_light.LIGHT_GROUP] == 0


def test_driving_straight_at_the_lamp_the_lamp_ahead_stretch_ends_the_route(
    tmp_path: Path,
) -> None:
    room = tmp_path / "facing.toml"
    room.write_text(CORRIDOR.format(heading=0))
    actions, ahead, zero, stretch = route_light.route_light((str(room), (200.0, 100.0, 0.0)))
    assert actions > 20
    # 700 mm off, the lamp is too far to read under 400; near the goal it reads ahead
    assert not lamp_ahead_at(str(room), 200.0, 0.0)
    assert 0 < ahead < actions
    # straight at it, once the lamp reads ahead it stays ahead to the goal
    assert stretch == ahead
    # nothing near in a 200 mm corridor: every lamp-ahead pose is state 0
    assert zero == ahead


def test_facing_away_the_route_turns_before_the_lamp_reads_ahead(tmp_path: Path) -> None:
    facing = tmp_path / "facing.toml"
    facing.write_text(CORRIDOR.format(heading=0))
    away = tmp_path / "away.toml"
    away.write_text(CORRIDOR.format(heading=180))
    a_facing, ahead_facing, _, _ = route_light.route_light((str(facing), (200.0, 100.0, 0.0)))
    a_away, ahead_away, _, stretch = route_light.route_light((str(away), (200.0, 100.0, 180.0)))
    # turning round (half a turn, in turns of action_motion's angle) costs actions, none of
    # them taken with the lamp ahead
    turns = math.ceil(math.pi / action_motion(route_light.CONFIG.actions)[2] - 1e-9)
    assert (a_away - ahead_away) >= (a_facing - ahead_facing) + turns - 1
    assert stretch == ahead_away > 0


def test_main_prints_a_row_a_room_and_refuses_no_room(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    room = tmp_path / "facing.toml"
    room.write_text(CORRIDOR.format(heading=0))
    assert route_light.main(["--arena", str(room), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith(str(room)))
    cells = [c.strip() for c in row.split("|")]
    assert cells[1] == "1"  # one start pose
    actions, ahead = int(cells[2]), int(cells[3])
    assert cells[4] == f"{100 * ahead / actions:.0f} %"
    with pytest.raises(SystemExit):
        route_light.main([])
