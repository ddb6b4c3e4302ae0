"""``khepera-rt serve`` as a command: config and flag errors, the serial budget, --fast runs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

SERVE = [sys.executable, "-m", "khepera_rt.cli", "serve"]


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*SERVE, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--set", "learner.tau=0"], "learner.tau"),
        (["--set", "share.enabled=true"], "share.enabled: robots share what they learn over"),
        (["--set", "learner.nonsense=1"], "learner.nonsense"),
        (["--set", "runtime.tick_period=-1"], "runtime.tick_period"),
        (["--baud", "12345"], "serial.baud"),
        (["--robot-id", "no spaces"], "bus.robot_id"),
        (["--steps", "0"], "--steps"),
        (["--fast", "--port", "/dev/ttyUSB0"], "--fast"),
        (["--resume", "/nonexistent/ckpt"], "--resume"),
        (["--zenoh-config", "/nonexistent.json5"], "--zenoh-config"),
        (["--set", "serial.reply_timeout=0.2"], "serial.reply_timeout"),
        (["--set", "serial.budget_margin=0.2"], "serial budget"),
        (["--arena", "no-such-arena"], "--arena"),
        (["--summary", "/nonexistent-folder/summary.json"], "--summary"),
        (["--checkpoint-dir", "/proc/version"], "--checkpoint-dir"),
        (["--config", "/tmp"], "is a folder"),
        (["--port", "/dev/ttyNO-SUCH"], "cannot open serial port /dev/ttyNO-SUCH: No such"),
    ],
)
def test_a_bad_flag_names_the_field_and_nothing_starts(args: list[str], needle: str) -> None:
    result = run(*args, "--steps", "5", "--no-bus") if "--steps" not in args else run(*args)
    assert result.returncode == 2, result.stderr
    assert needle in result.stderr
    assert "summary" not in result.stdout  # no tick ran


def test_a_bad_config_file_names_the_file_and_the_field(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[actions]\nforward_speed = 500\n", encoding="utf-8")
    result = run("--config", str(path), "--steps", "5", "--no-bus")
    assert result.returncode == 2
    assert "robot.toml" in result.stderr and "actions.forward_speed" in result.stderr


def test_the_serial_budget_refuses_with_the_numbers() -> None:
    result = run("--baud", "9600", "--steps", "5", "--no-bus")
    assert result.returncode == 2
    assert "9600 baud" in result.stderr and "ms" in result.stderr
    assert "100.0 ms tick" in result.stderr
    # --fast has no serial line: the same baud is fine there
    ok = run("--fast", "--baud", "9600", "--steps", "5", "--no-bus")
    assert ok.returncode == 0, ok.stderr


def test_fast_run_writes_the_summary_and_flags_override_the_config(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text('[runtime]\nseed = 1\n[bus]\nrobot_id = "fromfile"\n', encoding="utf-8")
    out = tmp_path / "summary.json"
    result = run(
        "--fast", "--steps", "400", "--no-bus", "--config", str(config), "--seed", "9",
        "--summary", str(out), "--status", "lines",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(out.read_text())
    for key in (
        "steps", "total_reward", "goals", "collisions", "states", "parted_states",
        "missed_ticks", "link_faults", "motors_stopped",
    ):  # fmt: skip
        assert key in summary
    assert summary["steps"] == 400 and summary["motors_stopped"] is True
    assert summary["robot_id"] == "fromfile" and summary["mode"] == "fast"
    assert summary["states"] >= 162
    assert "summary (steps done)" in result.stdout
    # the same seed gives the same run; another seed (from the flag, not the file) another
    again = tmp_path / "again.json"
    run("--fast", "--steps", "400", "--no-bus", "--seed", "9", "--summary", str(again))
    other = tmp_path / "other.json"
    run("--fast", "--steps", "400", "--no-bus", "--seed", "1", "--summary", str(other))
    a, b, c = (json.loads(p.read_text()) for p in (out, again, other))
    fields = ("total_reward", "collisions", "goals", "states")
    assert [a[k] for k in fields] == [b[k] for k in fields]
    assert [a[k] for k in fields] != [c[k] for k in fields]


def test_checkpoints_and_resume_continue_the_run_exactly(tmp_path: Path) -> None:
    ckpt = tmp_path / "ckpt"
    first, second, whole = (tmp_path / f"{n}.json" for n in ("first", "second", "whole"))
    common = ["--fast", "--no-bus", "--seed", "4", "--status", "off"]
    r1 = run(*common, "--steps", "300", "--checkpoint-dir", str(ckpt),
             "--checkpoint-every", "100", "--summary", str(first))  # fmt: skip
    assert r1.returncode == 0, r1.stderr
    assert len(list(ckpt.glob("*.ckpt"))) == 3  # at 100, 200 and the final 300
    r2 = run(*common, "--steps", "300", "--resume", str(ckpt), "--summary", str(second))
    assert r2.returncode == 0, r2.stderr
    r3 = run(*common, "--steps", "600", "--summary", str(whole))
    a, b = json.loads(second.read_text()), json.loads(whole.read_text())
    assert a["steps"] == b["steps"] == 600
    for key in ("total_reward", "goals", "collisions", "states", "parted_states"):
        assert a[key] == b[key], key
    assert r3.returncode == 0
    bad = run(*common, "--steps", "5", "--resume", "zenoh")
    assert bad.returncode == 2 and "--no-bus" in bad.stderr


def _serve_until_signalled(
    tmp_path: Path, sig: int, *extra: str, stdout: int | None = subprocess.DEVNULL,
    after_steps: int = 1,
) -> dict:  # type: ignore[type-arg]
    """serve until it has run ``after_steps`` ticks (a checkpoint there says so), then ``sig``.

    Waiting for the tick count, not for a fixed time: a loaded machine starts serve slowly."""
    summary = tmp_path / "summary.json"
    store = tmp_path / "reached"
    proc = subprocess.Popen(
        [*SERVE, "--no-bus", "--steps", "100000", "--summary", str(summary),
         "--checkpoint-dir", str(store), "--checkpoint-every", str(after_steps), *extra],
        stdout=stdout, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    if stdout == subprocess.PIPE:
        assert proc.stdout is not None
        proc.stdout.close()  # nobody reads serve's status line any more: a broken pipe
    deadline = time.monotonic() + 60
    while not (store.is_dir() and any(store.glob("*.ckpt"))):
        assert time.monotonic() < deadline, f"serve did not reach step {after_steps} in 60 s"
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    proc.send_signal(sig)
    try:
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    return json.loads(summary.read_text(encoding="utf-8"))  # type: ignore[no-any-return]


def test_sighup_from_a_closed_terminal_stops_the_motors(tmp_path: Path) -> None:
    summary = _serve_until_signalled(tmp_path, signal.SIGHUP, "--status", "off")
    assert summary["stop_reason"] == "SIGHUP"
    assert summary["motors_stopped"] is True and summary["steps"] > 0


def test_a_broken_stdout_never_keeps_the_motors_running(tmp_path: Path) -> None:
    # the status line writes into a closed pipe; serve must go on and stop cleanly
    # the status line is written every 50 ticks: by tick 60 it has met the broken pipe
    summary = _serve_until_signalled(
        tmp_path, signal.SIGTERM, "--status", "lines", stdout=subprocess.PIPE, after_steps=60
    )
    assert summary["stop_reason"] == "SIGTERM"
    assert summary["motors_stopped"] is True and summary["steps"] > 50


def test_a_fresh_run_refuses_a_folder_holding_another_run(tmp_path: Path) -> None:
    store = tmp_path / "ckpt"
    first = run("--fast", "--no-bus", "--steps", "120", "--checkpoint-dir", str(store))
    assert first.returncode == 0, first.stderr
    assert list(store.glob("*.ckpt"))
    again = run("--fast", "--no-bus", "--steps", "10", "--checkpoint-dir", str(store))
    assert again.returncode == 2
    assert "already holds" in again.stderr and "--resume" in again.stderr
    # continuing that run into the same folder is what the folder is for
    resumed = run("--fast", "--no-bus", "--steps", "10", "--checkpoint-dir", str(store),
                  "--resume", str(store))  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    # another robot's fresh run may share the folder
    other = run("--fast", "--no-bus", "--steps", "10", "--checkpoint-dir", str(store),
                "--robot-id", "other")  # fmt: skip
    assert other.returncode == 0, other.stderr


def test_summary_and_status_show_goals_episode_length_and_states_entered(tmp_path: Path) -> None:
    # A goal threshold so loose that goals come quickly, so episodes end within the run.
    out = tmp_path / "summary.json"
    result = run(
        "--fast", "--steps", "600", "--no-bus", "--seed", "3", "--status", "lines",
        "--set", "reward.goal_light_max=420", "--summary", str(out),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(out.read_text())
    assert summary["goals"] >= 2
    # the last episode is a real length, at most the run, and at least one tick
    assert 1 <= summary["last_episode_steps"] <= 600
    # states entered are the states actually used, not the table's 162
    assert 1 <= summary["states_entered"] < 162 <= summary["states"]
    assert summary["obstacle_penalties"] >= 0 and summary["turn_penalties"] >= 0
    final = result.stdout.strip().splitlines()[-1]
    assert f"goals {summary['goals']}" in final
    assert f"last episode steps {summary['last_episode_steps']}" in final
    assert f"states entered {summary['states_entered']}" in final
