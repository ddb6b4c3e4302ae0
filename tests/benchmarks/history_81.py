"""Whether the places of state 81 differ in the lessons the goals teach there, and whether the
history of Eq. 2 tells those places apart.

Section 19 of ``docs/results/README.md`` found state 81 (nothing near, the lamp not ahead)
aliased: a goal teaches it the rule that left it last (a *lesson*: forward, a turn or a
reverse), both kinds arrive within a room, and the states the State Partition Method parts
from 81 gather both kinds nearly as a random deal would (19.4).  That can have two causes:
the places where 81 is left do not differ in their lessons (then no history, and no
partition, can separate them), or they do and the history of Eq. 2 (the interval vectors
``y`` of the last c = 3 states passed through) does not tell them apart.  This reads which,
on the experiment's loop and seeds, from the runs as they are (nothing is undone):

* for every lesson, the robot's pose on its last tick in 81 (the simulator's, which the
  learner never sees), the history there (the last :data:`HISTORY_MAX` distinct states'
  ``y``, kept as the learner keeps its c = 3 and checked equal to it), and, with partition,
  the learner state the lesson was taken in (as ``first_lesson.py`` files it);
* the lessons are grouped by a key (the place at two resolutions, fixed in advance; the
  history of c = 1 .. :data:`HISTORY_MAX` states; with partition, the learner state, one
  run's own), pooled over the runs, and the share of each group's lessons that are of its
  most common kind (over the groups with two lessons or more, weighted by lessons) is set
  against the same share with the kinds dealt at random among each run's lessons of one
  :data:`BLOCK_TICKS` stretch (so a run's mix of kinds and its drift over the run are kept,
  and only the link between the key and the kind is broken): the share of the deals at or
  above it is the permutation test's p.  Only a key's share against its own deals says
  anything (a key of smaller groups has a higher share by chance alone).  The place is a key
  that only the simulator's pose gives, which the learner never sees;
* Eq. 3's view: of the pairs of one run's lessons (both with a c = 3 history), the share
  whose histories lie nearer than the vigilance p (Table 2's 3), which a parted state would
  take together, for pairs of one kind and of two kinds, and for pairs at one place and at
  two.

Nothing here is a default or a proposal: it reads what PS does.  From ``tests/benchmarks``:

    ../../.venv/bin/python history_81.py --runs 160 --steps 20000
"""

from __future__ import annotations

import argparse
import contextlib
import math
import statistics
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from itertools import chain, combinations
from typing import Any

import numpy as np
from _machine import cpu_model
from first_lesson import (
    BLOCK_TICKS,
    KINDS,
    LessonHooks,
    deal_test,
    group_ids,
    lesson_kind,
    trace_not_cleared,
)
from route_decided import EXIT_KINDS, NOTHING_NEAR_DARK, exit_kind

from khepera_rt.client import ACTION_NAMES
from khepera_rt.config import Config, with_overrides
from khepera_rt.experiment import batched
from khepera_rt.experiment.run import ExperimentSpec, make_specs

HISTORY_MAX = 6
"""The longest history read, in distinct states passed through (Table 2's c is 3)."""
PLACES = ((100.0, 4), (50.0, 8))
"""The place keys, fixed before any run: (square side mm, heading sectors)."""

Pose = tuple[float, float, float]
"""x mm, y mm, heading rad."""
Trail = tuple[tuple[int, ...], ...]
"""The ``y`` of the last distinct states passed through, newest first."""


@dataclass(frozen=True)
class Lesson:
    """A goal whose episode went through state 81, read at the robot's last tick there."""

    run: int
    tick: int
    """The goal's tick, as ``RouteHooks`` counts it."""
    kind: int
    """The index in :data:`first_lesson.KINDS` of the action that left 81 (-1: unknown)."""
    led_to: str
    """Where that action led (:data:`route_decided.EXIT_KINDS`)."""
    state: int
    """The learner state the lesson was taken in (81, or one parted from it)."""
    history: Trail
    """The ``y`` of the last distinct states passed through before that tick, newest first
    (up to :data:`HISTORY_MAX`; fewer right after an episode's start)."""
    pose: Pose
    """The robot's x mm, y mm and heading (rad) when that tick's readings were taken."""


@dataclass(frozen=True)
class Parting:
    """A state parted from 81: the contradiction that made it (Section IV.B)."""

    run: int
    tick: int
    action: int
    """The action of the rule whose transitions contradicted."""
    recorded: str
    """Where the recorded transition led (:data:`route_decided.EXIT_KINDS`' last two)."""
    now: str
    """Where this one led."""
    distance: float
    """Eq. 3's T between the recorded history and this one."""


