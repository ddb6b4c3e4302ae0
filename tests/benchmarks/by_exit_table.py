"""A table of ``first_lesson.py --by-exit``'s interventions, one row a room (section 20.3).

``first_lesson.py --by-exit`` prints, for one room, the paired difference in goals (at its
``--early`` step and at its last) when state 81 (nothing near, the lamp not ahead) is kept
deaf to all the goals' credit, and to the goals of one kind of lesson only (the episode left
81 last by forward, by a turn, or by a reverse).  This reads several of its outputs and
prints one Markdown row a file (a difference whose 95 % interval is clear of 0 in bold), how
many rooms show each effect either way, and, with ``--route-light``, Spearman's rank
correlation over the rooms of the share of the shortest route taken with the lamp ahead
(``route_light.py``, section 17.1) with the forward lessons' effect at the last step and with
the turn lessons' at the early step (two tests, fixed in advance), and its permutation p.
From ``tests/benchmarks``:

    ../../.venv/bin/python by_exit_table.py ../../docs/results/first_lesson/by_exit_family-*.txt \\
        --route-light ../../docs/results/route_light/route_light.txt
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from exit_81_table import permutation_p, spearman

KINDS = ("forward", "a turn", "a reverse")
Effect = tuple[float, float]
"""A paired difference in goals: its mean and its 95 % half-width."""


@dataclass(frozen=True)
class ByExit:
    """What one ``first_lesson.py --by-exit`` output says."""

    room: str
    early: int
    steps: int
    all_goals: tuple[Effect, Effect]
    """All the goals' credit in 81 undone (the file's ``--condition``): at early, at last."""
    kinds: dict[str, tuple[float, Effect, Effect]]
    """Kind -> (goals undone a run, the effect at early, at last), against 'none'."""


def _effect(text: str) -> Effect:
    m = re.fullmatch(r"\s*([+-]\d+\.\d+) \+- (\d+\.\d+)\s*", text)
    if m is None:
        raise ValueError(f"not a paired difference: {text!r}")
    return float(m.group(1)), float(m.group(2))


def parse(path: Path) -> ByExit:
    text = path.read_text()
    head = re.search(r"^# \S+, arena (\S+), \d+ x (\d+) steps", text, re.M)
    first = re.search(r"^all runs: paired difference in goals at (\d+) (.+?), at \d+ (.+)$",
                      text, re.M)  # fmt: skip
    if head is None or first is None or "by intervention" not in text:
        raise ValueError(f"{path}: not a first_lesson.py --by-exit output")
    kinds = {}
    for kind in KINDS:
        m = re.search(rf"^\s+{kind}:\s+(\d+\.\d+) \|(.+?)\|(.+?)\|", text, re.M)
        if m is None:
            raise ValueError(f"{path}: no '{kind}' intervention")
        kinds[kind] = (float(m.group(1)), _effect(m.group(2)), _effect(m.group(3)))
    room = Path(head.group(1)).stem
    return ByExit(room, int(first.group(1)), int(head.group(2)),
                  (_effect(first.group(2)), _effect(first.group(3))), kinds)  # fmt: skip


def shown(effect: Effect) -> str:
    mean, half = effect
    cell = f"{mean:+.2f} +- {half:.2f}"
    return f"**{cell}**" if abs(mean) > half else cell


def route_shares(path: Path) -> dict[str, float]:
    """Room -> the median share of its shortest routes with the lamp ahead (route_light.py)."""
    out = {}
    for line in path.read_text().splitlines():
        m = re.match(r"(\S+) \| \d+ \| \S+ \| \S+ \| (\d+) %", line)
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--route-light", type=Path, default=None)
    parser.add_argument("--seed", type=int, default=0, help="for the permutation p")
    args = parser.parse_args(argv)
    rows = [parse(f) for f in args.files]
    if len({(r.early, r.steps) for r in rows}) != 1:
        parser.error("the files read the goals at different steps")
    early, steps = rows[0].early, rows[0].steps
    print(f"| room | all goals' credit in 81 undone: at {early} | at {steps} | "
          + " | ".join(f"{k} lessons undone: a run | at {early} | at {steps}" for k in KINDS)
          + " |")  # fmt: skip
    print("|---|" + "---:|" * (2 + 3 * len(KINDS)))
    for r in rows:
        cells = [shown(r.all_goals[0]), shown(r.all_goals[1])]
        for k in KINDS:
            undone, at_early, at_end = r.kinds[k]
            cells += [f"{undone:.2f}", shown(at_early), shown(at_end)]
        print(f"| `{r.room}` | " + " | ".join(cells) + " |")
    effects = [("all goals", lambda r, j: r.all_goals[j])] + [
        (f"{k} lessons", lambda r, j, k=k: r.kinds[k][1 + j]) for k in KINDS]
    print(f"\nrooms of {len(rows)} whose interval is clear of 0: costs (more goals undone) ; "
          f"helps (fewer)")  # fmt: skip
    for name, get in effects:
        for j, at in enumerate((early, steps)):
            values = [get(r, j) for r in rows]
            cost = sum(m > h for m, h in values)
            helps = sum(m < -h for m, h in values)
            print(f"  {name:>17} at {at:>5}: {cost} ; {helps}")
    if args.route_light is not None:
        share = route_shares(args.route_light)
        ranked = [r for r in rows if r.room in share]
        if len(ranked) < 4:
            print("\nfewer than 4 rooms with a route share: no rank correlation")
            return 0
        rng = np.random.default_rng(args.seed)
        x = [share[r.room] for r in ranked]
        print(f"\nover the {len(ranked)} rooms, the lamp-ahead share of the route (route_light.py)"
              " against:")  # fmt: skip
        for name, y in (
            (f"the forward lessons undone, at {steps}", [r.kinds["forward"][2][0] for r in ranked]),
            (f"the turn lessons undone, at {early}", [r.kinds["a turn"][1][0] for r in ranked]),
        ):  # fmt: skip
            print(f"  {name}: Spearman {spearman(x, y):+.2f}, permutation p "
                  f"{permutation_p(x, y, rng):.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
