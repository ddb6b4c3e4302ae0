"""``paired_readings.py``: one method under several configs, paired run by run."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import paired_readings  # noqa: E402


def _rows(capsys: pytest.CaptureFixture[str], *argv: str) -> list[list[str]]:
    assert paired_readings.main(list(argv)) == 0
    lines = [x for x in capsys.readouterr().out.splitlines() if not x.startswith("#")]
    return [[c.strip() for c in line.split(" | ")] for line in lines[1:]]


def test_a_config_against_itself_differs_by_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    rows = _rows(capsys, "--runs", "3", "--steps", "2000", "--early", "1000",
                 "--config", "default", "--config", "default")  # fmt: skip
    assert rows[0][4:] == ["-", "-", "-"]
    assert rows[1][4:] == ["+0.00 +- 0.00"] * 3


def test_random_pairs_the_same_walk_so_a_goal_reward_change_is_exact(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # Random Search does not learn: with the goal worth 100 instead of 200 it walks the same
    # way, so each run's total falls by exactly 100 a goal
    rows = _rows(capsys, "--method", "random", "--runs", "4", "--steps", "5000",
                 "--config", "default", "--config", "reward.goal_reward=100")  # fmt: skip
    goals = float(rows[0][2].split(" +- ")[0])
    assert goals > 0, "no goal in the runs: the test would prove nothing"
    assert rows[1][2] == rows[0][2]  # the same goals
    assert rows[1][6].startswith(f"{-100 * goals:+.2f} +- ")


def test_bad_arguments_are_refused() -> None:
    assert paired_readings.parse_config("a.b=1;c.d=x") == {"a.b": 1, "c.d": "x"}
    assert paired_readings.parse_config("default") == {}
    with pytest.raises(SystemExit):
        paired_readings.main(["--config", "default"])
    with pytest.raises(SystemExit):
        paired_readings.main(["--config", "default", "--config", "default", "--early", "1500"])
