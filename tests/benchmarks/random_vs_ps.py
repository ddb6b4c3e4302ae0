"""How often Random Search finds the goal in a room, against what On-line PS makes of the room.

Reads the committed results (nothing is run): every ``results.json`` under ``docs/results/``
with Random and PS at 5000 steps and the default learner (the option sweeps, the long runs and
the sharing experiments are left out), and the rooms of ``room_family/family.json``.  Prints
each room's Random goals and totals and PS's total, then PS's median total in three bands of
Random's goals a run (section 12.2 of docs/results/README.md):

    .venv/bin/python tests/benchmarks/random_vs_ps.py
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
LEFT_OUT = ("options", "sweep", "sharing", "long", "100k", "calibration")
BANDS = ((0.0, 0.8), (0.8, 1.0), (1.0, float("inf")))


def rooms() -> list[tuple[str, float, float, float]]:
    """(room, Random goals a run, Random total, PS total), means over the runs."""
    out = []
    family = json.loads((RESULTS / "room_family" / "family.json").read_text())["rows"]
    for r in family:
        if r.get("meets_a") and r.get("meets_b"):
            name = Path(r["room"]).stem
            out.append(
                (name, r["random"]["goals"], r["random"]["total"], r["profit_sharing"]["total"])
            )
    for f in sorted(RESULTS.glob("**/results.json")):
        rel = f.parent.relative_to(RESULTS).as_posix()
        if any(part in rel for part in LEFT_OUT) or rel.startswith("room_family"):
            continue
        data = json.loads(f.read_text())
        if data["steps"] != 5000:
            continue
        by: dict[str, list[dict]] = {}
        for run in data["results"]:
            by.setdefault(run["method"], []).append(run)
        if "random" not in by or "profit_sharing" not in by:
            continue
        rnd, ps = by["random"], by["profit_sharing"]
        out.append(
            (
                rel,
                statistics.mean(r["goals"] for r in rnd),
                statistics.mean(r["total_reward"] for r in rnd),
                statistics.mean(r["total_reward"] for r in ps),
            )
        )
    return sorted(out, key=lambda row: row[1])


def main() -> int:
    rows = rooms()
    print(f"{'room':42s} {'Random goals':>12s} {'Random total':>12s} {'PS total':>9s}")
    for name, goals, rnd, ps in rows:
        print(f"{name:42s} {goals:12.2f} {rnd:12.1f} {ps:9.1f}")
    print()
    for lo, hi in BANDS:
        band = [ps for _, goals, _, ps in rows if lo <= goals < hi]
        if band:
            print(
                f"Random goals in [{lo:g}, {hi:g}): {len(band)} rooms, PS's median total "
                f"{statistics.median(band):.1f} (range {min(band):.1f} to {max(band):.1f})"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
