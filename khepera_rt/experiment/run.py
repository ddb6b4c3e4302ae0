"""One run through ``build_fast_loop``, and many runs over worker processes."""

from __future__ import annotations

import asyncio
import contextlib
import json
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from khepera_rt.config import Config
from khepera_rt.experiment.paper import METHODS
from khepera_rt.experiment.progress import RunProgress

# --- one run ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run: a method, its index among the runs, and everything it needs."""

    method: str
    index: int
    seed: int
    steps: int
    config: dict[str, Any]
    """The run's whole config as builtins (picklable, exact)."""
    every: int = 1000
    """Record the counters every this many steps."""
    curve_every: int = 50
    """Record the total reward every this many steps (the reward plot)."""
    trajectory: bool = False
    """Record the robot's pose every step (for the trajectory plot)."""


@dataclass
class RunResult:
    method: str
    index: int
    seed: int
    steps: int
    total_reward: float
    goals: int
    collisions: int
    states: int
    """Base states entered at least once plus parted states (see the module docstring)."""
    states_total: int
    """The learner's n_states: 162 base states + parted states."""
    parted_states: int
    missed_ticks: int
    link_faults: int
    obstacle_penalties: int = 0
    """Ticks whose reward was the obstacle penalty."""
    turn_penalties: int = 0
    """Ticks whose reward was the turning penalty."""
    at: list[dict[str, float]] = field(default_factory=list)
    """Counters at each ``every`` steps and at the last step: step, total_reward, goals,
    collisions, obstacle_penalties, turn_penalties, states, parted_states."""
    curve: list[float] = field(default_factory=list)
    """Total reward at steps curve_every, 2*curve_every, ..."""
    trajectory: list[list[float]] | None = None
    """(x mm, y mm) a step of the last complete episode, start to goal (or the last 600 steps)."""
    trajectory_complete: bool = False
    """The trajectory ends in a goal."""
    seconds: float = 0.0


def run_seed(seed: int, index: int) -> int:
    """The seed of run ``index``: same for every method (common random numbers)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint32)[0])


PARTITION_ONLY = ("vigilance", "min_visits", "history_length", "history", "child_weights",
                  "max_states", "novelty_check")  # fmt: skip
"""Learner fields that only the State Partition Method reads."""


def run_identity(spec: RunSpec) -> str:
    """What decides a run's outcome: fields its method does not read are left out."""
    cfg = json.loads(json.dumps(spec.config))
    learner = cfg["learner"]
    if spec.method == "random":
        cfg["learner"] = {"method": "random"}  # Random Search reads no learner parameter
    elif spec.method == "profit_sharing":
        for name in PARTITION_ONLY:
            learner.pop(name, None)
    return json.dumps([spec.method, spec.index, spec.seed, spec.steps, cfg], sort_keys=True)


class RunStopped(Exception):
    """A worker's run given up because the experiment is stopping (Ctrl-C or a failed run)."""


_STOP: Any = None
"""In a worker process, the pool's stop flag (a multiprocessing Event); None in the parent."""
_STOP_CHECK_EVERY = 64
"""A running run looks at the stop flag every this many steps (a few ms)."""


def _worker_init(stop: Any) -> None:
    """A worker leaves Ctrl-C to the parent, which stops the workers through ``stop``."""
    global _STOP
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STOP = stop


def run_one(spec: RunSpec) -> RunResult:
    """Run one method for ``spec.steps`` ticks through ``build_fast_loop`` (a worker process)."""
    if _STOP is not None and _STOP.is_set():
        raise RunStopped(f"{spec.method} run {spec.index}: not started")
    return asyncio.run(_run(spec))


