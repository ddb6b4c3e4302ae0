"""Resuming is exact: 1000 ticks + resume + 1000 ticks == 2000 uninterrupted ticks, bit for bit,
from a checkpoint folder (``serve --resume DIR``) and from the checkpoint service over zenoh
(``serve --resume zenoh``).  Real ``khepera-rt serve --fast`` processes, in-process simulator,
fixed seed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgspec

sys.path.insert(0, str(Path(__file__).parent))

from test_checkpoint_helpers import free_port
from test_checkpoint_service import Proc

from khepera_rt import checkpoint as ck
from khepera_rt.messages import WeightsSnapshot

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]
# A setting where 2000 ticks see goals (so episode ends and trace resets happen) and partitions.
RUN = [
    "serve",
    "--fast",
    "--seed",
    "2",
    "--set",
    "learner.min_visits=5",
    "--set",
    "learner.vigilance=1",
    "--set",
    "reward.goal_light_max=465",
    "--set",
    "reward.obstacle_rule=tick",
    "--set",
    "reward.turn_rule=either",
    "--set",
    "reward.goal_light_combine=mean",
    "--set",
    "reward.goal_light_sensors=[2, 3]",
    # the room and reverse this setting was picked in: under today's defaults this seed's
    # run earns no reward from step 1000 to 2000, so nothing is learned there to compare
    "--set",
    "actions.backward_speed=2",
    "--set",
    "sim.arena=" + str(
        Path(__file__).resolve().parents[1]
        / "docs" / "results" / "calibration" / "pass7-default" / "default_before.toml"
    ),
]


def _serve(*args: str, timeout: float = 120) -> dict[str, object]:
    summary = Path(args[args.index("--summary") + 1])
    out = subprocess.run(
        [*KHEPERA_RT, *RUN, "--status", "off", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    result: dict[str, object] = json.loads(summary.read_text())
    return result


def _comparable(snap: WeightsSnapshot) -> dict[str, object]:
    """Everything of a snapshot except what names the process that wrote it."""
    data = msgspec.to_builtins(snap)
    for name in ("run_id", "package_version"):
        data.pop(name, None)
    return data


def _final(directory: Path) -> WeightsSnapshot:
    snap, _path, rejected = ck.load_latest(directory)
    assert rejected == []
    return snap


def test_resume_from_folder_is_bit_for_bit(tmp_path: Path) -> None:
    whole = _serve(
        "--no-bus",
        "--steps",
        "2000",
        "--checkpoint-dir",
        str(tmp_path / "a"),
        "--summary",
        str(tmp_path / "a.json"),
    )
    _serve(
        "--no-bus",
        "--steps",
        "1000",
        "--checkpoint-dir",
        str(tmp_path / "b"),
        "--summary",
        str(tmp_path / "b1.json"),
    )
    half = _final(tmp_path / "b")
    assert half.step == 1000
    resumed = _serve(
        "--no-bus",
        "--steps",
        "1000",
        "--resume",
        str(tmp_path / "b"),
        "--checkpoint-dir",
        str(tmp_path / "b2"),
        "--summary",
        str(tmp_path / "b2.json"),
    )
    a, b = _final(tmp_path / "a"), _final(tmp_path / "b2")
    assert a.step == b.step == 2000
    # The run is not trivial: it reached goals, parted states, and learned after step 1000.
    assert a.goals > 0
    assert len(a.learner.weights) > a.learner.n_base_states
    assert a.learner.weights != half.learner.weights
    # Bit for bit: weights, traces, partitions, patterns, transitions, visits, RNG, counters.
    assert a.learner.weights == b.learner.weights
    assert a.total_reward == b.total_reward
    assert _comparable(a) == _comparable(b)
    for key in ("steps", "total_reward", "goals", "collisions", "states", "parted_states"):
        assert whole[key] == resumed[key], key


def test_resume_over_zenoh_from_the_checkpoint_service(tmp_path: Path) -> None:
    _serve(
        "--no-bus",
        "--steps",
        "2000",
        "--checkpoint-dir",
        str(tmp_path / "a"),
        "--summary",
        str(tmp_path / "a.json"),
    )
    store = tmp_path / "service"
    _serve(
        "--no-bus",
        "--steps",
        "1000",
        "--checkpoint-dir",
        str(store),
        "--summary",
        str(tmp_path / "b1.json"),
    )
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = Proc([*KHEPERA_RT, "checkpoint", "--dir", str(store), "--endpoint", endpoint])
    try:
        service.wait_line("ready")
        # serve listens on the endpoint; the service (connecting, retrying) answers its query.
        resumed = _serve(
            "--steps",
            "1000",
            "--resume",
            "zenoh",
            "--set",
            f"bus.endpoint={endpoint}",
            "--checkpoint-dir",
            str(tmp_path / "b2"),
            "--summary",
            str(tmp_path / "b2.json"),
        )
        assert service.stop() == 0
    finally:
        service.kill()
    assert any("query khepera/khepera/checkpoint/latest: answered" in e for e in service.errors)
    a, b = _final(tmp_path / "a"), _final(tmp_path / "b2")
    assert a.step == b.step == 2000
    assert _comparable(a) == _comparable(b)
    assert resumed["total_reward"] == a.total_reward
