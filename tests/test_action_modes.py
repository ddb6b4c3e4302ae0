"""A robot that cannot run away: the position action mode (issue 10, item 7).

When the host dies or the port vanishes for good, a Khepera keeps its last speed: it has no
command timeout.  ``[actions] mode = "position"`` sends each action as a move of one tick's
distance (``G,0,0`` then ``C,l,r``), which the robot's motion controller ends by itself; the
default, ``"speed"``, is the paper's ``D,l,r`` unchanged.  The simulator's position controller
follows the ``J`` profile (top speed, acceleration) through the one physics of
``khepera_rt.sim.robot``, and the ``sim`` process logs how far the robot went after the last
command that set its wheels.  Measured in ``tests/benchmarks/bench_link_loss.py``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import math
import os
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest
from test_client_pty import TIMEOUT, ScriptedRobot

from khepera_rt import runtime
from khepera_rt.client import (
    ACTION_SPEEDS,
    RobotClient,
    action_moves,
    check_serial_budget,
    tick_chars,
)
from khepera_rt.config import ActionConfig, Config, with_overrides
from khepera_rt.sim import FaultPlan, make_firmware
from khepera_rt.sim.arena import load_arena
from khepera_rt.sim.robot import ACC_UNIT, MM_PER_PULSE
from khepera_rt.transport import SerialTransport

PREVIOUS_DEFAULT_ROOM = (
    Path(__file__).resolve().parents[1]
    / "docs" / "results" / "calibration" / "pass7-default" / "default_before.toml"
)
"""The default room before section 13's rescaling (the regression figures below are its)."""
PREVIOUS_CALIBRATION = {
    "runtime.seed": 11,
    "sim.arena": str(PREVIOUS_DEFAULT_ROOM),
    "actions.backward_speed": 2,
    "reward.goal_light_max": 100,
    "reward.turn_rule": "either",  # the turning reading of that time (section 18 replaced it)
    "reward.turn_run_length": 8,
}

PYTHON = sys.executable

# --------------------------------------------------------------------------- the controller


def test_a_move_follows_the_profile_and_stops_on_its_target() -> None:
    for speed, acc, least_s in ((20, 64, 0.3), (20, 255, 0.17), (5, 255, 0.19)):
        fw = make_firmware("open", seed=1, noise=False)
        fw.receive(f"J,{speed},{acc},{speed},{acc}\nG,0,0\nC,80,-80\n".encode())
        robot = fw.robot
        speeds = [robot.profile_speed]
        done_at = None
        for k in range(1, 200):
            fw.advance_to(0.01 * k)
            speeds.append(robot.profile_speed)
            if done_at is None and all(robot.on_target):
                done_at = 0.01 * k
        left = np.array([v[0] for v in speeds])
        # speeds up and brakes by at most one acceleration step a sub-step, never past the top
        assert np.abs(np.diff(left)).max() <= acc * ACC_UNIT + 1e-9
        assert np.abs(left).max() <= speed + 1e-9
        assert done_at is not None and done_at >= least_s, (speed, acc, done_at)
        assert robot.counter_l == pytest.approx(80, abs=0.5)
        assert robot.counter_r == pytest.approx(-80, abs=0.5)
        assert fw.receive(b"K\n") == b"k,1,0,0,1,0,0\r\n"  # on target, position mode
        assert fw.receive(b"E\n") == b"e,0,0\r\n"


def test_motion_status_speed_and_position_mode() -> None:
    fw = make_firmware("open", seed=1)
    assert fw.receive(b"K\n") == b"k,1,1,0,1,1,0\r\n"  # at rest, speed mode
    fw.receive(b"D,8,0\n")
    assert fw.receive(b"K\n") == b"k,0,1,0,1,1,0\r\n"  # left moving, right at rest
    fw.receive(b"G,0,0\nC,400,400\n")
    fw.advance_to(0.2)
    k = fw.receive(b"K\n")[2:-2].split(b",")
    assert k[0:2] == [b"0", b"0"] and k[3:5] == [b"0", b"0"]  # moving, position mode
    assert 0 < int(k[2]) < 400 and 0 < int(k[5]) < 400  # the errors left, in pulses