async def _run(spec: RunSpec) -> RunResult:
    from khepera_rt.runtime import build_fast_loop

    t0 = time.perf_counter()
    config = msgspec.convert(spec.config, Config)
    loop, firmware = await build_fast_loop(config)
    at: list[dict[str, float]] = []
    curve: list[float] = []
    poses: list[list[float]] = []
    episode_starts: list[int] = [0]
    goals_seen = 0
    robot = firmware.robot
    agent = loop.agent
    every, curve_every, last = spec.every, spec.curve_every, spec.steps
    stop = asyncio.Event()
    stop_flag = _STOP

    def on_step(step: int) -> None:
        nonlocal goals_seen
        if stop_flag is not None and step % _STOP_CHECK_EVERY == 0 and stop_flag.is_set():
            stop.set()  # the loop ends before its next tick; this run is given up below
        if spec.trajectory:
            # the pose at this tick's readings (its action moves the robot until the next
            # tick); after a goal the new start, so the goal's own pose is not kept and an
            # episode's path ends one 0.1 s move before the goal was read
            poses.append([round(robot.x, 1), round(robot.y, 1)])
            if loop.goals != goals_seen:
                goals_seen = loop.goals
                episode_starts.append(len(poses) - 1)
        if step % curve_every == 0:
            curve.append(loop.total_reward)
        if step % every == 0 or step == last:
            at.append(
                {
                    "step": step,
                    "total_reward": loop.total_reward,
                    "goals": loop.goals,
                    "collisions": loop.collisions,
                    "obstacle_penalties": loop.obstacle_penalties,
                    "turn_penalties": loop.turn_penalties,
                    "states": loop.states_entered(),
                    "parted_states": agent.n_parted,
                }
            )

    loop.on_step = on_step
    await loop.run(steps=spec.steps, stop=stop)
    await loop.shutdown("experiment run done")
    if loop.steps < spec.steps:
        raise RunStopped(f"{spec.method} run {spec.index}: stopped at step {loop.steps}")
    trajectory = None
    complete = False
    if spec.trajectory and poses:
        if len(episode_starts) >= 2:
            # the last complete episode: from the start after the second-to-last goal (or the
            # run's start) to the tick before the reset of the last goal
            a, b = episode_starts[-2], episode_starts[-1]
            trajectory = poses[a:b]
            complete = True
        else:
            trajectory = poses[-600:]
    return RunResult(
        method=spec.method,
        index=spec.index,
        seed=spec.seed,
        steps=loop.steps,
        total_reward=loop.total_reward,
        goals=loop.goals,
        collisions=loop.collisions,
        states=loop.states_entered(),
        states_total=agent.n_states,
        parted_states=agent.n_parted,
        missed_ticks=loop.missed_ticks,
        link_faults=loop.link_faults,
        obstacle_penalties=loop.obstacle_penalties,
        turn_penalties=loop.turn_penalties,
        at=at,
        curve=curve,
        trajectory=trajectory,
        trajectory_complete=complete,
        seconds=time.perf_counter() - t0,
    )


# --- many runs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExperimentSpec:
    methods: tuple[str, ...] = METHODS
    runs: int = 20
    steps: int = 5000
    seed: int = 0
    jobs: int = 0
    """Worker processes (0: one per CPU core)."""
    config: Config = field(default_factory=Config)


def make_specs(spec: ExperimentSpec) -> list[RunSpec]:
    base = msgspec.to_builtins(spec.config)
    out = []
    for index in range(spec.runs):
        seed = run_seed(spec.seed, index)
        for method in spec.methods:
            cfg = json.loads(json.dumps(base))
            cfg["learner"]["method"] = method
            cfg["runtime"]["seed"] = seed
            out.append(RunSpec(method, index, seed, spec.steps, cfg, trajectory=True))
    return out


