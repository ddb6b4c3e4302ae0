"""Several simulated Kheperas in one arena, each behind its own pty (``khepera-rt sim --robots N``).

One :class:`~khepera_rt.sim.engine.Engine` with ``shared=True`` holds the N robots (they see
each other on their IR sensors and stop at each other's bodies); each robot has its own
:class:`~khepera_rt.sim.firmware.SimulatedFirmware` over its view of that engine, so its serial
protocol is exactly a lone robot's, and each firmware is served on its own pty by
:func:`~khepera_rt.sim.pty.serve_pty` in its own thread.  The threads share one lock (the
engine is one state) and one clock origin (the engine has one clock).

Seeds: robot ``k`` (1..N) gets seed ``seed + k - 1`` for its wheel, sensor, start and fault
streams (``khepera-rt fleet``'s rule, robot i seed N+i); the start poses of the N robots are
drawn from the arena's start region by one generator of their own, seeded by ``seed``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from khepera_rt.sim.arena import BODY_RADIUS_MM, Arena
from khepera_rt.sim.engine import Engine
from khepera_rt.sim.firmware import FaultPlan, SimulatedFirmware
from khepera_rt.sim.robot import SimulatedKhepera

_STREAM_SHARED_STARTS = 5
"""Spawn key of the start poses' generator (the firmware's streams use 1-4)."""
_SETS = 50
_DRAWS = 200
"""Draws of a whole set of start poses, and of one robot's pose within a set."""

Pose = tuple[float, float, float]


def start_generator(seed: int) -> np.random.Generator:
    """The seeded generator the N start poses are drawn with."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_STREAM_SHARED_STARTS,)))


def draw_apart(arena: Arena, n: int, rng: np.random.Generator) -> list[Pose]:
    """``n`` start poses from the arena's start region, no two bodies overlapping.

    Poses are drawn one by one, each again until it is clear of those before it; a set that
    gets stuck (the first ones taking the room the later ones need) is drawn afresh.  Raises
    ``ValueError`` when no set of ``n`` is found (the region is too small for them).
    """
    if n < 1:
        raise ValueError(f"robots: need at least 1, got {n}")
    most = 0
    for _ in range(_SETS):
        poses: list[Pose] = []
        for _ in range(n):
            for _ in range(_DRAWS):
                x, y, th = arena.draw_start(rng)
                if all(np.hypot(x - px, y - py) >= 2 * BODY_RADIUS_MM for px, py, _ in poses):
                    poses.append((x, y, th))
                    break
            else:
                break
        if len(poses) == n:
            return poses
        most = max(most, len(poses))
    raise ValueError(
        f"arena {arena.name!r}: its start region holds no {n} robots apart (at most {most} "
        f"found in {_SETS} tries; bodies are {2 * BODY_RADIUS_MM:g} mm across)"
    )


def shared_firmwares(
    arena: Arena,
    n: int,
    *,
    seed: int = 0,
    noise: bool = True,
    faults: FaultPlan | None = None,
) -> list[SimulatedFirmware]:
    """N firmwares over the robots of one shared engine, at start poses drawn apart."""
    poses = draw_apart(arena, n, start_generator(seed))
    seeds = [seed + k for k in range(n)]
    engine = Engine(arena, seeds, noise=noise, shared=True)
    for k, pose in enumerate(poses):
        engine.place(k, *pose)
    fws = [
        SimulatedFirmware(arena, seed=s, noise=noise, faults=faults,
                          robot=SimulatedKhepera(arena, engine=engine, index=k))
        for k, s in enumerate(seeds)
    ]  # fmt: skip
    # Each firmware's own start (its reset at birth) was drawn among the others' poses; the
    # poses drawn apart for the N together are the ones that count.
    for k, pose in enumerate(poses):
        engine.place(k, *pose)
    for fw in fws:
        fw.robot.clear_trajectory()
    return fws


def serve_shared(
    fws: list[SimulatedFirmware],
    *,
    baud: int | None = None,
    on_ready: Callable[[list[str]], None] = lambda paths: None,
    should_stop: Callable[[], bool] = lambda: False,
    wakeup_fds: list[int] | None = None,
    log: Callable[[str], None] = lambda text: None,
    links: list[Path] | None = None,
) -> None:
    """Serve each firmware on its own pty, one thread each, until ``should_stop()``
    (``links``: a stable symlink for each robot's pty, as ``serve_pty``'s ``link``).

    ``on_ready(paths)`` is called once, when every robot's device can be opened, with the
    paths in robot order.  A thread that fails stops them all, and the error is raised here.
    """
    from khepera_rt.sim.pty import serve_pty

    lock = threading.Lock()
    t0 = time.monotonic()
    paths: list[str | None] = [None] * len(fws)
    announced = threading.Event()
    failed: list[BaseException] = []
    ready_lock = threading.Lock()

    def stopping() -> bool:
        return bool(failed) or should_stop()

    def run(k: int) -> None:
        def ready(path: str) -> None:
            log(f"robot {k + 1} on {path}")
            with ready_lock:
                if paths[k] is None:
                    paths[k] = path
                    if all(p is not None for p in paths) and not announced.is_set():
                        announced.set()
                        on_ready([p for p in paths if p is not None])

        try:
            serve_pty(fws[k], baud=baud, on_ready=ready, should_stop=stopping,
                      wakeup_fd=None if wakeup_fds is None else wakeup_fds[k], log=log,
                      lock=lock, t0=t0, link=None if links is None else links[k])  # fmt: skip
        except BaseException as exc:  # handed to the caller; the others stop
            failed.append(exc)

    threads = [
        threading.Thread(target=run, args=(k,), name=f"sim-robot-{k + 1}", daemon=True)
        for k in range(len(fws))
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        # joined in short waits: the main thread must stay free to run a signal's handler
        while thread.is_alive():
            thread.join(0.1)
    if failed:
        raise failed[0]
