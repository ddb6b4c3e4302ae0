"""``khepera-rt sim --robots N``: robots of one shared arena, each on its own real pty."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import serial

from khepera_rt.sim.arena import BODY_RADIUS_MM, load_arena
from khepera_rt.sim.engine import MM_PER_PULSE, WHEEL_BASE_MM
from khepera_rt.sim.pty import spawn_shared_sim_process, stop_sim_process
from khepera_rt.sim.shared import draw_apart, shared_firmwares, start_generator

# A 1 m box, no wall within IR reach of the start region, and a start region small enough
# that two robots drawn in it stand within IR reach of each other.
CLOSE_START = """
name = "close start"
[boundary]
points = [[0, 0], [1000, 0], [1000, 1000], [0, 1000], [0, 0]]
[lamp]
position = [900, 900]
[start]
region = { x = [440, 560], y = [480, 520], heading_deg = [-30, 30] }
[goal]
center = [900, 900]
radius = 50
"""


def _ask(port: serial.Serial, request: bytes) -> list[int]:
    port.write(request)
    line = port.readline()  # bounded by the port's timeout
    assert line.endswith(b"\r\n"), line
    return [int(v) for v in line.decode().strip().split(",")[1:]]


def test_two_robots_in_one_process_see_each_other_over_their_ports(tmp_path: Path) -> None:
    arena_file = tmp_path / "close.toml"
    arena_file.write_text(CLOSE_START)
    arena = load_arena(str(arena_file))
    seed = 4
    # the same robots in process: the poses the simulator draws, and what they read
    fws = shared_firmwares(arena, 2, seed=seed, noise=False)
    poses = [fw.robot.pose for fw in fws]
    expected = [fw.robot.read_sensors()[0] for fw in fws]
    # each robot alone at its pose reads nothing (no wall in reach): what the shared
    # arena shows is the other robot
    alone = [fw.robot.engine.model(np.array([p[0]]), np.array([p[1]]), np.array([p[2]]))[0][0]
             for fw, p in zip(fws, poses, strict=True)]  # fmt: skip
    assert all((a == 0).all() for a in alone)
    assert sum(max(e) for e in expected) > 0  # they do see each other from these poses
    proc, paths = spawn_shared_sim_process(
        2, "--arena", str(arena_file), "--seed", str(seed), "--no-noise", "--exit-with-parent"
    )
    try:
        assert len(paths) == 2 and paths[0] != paths[1]
        seen = []
        for k, path in enumerate(paths):
            with serial.Serial(path, 38400, timeout=2) as port:
                x, y, mdeg = _ask(port, b"@POSE\n")
                assert (x, y) == (round(poses[k][0]), round(poses[k][1]))
                assert math.isclose(mdeg, math.degrees(poses[k][2]) * 1000, abs_tol=1)
                seen.append(_ask(port, b"N\n"))
        assert seen == expected
        # robot 1 drives into robot 2 and stops at its body; robot 2 feels it on its IR
        with serial.Serial(paths[0], 38400, timeout=2) as one, \
                serial.Serial(paths[1], 38400, timeout=2) as two:  # fmt: skip
            dx, dy = poses[1][0] - poses[0][0], poses[1][1] - poses[0][1]
            assert _ask(one, b"@POSE\n")
            # turn robot 1 towards robot 2 by position mode: heading error in wheel pulses
            turn = math.atan2(dy, dx) - poses[0][2]
            turn = math.atan2(math.sin(turn), math.cos(turn))
            pulses = round(turn * WHEEL_BASE_MM / 2 / MM_PER_PULSE)
            _ask(one, b"G,0,0\n")
            _ask(one, f"C,{-pulses},{pulses}\n".encode())
            for _ in range(60):  # at most 6 s
                status = _ask(one, b"K\n")  # per wheel: on target, mode, error
                if status[0] == status[3] == 1:
                    break
                one.timeout = 0.1
                one.read(1)  # a 0.1 s pause, bounded
                one.timeout = 2
            _ask(one, b"D,40,40\n")  # 32 mm/s: the gap closes in well under 3 s
            gap = math.inf
            for _ in range(60):  # at most about 6 s
                x1, y1, _t = _ask(one, b"@POSE\n")
                x2, y2, _t = _ask(two, b"@POSE\n")
                gap = math.hypot(x2 - x1, y2 - y1)
                assert gap >= 2 * BODY_RADIUS_MM - 1.5  # never overlapping (mm rounding)
                if max(_ask(two, b"N\n")) >= 900 and gap < 2 * BODY_RADIUS_MM + 1.5:
                    break
                one.timeout = 0.1
                one.read(1)
                one.timeout = 2
            assert gap < 2 * BODY_RADIUS_MM + 1.5  # stopped at contact
            assert max(_ask(two, b"N\n")) >= 900  # robot 2 reads a contact
            assert max(_ask(one, b"N\n")[1:5]) >= 900  # and so does robot 1, in front
            _ask(one, b"D,0,0\n")
        assert proc.poll() is None
    finally:
        assert stop_sim_process(proc) == 0


def test_robots_that_cannot_fit_the_start_region_are_refused() -> None:
    arena = load_arena("default")  # a 48 mm square of start positions: room for two 56 mm bodies
    poses = draw_apart(arena, 2, start_generator(0))
    assert math.dist(poses[0][:2], poses[1][:2]) >= 2 * BODY_RADIUS_MM
    with pytest.raises(ValueError, match="holds no 3 robots"):
        draw_apart(arena, 3, start_generator(0))
