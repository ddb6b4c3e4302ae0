"""A real robot's toolkit (``ping``, ``drive``, ``calibrate``) against ``khepera-rt sim``.

Every command runs as a real subprocess on the simulator's real pty; after each, the test
opens the pty itself and reads the wheel speeds (``E``): the robot must be stopped, whatever
ended the command (``q``, the end of the input, Ctrl-C on a terminal, the terminal closed,
SIGTERM, a lost link, an exception).
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from _lines import LineReader
from test_client_pty import ScriptedRobot

from khepera_rt import config as config_mod
from khepera_rt.client import RobotClient
from khepera_rt.sim.arena import load_arena, shipped_arenas
from khepera_rt.sim.pty import spawn_sim_process, stop_sim_process
from khepera_rt.toolkit import calibrate, run_on_robot
from khepera_rt.toolkit.drive import parse_tty_bytes
from khepera_rt.transport import LinkError, SerialTransport

CLI = [sys.executable, "-m", "khepera_rt.cli"]
TIMEOUT = 20.0


@pytest.fixture(scope="module")
def sim() -> Iterator[str]:
    """One simulator in real time for the module: its device path."""
    proc, path = spawn_sim_process("--seed", "5", "--baud", "38400")
    yield path
    stop_sim_process(proc)


def robot_state(path: str) -> tuple[tuple[int, int], tuple[int, int, int]]:
    """The wheel speeds (``E``) and the pose (``@POSE``), read over the pty."""

    async def read() -> tuple[tuple[int, int], tuple[int, int, int]]:
        client = RobotClient(SerialTransport(path, 38400), reply_timeout=1.0)
        await client.open()
        try:
            speed = await client.read_speed()
            pose = await client.sim_pose()
            assert pose is not None
            return speed, pose
        finally:
            await client.close()

    return asyncio.run(read())


def run(*args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, *args], input=stdin, capture_output=True, text=True, timeout=TIMEOUT, check=False
    )


def wait_for(reader: LineReader, text: str, timeout: float = 10.0) -> list[str]:
    """Lines up to the first that holds ``text`` (AssertionError after ``timeout`` s)."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = reader.line(max(deadline - time.monotonic(), 0.01))
        seen.append(line)
        if text in line:
            return seen
        if line == "":
            break
    raise AssertionError(f"{text!r} never came; got {seen}")


# --- ping -------------------------------------------------------------------------------------


def test_ping_reads_version_sensors_speed_and_says_which_baud_the_tick_needs(sim: str) -> None:
    done = run("ping", "--port", sim, "--count", "5")
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert "version (B): b,5.02,5.01" in out
    assert "proximity (N): n," in out and "light (O): o," in out
    assert "speed (E): e,0,0" in out and "position (H): h," in out
    assert "5 times: median" in out and "max" in out
    assert "93 characters, 26.6 ms at 38400 baud" in out
    assert "the 100 ms tick needs 19200 baud or more: 38400 is enough" in out
    assert "motors stopped (D,0,0 acknowledged)" in out

    slow = run("ping", "--port", sim, "--baud", "9600", "--count", "1")
    assert slow.returncode == 1
    assert "9600 is too slow, serve would refuse it" in slow.stdout
    assert "runtime.tick_period = 0.134 s" in slow.stdout


def test_ping_refuses_a_bad_baud_and_a_missing_port(tmp_path: Path) -> None:
    bad = run("ping", "--port", str(tmp_path / "nothing"), "--baud", "12345")
    assert bad.returncode == 2
    assert "expected one of 9600, 19200, 38400, 57600, 115200" in bad.stderr
    missing = run("ping", "--port", str(tmp_path / "nothing"))
    assert missing.returncode == 1
    assert f"cannot open serial port {tmp_path / 'nothing'}" in missing.stderr


