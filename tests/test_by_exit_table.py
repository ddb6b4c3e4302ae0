"""``by_exit_table.py``: one row a ``first_lesson.py --by-exit`` output, and the rank test."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))

import by_exit_table  # noqa: E402

OUTPUT = """# profit_sharing, arena ../rooms/{room}.toml, 160 x 20000 steps, seed 3, '81:goals' against 'none', sets none (AMD EPYC, 1 s)
all runs: paired difference in goals at 5000 {all5} +- 0.30, at 20000 -1.00 +- 2.00
the pairing: ...; it holds at every S

by intervention: 81 deaf to the goals whose episode left it last by ... : goals undone a run | paired difference from 'none' in goals at 5000 | at 20000 | from '81:goals' at 5000 | at 20000
     forward:  2.15 |   -0.19 +- 0.22 |   {fwd} +- 1.00 |   -0.23 +- 0.31 |   -1.73 +- 1.73
      a turn:  3.16 |   {turn} +- 0.10 |   +2.60 +- 2.60 |   +0.08 +- 0.24 |   +3.66 +- 2.19
   a reverse:  0.16 |   -0.04 +- 0.12 |   -0.09 +- 0.44 |   -0.08 +- 0.34 |   +0.97 +- 2.14
"""  # noqa: E501


def _write(tmp_path: Path, room: str, fwd: float, turn: float, all5: float = 0.4) -> Path:
    path = tmp_path / f"by_exit_{room}.txt"
    path.write_text(OUTPUT.format(room=room, fwd=f"{fwd:+.2f}", turn=f"{turn:+.2f}",
                                  all5=f"{all5:+.2f}"))  # fmt: skip
    return path


def test_a_row_is_read_from_the_output_and_an_interval_clear_of_0_is_bold(tmp_path: Path) -> None:
    got = by_exit_table.parse(_write(tmp_path, "family-000", -2.5, 0.05))
    assert (got.room, got.early, got.steps) == ("family-000", 5000, 20000)
    assert got.all_goals == ((0.4, 0.3), (-1.0, 2.0))
    assert got.kinds["forward"] == (2.15, (-0.19, 0.22), (-2.5, 1.0))
    assert got.kinds["a turn"][1] == (0.05, 0.1)
    assert got.kinds["a reverse"][0] == 0.16
    assert by_exit_table.shown((-2.5, 1.0)) == "**-2.50 +- 1.00**"
    assert by_exit_table.shown((0.05, 0.1)) == "+0.05 +- 0.10"
    bad = tmp_path / "other.txt"
    bad.write_text("# something else\n")
    with pytest.raises(ValueError, match=r"not a first_lesson\.py --by-exit output"):
        by_exit_table.parse(bad)


def test_the_rooms_are_counted_and_ranked_against_the_route_share(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shares = {f"family-{i:03d}": 40 + 10 * i for i in range(6)}
    lines = [f"{room} | 15 | 58 | 30 | {share} % | 20 | 28" for room, share in shares.items()]
    (tmp_path / "route_light.txt").write_text("room | poses | share\n" + "\n".join(lines))
    # the forward lessons' effect rises with the share, exactly in rank; the turns' falls
    files = [_write(tmp_path, room, fwd=-3.0 + i, turn=0.5 - 0.2 * i)
             for i, room in enumerate(shares)]  # fmt: skip
    assert by_exit_table.main([*map(str, files), "--route-light",
                               str(tmp_path / "route_light.txt")]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert out.count("| `family-") == 6
    # forward at 20000: -3, -2 clear of 0 (help), -1 not, 0 not, +1 not, +2 clear (cost)
    assert "forward lessons at 20000: 1 ; 2" in out
    assert "Spearman +1.00" in out and "Spearman -1.00" in out
    assert by_exit_table.route_shares(ROOT / "docs" / "results" / "route_light" /
                                      "route_light.txt")["family-006"] == 95.0  # fmt: skip
