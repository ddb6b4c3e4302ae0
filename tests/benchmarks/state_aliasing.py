"""Whether a base state's places differ in where its actions lead, and whether the history of
Eq. 2 tells those places apart: the State Partition Method's premise, read in a room.

The State Partition Method (paper Section IV.B) parts a state ``s`` when one rule ``(s, a)``
is seen to lead to two different states and the two histories (Eq. 2: the ``y`` of the last
c = 3 states passed through) lie at least p = 3 apart (Eq. 3); a later visit then joins the
part whose history it is near.  That helps only where a state's places differ in where its
rules lead *and* the history tells those places apart.  This reads both, in any arena, with
no learner (Random Search: a property of the room, the motion and Table 1):

* Random Search runs on the experiment's loop and seeds (``--runs`` x ``--steps``); every
  *stay* in a base state (its ticks from arriving to leaving) is noted at its first tick: the
  robot's pose there (the simulator's) and the history behind it (``history_81.Trails``, as
  the learner keeps it).  A stay whose noise-free readings at that pose give another state
  (the sensors' noise put it there) is left out, and counted;
* from that pose, for each action, the simulator repeats the action without noise (its own
  motion: a body that meets a wall moves up to it and stops) until the base state changes:
  the state the rule ``(s, a)`` leads to from there, or none within :data:`MAX_REPEATS` (a
  body pressed against a wall; the learner records no transition then, so these stays are
  only counted);
* for each of the ``--top`` busiest states and each rule, over the stays whose rule leaves:
  the share whose rule leads to the most common next state (1: nothing to part on); that
  share within groups of stays of one history (c = 1, 3, 6), of one place (50 mm squares x 8
  headings) and of one run's :data:`TIME_TICKS`-tick stretch (time alone, which groups stays
  at nearly one pose without any history), each against the next states dealt at random
  among one run's stays of one :data:`BLOCK_TICKS` stretch (``--shuffles`` deals; a key's
  share says something only against its own deals); and Eq. 3's view, over the pairs of one
  run's stays: the share whose c = 3 histories lie at least p apart among the pairs whose
  rule leads to two states (the contradictions a partition is made on) and among those
  leading to one (where a partition would be profitless);
* the room in one line: those figures over every (state, rule) with ``--min-stays`` stays or
  more, weighted by the stays whose rule leaves.

Nothing here is a default or a proposal, and no learner runs.  From ``tests/benchmarks``:

    ../../.venv/bin/python state_aliasing.py --arena default --runs 40 --steps 5000
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from _machine import cpu_model
from first_lesson import deal_test, group_ids
from history_81 import (
    HISTORY_MAX,
    Key,
    Pose,
    Trail,
    Trails,
    _SeenEngine,
    history_key,
    place_key,
    room_origin,
    seen_engine,
)

from khepera_rt.client import ACTION_NAMES, action_speeds
from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, make_specs
from khepera_rt.learn.encoding import TABLE1
from khepera_rt.sim.engine import Engine

MAX_REPEATS = 300
"""The most repeats of one action read from a pose (a turn comes round in 26)."""
SUBSTEPS = 10
"""The simulator's 10 ms sub-steps in one 0.1 s action."""
BLOCK_TICKS = 500
"""The deals shuffle the next states only among one run's stays of one such stretch: stays
close in time are at nearly one pose, and would otherwise make any key that groups them look
informative."""
TIME_TICKS = 50
"""The baseline key "time alone": one run's stays of one such stretch."""
PLACE = (50.0, 8)
"""The place key, fixed before any run: (square side mm, heading sectors)."""
HISTORIES = (1, 3, HISTORY_MAX)
"""The history lengths read (Table 2's c is 3)."""
NO_STATE = -1
"""The rule left the state within no :data:`MAX_REPEATS` (or the body was blocked first)."""


@dataclass(frozen=True)
class Stay:
    """One stay of a run in a base state, noted at its first tick."""

    run: int
    tick: int
    state: int
    history: Trail
    pose: Pose