def test_g_keeps_the_target_and_a_reset_brings_the_default_profile_back() -> None:
    fw = make_firmware("open", seed=1, noise=False, faults=FaultPlan(banner_at=(2.0,)))
    fw.receive(b"J,20,255,20,255\nG,0,0\nC,100,100\n")
    fw.receive(b"G,50,50\n")  # the counters move, the target stays: 50 pulses left
    fw.advance_to(1.0)
    assert fw.receive(b"H\n") == b"h,100,100\r\n"
    assert fw.robot.position_acc == (255, 255)
    fw.advance_to(2.5)
    assert fw.robot.position_acc == (64, 64) and fw.robot.position_max_speed == (20, 20)
    assert fw.robot.position_target is None


def test_a_run_of_moves_ends_one_move_after_the_last_command() -> None:
    fw = make_firmware("open", seed=3)
    fw.robot.place(120.0, 180.0, 0.0)
    fw.receive(b"J,20,255,20,255\n")
    for k in range(30):
        fw.advance_to(0.1 * k)
        fw.receive(b"G,0,0\nC,80,80\n")
    fw.advance_to(5.0)
    since = fw.since_last_motion()
    assert since is not None and since["command"] == "C,80,80"
    assert since["elapsed"] == pytest.approx(2.1)
    assert since["wheels_mm"] == pytest.approx(80 * MM_PER_PULSE, abs=0.05)
    assert since["moved_mm"] <= 80 * MM_PER_PULSE + 0.05


def test_a_checkpoint_mid_move_continues_exactly() -> None:
    def script(fw, start: int, stop: int) -> list[bytes]:  # type: ignore[no-untyped-def]
        out = []
        for k in range(start, stop):
            fw.advance_to(0.1 * k)
            move = b"C,80,-80\n" if k % 3 else b"C,80,80\n"
            out.append(fw.receive(b"N\nE\nK\nG,0,0\n" + move))
        return out

    straight = make_firmware("default", seed=4)
    full = script(straight, 0, 40)
    first = make_firmware("default", seed=4)
    head = script(first, 0, 20)
    first.advance_to(1.95)  # mid-move
    state = first.get_state()
    resumed = make_firmware("default", seed=4)
    resumed.set_state(state)
    assert head + script(resumed, 20, 40) == full
    assert resumed.robot.pose == straight.robot.pose


# --------------------------------------------------------------------------- speed mode as it was


def test_speed_mode_physics_is_unchanged_bit_for_bit() -> None:
    # Figures from the code before the position controller (commit 42057bf): the same
    # requests give the same bytes, pose and counters, in the default room of that time.
    fw = make_firmware(load_arena(PREVIOUS_DEFAULT_ROOM), seed=9)
    out = []
    actions = [b"D,8,8\n", b"D,-4,4\n", b"D,8,8\n", b"D,4,-4\n", b"D,-8,-8\n", b"D,2,2\n"]
    for k in range(400):
        fw.advance_to(0.1 * k)
        reset = b"@RESET\n" if k % 97 == 96 else b""
        out.append(fw.receive(b"N\nO\n" + actions[(k * 7) % 6] + reset + b"H\n"))
    digest = hashlib.sha256(b"".join(out)).hexdigest()
    assert digest == "a690600d348ed88b9a1364796112e18f043a8e662e3e33f66597eb7054d3d357"
    assert fw.robot.pose == (91.50483054946181, 72.17138855026444, 0.7277954255197615)
    assert (fw.robot.counter_l, fw.robot.counter_r) == (6563.398060577379, 6650.95095306865)


