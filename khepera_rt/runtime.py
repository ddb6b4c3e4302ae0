"""The tick loop: read, reward, learn, act, publish - at absolute deadlines on one clock.

One asyncio loop runs :meth:`ControlLoop.run`.  Each tick:

1. ``N`` and ``O`` through the robot client (pipelined by the client);
2. the reward of the previous action from the reward detector;
3. on a goal: ``agent.end_episode(reward)``, the detector reset, and the robot put back at
   the start (the simulator's ``@RESET``; on a real robot, motors stopped and the operator
   asked to carry it back - see :class:`OperatorReset`); otherwise ``agent.step`` updates and
   chooses;
4. ``D,l,r`` for the chosen action (``[actions] mode = "speed"``, the paper's), or in
   position mode ``G,0,0`` and ``C,l,r``: a move of the distance the action's speeds cover in
   one tick, which the robot ends by itself (so a robot whose host dies goes at most one
   action further);
5. the sensors and state messages to the publisher (nothing at all with a
   :class:`NullPublisher`, so a fast run pays nothing for the bus).

Ticks are anchored to absolute deadlines ``t0 + k * period`` accumulated on the clock (no
drift from the tick's own duration).  A tick that starts a whole period or more late skips
the periods it missed - they are counted in :attr:`ControlLoop.missed_ticks` and published
as an ``overrun`` event - and is never run back-to-back to catch up: a late action is worse
than a missed one on a moving robot.

A tick whose readings did not arrive (any :class:`~khepera_rt.transport.LinkError`) is lost
for the learner: ``agent.interrupt()`` makes it forget the previous state and action, so no
transition is recorded across the gap and the reward seen on the next good tick is not
credited (the trace and the weights are kept); the fault is counted and published; the
motors are stopped after ``runtime.max_missed_ticks`` consecutive failures (retried until
acknowledged); and a vanished port (or a link failing that long) is reopened with jittered
exponential backoff.  Learning resumes where it was on the next good tick.

The runtime is the only module that knows about time: it is handed a :class:`Clock`.
:class:`RealClock` is the asyncio loop's monotonic clock; :class:`VirtualClock` jumps
straight to each deadline, so a ``--fast`` run is as fast as the learner and the simulator.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import math
import time
from collections.abc import Awaitable, Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import msgspec
import numpy as np

from khepera_rt import __version__, messages
from khepera_rt.config import Config
from khepera_rt.transport import LinkClosed, LinkError

log = logging.getLogger(__name__)

LATENESS_WINDOW = 4096
"""Ticks of lateness kept for the median / p99 of the status line and the summary."""


# --- clocks ---------------------------------------------------------------------------------


class Clock(Protocol):
    """Where the runtime's time comes from."""

    def now(self) -> float:
        """Seconds on this clock."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Return at clock time ``t`` (at once if ``t`` has passed)."""
        ...


class RealClock:
    """The running asyncio loop's monotonic clock (``loop.time()``).

    The loop's selector rounds every timeout up to a whole millisecond, which alone would make
    ticks start 0-1 ms late.  So ``sleep_until`` arms a ``call_at`` timer ``fine_s`` before
    the deadline and sleeps the last fraction of a millisecond with ``time.sleep`` (a
    nanosleep, precise to tens of microseconds).  The loop is blocked for at most ``fine_s``
    a tick, at a moment it has nothing to do (the previous tick is over, the next has not
    begun); ``fine_s=0`` turns this off.
    """

    def __init__(self, fine_s: float = 0.0012) -> None:
        if fine_s < 0:
            raise ValueError(f"fine_s must be >= 0, got {fine_s}")
        self.fine_s = fine_s
        self._loop: asyncio.AbstractEventLoop | None = None

    def _get_loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        return self._loop

    def now(self) -> float:
        return self._get_loop().time()

    async def sleep_until(self, t: float) -> None:
        loop = self._get_loop()
        early = t - self.fine_s
        if early > loop.time():
            done = loop.create_future()
            handle = loop.call_at(early, _set_done, done)
            try:
                await done
            finally:
                handle.cancel()
        rest = t - loop.time()
        if rest > 0:
            time.sleep(rest)


