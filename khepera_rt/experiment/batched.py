"""The batched experiment path: the runs of a batch in lockstep on one simulator engine.

The reference path (:mod:`khepera_rt.experiment.run`, ``--engine serve``) runs every run
through ``build_fast_loop``: bytes, the codec, the robot client and the control loop around
an engine of one robot.  Here the runs of a batch share one
:class:`~khepera_rt.sim.engine.Engine` of R robots, one robot a run, and step together: each
tick the engine integrates every robot's 0.1 s at once and reads every robot's sensors at
once; then, robot by robot, the run's own reward detector (:class:`~khepera_rt.task.
RewardDetector`) and the run's own learner (:class:`~khepera_rt.learn.batched.BatchedAgents`,
the Agent of the reference with the Boltzmann choice and the Profit Sharing credit done for
all robots at once) turn the readings into the next wheel speeds.

What the reference path's client and control loop do on a simulated robot without faults is
done here the same way and in the same order, so a run gives the same numbers on both paths
(``tests/test_experiment_batched.py`` compares them):

* tick ``k`` runs at the virtual time reached by adding the tick period ``k`` times (the
  clock's float sum), and the robot is integrated to ``floor(t / 10 ms + 1e-6)``, as the
  in-process transport does;
* the plausibility check of the readings (``[serial] reread_*``) against the last good
  reading: a reading that fails it fails again on the re-read (the same refresh period gives
  the same reading), so the tick is lost: the learner is interrupted, the wheels keep their
  speeds, the next tick is checked against nothing (its two reads agree);
* after a goal the robot is put back at a start drawn from the simulator's start stream
  (``@RESET``), wheels stopped.

Not supported here (such runs go through the reference path, see :func:`unsupported`):
position mode, and a ``runtime.max_missed_ticks`` of 1 with the reading check on (a lost
tick would then stop the motors and reopen the port, with a backoff on the clock).
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Protocol

import msgspec
import numpy as np

from khepera_rt.client import action_speeds, reading_check
from khepera_rt.config import Config
from khepera_rt.experiment import run as run_mod
from khepera_rt.experiment.run import RunResult, RunSpec, RunStopped
from khepera_rt.learn.agent import Agent
from khepera_rt.learn.batched import BatchedAgents
from khepera_rt.runtime import seeds
from khepera_rt.sim.arena import BODY_RADIUS_MM, load_arena
from khepera_rt.sim.engine import SUBSTEP_S, Engine, warm_up
from khepera_rt.sim.firmware import _START_DRAWS as START_DRAWS
from khepera_rt.sim.firmware import start_stream
from khepera_rt.sim.shared import draw_apart, start_generator
from khepera_rt.task import RewardDetector

STOP_CHECK_EVERY = 64
"""A batch looks at the stop flag every this many ticks."""
BATCH_MAX = 64
"""Most runs in one batch: a long sweep's runs finish (and are kept on Ctrl-C) batch by
batch; the paper's 60 runs make one batch a core."""


def unsupported(spec: RunSpec) -> str | None:
    """Why ``spec`` cannot run on the batched path (None when it can)."""
    config = msgspec.convert(spec.config, Config)
    if config.actions.mode != "speed":
        return "position mode (actions.mode) runs through the reference path"
    if reading_check(config.serial) is not None and config.runtime.max_missed_ticks < 2:
        return "max_missed_ticks = 1 with the reading check on: a lost tick reopens the port"
    return None