def _fake_port(answer: bytes | None) -> Iterator[str]:
    """A pty whose other end answers every line with ``answer`` (None: stays silent)."""
    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    stop = threading.Event()

    def serve() -> None:
        import select

        end = time.monotonic() + TIMEOUT
        while not stop.is_set() and time.monotonic() < end:
            ready, _, _ = select.select([master], [], [], 0.05)
            if ready:
                try:
                    data = os.read(master, 1024)
                except OSError:
                    continue
                if answer is not None and b"\n" in data:
                    os.write(master, answer)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield os.ttyname(slave)
    finally:
        stop.set()
        thread.join(2)
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize(
    ("answer", "says"),
    [
        (None, "nothing answered B (the version) within 500 ms at 38400 baud"),
        (b"\x8f\xfe hello?\r\n", "not a Khepera's answer to B (the version) at 38400 baud"),
        (b"n,1,2,3\r\n", "not a Khepera's answer to B"),
    ],
)
def test_ping_says_what_is_wrong_with_a_port_that_is_no_khepera(
    answer: bytes | None, says: str
) -> None:
    for port in _fake_port(answer):
        done = run("ping", "--port", port, "--count", "1")
        assert done.returncode == 1
        assert says in done.stderr, done.stderr
        assert "Traceback" not in done.stderr


# --- drive ------------------------------------------------------------------------------------


def _drive(port: str, stdin: int | None = subprocess.PIPE) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, "drive", "--port", port], stdin=stdin, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _type(proc: subprocess.Popen[str], words: str) -> None:
    assert proc.stdin is not None
    proc.stdin.write(words + "\n")
    proc.stdin.flush()


def test_drive_from_a_pipe_follows_the_keys_and_stops_the_robot_on_q(sim: str) -> None:
    _, before = robot_state(sim)
    proc = _drive(sim)
    try:
        assert proc.stdout is not None
        out = LineReader(proc.stdout)
        wait_for(out, "D,0,0 acknowledged (stop)")  # drive starts from a stop
        _type(proc, "up")
        wait_for(out, "D,8,8 acknowledged (forward)")
        time.sleep(0.3)
        _type(proc, "left")
        wait_for(out, "D,-8,8 acknowledged (turn left)")
        _type(proc, "right down space up")
        wait_for(out, "D,8,-8 acknowledged (turn right)")
        wait_for(out, "D,-1,-1 acknowledged (backward)")
        wait_for(out, "D,0,0 acknowledged (stop)")
        wait_for(out, "D,8,8 acknowledged (forward)")
        _type(proc, "q")
        wait_for(out, "motors stopped (D,0,0 acknowledged)")
        assert proc.wait(TIMEOUT) == 0
    finally:
        proc.kill()
        proc.wait(TIMEOUT)
    after_speed, after = robot_state(sim)
    assert after_speed == (0, 0)
    assert after != before  # it did move


def test_drive_stops_the_robot_on_sigterm_and_at_the_end_of_its_input(sim: str) -> None:
    proc = _drive(sim)
    try:
        assert proc.stdout is not None
        out = LineReader(proc.stdout)
        _type(proc, "up")
        wait_for(out, "D,8,8 acknowledged (forward)")
        proc.send_signal(signal.SIGTERM)
        wait_for(out, "motors stopped (D,0,0 acknowledged)")
        assert proc.wait(TIMEOUT) == 128 + signal.SIGTERM
        assert proc.stderr is not None
        assert "stopped by SIGTERM" in proc.stderr.read()
    finally:
        proc.kill()
        proc.wait(TIMEOUT)
    assert robot_state(sim)[0] == (0, 0)

    ended = run("drive", "--port", sim, stdin="up right\n")
    assert ended.returncode == 0, ended.stderr
    assert "D,8,-8 acknowledged (turn right)" in ended.stdout
    assert "end of input: quit" in ended.stdout
    assert ended.stdout.rstrip().endswith("motors stopped (D,0,0 acknowledged)")
    assert robot_state(sim)[0] == (0, 0)


# A child whose controlling terminal is the pty: Ctrl-C there is a real SIGINT, and closing
# the terminal a real SIGHUP.
_ON_TTY = (
    "import fcntl, os, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); "
    "os.execv(sys.executable, [sys.executable, '-m', 'khepera_rt.cli', *sys.argv[1:]])"
)


def _drive_on_a_terminal(port: str) -> tuple[subprocess.Popen[bytes], int, int]:
    master, slave = os.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-c", _ON_TTY, "drive", "--port", port],
        stdin=slave, stdout=slave, stderr=slave, start_new_session=True,
    )  # fmt: skip
    return proc, master, slave