async def test_the_default_loop_learns_as_before() -> None:
    # serve --fast and the experiment run this loop; the figures are the code's before (the
    # default readings since turn_rule "either" and goal_reached_by "move"), with the room,
    # reverse and goal area of that time (section 13 of docs/results/README.md changed them)
    loop, fw = await runtime.build_fast_loop(with_overrides(Config(), PREVIOUS_CALIBRATION))
    await loop.run(3000)
    s = loop.summary()
    assert {k: s[k] for k in ("total_reward", "goals", "collisions", "states",
                              "states_entered", "parted_states", "obstacle_penalties")} == {
        "total_reward": 365.0, "goals": 2, "collisions": 877, "states": 167,
        "states_entered": 45, "parted_states": 5, "obstacle_penalties": 3,
    }  # fmt: skip
    assert fw.robot.pose == (117.211558367616, 28.000000764438845, -0.8698781034622339)


# --------------------------------------------------------------------------- the client


@pytest.fixture
async def robot() -> AsyncIterator[ScriptedRobot]:
    r = ScriptedRobot()
    try:
        yield r
    finally:
        await r.aclose()


async def test_over_a_pty_each_mode_sends_its_commands(robot: ScriptedRobot) -> None:
    client = RobotClient(SerialTransport(robot.port, 38400), reply_timeout=TIMEOUT)
    await client.open()
    try:
        for mode, act in (("speed", ["D"]), ("position", ["J", "G", "C"])):
            robot.seen.clear()
            config = with_overrides(Config(), {"actions.mode": mode})
            loop = runtime.build_loop(config, client, clock=runtime.RealClock())
            await loop.run(3)
            first_read = ["N", "O"] * (2 if mode == "speed" else 1)  # the first confirm read
            later = ["G", "C"] if mode == "position" else act
            assert robot.commands() == first_read + act + ["N", "O"] + later + ["N", "O"] + later
            if mode == "speed":
                assert robot.speeds == ACTION_SPEEDS[loop.last_action or 0]
        # a failed exchange: the robot may have reset, the profile goes again
        robot.seen.clear()
        robot.override["G"] = [b"junk\r\n"]
        with contextlib.suppress(Exception):
            await client.move_by(80, 80)
        await client.move_by(80, -80)
        assert robot.commands()[-3:] == ["J", "G", "C"]
        with pytest.raises(ValueError, match="outside"):
            await client.move_by(2**23, 0)
    finally:
        await client.close()


def test_the_moves_are_one_ticks_distance_and_fit_the_serial_budget() -> None:
    actions = ActionConfig(mode="position")
    assert action_moves(actions, 0.1) == ((80, 80), (-10, -10), (80, -80), (-80, 80))
    assert action_moves(actions, 0.05) == ((40, 40), (-5, -5), (40, -40), (-40, 40))
    # J,20,255,20,255 + j, G,0,0 + g, C,-80,80 + c, on top of N and O
    assert tick_chars(moves=action_moves(actions, 0.1), profile=(20, 255)) == 82 + 41
    check_serial_budget(19200, 0.1, actions=actions)
    with pytest.raises(ValueError, match="N, O, J, G, C requests and replies are 123"):
        check_serial_budget(9600, 0.1, actions=actions)


# --------------------------------------------------------------------------- link loss, measured


def _travel(stderr: str) -> dict[str, float | str]:
    match = re.search(
        r"since the last motion command: command=(\S+) at=([\d.]+)s elapsed=([\d.]+)s "
        r"wheels=([\d.]+)mm moved=([\d.]+)mm turned=(-?[\d.]+)deg",
        stderr,
    )
    assert match, stderr[-2000:]
    keys = ("command", "at", "elapsed", "wheels_mm", "moved_mm", "turned_deg")
    values = zip(keys, match.groups(), strict=True)
    return {k: (v if k == "command" else float(v)) for k, v in values}


def _one_action_mm(command: str) -> float:
    """Wheel travel of one action of the command's kind (D: in one 0.1 s tick)."""
    letter, left, right = command.split(",")
    per = 10 if letter == "D" else 1  # a speed covers 10 times itself in pulses a tick
    return 0.5 * (abs(int(left)) + abs(int(right))) * per * MM_PER_PULSE