def plan_batches(
    specs: Sequence[RunSpec], todo: Sequence[int], jobs: int
) -> tuple[list[list[int]], list[int]]:
    """Batches of the runs ``todo`` (positions in ``specs``) and the runs left to the
    reference path.  Runs that can share an engine are cut into ``jobs`` batches of about
    equal size (more, of at most :data:`BATCH_MAX` runs, when there are many), consecutive in
    ``specs`` (whose order is run-major, so each batch holds every method and the batches
    cost about the same)."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    rest = []
    for i in todo:
        if unsupported(specs[i]) is None:
            groups.setdefault(batch_key(specs[i]), []).append(i)
        else:
            rest.append(i)
    batches = []
    for members in groups.values():
        parts = max(1, min(len(members), max(jobs, -(-len(members) // BATCH_MAX))))
        bounds = np.linspace(0, len(members), parts + 1).round().astype(int).tolist()
        batches += [members[a:b] for a, b in itertools.pairwise(bounds) if b > a]
    return batches, rest


def run_batches(
    specs: Sequence[RunSpec],
    batches: Sequence[Sequence[int]],
    jobs: int,
    finish: Callable[[int, RunResult], None],
) -> None:
    """Run each batch (in this process with one job, else one process a batch at a time
    over ``jobs`` workers) and hand every result to ``finish(position, result)``.  On Ctrl-C
    or a failure the running batches stop within a few ticks and the error propagates."""
    if not batches:
        return
    if jobs == 1 or len(batches) == 1:
        for batch in batches:
            for i, result in zip(batch, run_batch([specs[i] for i in batch]), strict=True):
                finish(i, result)
        return
    ctx = multiprocessing.get_context()
    if ctx.get_start_method() == "fork":
        # forked workers inherit the compiled kernels (loading them costs each ~0.2 s)
        warm_up()
    futures: dict[Future[list[RunResult]], Sequence[int]] = {}
    with run_mod.sigint_deferred():
        stop = ctx.Event()
        pool = ProcessPoolExecutor(
            max_workers=min(jobs, len(batches)), mp_context=ctx,
            initializer=run_mod._worker_init, initargs=(stop,),
        )  # fmt: skip
        for batch in batches:
            futures[pool.submit(_batch_worker, [specs[i] for i in batch])] = batch
    try:
        for fut in as_completed(futures):
            for i, result in zip(futures[fut], fut.result(), strict=True):
                finish(i, result)
    except BaseException:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _batch_worker(specs: list[RunSpec]) -> list[RunResult]:
    """A worker process's batch, stopped by the pool's stop flag."""
    return run_batch(specs, stop=run_mod._STOP)


def batch_key(spec: RunSpec) -> tuple[Any, ...]:
    """Runs with equal keys can share an engine and a clock."""
    c = spec.config
    return (c["sim"]["arena"], c["sim"]["noise"], c["runtime"]["tick_period"], spec.steps,
            spec.every, spec.curve_every, spec.trajectory)  # fmt: skip


@dataclass
class _Run:
    """One run's own objects and counters (what the reference's ControlLoop counts)."""

    spec: RunSpec
    detector: RewardDetector
    speeds: tuple[tuple[int, int], ...]
    start: np.random.Generator
    total_reward: float = 0.0
    goals: int = 0
    collisions: int = 0
    obstacle_penalties: int = 0
    turn_penalties: int = 0
    link_faults: int = 0
    last_action: int | None = None


class _Readings:
    """What the reward detector reads of a tick's readings."""

    __slots__ = ("light", "proximity")

    def __init__(self, proximity: list[int], light: list[int]) -> None:
        self.proximity = proximity
        self.light = light


class LockstepHooks(Protocol):
    """What a caller of :func:`run_batch` may do between the robots' steps (the sharing
    measurement, ``tests/benchmarks/bench_sharing.py``: a goal's credit to the others)."""

    def start(self, agents: Sequence[Agent]) -> None:
        """The batch's learners, robot by robot, before the first tick."""

    def before_tick(self, k: int) -> None:
        """Tick ``k`` (0-based) is about to be run: no robot has stepped yet."""

    def after_goal(self, robot: int, k: int) -> None:
        """Robot ``robot`` reached the goal on tick ``k``; its learner ended the episode
        (before the robot is put back at a start)."""