class _SeenEngine(batched.Engine):
    """The batch's engine, remembered so that the hooks can read the robots' poses."""

    last: batched.Engine | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _SeenEngine.last = self


@contextlib.contextmanager
def seen_engine() -> Iterator[None]:
    """Make :func:`batched.run_batch` build a :class:`_SeenEngine` (only within)."""
    original = batched.Engine
    batched.Engine = _SeenEngine  # type: ignore[misc]
    try:
        yield
    finally:
        batched.Engine = original  # type: ignore[misc]


class Trails:
    """Per robot of a batch: the ``y`` of the last :data:`HISTORY_MAX` distinct states passed
    through (kept as the learner keeps its c, ``learner.history = "transitions"``) and the pose
    at which the readings of the learner's last step were taken.

    :meth:`see` is called from every ``before_tick`` (before any robot steps): the learner's
    current base state is then the one of its last step, whose readings were taken at the
    pose of the last call on which the robot went on to step (a lost tick, or a goal, is a
    call on which it did not: the learner's step count tells)."""

    def __init__(self, n: int) -> None:
        self._hist: list[deque[tuple[int, ...]]] = [deque(maxlen=HISTORY_MAX) for _ in range(n)]
        self._last_base = [-1] * n
        self._last_y: list[tuple[int, ...]] = [()] * n
        self._pose: list[Pose] = [(0.0, 0.0, 0.0)] * n
        """The pose of each robot's last step's readings."""
        self._pending: list[tuple[Pose, int]] = [((0.0, 0.0, 0.0), 0)] * n
        """The pose of the last call, and the learner's step count then."""

    def see(self, robot: int, agent: Any, engine: Any) -> tuple[bool, Trail, Pose]:
        """Whether the learner's last step arrived in a new base state (or started an
        episode), the history behind that state, and the pose of that step's readings."""
        pending, steps = self._pending[robot]
        if agent._steps > steps:
            self._pose[robot] = pending  # the robot stepped on the last call's readings
        base = agent._cur_base
        hist = self._hist[robot]
        arrived = False
        if base < 0:
            hist.clear()
        else:
            arrived = base != self._last_base[robot]
            if arrived and self._last_base[robot] >= 0:
                hist.appendleft(self._last_y[robot])
        self._last_base[robot] = base
        self._last_y[robot] = agent._cur_y
        self._pending[robot] = ((float(engine.x[robot]), float(engine.y[robot]),
                                 float(engine.theta[robot])), agent._steps)  # fmt: skip
        return arrived, tuple(hist), self._pose[robot]


class PlaceHooks(LessonHooks):
    """:class:`first_lesson.LessonHooks` that also note, for every goal, the pose and the
    history at the robot's last tick in state 81, and every state parted from 81."""

    def __init__(self) -> None:
        super().__init__()
        self.lessons: list[Lesson] = []
        self.partings: list[Parting] = []
        self.mismatches = 0
        """Ticks in 81 where the history kept here differs from the learner's own c."""
        self.engine: Any = None

    def start(self, agents: Sequence[Any]) -> None:
        super().start(agents)
        self.engine = _SeenEngine.last
        if self.engine is None:
            raise RuntimeError("PlaceHooks: run the batch within seen_engine()")
        n = len(agents)
        self._trails = Trails(n)
        self._at_81: list[tuple[Trail, Pose] | None] = [None] * n
        self._k = 0

    def before_tick(self, k: int) -> None:
        n_before = list(self._n_states)
        left_from = list(self._state_81)  # the learner state of each robot's last tick in 81
        super().before_tick(k)
        self._k = k
        engine = self.engine
        for i, agent in enumerate(self.agents):
            _, hist, pose = self._trails.see(i, agent, engine)
            base = agent._cur_base
            if base < 0:
                self._at_81[i] = None
            elif base == NOTHING_NEAR_DARK:
                mine = (tuple(chain.from_iterable(hist[: agent._c]))
                        if len(hist) >= agent._c else None)  # fmt: skip
                self.mismatches += mine != agent._history_vec
                self._at_81[i] = (hist, pose)
            if agent.n_states > n_before[i] and agent.parent[-1] == NOTHING_NEAR_DARK:
                self._note_parting(i, agent, left_from[i])

    def _note_parting(self, robot: int, agent: Any, parted_from: int) -> None:
        """The step that left 81 (from learner state ``parted_from``) parted it: the new
        state's own record is this transition; the one it contradicted is still filed under
        ``parted_from``."""
        part = agent._part
        new = agent.n_states - 1
        new_key = next(reversed(part.table))  # the record observe() made last
        assert new_key[0] == new
        action = new_key[1]
        now, history = part.table[(new, action)]
        recorded, recorded_history = part.table[(parted_from, action)]
        self.partings.append(Parting(
            robot, self._k, action, exit_kind(part.parent[recorded]), exit_kind(part.parent[now]),
            math.dist(recorded_history, history)))  # fmt: skip

    def finish(self) -> None:
        # a parting on the run's last step has no before_tick after it
        self._k += 1
        for i, agent in enumerate(self.agents):
            if agent.n_states > self._n_states[i] and agent.parent[-1] == NOTHING_NEAR_DARK:
                self._note_parting(i, agent, self._state_81[i])
        super().finish()

    def after_goal(self, robot: int, k: int) -> None:
        super().after_goal(robot, k)
        goal = self.records[robot].goals[-1]
        seen = self._at_81[robot]
        if goal.exit_81 is None or seen is None:
            return
        self.lessons.append(Lesson(
            robot, goal.tick, lesson_kind(goal.exit_81[0]), exit_kind(goal.exit_81[1]),
            self.exit_states[robot][-1], seen[0], seen[1]))  # fmt: skip


