"""What a learning run does with its ticks, and what it has learned at the end (a diagnosis).

For one arena, config and method this runs ``--runs`` runs of ``--steps`` ticks on the
experiment's fast loop and seeds, and reports per run and on average:

* goals, and the rule that reached each goal: its base state (Table 1) and its action;
* contact: ticks touching a wall, and of those the ones the IR part of the state cannot see
  (every sensor pair's mean below the first interval edge, 400: Table 1 reads "nothing near");
* the ticks spent in the two "nothing near" states, 0 (lamp ahead) and 81 (lamp not ahead);
* the learned policy there at the end: Eq. 1's probability of each action in states 0 and 81;
* before the first goal: the tick of the first goal, and for the runs without one yet at
  steps 1000, 2000 and 3000, the 40 mm cells visited in the last 1000 ticks and P(forward | 81);
* traps: the ticks spent in runs of at least 20 turns (either direction: a robot alternating
  right and left stays on the spot, and under ``turn_rule = "same_direction"`` pays nothing),
  and the ticks at which the robot has stayed within a 10 mm square for the last 10 s
  ("stuck"), and how many of those it was in contact (pressing against a wall, which the
  ``"onset"`` obstacle reading does not penalise after the contact's first tick);
* where the credit goes (learning methods): the weight change ``r * e`` that each kind of
  reward (goal, obstacle, turning) gave the four actions of states 0 and 81, a run on average,
  and its share of all that kind's credit;
* how sparse the learning signals are: contact onsets (a tick whose reading reaches the
  contact level after one that did not) against the obstacle penalties actually given (the
  ``"onset"`` reading re-arms only once the robot is clear), turning penalties, and the
  non-zero rewards before the first goal;
* how each goal was entered: the move that collected it (forward or backward: the default
  ``goal_reached_by = "move"``) and whether the reading was already in the goal area before
  that move (then a turn, or the noise, brought it in and the move only collected it);
* what the first goal teaches (learning methods): the rules whose credit from that one goal is
  at least ``tau * ln 10`` (each now at least 10 times as likely as an untouched rule of its
  state, Eq. 1), in how many states, and which action of state 81 it credited most;
* how the run goes on after that lesson: the runs grouped by the action of state 0 (lamp
  ahead) the first goal credited most and by P(forward | 0) right after it, with their goals
  after the first (``TAKE_OFF_GOALS`` or more: taken off), and by what the first
  ``EARLY_GOALS`` goals credited most in state 81 (:func:`early_81_kind`); and where the runs
  taught "forward" that did not take off ended up (:func:`end_state`).

It never changes what it measures: the loop, the learner and the seeds are the experiment's.

    .venv/bin/python tests/benchmarks/diagnose_policy.py --runs 20
    .venv/bin/python tests/benchmarks/diagnose_policy.py --arena open --set learner.trace=loop_free
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import sys
from collections import Counter, deque
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import msgspec
import numpy as np
from _machine import cpu_model

from khepera_rt import experiment
from khepera_rt.client import ACTION_NAMES
from khepera_rt.config import Config
from khepera_rt.runtime import build_fast_loop

HEADINGS = np.radians(np.arange(0, 360, 15))
"""Headings tried when asking whether any turn on the spot would show the lamp ahead."""
CELL_MM = 40.0
"""Cell size for counting the floor a run covers."""
EARLY_STEPS = (1000, 2000, 3000)
TURN_TRAP = 20
"""A run of at least this many consecutive turns (either direction) counts as a trap."""
EARLY_GOALS = 3
"""How many of a run's first goals the state-81 credit is read for (:func:`early_81_kind`)."""
TAKE_OFF_GOALS = 20
"""Goals after the first that count a run as taken off: over 20,000 steps about one a 1000,
four times Random's rate after its first goal (docs/results/time_scale/)."""
STUCK_TICKS, STUCK_MM = 100, 10.0
"""Stuck: the last STUCK_TICKS positions all lie within a STUCK_MM square."""
HIDDEN_EVERY = 10
"""Test one state-81 tick in this many for a hidden lamp (24 model evaluations each)."""
CREDIT_KINDS = ("goal", "obstacle", "turning")
LAMP_AHEAD, LAMP_NOT_AHEAD = 0, 81
"""Table 1 states with every proximity pair below 400: y = [0, 0, 0, 0, y5]."""
NEAR_EDGE = 400
"""Table 1's first proximity interval edge."""
N_BASE_STATES = 162
"""Table 1's states: the first goal's lesson is counted over these (parted states follow)."""