def run_batch(
    specs: Sequence[RunSpec],
    stop: Any = None,
    *,
    shared: bool = False,
    hooks: LockstepHooks | None = None,
) -> list[RunResult]:
    """Run ``specs`` (equal :func:`batch_key`, all supported) in lockstep; results in order.

    ``stop`` (an object with ``is_set()``) is looked at every few ticks: once set, the batch
    gives up with :class:`RunStopped`.

    ``shared``: the robots are in ONE arena (``Engine(shared=True)``: they see and stop each
    other), started at poses drawn apart as ``khepera-rt sim --robots N`` draws them (with the
    first robot's simulator seed), and put back after a goal at a start clear of the others,
    as the shared simulator's ``@RESET`` does.  ``hooks``: see :class:`LockstepHooks`.
    """
    t0 = time.perf_counter()
    if len({batch_key(s) for s in specs}) != 1:
        raise ValueError("run_batch: the runs differ in arena, noise, tick or steps")
    configs = [msgspec.convert(s.config, Config) for s in specs]
    first = configs[0]
    arena = load_arena(first.sim.arena)
    sim_seeds = []
    learner_rngs = []
    for c in configs:
        sim_seed, learner_rng, _ = seeds(c.runtime.seed)
        sim_seeds.append(sim_seed)
        learner_rngs.append(learner_rng)
    engine = Engine(arena, sim_seeds, noise=first.sim.noise, shared=shared)
    agents = BatchedAgents([c.learner for c in configs], learner_rngs)
    runs = [
        _Run(s, RewardDetector(c.reward), action_speeds(c.actions), start_stream(seed))
        for s, c, seed in zip(specs, configs, sim_seeds, strict=True)
    ]
    n = len(runs)
    if shared:
        # each robot's start at birth is drawn from its start stream (as the firmware's),
        # then the N poses drawn apart for all of them take its place (shared_firmwares)
        for run in runs:
            engine.arena.draw_start(run.start)
        for i, pose in enumerate(draw_apart(arena, n, start_generator(sim_seeds[0]))):
            engine.place(i, *pose)
    else:
        for i, run in enumerate(runs):
            _reset(engine, run, i)
    if hooks is not None:
        hooks.start(agents.agents)
    checks = [reading_check(c.serial) for c in configs]
    light_keep = np.array([1.0 - ch.light_fall if ch else 0.0 for ch in checks])
    prox_keep = np.array([1.0 - ch.proximity_fall if ch else 0.0 for ch in checks])
    prox_from = np.array([ch.proximity_from if ch else 0 for ch in checks])
    light_on = np.array([bool(ch and ch.light_fall > 0) for ch in checks])
    prox_on = np.array([bool(ch and ch.proximity_fall > 0) for ch in checks])
    checking = bool(light_on.any() or prox_on.any())
    last_good = np.zeros((n, 16), dtype=np.int64)
    has_last = np.zeros(n, dtype=bool)

    spec0 = specs[0]
    steps, every, curve_every = spec0.steps, spec0.every, spec0.curve_every
    period = first.runtime.tick_period
    xs = np.empty((steps, n)) if spec0.trajectory else None
    ys = np.empty((steps, n)) if spec0.trajectory else None
    episode_starts: list[list[int]] = [[0] for _ in range(n)]
    at: list[list[dict[str, float]]] = [[] for _ in range(n)]
    curve: list[list[float]] = [[] for _ in range(n)]
    deadline = 0.0
    assessors = [run.detector.assess for run in runs]
    step = agents.step
    for k in range(steps):
        if stop is not None and k % STOP_CHECK_EVERY == 0 and stop.is_set():
            raise RunStopped(f"batch of {n} runs: stopped at step {k}")
        engine.advance_to_step(math.floor(deadline / SUBSTEP_S + 1e-6))
        sample = engine.read_sensors()
        lost = np.zeros(n, dtype=bool)
        if checking:
            # The client's plausibility check, against the last good reading (the rule is
            # ReadingCheck.suspect's; here for all robots at once).
            light, before = sample[:, 8:], last_good[:, 8:]
            fell = (light < light_keep[:, None] * before).any(axis=1) & light_on
            prox, pbefore = sample[:, :8], last_good[:, :8]
            fell |= ((pbefore >= prox_from[:, None]) & (prox < prox_keep[:, None] * pbefore)
                     ).any(axis=1) & prox_on  # fmt: skip
            lost = fell & has_last
            last_good = np.where(lost[:, None], last_good, sample)
            has_last = ~lost
        proximity_rows = sample[:, :8].tolist()
        light_rows = sample[:, 8:].tolist()
        agents.encode(sample)
        if hooks is not None:
            hooks.before_tick(k)
        movers: list[int] = []
        left: list[int] = []
        right: list[int] = []
        for i, (run, assess, proximity, light, gone) in enumerate(
            zip(runs, assessors, proximity_rows, light_rows, lost.tolist(), strict=True)
        ):
            if gone:
                # the tick is lost to the learner; the wheels keep the last speeds
                run.link_faults += 1
                agents.interrupt(i)
                run.last_action = None
                continue
            # the detector only indexes the readings: lists, without Readings' validation
            # (the engine's readings are in range by construction)
            outcome = assess(_Readings(proximity, light), run.last_action)  # type: ignore[arg-type]
            reward = outcome.reward
            run.total_reward += reward
            kind = outcome.kind
            if kind:
                if kind == "obstacle":
                    run.obstacle_penalties += 1
                elif kind == "turning":
                    run.turn_penalties += 1
            if outcome.collision:
                run.collisions += 1
            if outcome.goal:
                run.goals += 1
                agents.end_episode(i, reward)
                if hooks is not None:
                    hooks.after_goal(i, k)
                run.detector.reset()
                run.last_action = None
                if shared:
                    _reset_shared(engine, run, i)
                else:
                    _reset(engine, run, i)
                # the robot is elsewhere now: its next reading is checked against nothing
                has_last[i] = False
                episode_starts[i].append(k)
            else:
                action = step(i, reward)
                run.last_action = action
                movers.append(i)
                speed_l, speed_r = run.speeds[action]
                left.append(speed_l)
                right.append(speed_r)
        if movers:
            engine.set_speeds(left, right, np.array(movers))
        if xs is not None and ys is not None:
            xs[k] = engine.x
            ys[k] = engine.y
        done = k + 1
        if done % curve_every == 0:
            for i, run in enumerate(runs):
                curve[i].append(run.total_reward)
        if done % every == 0 or done == steps:
            for i, run in enumerate(runs):
                at[i].append({
                    "step": done, "total_reward": run.total_reward, "goals": run.goals,
                    "collisions": run.collisions,
                    "obstacle_penalties": run.obstacle_penalties,
                    "turn_penalties": run.turn_penalties, "states": agents.states_entered(i),
                    "parted_states": agents.n_parted(i),
                })  # fmt: skip
        deadline += period
    seconds = (time.perf_counter() - t0) / n
    out = []
    for i, run in enumerate(runs):
        trajectory, complete = None, False
        if xs is not None and ys is not None:
            trajectory, complete = _last_episode(xs[:, i], ys[:, i], episode_starts[i])
        out.append(RunResult(
            method=run.spec.method, index=run.spec.index, seed=run.spec.seed, steps=steps,
            total_reward=run.total_reward, goals=run.goals, collisions=run.collisions,
            states=agents.states_entered(i), states_total=agents.n_states(i),
            parted_states=agents.n_parted(i), missed_ticks=0, link_faults=run.link_faults,
            obstacle_penalties=run.obstacle_penalties, turn_penalties=run.turn_penalties,
            at=at[i], curve=curve[i], trajectory=trajectory, trajectory_complete=complete,
            seconds=seconds,
        ))  # fmt: skip
    return out