def run(specs: Sequence[Any]) -> PlaceHooks:
    hooks = PlaceHooks()
    with seen_engine():
        batched.run_batch(specs, hooks=hooks)
    hooks.finish()
    return hooks


Key = Callable[[Any], Any]
"""A grouping of what has a ``pose`` and a ``history`` (a :class:`Lesson`, or
``state_aliasing``'s stays): a hashable, or None for no group."""


def room_origin(arena: Any) -> tuple[float, float]:
    """The corner of the room's bounding box, from which the place squares count."""
    points = arena.boundary.points
    return min(x for x, _ in points), min(y for _, y in points)


def place_key(origin: tuple[float, float], side: float, sectors: int) -> Key:
    """The square of ``side`` mm (from the room's corner ``origin``) and the heading sector."""

    def key(item: Any) -> Any:
        x, y, theta = item.pose
        sector = int((theta % (2 * math.pi)) / (2 * math.pi) * sectors) % sectors
        return (int((x - origin[0]) // side), int((y - origin[1]) // side), sector)

    return key


def history_key(c: int) -> Key:
    """The history of the last ``c`` distinct states (None, no group, if shorter)."""

    def key(item: Any) -> Any:
        return item.history[:c] if len(item.history) >= c else None

    return key


def purity_test(
    lessons: Sequence[Lesson], key: Key, shuffles: int, rng: np.random.Generator
) -> tuple[float, int, int, float, float]:
    """:func:`deal_test` of the lessons' kinds by ``key``, dealt within each run's
    :data:`BLOCK_TICKS` stretches."""
    groups = group_ids(lessons, key)
    kinds = np.array([le.kind for le in lessons], dtype=np.int64)
    blocks = np.array([le.run * 1_000_000 + le.tick // BLOCK_TICKS for le in lessons])
    return deal_test(groups, kinds, blocks, shuffles, rng)


def flat(history: Trail, c: int) -> tuple[float, ...] | None:
    return tuple(float(v) for v in chain.from_iterable(history[:c])) if len(history) >= c else None


def pair_lines(lessons: Sequence[Lesson], c: int, vigilance: float, place: Key) -> list[str]:
    """Eq. 3's view of the pairs of one run's lessons: the share nearer than ``vigilance``."""
    cells: dict[tuple[bool, bool], list[int]] = {}
    by_run: dict[int, list[Lesson]] = {}
    for lesson in lessons:
        by_run.setdefault(lesson.run, []).append(lesson)
    for run_lessons in by_run.values():
        with_history = [(le, h) for le in run_lessons if (h := flat(le.history, c)) is not None]
        for (a, ha), (b, hb) in combinations(with_history, 2):
            close = int(math.dist(ha, hb) < vigilance)
            cell = cells.setdefault((a.kind == b.kind, place(a) == place(b)), [0, 0])
            cell[0] += close
            cell[1] += 1
    lines = [f"\nEq. 3's view: pairs of one run's lessons with a c = {c} history, the share "
             f"nearer than p = {vigilance:g} (a parted state whose pattern is one of the two "
             f"would take in the other)"]  # fmt: skip
    for same_kind in (True, False):
        for same_place in (True, False):
            near, total = cells.get((same_kind, same_place), [0, 0])
            share = f"{near / total:.3f}" if total else "-"
            lines.append(f"  {'one kind' if same_kind else 'two kinds':>9}, "
                         f"{'one place' if same_place else 'two places':>10}: {total:6d} pairs, "
                         f"{share} near")  # fmt: skip
    return lines


def parting_lines(partings: Sequence[Parting], runs: int) -> list[str]:
    lines = [f"\nstates parted from 81: {len(partings)} ({len(partings) / runs:.2f} a run); "
             "the contradiction: the action | the recorded transition led to | this one led to "
             "| count | Eq. 3's T, median"]  # fmt: skip
    table: dict[tuple[int, str, str], list[float]] = {}
    for p in partings:
        table.setdefault((p.action, p.recorded, p.now), []).append(p.distance)
    for (action, recorded, now), ds in sorted(table.items(), key=lambda kv: -len(kv[1])):
        lines.append(f"  {ACTION_NAMES[action]:>10} | {recorded:>23} | {now:>23} | "
                     f"{len(ds):4d} | {statistics.median(ds):.2f}")  # fmt: skip
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="default")
    parser.add_argument("--runs", type=int, default=160)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default="profit_sharing",
                        choices=("profit_sharing", "partition"))  # fmt: skip
    parser.add_argument("--shuffles", type=int, default=1000,
                        help="the permutation tests' random deals")  # fmt: skip
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs {args.runs}: at least 1")
    if not 1 <= args.shuffles <= 100_000:
        parser.error(f"--shuffles {args.shuffles}: 1..100000")
    sets = dict(s.split("=", 1) for s in args.set)
    config = with_overrides(Config(), {"sim.arena": args.arena, **sets})
    if config.learner.history != "transitions":
        parser.error("the reading keeps the history as learner.history 'transitions' does")
    if (why := trace_not_cleared(config)) is not None:
        parser.error(why)
    specs = make_specs(ExperimentSpec(runs=args.runs, steps=args.steps, seed=args.seed,
                                      config=config, methods=(args.method,)))  # fmt: skip
    t0 = time.perf_counter()
    hooks = run(specs)
    seconds = time.perf_counter() - t0
    lessons = [le for le in hooks.lessons if le.kind >= 0]
    c, p = config.learner.history_length, config.learner.vigilance
    print(f"# {args.method}, arena {args.arena}, {args.runs} x {args.steps} steps, seed "
          f"{args.seed}, sets {sets or 'none'} ({cpu_model()}, {seconds:.0f} s)")  # fmt: skip
    print(f"lessons in 81 (a goal whose episode went there): {len(hooks.lessons)}, "
          f"{len(hooks.lessons) - len(lessons)} of an unknown kind left out; ticks in 81 where "
          f"the history kept here differs from the learner's: {hooks.mismatches}")  # fmt: skip
    counts = [sum(le.kind == k for le in lessons) for k in range(len(KINDS))]
    print("the kinds: " + ", ".join(f"{name} {n}" for name, n in zip(KINDS, counts, strict=True))
          + "; where they led: " + ", ".join(
              f"{kind} {sum(le.led_to == kind for le in lessons)}" for kind in EXIT_KINDS))
    short = sum(len(le.history) < c for le in lessons)
    print(f"lessons with fewer than c = {c} states behind them (no history, never parted or "
          f"classified): {short}")
    origin = room_origin(hooks.engine.arena)
    keys: list[tuple[str, Key]] = [
        (f"the place: {side:g} mm squares x {n} headings", place_key(origin, side, n))
        for side, n in PLACES]
    keys += [(f"the history of c = {k} states" + (" (Table 2)" if k == c else ""),
              history_key(k)) for k in range(1, HISTORY_MAX + 1)]  # fmt: skip
    if args.method == "partition":
        # a learner state is one run's own
        keys.append(("the learner state (81 or parted from it)", lambda le: (le.run, le.state)))
    rng = np.random.default_rng(args.seed)
    print(f"\nthe lessons by a key, pooled over the runs: groups of 2 or more | lessons in "
          f"them | the share of a group's lessons of its most common kind | the kinds dealt "
          f"at random within each run's {BLOCK_TICKS}-tick stretches ({args.shuffles} deals): "
          f"mean | p")  # fmt: skip
    for name, key in keys:
        seen, n, g, dealt, pv = purity_test(lessons, key, args.shuffles, rng)
        print(f"  {name:>44}: {g:5d} | {n:5d} | {seen:.3f} | {dealt:.3f} | {pv:.3f}")
    fine = place_key(origin, *PLACES[-1])
    print("\n".join(pair_lines(lessons, c, p, fine)))
    if args.method == "partition":
        print("\n".join(parting_lines(hooks.partings, args.runs)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