class StayHooks:
    """:class:`khepera_rt.experiment.batched.LockstepHooks` that note every stay."""

    def __init__(self) -> None:
        self.stays: list[Stay] = []
        self.engine: Any = None
        self.agents: Sequence[Any] = ()

    def start(self, agents: Sequence[Any]) -> None:
        self.engine = _SeenEngine.last
        if self.engine is None:
            raise RuntimeError("StayHooks: run the batch within seen_engine()")
        self.agents = agents
        self._trails = Trails(len(agents))

    def before_tick(self, k: int) -> None:
        for i, agent in enumerate(self.agents):
            arrived, hist, pose = self._trails.see(i, agent, self.engine)
            if arrived and agent._cur_base >= 0:
                self.stays.append(Stay(i, k - 1, agent._cur_base, hist, pose))

    def after_goal(self, robot: int, k: int) -> None:
        pass


def stays_of(specs: Sequence[Any]) -> tuple[list[Stay], Any]:
    hooks = StayHooks()
    with seen_engine():
        batched.run_batch(specs, hooks=hooks)
    return hooks.stays, hooks.engine


def encode_all(engine: Any, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Table 1's base state of the noise-free readings at each pose (the readings rounded and
    clipped as the engine gives them; :meth:`StateEncoding.encode`'s rule, for many at once)."""
    prox, light = engine.model(x, y, th)
    prox = np.clip(np.rint(prox), 0, TABLE1.proximity_max)
    light = np.clip(np.rint(light), 0, TABLE1.light_max)
    state = np.zeros(len(prox), dtype=np.int64)
    place = 1
    for g in TABLE1.groups:
        src = prox if g.sensor == "proximity" else light
        mean = src[:, list(g.indices)].sum(axis=1) / len(g.indices)
        state += np.searchsorted(np.asarray(g.edges), mean, side="right") * place
        place *= g.n_intervals
    return state


def next_states(arena: Any, poses: np.ndarray, states: np.ndarray,
                speeds: tuple[int, int]) -> np.ndarray:  # fmt: skip
    """For each pose (in base state ``states``), the base state that repeating the action of
    wheel ``speeds`` from it reaches first, or :data:`NO_STATE`: the simulator's own motion
    without noise (a body that meets a wall moves up to it), one robot a pose, none seeing
    another."""
    n = len(poses)
    engine = Engine(arena, [0] * n, noise=False)
    for i, (x, y, th) in enumerate(poses.tolist()):
        engine.place(i, x, y, th)
    engine.set_speeds(*speeds)
    out = np.full(n, NO_STATE)
    live = np.arange(n)
    for repeat in range(1, MAX_REPEATS + 1):
        x, y, th = engine.x[live].copy(), engine.y[live].copy(), engine.theta[live].copy()
        engine.advance_to_step(repeat * SUBSTEPS)
        now = encode_all(engine, engine.x[live], engine.y[live], engine.theta[live])
        left = now != states[live]
        out[live[left]] = now[left]
        # a body that did not move at all is pressed against a wall: without noise its
        # readings stay as they are, so it never leaves (no state)
        still = ~left & (engine.x[live] == x) & (engine.y[live] == y) & (engine.theta[live] == th)
        done = left | still
        if done.any():
            engine.set_speeds(0, 0, robots=live[done])
        live = live[~done]
        if not len(live):
            break
    return out


def time_key(stay: Stay) -> Any:
    """Time alone: the stay's run and :data:`TIME_TICKS` stretch (no place, no history)."""
    return (stay.run, stay.tick // TIME_TICKS)


def far_shares(
    stays: Sequence[Stay],
    labels: np.ndarray,
    c: int,
    vigilance: float,
    rng: np.random.Generator,
    max_pairs: int = 200_000,
) -> tuple[float, float]:
    """Of the pairs of one run's stays with a c-state history (all, or ``max_pairs`` drawn
    from them), the share at least ``vigilance`` apart: among the pairs with different
    labels, and among those with one label (nan where there are none)."""
    keyed = [j for j, s in enumerate(stays) if len(s.history) >= c]
    h = np.array([[float(v) for y in stays[j].history[:c] for v in y] for j in keyed])
    lab = labels[keyed] if keyed else labels[:0]
    by_run: dict[int, list[int]] = {}
    for row, j in enumerate(keyed):
        by_run.setdefault(stays[j].run, []).append(row)
    firsts, seconds = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
    for rows in by_run.values():
        a, b = np.triu_indices(len(rows), 1)
        firsts.append(np.asarray(rows)[a])
        seconds.append(np.asarray(rows)[b])
    a, b = np.concatenate(firsts), np.concatenate(seconds)
    if not len(a):
        return float("nan"), float("nan")
    if len(a) > max_pairs:
        pick = rng.choice(len(a), max_pairs, replace=False)
        a, b = a[pick], b[pick]
    far = np.sqrt(((h[a] - h[b]) ** 2).sum(axis=1)) >= vigilance
    differ = lab[a] != lab[b]

    def share(pairs: np.ndarray) -> float:
        return float(far[pairs].mean()) if pairs.any() else float("nan")

    return share(differ), share(~differ)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="default")
    parser.add_argument("--runs", type=int, default=40)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--top", type=int, default=6, help="the busiest states shown")
    parser.add_argument("--min-stays", type=int, default=50,
                        help="the room's line counts the states with this many stays or more")
    parser.add_argument("--shuffles", type=int, default=200)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.steps < 1:
        parser.error("--runs and --steps: at least 1")
    if not 1 <= args.shuffles <= 100_000:
        parser.error(f"--shuffles {args.shuffles}: 1..100000")
    if args.top < 1 or args.min_stays < 2:
        parser.error("--top at least 1, --min-stays at least 2")
    sets = dict(s.split("=", 1) for s in args.set)
    config = with_overrides(Config(), {"sim.arena": args.arena, **sets})
    if config.learner.history != "transitions":
        parser.error("the reading keeps the history as learner.history 'transitions' does")
    specs = make_specs(ExperimentSpec(runs=args.runs, steps=args.steps, seed=args.seed,
                                      config=config, methods=("random",)))  # fmt: skip
    t0 = time.perf_counter()
    stays, engine = stays_of(specs)
    speeds = action_speeds(config.actions)
    by_state: dict[int, list[Stay]] = {}
    for stay in stays:
        by_state.setdefault(stay.state, []).append(stay)
    # a stay whose noise-free readings at its first pose give another state was put in its
    # state by the sensors' noise: from there every rule would "leave" at once; left out
    misread = 0
    for s, group in by_state.items():
        poses = np.array([st.pose for st in group])
        clean = encode_all(engine, poses[:, 0], poses[:, 1], poses[:, 2]) == s
        misread += int((~clean).sum())
        by_state[s] = [st for st, ok in zip(group, clean.tolist(), strict=True) if ok]
    busy = sorted((s for s, v in by_state.items() if len(v) >= args.min_stays),
                  key=lambda s: -len(by_state[s]))  # fmt: skip
    nexts: dict[int, np.ndarray] = {}
    for s in busy:
        group = by_state[s]
        poses = np.array([st.pose for st in group])
        nexts[s] = np.stack([next_states(engine.arena, poses, np.full(len(group), s), speeds[a])
                             for a in range(len(ACTION_NAMES))], axis=1)  # fmt: skip
    seconds = time.perf_counter() - t0
    c, p = config.learner.history_length, config.learner.vigilance
    origin = room_origin(engine.arena)
    keys: list[tuple[str, Key]] = [(f"c={k}", history_key(k)) for k in HISTORIES]
    keys.append((f"place {PLACE[0]:g} mm x {PLACE[1]}", place_key(origin, *PLACE)))
    keys.append((f"time alone ({TIME_TICKS} ticks)", time_key))
    rng = np.random.default_rng(args.seed)
    print(f"# Random Search, arena {args.arena}, {args.runs} x {args.steps} steps, seed "
          f"{args.seed}, sets {sets or 'none'} ({cpu_model()}, {seconds:.0f} s)")  # fmt: skip
    print(f"{len(stays)} stays in {len(by_state)} base states, {misread} of them left out (the "
          f"noise-free readings at the first pose give another state); {len(busy)} states with "
          f"{args.min_stays} stays or more ({sum(len(by_state[s]) for s in busy)} stays)")
    print(f"\nper state and rule: stays | the share whose rule does not leave within "
          f"{MAX_REPEATS} repeats | of those that leave: next states seen | the most common's "
          f"share | that share by key (the next states dealt at random within each run's "
          f"{BLOCK_TICKS}-tick stretches, {args.shuffles} deals: mean, p) | Eq. 3 (c = {c}, "
          f"p = {p:g}), pairs of one run's stays: the share at least p apart of those leading "
          f"to two states ; to one")  # fmt: skip
    room: dict[str, list[tuple[int, float, float]]] = {}
    for rank, s in enumerate(busy):
        group = by_state[s]
        for a, name in enumerate(ACTION_NAMES):
            labels = nexts[s][:, a]
            leaves = labels != NO_STATE
            stuck = 1.0 - float(leaves.mean())
            sub = [group[j] for j in np.flatnonzero(leaves)]
            if len(sub) < 2:
                if rank < args.top:
                    print(f"  {s:3d} {name:>10}: {len(group):5d} | {stuck:.3f} | -")
                continue
            codes = np.unique(labels[leaves], return_inverse=True)[1]
            top = float(np.bincount(codes).max()) / len(codes)
            blocks = np.array([st.run * 1_000_000 + st.tick // BLOCK_TICKS for st in sub])
            cells = []
            for kname, key in keys:
                pure, _, _, dealt, pv = deal_test(group_ids(sub, key), codes, blocks,
                                                  args.shuffles, rng)  # fmt: skip
                cells.append(f"{kname} {pure:.3f} ({dealt:.3f}, {pv:.3f})")
                room.setdefault(kname, []).append((len(sub), pure, dealt))
            differ, same = far_shares(sub, codes, c, p, rng)
            room.setdefault("top", []).append((len(sub), top, top))
            room.setdefault("far", []).append((len(sub), differ, same))
            if rank < args.top:
                print(f"  {s:3d} {name:>10}: {len(group):5d} | {stuck:.3f} | "
                      f"{int(codes.max()) + 1:2d} | {top:.3f} | " + " | ".join(cells) +
                      f" | {differ:.3f} ; {same:.3f}")  # fmt: skip

    def mean_of(rows: list[tuple[int, float, float]], j: int) -> float:
        """The mean of the rows' ``j``-th figure (0 or 1) weighted by their stays that leave,
        nan ones left out."""
        ok = [(w, r[j]) for w, *r in rows if not math.isnan(r[j])]
        return sum(w * v for w, v in ok) / sum(w for w, _ in ok) if ok else float("nan")

    line = [f"the room, over the {len(busy)} states x 4 rules, weighted by the stays whose "
            f"rule leaves: most common next state {mean_of(room['top'], 0):.3f}"]  # fmt: skip
    for kname, _ in keys:
        line.append(f"by {kname} {mean_of(room[kname], 0):.3f} (dealt "
                    f"{mean_of(room[kname], 1):.3f})")  # fmt: skip
    line.append(f"Eq. 3, at least p apart: pairs to two states {mean_of(room['far'], 0):.3f}, "
                f"to one {mean_of(room['far'], 1):.3f}")  # fmt: skip
    print("\n" + "; ".join(line))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