def _reset(engine: Engine, run: _Run, i: int) -> None:
    """``@RESET``: robot ``i`` back at a start drawn from its start stream, wheels stopped."""
    x, y, theta = engine.arena.draw_start(run.start)
    engine.set_speeds(0, 0, np.array([i]))
    engine.place(i, x, y, theta)


def _reset_shared(engine: Engine, run: _Run, i: int) -> None:
    """``@RESET`` in a shared arena, as ``SimulatedFirmware.reset_episode`` does it: a start
    clear of the other robots (:meth:`~khepera_rt.sim.arena.Arena.draw_start_clear`), wheels
    stopped."""
    engine.set_speeds(0, 0, np.array([i]))

    def taken(x: float, y: float) -> bool:
        gap = np.hypot(engine.x - x, engine.y - y)
        gap[i] = np.inf
        return bool(gap.min() < 2 * BODY_RADIUS_MM)

    pose = engine.arena.draw_start_clear(run.start, taken, START_DRAWS)
    if pose is not None:
        engine.place(i, *pose)


def _last_episode(
    xs: np.ndarray, ys: np.ndarray, starts: list[int]
) -> tuple[list[list[float]], bool]:
    """The trajectory the reference keeps: (x mm, y mm) a step, rounded to 0.1 mm, of the
    last complete episode (from the start after the second-to-last goal, or the run's start,
    to the tick before the last goal's reset), else of the last 600 steps."""
    if len(starts) >= 2:
        a, b = starts[-2], starts[-1]
        complete = True
    else:
        a, b = max(0, len(xs) - 600), len(xs)
        complete = False
    # Python's round (correctly rounded decimal), as the reference's: numpy's differs
    return [[round(x, 1), round(y, 1)] for x, y in zip(xs[a:b].tolist(), ys[a:b].tolist(),
                                                       strict=True)], complete  # fmt: skip