async def _diagnose(spec: experiment.RunSpec) -> dict[str, Any]:
    config = msgspec.convert(spec.config, Config)
    loop, firmware = await build_fast_loop(config)
    robot = firmware.robot
    agent = loop.agent
    step_agent = agent.step
    last: list[Any] = [None]

    def step(*args: Any) -> Any:
        decision = step_agent(*args)
        last[0] = decision
        return decision

    agent.step = step  # type: ignore[method-assign]
    credit_by_kind = {kind: np.zeros((2, 4)) for kind in CREDIT_KINDS}
    credit_total = dict.fromkeys(CREDIT_KINDS, 0.0)
    ps = agent._ps
    credit_ps = ps.credit

    def credit(reward: float) -> None:
        # the weight change this reward makes is reward * trace (On-line PS's update)
        kind = ("goal" if reward > 0 else
                "obstacle" if reward == config.reward.obstacle_penalty else "turning")  # fmt: skip
        trace = ps.trace
        credit_by_kind[kind] += reward * trace[[LAMP_AHEAD, LAMP_NOT_AHEAD]]
        credit_total[kind] += reward * float(trace.sum())
        credit_ps(reward)

    ps.credit = credit  # type: ignore[method-assign]
    signals: Counter[str] = Counter()
    first_lesson: dict[str, Any] = {}
    early_81: list[int] = []  # the action of state 81 each of the first goals credited most
    lock_in = config.learner.tau * math.log(10.0)
    detector = loop.detector
    assess = detector.assess
    was_contact = [False]
    was_in_goal = [False]
    entries: Counter[str] = Counter()
    goal_max = config.reward.goal_light_max

    def assess_counted(readings: Any, last_action: Any) -> Any:
        outcome = assess(readings, last_action)
        if outcome.collision and not was_contact[0]:
            signals["onsets"] += 1
        was_contact[0] = bool(outcome.collision)
        if outcome.kind == "obstacle":
            signals["obstacle"] += 1
        elif outcome.kind == "turning":
            signals["turning"] += 1
        if outcome.reward != 0.0 and first_goal < 0 and not outcome.goal:
            signals["before_first_goal"] += 1
        if outcome.goal and last_action is not None:
            name = ACTION_NAMES[last_action]
            entries[name] += 1
            entries[f"{name}_already_in"] += was_in_goal[0]
        was_in_goal[0] = detector.goal_light(readings.light) <= goal_max
        if outcome.goal and config.learner.method != "random" and len(early_81) < EARLY_GOALS:
            row = ps.trace[LAMP_NOT_AHEAD]
            early_81.append(int(row.argmax()) if row.max() > 0 else -1)
        if outcome.goal and not first_lesson and config.learner.method != "random":
            gain = outcome.reward * ps.trace[:N_BASE_STATES]
            locked = gain >= lock_in
            first_lesson["lock_in"] = lock_in
            first_lesson["rules"] = int(locked.sum())
            first_lesson["states"] = int(locked.any(axis=1).sum())
            row = gain[LAMP_AHEAD]
            first_lesson["best_0"] = int(row.argmax()) if row.max() > 0 else -1
        return outcome

    detector.assess = assess_counted  # type: ignore[method-assign]
    counts: Counter[str] = Counter()
    goal_rules: Counter[str] = Counter()
    goals_seen = 0
    first_goal = -1
    cells: set[tuple[int, int]] = set()
    early: dict[int, tuple[int, float]] = {}

    recent: deque[tuple[float, float]] = deque(maxlen=STUCK_TICKS)
    turn_run = [0]

    def on_step(step: int) -> None:
        nonlocal goals_seen, first_goal
        cells.add((int(robot.x // CELL_MM), int(robot.y // CELL_MM)))
        recent.append((robot.x, robot.y))
        if len(recent) == STUCK_TICKS:
            xs, ys = [p[0] for p in recent], [p[1] for p in recent]
            if max(xs) - min(xs) < STUCK_MM and max(ys) - min(ys) < STUCK_MM:
                counts["stuck"] += 1
                counts["stuck_contact"] += robot.in_contact
        if last[0] is not None and last[0].action in (2, 3):
            turn_run[0] += 1
            if turn_run[0] == TURN_TRAP:
                counts["turn_trap"] += TURN_TRAP
            elif turn_run[0] > TURN_TRAP:
                counts["turn_trap"] += 1
        else:
            turn_run[0] = 0
        if step % 1000 == 0:
            if step in EARLY_STEPS and first_goal < 0:
                early[step] = (len(cells), agent.probabilities(LAMP_NOT_AHEAD)[0])
            cells.clear()
        if loop.goals != goals_seen:
            if first_goal < 0:
                first_goal = step
                if first_lesson:  # a learner's: the policy right after the first goal's credit
                    p_0 = agent.probabilities(LAMP_AHEAD)
                    first_lesson["p_0_after"] = [float(x) for x in p_0]
            goals_seen = loop.goals
            d = last[0]
            if d is not None:
                goal_rules[f"{d.base_state}:{ACTION_NAMES[d.action]}"] += 1
        d = last[0]
        if d is not None and d.base_state in (LAMP_AHEAD, LAMP_NOT_AHEAD):
            counts[f"in_{d.base_state}"] += 1
            if d.base_state == LAMP_NOT_AHEAD and counts["in_81"] % HIDDEN_EVERY == 0:
                counts["in_81_tested"] += 1
                if not _lamp_ahead_at_some_heading(robot, config.reward.goal_light_max):
                    counts["in_81_hidden"] += 1
        if robot.in_contact:
            counts["contact"] += 1
            prox, _ = robot.read_sensors()
            pairs = [(prox[i] + prox[i + 1]) / 2 for i in range(0, 8, 2)]
            if max(pairs) < NEAR_EDGE:
                counts["blind_contact"] += 1

    loop.on_step = on_step
    await loop.run(steps=spec.steps)
    await loop.shutdown("diagnosis done")
    return {
        "index": spec.index,
        "goals": loop.goals,
        "contact": counts["contact"],
        "blind_contact": counts["blind_contact"],
        "turn_trap": counts["turn_trap"],
        "stuck": counts["stuck"],
        "stuck_contact": counts["stuck_contact"],
        "in_0": counts[f"in_{LAMP_AHEAD}"],
        "in_81": counts[f"in_{LAMP_NOT_AHEAD}"],
        "in_81_tested": counts["in_81_tested"],
        "in_81_hidden": counts["in_81_hidden"],
        "p_0": agent.probabilities(LAMP_AHEAD),
        "p_81": agent.probabilities(LAMP_NOT_AHEAD),
        "goal_rules": dict(goal_rules),
        "first_goal": first_goal,
        "early": early,
        "credit": {k: v.tolist() for k, v in credit_by_kind.items()},
        "credit_total": credit_total,
        "signals": dict(signals),
        "first_lesson": first_lesson,
        "early_81": early_81,
        "entries": dict(entries),
    }


def end_state(r: dict[str, Any], steps: int) -> str:
    """Where a run ended up, in section 12.2's kinds: pressing against a wall on more than half
    its ticks, else its policy in state 0 (lamp ahead, nothing near) at the end: an action at
    0.75 or more (a turn either way counted as turning), or 'mixed'."""
    if r["contact"] > steps / 2:
        return "pressing"
    p0 = r["p_0"]
    if p0[0] >= 0.75:
        return "forward at the lamp"
    if p0[1] >= 0.75:
        return "backing away"
    if p0[2] + p0[3] >= 0.75:
        return "turning at the lamp"
    return "mixed"


def early_81_kind(actions: list[int]) -> str:
    """What a run's first :data:`EARLY_GOALS` goals credited most in state 81 (lamp not ahead,
    nothing near): 'same' (one action each time), 'varied', 'not always' (state 81 was not in
    the trace of one of them), or 'fewer goals'."""
    if len(actions) < EARLY_GOALS:
        return "fewer goals"
    if min(actions) < 0:
        return "not always"
    return "same" if len(set(actions)) == 1 else "varied"


def _print_lesson_groups(rows: list[dict[str, Any]], steps: int) -> None:
    """The runs with a first goal, grouped by what it taught states 0 and 81, and how they went
    on; and where the runs that did not take off after a 'forward' lesson ended up."""

    def line(label: str, group: list[dict[str, Any]]) -> str:
        after = [r["goals"] - 1 for r in group]
        many = sum(a >= TAKE_OFF_GOALS for a in after)
        med = f"{statistics.median(after):g}" if after else "-"
        return (
            f"{label} {len(group)} runs, goals after the first: median {med}, "
            f"{many} with >= {TAKE_OFF_GOALS}"
        )

    had = [r for r in rows if r["first_lesson"]]
    by_action: dict[str, list[dict[str, Any]]] = {}
    for r in had:
        best = r["first_lesson"].get("best_0", -1)
        by_action.setdefault(ACTION_NAMES[best] if best >= 0 else "none", []).append(r)
    print("the first goal's lesson and the run after it (runs grouped by the action of state 0 it "
          "credited most; 'none': state 0 not in its trace):")  # fmt: skip
    for name in (*ACTION_NAMES, "none"):
        if name in by_action:
            print("  " + line(f"{name}:", by_action[name]))
    fwd = [r for r in had if r["first_lesson"]["p_0_after"][0] >= 0.5]
    rest = [r for r in had if r not in fwd]
    print("  " + line("P(forward | 0) >= 0.5 right after it:", fwd))
    print("  " + line("P(forward | 0) < 0.5 right after it:", rest))
    by_81: dict[str, list[dict[str, Any]]] = {}
    for r in had:
        by_81.setdefault(early_81_kind(r["early_81"]), []).append(r)
    print(f"  by what the first {EARLY_GOALS} goals credited most in state 81:")
    for kind in ("same", "varied", "not always", "fewer goals"):
        if kind in by_81:
            print("    " + line(f"{kind}:", by_81[kind]))
    stayed = [r for r in by_action.get("forward", []) if r["goals"] - 1 < TAKE_OFF_GOALS]
    kinds = Counter(end_state(r, steps) for r in stayed)
    print(f"  the {len(stayed)} runs taught 'forward' that did not take off, at the end: "
          f"{dict(kinds.most_common())}")  # fmt: skip


def _lamp_ahead_at_some_heading(robot: Any, _: int) -> bool:
    """Whether a turn on the spot could bring Table 1's light bit to "ahead" (y5 = 0): the
    noise-free front pair's mean at or below 400 at one of :data:`HEADINGS`."""
    for th in HEADINGS:
        _, light = robot._model(robot.x, robot.y, float(th))
        if (light[2] + light[3]) / 2 <= NEAR_EDGE:
            return True
    return False


def _run(spec: experiment.RunSpec) -> dict[str, Any]:
    return asyncio.run(_diagnose(spec))


def _mean(xs: list[int]) -> str:
    return f"{statistics.mean(xs):.2f}" if xs else "-"


def _fmt_p(p: list[float]) -> str:
    return " ".join(f"{x:.2f}" for x in p)


def _fmt_w(w: Any) -> str:
    return " ".join(f"{x:+6.1f}" for x in w)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default=None, help="arena name or TOML file (default: default)")
    parser.add_argument(
        "--method", default="profit_sharing", choices=["random", "profit_sharing", "partition"]
    )
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override, as for khepera-rt experiment (repeatable)",
    )
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    exp_parser = argparse.ArgumentParser()
    experiment.add_arguments(exp_parser)
    exp_argv = ["--steps", str(args.steps), "--runs", str(args.runs), "--methods", args.method]
    if args.arena:
        exp_argv += ["--arena", args.arena]
    for item in args.set:
        exp_argv += ["--set", item]
    specs = experiment.make_specs(experiment.build_spec(exp_parser.parse_args(exp_argv)))
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(_run, specs))
    names = " ".join(ACTION_NAMES)
    print(
        f"# {args.method}, arena {args.arena or 'default'}, {args.runs} x {args.steps} steps, "
        f"sets {args.set or 'none'} ({cpu_model()})"
    )
    print(f"P(action) order: {names}")
    print(
        "run goals contact blind in_0 in_81 | P(.|0)               | P(.|81)              "
        "| goal rules (base state:action)"
    )
    for r in rows:
        print(
            f"{r['index']:3d} {r['goals']:5d} {r['contact']:7d} {r['blind_contact']:5d} "
            f"{r['in_0']:4d} {r['in_81']:5d} | {_fmt_p(r['p_0'])} | {_fmt_p(r['p_81'])} | "
            f"{r['goal_rules']}"
        )
    rules: Counter[str] = Counter()
    for r in rows:
        rules.update(r["goal_rules"])
    total_goals = sum(r["goals"] for r in rows)
    contact = sum(r["contact"] for r in rows)
    blind = sum(r["blind_contact"] for r in rows)
    forward_0 = [r["p_0"][0] for r in rows]
    learned = [r["goals"] for r in rows if r["p_0"][0] >= 0.5]
    others = [r["goals"] for r in rows if r["p_0"][0] < 0.5]
    print()
    print(
        f"goals a run {total_goals / len(rows):.2f}; contact ticks a run "
        f"{contact / len(rows):.0f}, of which blind {blind / max(contact, 1):.1%}"
    )
    print(
        f"traps a run: {statistics.mean(r['turn_trap'] for r in rows):.0f} ticks in runs of "
        f">= {TURN_TRAP} turns ({sum(r['turn_trap'] > 0 for r in rows)} runs); stuck "
        f"(10 s within {STUCK_MM:.0f} mm) {statistics.mean(r['stuck'] for r in rows):.0f} ticks, "
        f"of them in contact {statistics.mean(r['stuck_contact'] for r in rows):.0f}"
    )
    tested = sum(r["in_81_tested"] for r in rows)
    hidden = sum(r["in_81_hidden"] for r in rows) / max(tested, 1)
    print(
        f"ticks a run in state 0 {statistics.mean(r['in_0'] for r in rows):.0f}, "
        f"in state 81 {statistics.mean(r['in_81'] for r in rows):.0f}; of those in 81, "
        f"{hidden:.0%} where no turn on the spot shows the lamp ahead ({tested} tested)"
    )
    print(
        f"P(forward | state 0) at the end: median {statistics.median(forward_0):.2f}; "
        f"runs with >= 0.5: {len(learned)} of {len(rows)}, their goals a run "
        f"{_mean(learned)}; the others' {_mean(others)}"
    )
    firsts = [r["first_goal"] if r["first_goal"] >= 0 else args.steps + 1 for r in rows]
    print(
        f"first goal: median tick {statistics.median(firsts):.0f} "
        f"({sum(r['first_goal'] < 0 for r in rows)} runs without one count as {args.steps + 1})"
    )
    for step in EARLY_STEPS:
        pre = [r["early"][step] for r in rows if step in r["early"]]
        if pre:
            print(
                f"  at step {step}, {len(pre)} runs without a goal yet: cells visited in the "
                f"last 1000 ticks {statistics.mean(c for c, _ in pre):.1f}, P(forward | 81) "
                f"{statistics.mean(p for _, p in pre):.2f}"
            )

    def per_run(key: str) -> float:
        return statistics.mean(r["signals"].get(key, 0) for r in rows)

    print(
        f"signals a run: contact onsets {per_run('onsets'):.1f}, obstacle penalties given "
        f"{per_run('obstacle'):.1f}, turning penalties {per_run('turning'):.1f}; non-zero "
        f"rewards before the first goal {per_run('before_first_goal'):.1f}"
    )
    entry = Counter[str]()
    for r in rows:
        entry.update(r["entries"])
    moves = "; ".join(
        f"{name} {entry[name]} (reading already in the area before it: "
        f"{entry[name + '_already_in']})"
        for name in ACTION_NAMES
        if entry[name]
    )
    print(f"goals collected by: {moves or 'none'}")
    lessons = [r["first_lesson"] for r in rows if r["first_lesson"]]
    if lessons:
        # the first goal's most-credited action of state 81 is the first of early_81
        firsts_81 = [r["early_81"][0] for r in rows if r["first_lesson"]]
        best = Counter(ACTION_NAMES[a] if a >= 0 else "none" for a in firsts_81)
        rules_locked = statistics.mean(x["rules"] for x in lessons)
        states_locked = statistics.mean(x["states"] for x in lessons)
        print(
            f"the first goal ({len(lessons)} runs): rules credited >= tau ln 10 "
            f"(+{lessons[0]['lock_in']:.1f}) {rules_locked:.1f} a run, in {states_locked:.1f} "
            f"states; the action of state 81 it credited most: {dict(best.most_common())}"
        )
    if lessons:
        _print_lesson_groups(rows, args.steps)
    shares = ", ".join(f"{k} {v / max(total_goals, 1):.0%}" for k, v in rules.most_common(8))
    print(f"rules that reached the goal (base state:action, share of goals): {shares}")
    if args.method != "random":
        print("credit a run (weight change r * e) by reward kind, to forward backward turn_right "
              "turn_left:")  # fmt: skip
        for kind in CREDIT_KINDS:
            per = np.mean([r["credit"][kind] for r in rows], axis=0)
            total = statistics.mean(r["credit_total"][kind] for r in rows)
            share = per.sum() / total if total else 0.0
            print(
                f"  {kind:8s} all states {total:+8.1f}; state 0 {_fmt_w(per[0])}; state 81 "
                f"{_fmt_w(per[1])} (0 and 81: {share:.0%} of it)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
