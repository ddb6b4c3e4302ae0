"""Whether a base state's places differ in where its actions lead, and whether the history of
Eq. 2 tells those places apart: the State Partition Method's premise, read in a room.

The State Partition Method (paper Section IV.B) parts a state ``s`` when one rule ``(s, a)``
is seen to lead to two different states and the two histories (Eq. 2: the ``y`` of the last
c = 3 states passed through) lie at least p = 3 apart (Eq. 3); a later visit then joins the
part whose history it is near.  That helps only where a state's places differ in where its
rules lead *and* the history tells those places apart.  This reads both, in any arena, with
no learner (Random Search, a property of the room and of the motion):

* Random Search runs on the experiment's loop and seeds (``--runs`` x ``--steps``); every
  *stay* in a base state (its ticks from arriving to leaving) is noted at its first tick: the
  robot's pose there (the simulator's) and the history behind it (``history_81.Trails``, as
  the learner keeps it);
* from that pose, for each action, the action is repeated under the simulator's noise-free
  motion (``khepera_rt.sim.route``'s, one action a straight step or a turn on the spot) and
  readings until the base state changes: the state the rule ``(s, a)`` leads to from there
  (none if it does not within :data:`MAX_REPEATS`, or the body is blocked first);
* for each of the ``--top`` busiest states and each action: the share of the stays whose
  rule leads to the most common next state (1: nothing to part on); that share within groups
  of stays of one history (c = 1, 3, 6) and of one place (50 mm squares x 8 headings, the
  ceiling), against the next states dealt at random among the state's stays (a permutation
  test, ``--shuffles`` deals); and Eq. 3's view: of the pairs of the state's stays whose rule
  leads to different states, the share whose c = 3 histories lie at least p apart (a
  partition could be made on them), and of the pairs leading to one state, the same share
  (a partition made there would be profitless);
* the room in one line: those figures over every (state, action) with ``--min-stays`` stays
  or more, weighted by stays.

Nothing here is a default or a proposal, and no learner runs.  From ``tests/benchmarks``:

    ../../.venv/bin/python state_aliasing.py --arena default --runs 40 --steps 5000
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from _machine import cpu_model
from history_81 import HISTORY_MAX, Pose, Trail, Trails, _SeenEngine, seen_engine

from khepera_rt.client import ACTION_NAMES
from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, make_specs
from khepera_rt.learn.encoding import TABLE1
from khepera_rt.sim.route import action_motion

MAX_REPEATS = 300
"""The most repeats of one action read from a pose (a turn comes round in 26)."""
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
                self.stays.append(Stay(i, agent._cur_base, hist, pose))

    def after_goal(self, robot: int, k: int) -> None:
        pass


def stays_of(specs: Sequence[Any]) -> tuple[list[Stay], Any]:
    hooks = StayHooks()
    with seen_engine():
        batched.run_batch(specs, hooks=hooks)
    return hooks.stays, hooks.engine


def encode_all(engine: Any, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Table 1's base state of the noise-free readings at each pose."""
    prox, light = engine.model(x, y, th)
    prox = np.clip(np.rint(prox), 0, TABLE1.proximity_max).astype(int).tolist()
    light = np.clip(np.rint(light), 0, TABLE1.light_max).astype(int).tolist()
    return np.array([TABLE1.encode(p, li)[0] for p, li in zip(prox, light, strict=True)])