def run_all(
    specs: Sequence[RunSpec],
    jobs: int,
    *,
    progress: bool = True,
    label: str = "",
    done: Mapping[int, RunResult] | None = None,
    on_result: Callable[[int, RunResult], None] | None = None,
    engine: str = "serve",
) -> list[RunResult]:
    """Run every spec over ``jobs`` processes (1: in this process), in a stable order.

    ``engine``: ``"serve"`` runs each run through ``build_fast_loop`` (the reference);
    ``"batched"`` runs them in lockstep batches on the simulator engine
    (:mod:`khepera_rt.experiment.batched`, the same results), each batch a process; runs the
    batched path does not support go through the reference path.

    ``done`` holds results already at hand (by position in ``specs``: a resume), which are not
    run again; ``on_result(i, result)`` is called in this process as each run finishes (the
    run folder writes it there).  On Ctrl-C (``KeyboardInterrupt``) or a failed run the
    workers stop within a few steps, the runs that finished meanwhile still go to
    ``on_result``, and the exception propagates.
    """
    results: list[RunResult | None] = [None] * len(specs)
    for i, r in (done or {}).items():
        results[i] = r
    todo = [i for i, r in enumerate(results) if r is None]
    bar = None
    if progress:
        totals: dict[str, int] = {}
        finished: dict[str, int] = {}
        for i, s in enumerate(specs):
            totals[s.method] = totals.get(s.method, 0) + 1
            finished[s.method] = finished.get(s.method, 0) + (results[i] is not None)
        bar = RunProgress(totals, finished, title=label)

    def finish(i: int, result: RunResult) -> None:
        if results[i] is not None:
            return
        if on_result is not None:
            on_result(i, result)
        results[i] = result
        if bar:
            bar.advance(specs[i].method)

    # never more workers than runs: a fork pool starts all of its workers at once
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
    try:
        if engine == "batched":
            from khepera_rt.experiment.batched import plan_batches, run_batches

            batches, todo = plan_batches(specs, todo, jobs)
            run_batches(specs, batches, jobs, finish)
        if todo and jobs == 1:
            _run_here(specs, todo, finish)
        elif todo:
            _run_pool(specs, todo, jobs, finish)
    finally:
        if bar:
            bar.close()
    return [r for r in results if r is not None]


def _run_here(
    specs: Sequence[RunSpec], todo: Sequence[int], finish: Callable[[int, RunResult], None]
) -> None:
    """The runs in this process.  Ctrl-C only sets the stop flag, which the running run looks
    at every few steps: a KeyboardInterrupt raised at any point could land inside
    ``asyncio.run`` while it makes or closes its event loop, and print that loop's teardown
    errors.  Once the run has stopped cleanly, the interrupt is raised here."""
    global _STOP
    flag = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGINT, lambda *_: flag.set())
    _STOP = flag
    try:
        for i in todo:
            try:
                result = run_one(specs[i])
            except RunStopped:
                if flag.is_set():
                    raise KeyboardInterrupt from None
                raise
            finish(i, result)
            if flag.is_set():
                raise KeyboardInterrupt
    finally:
        _STOP = None
        if in_main:
            signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C back while a process pool is made and fed: a KeyboardInterrupt inside
    ``submit``, before the pool's manager thread has started, leaves a pool that cannot be
    shut down (``cannot join thread before it is started``) and workers that keep the
    process alive.  The signal is delivered when the block ends (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _run_pool(
    specs: Sequence[RunSpec],
    todo: Sequence[int],
    jobs: int,
    finish: Callable[[int, RunResult], None],
) -> None:
    ctx = multiprocessing.get_context()
    futures: dict[Future[RunResult], int] = {}
    with sigint_deferred():
        stop = ctx.Event()
        pool = ProcessPoolExecutor(
            max_workers=jobs, mp_context=ctx, initializer=_worker_init, initargs=(stop,)
        )
        for i in todo:
            futures[pool.submit(run_one, specs[i])] = i
    try:
        for fut in as_completed(futures):
            finish(futures[fut], fut.result())
    except BaseException:
        # Ctrl-C or a failed run: running runs give up at their next look at the flag, queued
        # ones at once; what finished meanwhile is kept
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)
        for fut, i in futures.items():
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                finish(i, fut.result())
        raise
    pool.shutdown(wait=True)


def by_method(results: Sequence[RunResult]) -> dict[str, list[RunResult]]:
    out: dict[str, list[RunResult]] = {}
    for r in results:
        out.setdefault(r.method, []).append(r)
    for runs in out.values():
        runs.sort(key=lambda r: r.index)
    return out