def _wait_for_steps(proc: subprocess.Popen[bytes], steps: int, timeout: float) -> int:
    """Read serve's live status line until it shows ``steps`` ticks (bounded in time)."""
    assert proc.stdout is not None
    buf = b""
    seen = 0
    deadline = time.monotonic() + timeout
    while seen < steps and time.monotonic() < deadline and proc.poll() is None:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready:
            buf = (buf + os.read(proc.stdout.fileno(), 4096))[-4096:]
            found = re.findall(rb"step (\d+)", buf)
            seen = int(found[-1]) if found else 0
    return seen


@pytest.mark.parametrize("mode", ["speed", "position"])
def test_a_host_killed_mid_action_leaves_the_robot_running_or_stopped(
    tmp_path: Path, mode: str
) -> None:
    """serve drives the simulator over a real pty and is killed with SIGKILL mid-action; the
    simulator goes on in real time.  Speed mode: the robot keeps its last speed (the issue).
    Position mode: it stops within one action's distance of the last command."""
    link = tmp_path / "khepera"
    sim = subprocess.Popen(
        [PYTHON, "-m", "khepera_rt.cli", "sim", "--seed", "1", "--baud", "38400",
         "--link", str(link)],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    serve = None
    try:
        assert sim.stdout is not None
        ready, _, _ = select.select([sim.stdout], [], [], 20)
        assert ready and sim.stdout.readline().startswith(b"/dev/")
        serve = subprocess.Popen(
            [PYTHON, "-m", "khepera_rt.cli", "serve", "--port", str(link), "--no-bus",
             "--status", "live", "--seed", "3", "--set", f"actions.mode={mode}"],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        assert _wait_for_steps(serve, 15, timeout=40) >= 15
        # somewhere inside a tick: the last action is on its way
        time.sleep(float(np.random.default_rng(7 + len(mode)).uniform(0.0, 0.1)))
        serve.send_signal(signal.SIGKILL)
        serve.wait(10)
        time.sleep(1.2)  # twelve ticks' time with nobody at the other end
    finally:
        if serve is not None and serve.poll() is None:
            serve.kill()
            serve.wait(10)
        sim.send_signal(signal.SIGTERM)
        _, err = sim.communicate(timeout=20)
    travel = _travel(err.decode(errors="replace"))
    command = str(travel["command"])
    one = _one_action_mm(command)
    assert float(travel["elapsed"]) >= 1.2
    if mode == "speed":
        assert command.startswith("D,")
        # 1.2 s at the last speed: twelve actions' travel, and it would go on
        assert float(travel["wheels_mm"]) >= 10 * one, travel
    else:
        assert command.startswith("C,")
        assert float(travel["wheels_mm"]) <= one + 0.3, travel
        assert float(travel["moved_mm"]) <= one + 0.3, travel


@pytest.mark.parametrize("mode", ["speed", "position"])
async def test_a_port_gone_for_good_leaves_the_robot_running_or_stopped(mode: str) -> None:
    """The in-process simulator vanishes for good at 3 s; serve's loop keeps trying to reopen
    (with backoff, on the virtual clock) and can never stop the motors."""
    config = with_overrides(Config(), {"actions.mode": mode, "runtime.seed": 2})
    loop, fw = await runtime.build_fast_loop(config, faults=FaultPlan(vanish_after=3.0))
    stop = asyncio.Event()
    clock = loop.clock

    async def stop_at(t: float) -> None:
        for _ in range(100_000):  # bounded: the loop yields every few virtual sleeps
            if clock.now() >= t:
                break
            await asyncio.sleep(0)
        stop.set()

    watchdog = asyncio.create_task(stop_at(8.0))
    started = time.monotonic()
    await loop.run(None, stop)
    await watchdog
    assert time.monotonic() - started < 30
    assert loop.link_faults >= 1 and loop.reopens >= 1
    fw.advance_to(clock.now())
    since = fw.since_last_motion()
    assert since is not None and since["elapsed"] >= 4.9
    one = _one_action_mm(since["command"])
    if mode == "speed":
        assert since["command"].startswith("D,")
        assert since["wheels_mm"] >= 40 * one  # five seconds at the last speed
    else:
        assert since["command"].startswith("C,")
        assert since["wheels_mm"] <= one + 0.3
    assert math.isfinite(since["moved_mm"])