def next_states(engine: Any, poses: np.ndarray, states: np.ndarray, action: int,
                motion: tuple[float, float, float]) -> np.ndarray:  # fmt: skip
    """For each pose (in base state ``states``), the base state that repeating ``action``
    from it reaches first, or :data:`NO_STATE`."""
    fwd, back, turn = motion
    x, y, th = (poses[:, j].copy() for j in range(3))
    out = np.full(len(poses), NO_STATE)
    live = np.arange(len(poses))
    arena = engine.arena
    for _ in range(MAX_REPEATS):
        if not len(live):
            break
        c, s = np.cos(th[live]), np.sin(th[live])
        if action == 0:
            nx, ny, nth = x[live] + fwd * c, y[live] + fwd * s, th[live]
        elif action == 1:
            nx, ny, nth = x[live] - back * c, y[live] - back * s, th[live]
        else:
            nx, ny = x[live], y[live]
            nth = th[live] + (-turn if action == 2 else turn)
        if action in (0, 1):
            free = np.array([arena.where_blocked(float(a), float(b)) is None
                             for a, b in zip(nx, ny, strict=True)], dtype=bool)  # fmt: skip
        else:
            free = np.ones(len(live), dtype=bool)
        live, nx, ny, nth = live[free], nx[free], ny[free], nth[free]
        x[live], y[live], th[live] = nx, ny, nth
        if not len(live):
            break
        now = encode_all(engine, nx, ny, nth)
        left = now != states[live]
        out[live[left]] = now[left]
        live = live[~left]
    return out


Key = Callable[[Stay], Any]