def _read_until(master: int, text: bytes, timeout: float = 10.0) -> bytes:
    import select

    seen = b""
    deadline = time.monotonic() + timeout
    while text not in seen and time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.05)
        if ready:
            try:
                seen += os.read(master, 4096)
            except OSError:
                break
    assert text in seen, f"{text!r} never came; got {seen[-400:]!r}"
    return seen


def test_drive_on_a_terminal_ctrl_c_stops_the_robot_and_restores_the_terminal(sim: str) -> None:
    proc, master, slave = _drive_on_a_terminal(sim)
    try:
        before = termios.tcgetattr(slave)
        _read_until(master, b"keys: up forward")
        lflag = termios.tcgetattr(slave)[3]
        assert not lflag & termios.ICANON and not lflag & termios.ECHO  # cbreak while driving
        os.write(master, b"\x1b[A")  # the up arrow
        _read_until(master, b"D,8,8 forward")
        os.write(master, b"\x1b[D")  # the left arrow
        _read_until(master, b"D,-8,8 turn left")
        os.write(master, b"\x03")  # Ctrl-C
        _read_until(master, b"motors stopped (D,0,0 acknowledged)")
        assert proc.wait(TIMEOUT) == 128 + signal.SIGINT
        after = termios.tcgetattr(slave)
        assert after[3] & termios.ICANON and after[3] & termios.ECHO
        assert after == before
    finally:
        proc.kill()
        proc.wait(TIMEOUT)
        os.close(master)
        os.close(slave)
    assert robot_state(sim)[0] == (0, 0)


def test_drive_stops_the_robot_when_its_terminal_is_closed(sim: str) -> None:
    proc, master, slave = _drive_on_a_terminal(sim)
    try:
        os.close(slave)
        _read_until(master, b"keys: up forward")
        os.write(master, b"\x1b[A")
        _read_until(master, b"D,8,8 forward")
        os.close(master)  # the terminal window closes: SIGHUP
        assert proc.wait(TIMEOUT) == 128 + signal.SIGHUP
    finally:
        proc.kill()
        proc.wait(TIMEOUT)
    assert robot_state(sim)[0] == (0, 0)


def test_drive_stops_the_robot_after_the_link_is_lost(tmp_path: Path) -> None:
    link = tmp_path / "khepera"
    # The device vanishes on the simulator's clock, which starts when the simulator does, so
    # `drive` must start and drive forward before then: at 1.5 s it did not on a loaded host
    # (load average 7 on 2 cores), and the test failed with the link already gone.
    sim, _ = spawn_sim_process(
        "--seed", "2", "--link", str(link), "--vanish-after", "3", "--reappear-after", "0.5"
    )
    try:
        proc = _drive(str(link))
        try:
            assert proc.stdout is not None
            out = LineReader(proc.stdout)
            _type(proc, "up")
            wait_for(out, "D,8,8 acknowledged (forward)")
            wait_for(out, "motors stopped (D,0,0 acknowledged after reopening the port)")
            assert proc.wait(TIMEOUT) == 1
            assert proc.stderr is not None
            assert "the link failed (closed)" in proc.stderr.read()
        finally:
            proc.kill()
            proc.wait(TIMEOUT)
        assert robot_state(str(link))[0] == (0, 0)
    finally:
        stop_sim_process(sim)


def test_an_exception_in_a_command_still_stops_the_robot(
    sim: str, capsys: pytest.CaptureFixture[str]
) -> None:
    config = config_mod.with_overrides(config_mod.load(None), {"serial.port": sim})

    async def job(client: RobotClient, version: tuple[int | float, ...]) -> int:
        await client.set_speed(8, 8)
        raise RuntimeError("a bug in the middle of driving")

    assert run_on_robot("drive", config, job) == 1
    out, err = capsys.readouterr()
    assert "unexpected error" in err and "a bug in the middle of driving" in err
    assert "motors stopped (D,0,0 acknowledged)" in out
    assert robot_state(sim)[0] == (0, 0)


def test_terminal_keys_are_parsed_across_reads() -> None:
    assert parse_tty_bytes(b"\x1b[A\x1b[B\x1b[C\x1b[D q") == (
        ["up", "down", "right", "left", "stop", "quit"], b"")  # fmt: skip
    keys, rest = parse_tty_bytes(b"w\x1b[")
    assert keys == ["up"] and rest == b"\x1b["
    assert parse_tty_bytes(rest + b"A") == (["up"], b"")
    assert parse_tty_bytes(b"x\x1b[Z") == ([], b"")  # unknown keys are ignored


