"""``khepera-rt fleet`` (issue 13 item 3): real router, services, serve and simulator processes.

Two to three robots for a few seconds each: the fleet stores checkpoints per robot, records
every robot, and stops with every robot's motors acknowledged; a robot killed with SIGKILL
leaves the others ticking, and the restart command the fleet prints continues that robot
alone from the checkpoint service.
"""

from __future__ import annotations

import json
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

from test_checkpoint_helpers import free_port
from test_router import States, client_session, stop, wait_until

from khepera_rt import checkpoint
from khepera_rt.fleet import robot_ids

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]


def checkpoint_steps(folder: Path, robot_id: str) -> list[int]:
    names = [checkpoint.CheckpointName.parse(p.name) for p in folder.glob("*.ckpt")]
    return sorted(n.step for n in names if n is not None and n.robot_id == robot_id)


def start_fleet(tmp_path: Path, *flags: str) -> tuple[subprocess.Popen[bytes], Path, str, Path]:
    """``khepera-rt fleet *flags`` on a free loopback port, its output in a log, once its
    manifest is written: the process, its folder, the router's endpoint and the log."""
    folder = tmp_path / "fleet"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "fleet.log"
    with log.open("wb") as out:
        fleet = subprocess.Popen(
            [*KHEPERA_RT, "fleet", "--dir", str(folder), "--endpoint", endpoint, *flags],
            stdout=out, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        wait_until(lambda: (folder / "fleet.json").exists(), 60, "the fleet's manifest", fleet)
    except AssertionError:
        stop(fleet)
        raise
    return fleet, folder, endpoint, log


def test_robot_ids() -> None:
    assert robot_ids(3) == ["khepera-01", "khepera-02", "khepera-03"]
    assert robot_ids(100)[0] == "khepera-001" and robot_ids(100)[-1] == "khepera-100"


def test_fleet_refuses_bad_flags_naming_them(tmp_path: Path) -> None:
    for argv, said in [
        (["--robots", "0"], "--robots: must be 1 to 999, got 0"),
        (["--robots", "2", "--services", "checkpoint,radio"], "--services: radio is not one"),
        (["--robots", "2", "--arena", "nowhere"], "--arena: nowhere: no such shipped arena"),
        (["--robots", "2", "--endpoint", "udp/1.2.3.4"], "--endpoint: 'udp/1.2.3.4' is not"),
        (["--robots", "2", "--steps", "0"], "--steps: must be at least 1, got 0"),
        (
            ["--robots", "2", "--endpoint", "tcp/0.0.0.0:7447"],
            "--endpoint: 0.0.0.0 is not loopback",
        ),
        (["--robots", "2", "--per-process", "0"], "--per-process: must be 1 to 999, got 0"),
    ]:
        out = subprocess.run([*KHEPERA_RT, "fleet", "--dir", str(tmp_path), *argv],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        assert out.returncode == 2, argv
        assert said in out.stderr, (argv, out.stderr)
    assert not (tmp_path / "router.log").exists()  # nothing was started


def test_fleet_runs_two_robots_with_the_services_and_stops_them(tmp_path: Path) -> None:
    import urllib.request

    fleet, folder, _, log = start_fleet(
        tmp_path, "--robots", "2", "--services", "checkpoint,monitor,dashboard",
        "--dashboard-listen", "127.0.0.1:0", "--set", "runtime.weights_every=10", "--seed", "1",
    )  # fmt: skip
    ids = robot_ids(2)
    try:
        wait_until(lambda: "dashboard: http://" in log.read_text(), 60, "the dashboard", fleet)
        url = re.search(r"dashboard: (http://\S+?)/?;", log.read_text())
        assert url, log.read_text()

        def dashboard_sees_both() -> bool:
            with urllib.request.urlopen(f"{url[1]}/api/health", timeout=5) as reply:
                return bool(json.loads(reply.read())["alive"] == 2)

        wait_until(dashboard_sees_both, 30, "both robots alive on the dashboard", fleet)
        wait_until(lambda: all(len(checkpoint_steps(folder / "checkpoints", r)) >= 2 for r in ids),
                   60, "two checkpoints of each robot", fleet)  # fmt: skip
        fleet.send_signal(signal.SIGINT)
        assert fleet.wait(60) == 0, log.read_text()
    finally:
        stop(fleet)
    text = log.read_text()
    lines = {line.split(":")[0]: line for line in text.splitlines()}
    for robot_id in ids:
        stored = checkpoint_steps(folder / "checkpoints", robot_id)
        summary = json.loads((folder / f"{robot_id}.summary.json").read_text())
        assert summary["motors_stopped"] is True and summary["stop_reason"] == "SIGINT"
        # every 10 ticks, and the last tick's snapshot at the stop
        assert stored[:2] == [10, 20] and stored[-1] == summary["steps"], (robot_id, stored)
        line = lines[robot_id]
        assert line.startswith(f"{robot_id}: {summary['steps']} steps,"), line
        assert f"motors stopped and acknowledged, {len(stored)} checkpoints stored (SIGINT)" in line
    assert "2 of 2 robots' motors stopped and acknowledged" in text
    # the monitor's recorder saw both robots through the router
    keys = {json.loads(line)["key"] for line in (folder / "record.jsonl").read_text().splitlines()}
    assert {"khepera/khepera-01/state", "khepera/khepera-02/state"} <= keys
    manifest = json.loads((folder / "fleet.json").read_text())
    assert set(manifest["robots"]) == set(ids)
    assert set(manifest["services"]) == {"checkpoint", "monitor", "dashboard"}


def test_a_killed_robot_leaves_the_others_ticking_and_resumes_alone(tmp_path: Path) -> None:
    fleet, folder, endpoint, log = start_fleet(
        tmp_path, "--robots", "3", "--set", "runtime.weights_every=10", "--seed", "5"
    )
    session = None
    ids = robot_ids(3)
    others = [ids[0], ids[2]]
    try:
        session = client_session(endpoint)
        states = States(session)
        wait_until(
            lambda: all(len(checkpoint_steps(folder / "checkpoints", r)) >= 2 for r in ids),
            60, "two checkpoints of every robot", fleet,
        )  # fmt: skip
        manifest = json.loads((folder / "fleet.json").read_text())
        victim = manifest["robots"][ids[1]]
        subprocess.run(["kill", "-9", str(victim["pid"])], check=True, timeout=10)

        def gone() -> bool:
            replies = session.liveliness().get(f"khepera/{ids[1]}/alive", timeout=2)
            return not any(r.ok is not None for r in replies)

        wait_until(gone, 20, f"{ids[1]}'s token gone from the router", fleet)
        wait_until(lambda: "killed by SIGKILL" in log.read_text(), 10, "the fleet's report", fleet)
        assert f"Restart it alone with: {victim['restart']}" in log.read_text()
        at_kill = {r: states.last(r) for r in others}
        seen_before = len(states.of(ids[1]))
        wait_until(lambda: all(states.last(r) >= at_kill[r] + 10 for r in others), 30,
                   "ten more ticks of each other robot", fleet)  # fmt: skip

        # the restart the fleet printed, continued from the checkpoint service
        stored = checkpoint_steps(folder / "checkpoints", ids[1])[-1]
        argv = shlex.split(victim["restart"])
        assert argv[:2] == ["khepera-rt", "serve"] and argv[-2:] == ["--resume", "zenoh"]
        summary = tmp_path / "again.json"
        again = subprocess.run(
            [*KHEPERA_RT, *argv[1:], "--steps", "15", "--status", "off",
             "--summary", str(summary)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert again.returncode == 0, again.stdout + again.stderr
        assert f"resumed from zenoh (the checkpoint service) at step {stored}" in again.stdout
        result = json.loads(summary.read_text())
        assert result["steps"] == stored + 15 and result["motors_stopped"] is True  # 15 more
        resumed = states.of(ids[1])[seen_before:]
        # it went on from its checkpoint: a state's step counts the ticks before it, so the
        # first tick after a checkpoint of 20 ticks is step 20 (a fresh start's would be 0)
        assert resumed and min(resumed) == stored
        for r in others:  # ... alone: the others were never restarted, their steps only grew
            steps = states.of(r)
            assert steps == sorted(steps) and steps[-1] > at_kill[r] + 10, r
        assert fleet.poll() is None

        fleet.send_signal(signal.SIGINT)
        assert fleet.wait(60) == 1  # one robot did not stop cleanly: the one killed
        text = log.read_text()
        for r in others:
            line = next(line for line in text.splitlines() if line.startswith(f"{r}: "))
            assert "motors stopped and acknowledged" in line and "(SIGINT)" in line, line
        line = next(line for line in text.splitlines() if line.startswith(f"{ids[1]}: "))
        assert "killed by SIGKILL before its summary" in line, line
        assert "2 of 3 robots' motors stopped and acknowledged" in text
    finally:
        if session is not None:
            session.close()
        stop(fleet)


def test_several_robots_a_process_share_one_loop_and_all_stop(tmp_path: Path) -> None:
    folder = tmp_path / "fleet"
    out = subprocess.run(
        [*KHEPERA_RT, "fleet", "--robots", "3", "--per-process", "2", "--steps", "20",
         "--dir", str(folder), "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--services", "none",
         "--seed", "2"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    manifest = json.loads((folder / "fleet.json").read_text())["robots"]
    assert [manifest[r]["process"] for r in robot_ids(3)] == ["worker-01", "worker-01", "worker-02"]
    assert manifest["khepera-01"]["pid"] == manifest["khepera-02"]["pid"]
    for robot_id in robot_ids(3):
        line = next(x for x in out.stdout.splitlines() if x.startswith(f"{robot_id}: "))
        assert (
            line.startswith(f"{robot_id}: 20 steps,") and "motors stopped and acknowledged" in line
        )
    assert "3 of 3 robots' motors stopped and acknowledged" in out.stdout


def test_a_router_that_dies_is_started_again_and_the_robots_publish_again(tmp_path: Path) -> None:
    fleet, folder, endpoint, log = start_fleet(
        tmp_path, "--robots", "2", "--services", "none", "--seed", "7"
    )
    session = None
    ids = robot_ids(2)
    try:
        session = client_session(endpoint)
        states = States(session)
        wait_until(lambda: all(states.last(r) >= 5 for r in ids), 60, "both robots", fleet)
        first_router = json.loads((folder / "fleet.json").read_text())["router"]["pid"]
        subprocess.run(["kill", "-9", str(first_router)], check=True, timeout=10)
        before = {r: states.last(r) for r in ids}
        wait_until(lambda: "starting it again" in log.read_text(), 20, "the router restart", fleet)
        wait_until(lambda: all(states.last(r) > before[r] + 5 for r in ids), 30,
                   "states through the new router", fleet)  # fmt: skip
        again = json.loads((folder / "fleet.json").read_text())["router"]["pid"]
        assert again != first_router
        fleet.send_signal(signal.SIGINT)
        assert fleet.wait(60) == 0, log.read_text()
        assert "2 of 2 robots' motors stopped and acknowledged" in log.read_text()
    finally:
        if session is not None:
            session.close()
        stop(fleet)


def test_a_taken_router_port_is_named_and_no_robot_starts(tmp_path: Path) -> None:
    import socket

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        out = subprocess.run(
            [*KHEPERA_RT, "fleet", "--robots", "2", "--dir", str(tmp_path),
             "--endpoint", f"tcp/127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert out.returncode == 2, out.stdout + out.stderr
    assert "the router exited (exit status 2) before it was ready" in out.stdout
    assert "Address already in use" in out.stdout and "--endpoint" in out.stdout
    assert not list(tmp_path.glob("khepera-0*.log"))  # no robot was started


def test_fleet_in_a_shared_arena_drives_each_robot_through_its_pty_of_one_simulator(
    tmp_path: Path,
) -> None:
    # four robots (the fleet) in the fleet arena, whose start strip holds them apart
    fleet, folder, _, log = start_fleet(
        tmp_path, "--robots", "4", "--shared-arena", "--services", "none", "--steps", "15",
        "--seed", "3", "--arena", "fleet",
    )  # fmt: skip
    try:
        assert fleet.wait(60) == 0, log.read_text()  # every robot's 15 steps done
    finally:
        stop(fleet)
    sim_log = (folder / "sim.log").read_text()
    assert "serving 4 robots in one arena 'fleet' seed 3" in sim_log
    for k, robot_id in enumerate(robot_ids(4), start=1):
        summary = json.loads((folder / f"{robot_id}.summary.json").read_text())
        assert summary["steps"] == 15 and summary["motors_stopped"] is True
        # each serve's last command, its motors' stop, reached its own robot of the one sim
        assert f"robot {k}: since the last motion command: command=D,0,0" in sim_log, sim_log
        # and no serve started a simulator of its own
        assert "serving arena" not in (folder / f"{robot_id}.log").read_text()
    manifest = json.loads((folder / "fleet.json").read_text())
    assert manifest["simulator"].startswith("one khepera-rt sim process, every robot")
    assert "4 of 4 robots' motors stopped and acknowledged" in log.read_text()