def place_key(origin: tuple[float, float], side: float, sectors: int) -> Key:
    def key(stay: Stay) -> Any:
        x, y, theta = stay.pose
        sector = int((theta % (2 * math.pi)) / (2 * math.pi) * sectors) % sectors
        return (int((x - origin[0]) // side), int((y - origin[1]) // side), sector)

    return key


def history_key(c: int) -> Key:
    return lambda stay: stay.history[:c] if len(stay.history) >= c else None


def purity(groups: np.ndarray, labels: np.ndarray) -> float:
    """The share of the items whose label is their group's most common, over the groups of two
    or more (``groups`` -1: in none); nan if there are none."""
    keep = groups >= 0
    g, lab = groups[keep], labels[keep]
    if not len(g):
        return float("nan")
    pairs = g * (int(lab.max()) + 1) + lab
    counts = np.bincount(pairs, minlength=(int(g.max()) + 1) * (int(lab.max()) + 1))
    counts = counts.reshape(int(g.max()) + 1, int(lab.max()) + 1)
    sizes = counts.sum(axis=1)
    big = sizes >= 2
    total = int(sizes[big].sum())
    return float(counts[big].max(axis=1).sum()) / total if total else float("nan")


def group_ids(stays: Sequence[Stay], key: Key) -> np.ndarray:
    ids: dict[Any, int] = {}
    return np.array([-1 if (v := key(s)) is None else ids.setdefault(v, len(ids))
                     for s in stays], dtype=np.int64)  # fmt: skip


def purity_test(groups: np.ndarray, labels: np.ndarray, shuffles: int,
                rng: np.random.Generator) -> tuple[float, float, float]:  # fmt: skip
    """The purity of ``labels`` by ``groups``, the deals' mean, and the one-sided p."""
    seen = purity(groups, labels)
    if math.isnan(seen):
        return seen, float("nan"), float("nan")
    dealt = np.array([purity(groups, rng.permutation(labels)) for _ in range(shuffles)])
    p = (1 + int((dealt >= seen - 1e-12).sum())) / (1 + shuffles)
    return seen, float(dealt.mean()), p


def far_shares(
    stays: Sequence[Stay],
    labels: np.ndarray,
    c: int,
    vigilance: float,
    rng: np.random.Generator,
    max_pairs: int = 200_000,
) -> tuple[float, float]:
    """Of the pairs of stays with a c-state history (all, or ``max_pairs`` drawn), the share at
    least ``vigilance`` apart: among pairs with different labels, and with one label."""
    idx = np.array([j for j, s in enumerate(stays) if len(s.history) >= c])
    if len(idx) < 2:
        return float("nan"), float("nan")
    h = np.array([[v for y in stays[j].history[:c] for v in y] for j in idx], dtype=float)
    lab = labels[idx]
    n = len(idx)
    if n * (n - 1) // 2 <= max_pairs:
        a, b = np.triu_indices(n, 1)
    else:
        a, b = rng.integers(0, n, max_pairs), rng.integers(0, n, max_pairs)
        keep = a != b
        a, b = a[keep], b[keep]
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
    motion = action_motion(config.actions)
    by_state: dict[int, list[Stay]] = {}
    for stay in stays:
        by_state.setdefault(stay.state, []).append(stay)
    busy = sorted((s for s, v in by_state.items() if len(v) >= args.min_stays),
                  key=lambda s: -len(by_state[s]))  # fmt: skip
    nexts: dict[int, np.ndarray] = {}
    for s in busy:
        group = by_state[s]
        poses = np.array([st.pose for st in group])
        nexts[s] = np.stack([next_states(engine, poses, np.full(len(group), s), a, motion)
                             for a in range(len(ACTION_NAMES))], axis=1)  # fmt: skip
    seconds = time.perf_counter() - t0
    c, p = config.learner.history_length, config.learner.vigilance
    bounds = engine.arena.boundary.points
    origin = (min(x for x, _ in bounds), min(y for _, y in bounds))
    keys: list[tuple[str, Key]] = [(f"c={k}", history_key(k)) for k in HISTORIES]
    keys.append((f"place {PLACE[0]:g} mm x {PLACE[1]}", place_key(origin, *PLACE)))
    rng = np.random.default_rng(args.seed)
    print(f"# Random Search, arena {args.arena}, {args.runs} x {args.steps} steps, seed "
          f"{args.seed}, sets {sets or 'none'} ({cpu_model()}, {seconds:.0f} s)")  # fmt: skip
    print(f"{len(stays)} stays in {len(by_state)} base states; {len(busy)} states with "
          f"{args.min_stays} stays or more ({sum(len(by_state[s]) for s in busy)} stays)")
    print(f"\nper state and action: stays | next states seen | the share of the stays whose "
          f"rule leads to the most common | that share by key (the deals' mean, p; "
          f"{args.shuffles} deals) | Eq. 3 (c = {c}, p = {p:g}): the share at least p apart "
          f"of the pairs leading to two states ; to one")  # fmt: skip
    room: dict[str, list[tuple[int, float, float]]] = {}
    for rank, s in enumerate(busy):
        group = by_state[s]
        for a, name in enumerate(ACTION_NAMES):
            labels = nexts[s][:, a]
            seen = labels[labels != NO_STATE]
            codes = labels - labels.min()  # non-negative for the bincounts
            top = float(np.bincount(codes).max()) / len(labels)
            cells = []
            weights = []
            for kname, key in keys:
                ids = group_ids(group, key)
                pure, dealt, pv = purity_test(ids, codes, args.shuffles, rng)
                cells.append(f"{kname} {pure:.3f} ({dealt:.3f}, {pv:.3f})")
                weights.append((kname, pure, dealt))
            differ, same = far_shares(group, codes, c, p, rng)
            for kname, pure, dealt in weights:
                room.setdefault(kname, []).append((len(group), pure, dealt))
            room.setdefault("top", []).append((len(group), top, top))
            room.setdefault("far", []).append((len(group), differ, same))
            if rank < args.top:
                print(f"  {s:3d} {name:>10}: {len(group):5d} | {len(np.unique(seen)):2d} | "
                      f"{top:.3f} | " + " | ".join(cells) +
                      f" | {differ:.3f} ; {same:.3f}")  # fmt: skip

    def mean_of(rows: list[tuple[int, float, float]], j: int) -> float:
        """The stays-weighted mean of the rows' ``j``-th figure (0 or 1), nan ones left out."""
        ok = [(w, r[j]) for w, *r in rows if not math.isnan(r[j])]
        return sum(w * v for w, v in ok) / sum(w for w, _ in ok) if ok else float("nan")

    line = [f"the room, over the {len(busy)} states x 4 actions, weighted by stays: most "
            f"common next state {mean_of(room['top'], 0):.3f}"]  # fmt: skip
    for kname, _ in keys:
        line.append(f"by {kname} {mean_of(room[kname], 0):.3f} (dealt "
                    f"{mean_of(room[kname], 1):.3f})")  # fmt: skip
    line.append(f"Eq. 3 far: pairs to two states {mean_of(room['far'], 0):.3f}, to one "
                f"{mean_of(room['far'], 1):.3f}")  # fmt: skip
    print("\n" + "; ".join(line))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
