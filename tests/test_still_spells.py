"""``still_spells.py``: turning at the same place, and how much of it the turning penalty sees."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import still_spells  # noqa: E402
from credit_ablation import parse_condition  # noqa: E402

from khepera_rt.config import Config, with_overrides  # noqa: E402
from khepera_rt.experiment import batched  # noqa: E402
from khepera_rt.experiment.run import ExperimentSpec, make_specs  # noqa: E402


def _spells(turn_rule: str) -> tuple[list[still_spells.Spells], list[batched.RunResult]]:
    config = with_overrides(Config(), {"sim.arena": "default", "reward.turn_rule": turn_rule})
    specs = make_specs(
        ExperimentSpec(runs=3, steps=3000, seed=0, config=config, methods=("profit_sharing",))
    )
    hooks = still_spells.SpellHooks(parse_condition("all:both"), config)
    results = batched.run_batch(specs, hooks=hooks)
    return hooks.spells, results


def test_under_the_place_reading_every_turn_past_the_run_length_is_paid() -> None:
    spells, results = _spells("place")
    past = sum(s.past[0] for s in spells)
    assert past > 0, "no long spell: the test would prove nothing"
    # "place" counts a spell's turns across its reverses, as the script does: each is paid,
    # unless the obstacle's penalty came first on that tick (rewards never add)
    paid = sum(s.paid[0] for s in spells)
    assert 0.9 * past <= paid <= past
    assert past - paid <= sum(r.obstacle_penalties for r in results)
    # and every turning penalty the robot earned fell in a spell
    assert sum(s.paid[0] for s in spells) <= sum(r.turn_penalties for r in results)


def test_under_the_default_reading_a_reverse_hides_turns_from_the_penalty() -> None:
    spells, _ = _spells("either")
    past = sum(s.past[0] for s in spells)
    paid = sum(s.paid[0] for s in spells)
    # the robot that never learns turns past the run length, reverses between, and pays less
    assert 0 < paid < past
    # a long spell has more than turn_run_length turns, so at least that many ticks
    n = Config().reward.turn_run_length
    assert all(t > n for s in spells for t in s.lengths)
    assert all(s.spells[1] <= s.spells[0] and s.past[1] <= s.past[0] for s in spells)


def test_main_prints_a_row_a_condition(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--runs", "2", "--steps", "1000", "--condition", "none", "--condition", "all:both"]
    assert still_spells.main(argv) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if not line.startswith("#")]
    assert [r.split(" | ")[0] for r in rows[1:]] == ["none", "all:both"]