def _set_done(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)


class VirtualClock:
    """A clock that only moves when the runtime sleeps: ``sleep_until`` jumps to ``t``.

    Nothing waits in real time, so a simulated run goes as fast as the code.  It still
    yields to the event loop every :attr:`yield_every` sleeps so that signal handlers and
    the status line get a turn during a long ``--fast`` run.
    """

    yield_every = 64

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._sleeps = 0

    def now(self) -> float:
        return self._now

    async def sleep_until(self, t: float) -> None:
        if t > self._now:
            self._now = t
        self._sleeps += 1
        if self._sleeps % self.yield_every == 0:
            await asyncio.sleep(0)


# --- what the loop drives (the other rooms' objects, by the methods used here) --------------


class Readings(Protocol):
    proximity: Sequence[int]
    light: Sequence[int]


class Client(Protocol):
    async def read_sensors(self) -> Any: ...
    async def set_speed(self, left: int, right: int) -> None: ...
    async def move_by(self, left: int, right: int) -> None: ...
    async def stop_motors(self) -> bool: ...
    async def sim_reset(self) -> bool: ...
    async def reopen(self) -> None: ...


class Detector(Protocol):
    def assess(self, readings: Any, last_action: int | None) -> Any: ...
    def reset(self) -> None: ...
    def get_state(self) -> dict[str, Any]: ...
    def set_state(self, state: dict[str, Any]) -> None: ...


class Agent(Protocol):
    @property
    def n_states(self) -> int: ...
    @property
    def n_parted(self) -> int: ...

    def step(self, proximity: Sequence[int], light: Sequence[int], reward: float) -> Any: ...
    def end_episode(self, reward: float) -> None: ...
    def interrupt(self) -> None: ...
    def snapshot(self) -> messages.LearnerState: ...


# --- publishers -----------------------------------------------------------------------------


class Publisher(Protocol):
    """Where the loop's messages go; ``enabled`` False means build none at all."""

    enabled: bool

    def publish(self, message: msgspec.Struct) -> None:
        """Hand a message over without blocking (a congested bus drops it)."""
        ...

    def has_subscribers(self, kind: type[msgspec.Struct]) -> bool:
        """Whether anyone wants messages of ``kind`` now (what costs I/O is skipped if not)."""
        ...


class NullPublisher:
    """Publishes nothing; the loop then builds no per-tick messages."""

    enabled = False

    def publish(self, message: msgspec.Struct) -> None:
        del message

    def has_subscribers(self, kind: type[msgspec.Struct]) -> bool:
        del kind
        return False


class ListPublisher:
    """Keeps every message in :attr:`messages` (tests, and tools that read a run back)."""

    enabled = True

    def __init__(self) -> None:
        self.messages: list[msgspec.Struct] = []

    def publish(self, message: msgspec.Struct) -> None:
        self.messages.append(message)

    def has_subscribers(self, kind: type[msgspec.Struct]) -> bool:
        del kind
        return True


# --- robot reset after a goal ---------------------------------------------------------------


ResetRobot = Callable[[], Awaitable[bool]]
"""Puts the robot back at the start after a goal; True once it is there."""


class OperatorReset:
    """A real robot's reset after a goal: stop the motors and wait for the operator.

    The operator carries the robot back to the start and then presses Enter in the serve
    terminal or sends ``SIGUSR1`` to the serve process (``kill -USR1 <pid>``); serve wires
    both to :meth:`release`.  The wait ends early, returning False, when the run stops.
    """

    def __init__(self, client: Client, stop: asyncio.Event) -> None:
        self.client = client
        self.stop = stop
        self._released = asyncio.Event()
        self.waiting = False

    def release(self) -> None:
        """The robot is back at the start: learning goes on."""
        self._released.set()

    async def __call__(self) -> bool:
        try:
            await self.client.stop_motors()
        except LinkError as exc:
            log.warning("could not stop the motors after the goal: %s", exc)
        self._released.clear()
        self.waiting = True
        log.warning(
            "goal reached: put the robot back at the start, then press Enter "
            "(or send SIGUSR1 to this process)"
        )
        try:
            return await _wait_any(self._released, self.stop) is self._released
        finally:
            self.waiting = False


