"""Snags of ``khepera-rt serve`` a new user hit (issue 12, item 5), each pinned by a test.

1. ``serve --resume DIR`` (or ``zenoh``) said nothing of what it resumed from.
2. ``serve --set p=2`` was refused while ``experiment --set p=2`` worked.
3. The partition event read "state 90 parted from 90": not the new state, nor its origin.
4. ``--baud 12345`` did not list the line speeds there are.
5. ``serve --nope`` printed the top-level usage instead of serve's.
"""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from test_checkpoint_helpers import free_port
from test_checkpoint_service import Proc

from khepera_rt import config as config_mod
from khepera_rt import messages
from khepera_rt.checkpoint import CheckpointName
from khepera_rt.runtime import ListPublisher, build_fast_loop

REPO = Path(__file__).resolve().parent.parent

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]
SERVE = [*KHEPERA_RT, "serve"]


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*SERVE, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


# --- 1. what --resume resumed from ---------------------------------------------------------


def test_resume_from_a_folder_says_which_file_and_step(tmp_path: Path) -> None:
    store = tmp_path / "ckpt"
    common = ["--fast", "--no-bus", "--seed", "4", "--status", "off"]
    first = run(*common, "--steps", "120", "--checkpoint-dir", str(store))
    assert first.returncode == 0, first.stderr
    names = [(n.step, p) for p in store.glob("*.ckpt") if (n := CheckpointName.parse(p.name))]
    newest = max(names)[1]
    again = run(*common, "--steps", "10", "--resume", str(store))
    assert again.returncode == 0, again.stderr
    lines = [line for line in again.stdout.splitlines() if "resum" in line]
    assert len(lines) == 1, again.stdout
    assert str(newest) in lines[0] and "step 120" in lines[0]


def test_resume_over_zenoh_says_zenoh_and_the_step(tmp_path: Path) -> None:
    store = tmp_path / "service"
    first = run("--fast", "--no-bus", "--seed", "4", "--steps", "120", "--status", "off",
                "--checkpoint-dir", str(store))  # fmt: skip
    assert first.returncode == 0, first.stderr
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = Proc([*KHEPERA_RT, "checkpoint", "--dir", str(store), "--endpoint", endpoint])
    try:
        service.wait_line("ready")
        resumed = run("--fast", "--seed", "4", "--steps", "10", "--status", "off",
                      "--resume", "zenoh", "--set", f"bus.endpoint={endpoint}")  # fmt: skip
        assert service.stop() == 0
    finally:
        service.kill()
    assert resumed.returncode == 0, resumed.stderr
    lines = [line for line in resumed.stdout.splitlines() if "resum" in line]
    assert len(lines) == 1, resumed.stdout
    assert "zenoh" in lines[0] and "step 120" in lines[0]


# --- 2. the paper's symbols in serve --set -------------------------------------------------


def test_serve_set_takes_the_papers_table2_symbols(tmp_path: Path) -> None:
    out = tmp_path / "summary.json"
    result = run(
        "--fast", "--no-bus", "--steps", "5", "--status", "off", "--summary", str(out),
        "--set", "p=2", "--set", "tau=4", "--set", "N=3", "--set", "c=2", "--set", "w0=5",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert json.loads(out.read_text())["steps"] == 5
    # a bad value still names the field it stands for
    bad = run("--fast", "--no-bus", "--steps", "5", "--set", "tau=0")
    assert bad.returncode == 2 and "learner.tau" in bad.stderr


# --- 3. the partition event ----------------------------------------------------------------


def test_the_partition_event_names_the_new_state_and_its_origin() -> None:
    config = config_mod.with_overrides(
        config_mod.Config(),
        {"learner.min_visits": 5, "learner.vigilance": 1, "runtime.seed": 2},
    )
    publisher = ListPublisher()

    async def go() -> object:
        control, _fw = await build_fast_loop(config, publisher=publisher)
        await control.run(1500, asyncio.Event())
        return control.agent

    agent = asyncio.run(go())
    details = [
        m.detail
        for m in publisher.messages
        if isinstance(m, messages.Event) and m.kind == "partition"
    ]
    assert len(details) >= 2, "the setting should part within 1500 ticks"
    parent: list[int] = agent.parent  # type: ignore[attr-defined]
    n_base: int = agent.n_base_states  # type: ignore[attr-defined]
    for i, detail in enumerate(details):
        found = re.fullmatch(r"state (\d+) parted from state (\d+)", detail)
        assert found, detail
        new, origin = int(found[1]), int(found[2])
        assert new == n_base + i  # the states parted off, in the order they were made
        assert origin == parent[new] < n_base and origin != new


# --- 4. --baud lists the rates -------------------------------------------------------------


def test_a_bad_baud_lists_the_line_speeds() -> None:
    for args in (["--baud", "12345"], ["--set", "serial.baud=12345"]):
        result = run(*args, "--steps", "5", "--no-bus")
        assert result.returncode == 2
        assert "serial.baud" in result.stderr and "12345" in result.stderr
        assert "9600, 19200, 38400, 57600, 115200" in result.stderr, result.stderr
        assert "summary" not in result.stdout


# --- 5. a subcommand's unknown flag --------------------------------------------------------


def test_an_unknown_flag_shows_the_subcommands_usage() -> None:
    result = run("--nope")
    assert result.returncode == 2
    assert result.stderr.startswith("usage: khepera-rt serve "), result.stderr
    assert "khepera-rt serve: error: unrecognized arguments: --nope" in result.stderr
    # an unknown flag before the subcommand is still the top-level parser's
    top = subprocess.run([*KHEPERA_RT, "--nope", "serve"], capture_output=True, text=True,
                         timeout=60, cwd=REPO)  # fmt: skip
    assert top.returncode == 2
    assert "khepera-rt: error: unrecognized arguments: --nope" in top.stderr