# --- calibrate --------------------------------------------------------------------------------


def test_calibrate_on_the_simulator_prints_thresholds_config_check_accepts(
    sim: str, tmp_path: Path
) -> None:
    steps = len(calibrate.STEPS)
    done = run("calibrate", "--port", sim, "--sim-arena", "default", "--samples", "3",
               stdin="\n" * steps)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stderr.count("then press Enter") == steps
    assert "motors stopped (D,0,0 acknowledged)" in done.stderr
    room = tmp_path / "room.toml"
    room.write_text(done.stdout)
    check = run("config", "--check", str(room))
    assert check.returncode == 0, check.stderr
    reward = config_mod.load(room).reward
    # the simulated room: about 100 at the goal's edge, 1023 in contact, about 100 when clear
    assert 50 <= reward.goal_light_max <= 150
    # 0.9 x the weakest wall-contact reading: 1023 at contact, less the sensor noise (sd about
    # 35 there; the real-time pty samples different noise each run), so 0.9 x (1023 - 4 sd)
    assert 800 <= reward.obstacle_proximity_min <= 921
    assert 60 <= reward.obstacle_clear_below <= 200
    assert "# goal: the brightest light sensor at the goal's edge read" in done.stdout
    assert robot_state(sim)[0] == (0, 0)


async def test_a_calibration_sample_waits_past_serves_reply_budget() -> None:
    """A sample allows calibrate.SAMPLE_REPLY_TIMEOUT_S for its reply (it has no tick), and
    the client keeps serve's budget outside it."""
    robot = ScriptedRobot()
    client = RobotClient(SerialTransport(robot.port, 38400), reply_timeout=0.05)
    try:
        await client.open()
        # both replies 0.2 s late (in order): past serve's 50 ms, inside calibration's 0.5 s
        robot.delay.update(N=0.2, O=0.2)
        got = await calibrate._sample(client, 1, calibrate.STEPS[0])
        assert len(got) == 1 and client.reply_timeout == 0.05
        robot.delay.update(N=0.2, O=0.2)
        with pytest.raises(LinkError, match="within 50 ms"):
            await client.read_sensors()
    finally:
        await client.close()
        await robot.aclose()


def test_calibrate_refuses_readings_that_contradict_each_other_and_an_early_eof(
    sim: str,
) -> None:
    # nobody moves the robot: the goal reads like the start
    same = run("calibrate", "--port", sim, "--samples", "2", "--yes")
    assert same.returncode == 1
    assert "the start would count as the goal" in same.stderr
    assert same.stdout == ""
    short = run("calibrate", "--port", sim, "--samples", "2", stdin="\n\n")
    assert short.returncode == 1
    assert "stdin ended before step 3 (goal, turned away): nothing measured" in short.stderr


def test_calibrate_finds_its_spots_in_the_rooms_and_says_why_not_in_a_maze() -> None:
    assert {"default", "open", "aliased"} <= set(shipped_arenas())
    with pytest.raises(ValueError, match="aliased: no stretch of wall with 80 mm of room"):
        calibrate.sim_spots(load_arena("aliased"))
    for name in ("default", "open"):
        arena = load_arena(name)
        spots = calibrate.sim_spots(arena)
        assert set(spots) == set(calibrate.STEPS)
        for x, y, _ in spots.values():
            assert arena.where_blocked(x, y) is None


def test_the_simulator_places_the_robot_and_refuses_a_spot_inside_a_wall() -> None:
    from khepera_rt.sim.firmware import make_firmware

    fw = make_firmware("default", seed=1)
    fw.receive(b"D,8,8\n")
    assert fw.receive(b"@PLACE,100,200,90000\n") == b"@place\r\n"
    assert fw.receive(b"E\n") == b"e,0,0\r\n"  # put down by hand: wheels stopped
    assert fw.receive(b"@POSE\n") == b"@pose,100,200,90000\r\n"
    assert fw.receive(b"@PLACE,5,5,0\n") == b"z,Protocol error\r\n"
    assert fw.receive(b"@PLACE,1,2\n") == b"z,Protocol error\r\n"