async def _wait_any(*events: asyncio.Event, timeout: float | None = None) -> asyncio.Event | None:
    """Wait for the first of ``events`` to be set; return it (None on timeout)."""
    for event in events:
        if event.is_set():
            return event
    waiters = {asyncio.ensure_future(e.wait()): e for e in events}
    try:
        done, _ = await asyncio.wait(waiters, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waiters:
            w.cancel()
    for w in done:
        return waiters[w]
    return None


# --- the loop -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LatenessStats:
    """Tick lateness over the last :data:`LATENESS_WINDOW` ticks (max: over the whole run)."""

    median: float
    p99: float
    max: float
    last: float


class ControlLoop:
    """The tick loop over a robot client, a reward detector, an agent, a publisher, a clock.

    Counters (all since the learner began; a resumed loop continues them):
    :attr:`steps` (ticks run), :attr:`total_reward`, :attr:`goals`, :attr:`collisions`,
    :attr:`missed_ticks` (periods skipped by overruns or spent reopening the port),
    :attr:`link_faults` (failed exchanges), :attr:`partitions`; and for this process only
    :attr:`readings_lost` (ticks the learner never saw) and :attr:`reopens`.
    """

    def __init__(
        self,
        client: Client,
        detector: Detector,
        agent: Agent,
        publisher: Publisher,
        clock: Clock,
        config: Config,
        *,
        speeds: Sequence[tuple[int, int]],
        rng: np.random.Generator,
        reset_robot: ResetRobot | None = None,
        sim_state: Callable[[], str] | None = None,
        group_means: Callable[[Sequence[int], Sequence[int]], list[float]] | None = None,
        backoff: Callable[[np.random.Generator, float, float], Iterator[float]] | None = None,
        run_id: str = "",
        on_step: Callable[[int], None] | None = None,
        moves: Sequence[tuple[int, int]] | None = None,
    ) -> None:
        self.client = client
        self.detector = detector
        self.agent = agent
        self.publisher = publisher
        self.clock = clock
        self.config = config
        self.robot_id = config.bus.robot_id
        self.period = config.runtime.tick_period
        self.speeds = [tuple(s) for s in speeds]
        self.moves = None if moves is None else [tuple(m) for m in moves]
        """Position mode: each action's wheel moves in pulses (None: speed mode, ``speeds``)."""
        self.rng = rng
        self.reset_robot: ResetRobot = reset_robot or client.sim_reset
        self.sim_state = sim_state
        self._group_means = group_means
        self._backoff = backoff or _default_backoff
        self.run_id = run_id
        self.on_step = on_step
        """Called after every tick with :attr:`steps` (serve's periodic checkpoints)."""
        self.after_action: Callable[[int, float], Awaitable[None]] | None = None
        """Awaited with (step, tick time) after a tick's action was sent and published, before
        the next tick (serve's true-pose poll of the simulator, every few ticks)."""
        self.before_tick: Callable[[], None] | None = None
        """Called at the start of every tick, before the readings (serve merges the other
        robots' shares here, so the learner never changes mid-step)."""
        self.after_goal: Callable[[], None] | None = None
        """Called on a goal tick once the learner has ended the episode (serve publishes the
        goal's credit to the other robots here: ``share.enabled``)."""
        # counters
        self.steps = 0
        self.total_reward = 0.0
        self.goals = 0
        self.collisions = 0
        self._in_contact = False
        """In contact on the last tick assessed (a collision event marks each new contact)."""
        self.missed_ticks = 0
        self.link_faults = 0
        self.partitions = 0
        self.reopens = 0
        self.readings_lost = 0
        """Ticks whose readings did not arrive (the learner did not see them)."""
        self.obstacle_penalties = 0
        """Ticks whose reward was the obstacle penalty (this process)."""
        self.turn_penalties = 0
        """Ticks whose reward was the turning penalty (this process)."""
        self.episode_steps = 0
        """Ticks since the current episode began (this process)."""
        self.last_episode_steps: int | None = None
        """Ticks of the last episode that ended in a goal (None before the first, here)."""
        # link and tick state
        self.link_ok = True
        self.motors_stopped_for_fault = False
        self.last_action: int | None = None
        self.lateness = 0.0
        self._lateness_window: collections.deque[float] = collections.deque(maxlen=LATENESS_WINDOW)
        self._lateness_max = 0.0
        self._consecutive_failures = 0
        self._deadline: float | None = None
        self._stop: asyncio.Event | None = None

    # -- restoring ---------------------------------------------------------------------------

    def restore_counters(self, snapshot: messages.WeightsSnapshot) -> None:
        """Continue the counters, the detector and the pending action of ``snapshot``.

        The learner is restored by whoever built :attr:`agent` (``restore_agent``), the
        simulator by whoever built it (``fw.set_state``); the clock by building the
        :class:`VirtualClock` at ``snapshot.clock_time``.
        """
        self.steps = snapshot.step
        self.total_reward = snapshot.total_reward
        self.goals = snapshot.goals
        self.collisions = snapshot.collisions
        self.missed_ticks = snapshot.missed_ticks
        self.link_faults = snapshot.link_faults
        self.last_action = None if snapshot.last_action < 0 else snapshot.last_action
        if snapshot.task_state:
            self.detector.set_state(dict(snapshot.task_state))

    def snapshot(self) -> messages.WeightsSnapshot:
        """Everything needed to continue this run exactly (learner, counters, detector,
        pending action, clock, and the in-process simulator when there is one)."""
        return messages.WeightsSnapshot(
            robot_id=self.robot_id,
            step=self.steps,
            time=self.clock.now(),
            total_reward=self.total_reward,
            goals=self.goals,
            collisions=self.collisions,
            learner=self.agent.snapshot(),
            package_version=__version__,
            run_id=self.run_id,
            task_state=dict(self.detector.get_state()),
            sim_state=self.sim_state() if self.sim_state is not None else "",
            clock_time=self.clock.now(),
            last_action=-1 if self.last_action is None else self.last_action,
            missed_ticks=self.missed_ticks,
            link_faults=self.link_faults,
        )

    # -- running -----------------------------------------------------------------------------

    async def run(self, steps: int | None = None, stop: asyncio.Event | None = None) -> None:
        """Run ``steps`` ticks (None: until ``stop`` is set).

        Returns with the motors as the last tick left them, so that a snapshot taken now
        continues the run exactly; call :meth:`shutdown` to stop them.  On an unhandled
        error the motors are stopped before the error propagates.
        """
        stop = stop if stop is not None else asyncio.Event()
        self._stop = stop
        clock = self.clock
        period = self.period
        weights_every = self.config.runtime.weights_every
        # A fresh run ticks at once; a resumed one one period after the snapshot's clock, the
        # same float sum as if it had never stopped.
        deadline = clock.now() if self.steps == 0 else clock.now() + period
        done = 0
        self._event("start", f"run {self.run_id}" if self.run_id else "")
        try:
            while not stop.is_set() and (steps is None or done < steps):
                await clock.sleep_until(deadline)
                if stop.is_set():
                    break
                now = clock.now()
                late = now - deadline
                if late >= period:
                    skipped = int(late // period)
                    self.missed_ticks += skipped
                    deadline += skipped * period
                    late = now - deadline
                    self._event(
                        "overrun",
                        f"{skipped} tick(s) skipped, {late + skipped * period:.4f} s late",
                    )
                self.lateness = late
                self._lateness_window.append(late)
                if late > self._lateness_max:
                    self._lateness_max = late
                self._deadline = deadline
                if self.before_tick is not None:
                    self.before_tick()
                reanchor = await self._tick(now, late)
                self.steps += 1
                self.episode_steps += 1
                done += 1
                if self.steps % weights_every == 0 and self.publisher.enabled:
                    # after the count: the snapshot is the state between this tick and the
                    # next, exactly what a resume continues from
                    self.publisher.publish(self.snapshot())
                if self.on_step is not None:
                    self.on_step(self.steps)
                deadline += period
                if reanchor:
                    # after an operator reset or a reopen, start a fresh schedule from now
                    deadline = max(deadline, clock.now())
        except BaseException as exc:
            if not isinstance(exc, asyncio.CancelledError):
                log.error("control loop failed: %r; stopping the motors", exc)
            await self.shutdown(reason=f"error: {exc!r}")
            raise

    async def shutdown(self, reason: str = "") -> bool:
        """Stop the motors (``D,0,0`` until acknowledged, a few tries) and publish ``stop``."""
        stopped = await self.stop_motors()
        self._event("stop", f"{reason}; motors {'stopped' if stopped else 'NOT confirmed stopped'}")
        return stopped

    async def stop_motors(self) -> bool:
        """``D,0,0`` until acknowledged (the client retries); True once it was."""
        # the client sends D,0,0 until acknowledged, a few times
        try:
            return bool(await self.client.stop_motors())
        except LinkError as exc:
            log.warning("stop motors failed: %s", exc)
            return False

    async def _tick(self, now: float, late: float) -> bool:
        """One tick; True when the schedule must restart from the clock's now."""
        client = self.client
        try:
            readings = await client.read_sensors()
        except LinkError as exc:
            self.readings_lost += 1
            return await self._tick_failed(exc, now)
        if not self.link_ok:
            self._link_regained(now)
        outcome = self.detector.assess(readings, self.last_action)
        reward = float(outcome.reward)
        self.total_reward += reward
        publishing = self.publisher.enabled
        kind = getattr(outcome, "kind", "")
        if kind == "obstacle":
            self.obstacle_penalties += 1
        elif kind == "turning":
            self.turn_penalties += 1
        if outcome.collision:
            self.collisions += 1
            if publishing and not self._in_contact:
                # one event a contact, when it begins: a robot pressing a wall is in contact
                # for many ticks (the counter counts those), and an event a tick floods the bus
                self._event("collision", f"contact began; reward {reward:g}")
        self._in_contact = bool(outcome.collision)
        if outcome.goal:
            return await self._goal(readings, reward, now, late)
        agent = self.agent
        decision = agent.step(readings.proximity, readings.light, reward)
        action = decision.action
        if decision.parted:
            self.partitions += 1
            if publishing:
                # the new state is the last one added; it was parted off the base state of the
                # previous state (decision.state is where the robot is now)
                new = agent.n_states - 1
                parents = getattr(agent, "parent", None)
                origin = f" from state {parents[new]}" if parents is not None else ""
                self._event("partition", f"state {new} parted{origin}")
        try:
            if self.moves is None:
                left, right = self.speeds[action]
                await client.set_speed(left, right)
            else:
                left, right = self.moves[action]
                await client.move_by(left, right)
        except LinkError as exc:
            # the chosen action never reached the wheels: nothing may be credited to it
            agent.interrupt()
            return await self._tick_failed(exc, now)
        self.last_action = action
        if publishing:
            self._publish_tick(
                readings,
                now,
                late,
                reward,
                decision.base_state,
                decision.state,
                action,
                list(decision.group_means),
            )
        if self.after_action is not None:
            await self.after_action(self.steps, now)
        return False

    async def _goal(self, readings: Any, reward: float, now: float, late: float) -> bool:
        self.goals += 1
        # the goal tick ends the episode and is counted in it; the count after this tick
        # (run's "episode_steps += 1") then starts the next episode at 0
        self.last_episode_steps = self.episode_steps + 1
        self.episode_steps = -1
        self.agent.end_episode(reward)
        if self.after_goal is not None:
            self.after_goal()
        self.detector.reset()
        self.last_action = None
        if self.publisher.enabled:
            means = (
                self._group_means(readings.proximity, readings.light) if self._group_means else []
            )
            # no action on a goal tick: base state, state and action are -1
            self._publish_tick(readings, now, late, reward, -1, -1, -1, means)
            self._event("goal", f"goal {self.goals}, reward {reward:g}")
        try:
            placed = await self.reset_robot()
        except LinkError as exc:
            await self._tick_failed(exc, now)
            return True
        forget = getattr(self.client, "forget_readings", None)
        if forget is not None:
            # the robot is back at the start: the goal's readings say nothing of its next ones
            forget()
        stopping = self._stop is not None and self._stop.is_set()
        if not placed and not stopping:
            self._event("link_fault", "robot reset after the goal not acknowledged")
            self.link_faults += 1
        return True

    def _publish_tick(
        self, readings: Any, now: float, late: float, reward: float,
        base_state: int, state: int, action: int, group_means: list[float],
    ) -> None:  # fmt: skip
        pub = self.publisher
        robot_id = self.robot_id
        pub.publish(
            messages.SensorSnapshot(
                robot_id=robot_id, step=self.steps, time=now,
                proximity=list(readings.proximity), light=list(readings.light),
                group_means=group_means,
            )
        )  # fmt: skip
        agent = self.agent
        pub.publish(
            messages.StateSnapshot(
                robot_id=robot_id, step=self.steps, time=now, base_state=base_state,
                state=state, action=action, reward=reward, total_reward=self.total_reward,
                goals=self.goals, collisions=self.collisions, n_states=agent.n_states,
                n_parted=agent.n_parted, lateness=late, missed_ticks=self.missed_ticks,
                link_ok=self.link_ok, obstacle_penalties=self.obstacle_penalties,
                turn_penalties=self.turn_penalties, episode_steps=self.episode_steps + 1,
                last_episode_steps=-1 if self.last_episode_steps is None
                else self.last_episode_steps,
            )
        )  # fmt: skip

    async def _tick_failed(self, exc: LinkError, now: float) -> bool:
        self.link_faults += 1
        self._consecutive_failures += 1
        self.agent.interrupt()
        self.last_action = None
        kind = getattr(exc, "kind", "link")
        self._event("link_fault", f"{kind}: {exc}")
        if self.link_ok:
            self.link_ok = False
            log.warning("link lost: %s: %s", kind, exc)
            self._event("link_lost", f"{kind}: {exc}")
        limit = self.config.runtime.max_missed_ticks
        failing_long = self._consecutive_failures >= limit
        if failing_long and not self.motors_stopped_for_fault:
            stopped = await self.stop_motors()
            # not acknowledged: try again on the next failed tick, and after a reopen
            self.motors_stopped_for_fault = stopped
            self._event(
                "motors_stopped",
                f"after {self._consecutive_failures} failed ticks"
                + ("" if stopped else " (not acknowledged)"),
            )
        if isinstance(exc, LinkClosed) or (
            failing_long and self._consecutive_failures % limit == 0
        ):
            await self._reopen()
            return True
        return False

    def _link_regained(self, now: float) -> None:
        log.warning("link regained after %d failed tick(s)", self._consecutive_failures)
        self._event("link_regained", f"after {self._consecutive_failures} failed tick(s)")
        self.link_ok = True
        self._consecutive_failures = 0
        self.motors_stopped_for_fault = False

    async def _reopen(self) -> None:
        """Reopen the port with jittered exponential backoff until it opens or the run stops."""
        serial = self.config.serial
        started = self.clock.now()
        for delay in self._backoff(self.rng, serial.reopen_backoff_min, serial.reopen_backoff_max):
            if await self._pause(delay):
                return
            self.reopens += 1
            try:
                await self.client.reopen()
            except LinkError as exc:
                # a warning, not info: a device that stays gone shows up in serve's log (the
                # bus has already had the link_lost event; reopen attempts are not ticks, so
                # they are not link_fault events)
                log.warning("reopen failed: %s: %s", getattr(exc, "kind", "link"), exc)
                continue
            log.warning("port reopened after %.2f s", self.clock.now() - started)
            if not self.motors_stopped_for_fault:
                # the first thing on a fresh link: the wheels stop until a good tick
                self.motors_stopped_for_fault = await self.stop_motors()
            break
        # the periods spent reopening ran no tick
        self.missed_ticks += int((self.clock.now() - started) // self.period)

    async def _pause(self, delay: float) -> bool:
        """Wait ``delay`` s on the clock; True if the run was stopped meanwhile."""
        stop = self._stop
        if isinstance(self.clock, VirtualClock) or stop is None:
            await self.clock.sleep_until(self.clock.now() + delay)
            return stop is not None and stop.is_set()
        return await _wait_any(stop, timeout=delay) is stop

    # -- events and stats --------------------------------------------------------------------

    def _event(self, kind: str, detail: str = "") -> None:
        if not self.publisher.enabled:
            return
        self.publisher.publish(
            messages.Event(
                robot_id=self.robot_id,
                step=self.steps,
                time=self.clock.now(),
                kind=kind,  # type: ignore[arg-type]
                detail=detail,
            )
        )

    def publish_event(self, kind: str, detail: str = "") -> None:
        """Publish an event from outside the loop (serve's ``resumed``, a client fault)."""
        self._event(kind, detail)

    def lateness_stats(self) -> LatenessStats:
        window = self._lateness_window
        if not window:
            return LatenessStats(0.0, 0.0, 0.0, 0.0)
        arr = np.fromiter(window, dtype=float, count=len(window))
        return LatenessStats(
            median=float(np.median(arr)),
            p99=float(np.percentile(arr, 99)),
            max=self._lateness_max,
            last=self.lateness,
        )

    def states_entered(self) -> int:
        """States the learner has actually used: base states entered at least once plus
        parted states (:attr:`agent`'s ``n_states`` is the table's size, entered or not)."""
        visits = getattr(self.agent, "visits", None)
        n_base = getattr(self.agent, "n_base_states", None)
        if visits is None or n_base is None:
            return int(self.agent.n_states)
        return int((visits[:n_base] > 0).sum()) + int(self.agent.n_parted)

    def summary(self) -> dict[str, Any]:
        """The final summary: what ``serve`` prints and writes with ``--summary``."""
        stats = self.lateness_stats()
        return {
            "robot_id": self.robot_id,
            "steps": self.steps,
            "total_reward": self.total_reward,
            "goals": self.goals,
            "collisions": self.collisions,
            "states": self.agent.n_states,
            "states_entered": self.states_entered(),
            "parted_states": self.agent.n_parted,
            "last_episode_steps": self.last_episode_steps,
            "obstacle_penalties": self.obstacle_penalties,
            "turn_penalties": self.turn_penalties,
            "partitions": self.partitions,
            "missed_ticks": self.missed_ticks,
            "link_faults": self.link_faults,
            "reopens": self.reopens,
            "lateness_median_s": stats.median,
            "lateness_p99_s": stats.p99,
            "lateness_max_s": stats.max,
        }


def _default_backoff(rng: np.random.Generator, min_s: float, max_s: float) -> Iterator[float]:
    """Full-jitter exponential backoff (used when the client module gives none)."""
    attempt = 0
    while True:
        cap = min(max_s, min_s * math.pow(2.0, attempt))
        yield float(rng.uniform(min_s, max(cap, min_s)))
        attempt = min(attempt + 1, 62)


def sim_state_of(firmware: Any) -> Callable[[], str]:
    """The ``sim_state`` hook for an in-process simulated firmware."""
    return lambda: json.dumps(firmware.get_state())


# --- building a loop ------------------------------------------------------------------------


def seeds(seed: int) -> tuple[int, np.random.Generator, np.random.Generator]:
    """Independent streams of one run seed: (simulator seed, learner rng, runtime rng).

    Spawned from one ``SeedSequence`` so that the simulator's noise, the learner's choices and
    the backoff jitter never share numbers, and a run is fixed by ``runtime.seed`` alone.
    """
    root = np.random.SeedSequence(seed)
    sim_ss, learner_ss, runtime_ss = root.spawn(3)
    sim_seed = int(sim_ss.generate_state(1, dtype=np.uint32)[0])
    return sim_seed, np.random.default_rng(learner_ss), np.random.default_rng(runtime_ss)


def _warn_learner_differences(config: Config, state: messages.LearnerState) -> None:
    """A resumed learner keeps the parameters it learned with: say which ones the config
    would have changed, so that a resume with other flags is never a silent surprise."""
    wanted = msgspec.to_builtins(config.learner)
    differ = [
        f"{name}={state.params[name]!r} (config: {value!r})"
        for name, value in wanted.items()
        if name in state.params and state.params[name] != value
    ]
    if differ:
        log.warning(
            "resumed learner keeps the parameters it was trained with: %s", ", ".join(differ)
        )


def build_loop(
    config: Config,
    client: Any,
    *,
    clock: Clock,
    publisher: Publisher | None = None,
    resume: messages.WeightsSnapshot | None = None,
    sim_state: Callable[[], str] | None = None,
    reset_robot: ResetRobot | None = None,
    run_id: str = "",
) -> ControlLoop:
    """A :class:`ControlLoop` over ``client`` with the learner, reward detector and action
    table of ``config`` - or, with ``resume``, the learner and counters of that snapshot."""
    from khepera_rt.client import action_moves, action_speeds, backoff_delays, reading_check
    from khepera_rt.learn.agent import make_agent, restore_agent
    from khepera_rt.task import RewardDetector

    _, learner_rng, runtime_rng = seeds(config.runtime.seed)
    if hasattr(client, "reading_check"):
        # the plausibility check of the readings is the link's, set from [serial]
        client.reading_check = reading_check(config.serial)
    actions = config.actions
    moves = None
    if actions.mode == "position":
        moves = action_moves(actions, config.runtime.tick_period)
        client.position_profile = (actions.position_max_speed, actions.position_acceleration)
    if resume is not None:
        _warn_learner_differences(config, resume.learner)
    agent = restore_agent(resume.learner) if resume else make_agent(config.learner, learner_rng)
    encoding = getattr(agent, "encoding", None)
    loop = ControlLoop(
        client,
        RewardDetector(config.reward),
        agent,
        publisher or NullPublisher(),
        clock,
        config,
        speeds=action_speeds(config.actions),
        rng=runtime_rng,
        reset_robot=reset_robot,
        sim_state=sim_state,
        group_means=(lambda p, q: list(encoding.group_means(p, q))) if encoding else None,
        backoff=backoff_delays,
        run_id=run_id,
        moves=moves,
    )
    if resume is not None:
        loop.restore_counters(resume)
    return loop


async def build_fast_loop(
    config: Config,
    *,
    publisher: Publisher | None = None,
    resume: messages.WeightsSnapshot | None = None,
    faults: Any = None,
    run_id: str = "",
) -> tuple[ControlLoop, Any]:
    """The in-process simulated robot on a :class:`VirtualClock`, its client opened, and a
    loop over it: ``serve --fast`` and the experiment run exactly this.

    With ``resume`` the simulator, the clock, the learner and the counters continue from the
    snapshot, so N ticks + resume + M ticks equals N + M ticks.  Returns (loop, firmware).
    """
    from khepera_rt.client import RobotClient
    from khepera_rt.sim.firmware import make_firmware
    from khepera_rt.transport import InProcessTransport

    sim_seed, _, _ = seeds(config.runtime.seed)
    firmware = make_firmware(
        arena=config.sim.arena, seed=sim_seed, noise=config.sim.noise, faults=faults
    )
    if resume is not None and resume.sim_state:
        firmware.set_state(json.loads(resume.sim_state))
    clock = VirtualClock(resume.clock_time if resume is not None else 0.0)
    client = RobotClient(
        InProcessTransport(firmware, clock.now), reply_timeout=config.serial.reply_timeout
    )
    await client.open()
    loop = build_loop(
        config, client, clock=clock, publisher=publisher, resume=resume,
        sim_state=sim_state_of(firmware), run_id=run_id,
    )  # fmt: skip
    return loop, firmware
