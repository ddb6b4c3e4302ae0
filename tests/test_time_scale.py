"""Section 13.3's two measurements: ``time_scale.py``'s rates and ``diagnose_policy.py``'s
first-lesson groups."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import time_scale  # noqa: E402


def a_run(goals_by_step: dict[int, int], steps: int) -> SimpleNamespace:
    return SimpleNamespace(
        steps=steps, at=[{"step": s, "goals": g} for s, g in sorted(goals_by_step.items())]
    )


def test_the_rate_after_the_first_goal_counts_from_the_next_whole_block() -> None:
    run = a_run({1000: 0, 2000: 1, 3000: 3, 4000: 4, 5000: 8, 6000: 9}, 6000)
    # first goal at 1500: counted from step 2000 on, 8 goals in 4000 steps
    assert time_scale.rate_after(run, 1500, 6000) == pytest.approx(2.0)
    # to step 5000: 7 goals in 3000 steps
    assert time_scale.rate_after(run, 1500, 5000) == pytest.approx(7 / 3)
    # a first goal on a block's edge starts the count there
    assert time_scale.rate_after(run, 2000, 6000) == pytest.approx(2.0)
    # no whole block left after the first goal
    assert time_scale.rate_after(run, 5500, 6000) is None
    assert time_scale.rate_after(run, 4200, 5000) is None


def test_the_needed_rate_reaches_the_papers_fifteen_goals_by_5000() -> None:
    # a first goal at step 1000 leaves 14 goals for 4000 steps
    assert time_scale.needed_rate(1000) == pytest.approx(3.5)
    assert time_scale.needed_rate(3000) == pytest.approx(7.0)
    assert time_scale.needed_rate(5000) is None


def test_bad_steps_are_refused_by_name(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "benchmarks" / "time_scale.py"),
         "--rooms", str(tmp_path), "--steps", "4500"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode != 0
    assert "--steps must be a multiple of 1000 and at least 5000" in out.stderr
    empty = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "benchmarks" / "time_scale.py"),
         "--rooms", str(tmp_path)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert empty.returncode != 0 and f"no *.toml in {tmp_path}" in empty.stderr


def test_the_first_lessons_are_grouped_by_what_state_0_was_taught(
    capsys: pytest.CaptureFixture[str],
) -> None:
    import diagnose_policy

    def run(goals: int, best_0: int, p_forward: float, early_81: list[int]) -> dict[str, object]:
        lesson = {"best_0": best_0, "p_0_after": [p_forward, 0.0, 0.0, 0.0]}
        return {"goals": goals, "first_lesson": lesson, "early_81": early_81,
                "contact": 100, "p_0": [1.0, 0.0, 0.0, 0.0]}  # fmt: skip

    rows = [run(30, 0, 0.9, [2, 2, 2]), run(2, 0, 0.9, [2, 3]), run(21, 0, 0.4, [2, 3, 2]),
            run(3, 1, 0.1, [3, -1, 3]),
            {"goals": 0, "first_lesson": {}, "early_81": []}]  # fmt: skip
    diagnose_policy._print_lesson_groups(rows, 20000)
    out = capsys.readouterr().out
    # 20 or more goals after the first one counts as taken off; the run without a goal is out
    assert "forward: 3 runs, goals after the first: median 20, 2 with >= 20" in out
    assert "backward: 1 runs, goals after the first: median 2, 0 with >= 20" in out
    assert "turn_right" not in out
    fwd = "P(forward | 0) >= 0.5 right after it: 2 runs, goals after the first: median 15,"
    assert fwd + " 1 with >= 20" in out
    assert "P(forward | 0) < 0.5 right after it: 2 runs" in out
    assert "same: 1 runs, goals after the first: median 29, 1 with >= 20" in out
    assert "varied: 1 runs, goals after the first: median 20, 1 with >= 20" in out
    assert "not always: 1 runs" in out and "fewer goals: 1 runs" in out
    # of the three runs taught forward, the one below 20 goals after its first
    assert "the 1 runs taught 'forward' that did not take off, at the end: " in out
    assert "{'forward at the lamp': 1}" in out


def test_a_runs_end_state_is_read_in_section_12s_kinds() -> None:
    import diagnose_policy

    def run(contact: int, p_0: list[float]) -> dict[str, object]:
        return {"contact": contact, "p_0": p_0}

    assert diagnose_policy.end_state(run(12000, [1.0, 0, 0, 0]), 20000) == "pressing"
    assert diagnose_policy.end_state(run(9000, [0.8, 0.1, 0.1, 0]), 20000) == "forward at the lamp"
    assert diagnose_policy.end_state(run(0, [0.1, 0.9, 0, 0]), 20000) == "backing away"
    assert diagnose_policy.end_state(run(0, [0.1, 0.1, 0.4, 0.4]), 20000) == "turning at the lamp"
    assert diagnose_policy.end_state(run(0, [0.4, 0.4, 0.1, 0.1]), 20000) == "mixed"


def test_the_first_goals_credit_in_state_81_is_read_in_four_kinds() -> None:
    import diagnose_policy

    assert diagnose_policy.early_81_kind([2, 2, 2]) == "same"
    assert diagnose_policy.early_81_kind([2, 3, 2]) == "varied"
    assert diagnose_policy.early_81_kind([2, -1, 2]) == "not always"
    assert diagnose_policy.early_81_kind([2, 2]) == "fewer goals"


@pytest.mark.parametrize("method", ["random", "profit_sharing"])
def test_the_diagnosis_runs_for_random_and_for_a_learner(near_lamp: str, method: str) -> None:
    # near the lamp every run reaches goals, so the first-goal paths run (they once failed for
    # Random, which has no lesson)
    out = subprocess.run(
        [sys.executable, "diagnose_policy.py", "--runs", "2", "--steps", "300", "--workers", "1",
         "--arena", near_lamp, "--method", method],
        capture_output=True, text=True, timeout=120, cwd=ROOT / "tests" / "benchmarks",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert "first goal: median tick" in out.stdout
    has_lesson = "the first goal's lesson and the run after it" in out.stdout
    assert has_lesson == (method != "random")
