"""The async robot client: the Khepera protocol over a :class:`~khepera_rt.transport.Transport`.

One exchange is: write the requests of a tick in one go (pipelined, e.g. ``N`` and ``O``
together), then read until every reply has come back, matching them first-in first-out by
their letter.  Anything else is a fault of that exchange and raises a :class:`LinkError`
whose ``kind`` names it:

=====================  =====================================================================
kind                   what came back
=====================  =====================================================================
``junk``               a line that is no reply (noise), or a reply with the wrong letter
``truncated``          a reply with too few/many values or cut off mid-line
``protocol_error``     ``z,Protocol error`` (the robot refused the arguments)
``command_not_found``  ``Command not found`` (the robot did not know the letter)
``banner``             the reset banner in mid-run (the robot rebooted; its motors stopped)
``timeout``            no complete reply within ``reply_timeout`` (:class:`ReplyTimeout`); what
                       has come when the client looks counts, even if it looks late
``closed``             the device vanished or is not open (:class:`LinkClosed`)
``out_of_range``       a reading outside its sensor range (proximity 0..1023, light 0..512)
``implausible``        a reading that failed the plausibility check twice (see below)
=====================  =====================================================================

After a fault the client *drains*: it drops what it has buffered and reads and discards
until the line has been quiet for a moment (bounded), so a late reply to a failed exchange
can never be taken for the answer to the next one; the codec then resynchronises on the
next line boundary.  (The protocol has no sequence numbers: a robot that answers later
than the reply timeout plus the quiet period cannot be told from a prompt one; such a late
reply shows up as a letter mismatch, a fault, unless a whole tick's replies come late.)
Every fault is counted in :attr:`RobotClient.health` and reported to
``on_fault(kind, message)``.  The caller (the runtime's tick loop) decides what a fault
means for the tick: the learner never sees readings from a failed exchange.

The protocol has no checksum, so a reply can parse and still be wrong: cut inside its last
number with its line end kept, ``500`` arrives as ``5``.  With a :class:`ReadingCheck`
(:attr:`RobotClient.reading_check`; the runtime sets it from ``[serial]``) a reading that
falls further than a sensor can between two ticks is read once more before it is used: the
second reading is used when it passes the check; when it fails too the tick fails as
``implausible`` (a lost tick: the learner sees neither reading, and no transition or reward
crosses the gap).  With nothing to check against (after an open, a failed check or a goal's
reset) the sensors are read twice and used only if the two agree, so a real fall costs one
lost tick and a wrong reading is never handed out unless two cut the same way.

Actions reach the wheels in one of two modes (``[actions] mode``): speed mode sends ``D,l,r``
(:meth:`RobotClient.set_speed`), which the robot holds until told otherwise - also when its
host is gone; position mode sends ``G,0,0`` and ``C,l,r`` (:meth:`RobotClient.move_by`), a
move of one action's distance that the robot's motion controller ends by itself, preceded by
the profile ``J`` after an open or a failed exchange (a reset robot is back at its default
profile).

Also here: the action tables (:func:`action_speeds`, :func:`action_moves`), jittered
exponential backoff for reopening a lost port (:func:`backoff_delays`) and the serial budget check
(:func:`check_serial_budget`): one tick's requests and replies must fit in the tick period
at the configured baud.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from khepera_rt.config import ActionConfig, SerialConfig
from khepera_rt.protocol import (
    COMMAND_NOT_FOUND,
    REPLY_ARITY,
    SPEED_LIMIT,
    Banner,
    ErrorReply,
    HostCodec,
    HostEvent,
    Junk,
    Reply,
)
from khepera_rt.transport import LinkClosed, LinkError, Transport

__all__ = [
    "ACTION_NAMES",
    "ACTION_SPEEDS",
    "BAUD_RATES",
    "FAULT_KINDS",
    "LIGHT_RANGE",
    "N_SENSORS",
    "PROXIMITY_RANGE",
    "BadReply",
    "LinkClosed",
    "LinkError",
    "LinkHealth",
    "ReadingCheck",
    "Readings",
    "ReplyTimeout",
    "RobotClient",
    "SerialBudget",
    "action_moves",
    "action_speeds",
    "backoff_delays",
    "check_serial_budget",
    "reading_check",
    "serial_budget",
    "tick_chars",
    "tick_wire_time",
]

PROXIMITY_RANGE: Final = (0, 1023)
"""Valid proximity readings (10-bit A/D; higher is nearer)."""
LIGHT_RANGE: Final = (0, 512)
"""Valid ambient light readings (the paper: 0..512; about 500 in the dark, lower is brighter)."""
N_SENSORS: Final = 8

FAULT_KINDS: Final = (
    "junk",
    "truncated",
    "protocol_error",
    "command_not_found",
    "timeout",
    "banner",
    "closed",
    "out_of_range",
    "implausible",
)


class ReplyTimeout(LinkError):
    """No complete reply within the reply timeout."""

    kind = "timeout"


class BadReply(LinkError):
    """Something other than the expected reply came back (see the module table for kinds)."""


@dataclass(frozen=True, slots=True)
class Readings:
    """One tick's sensor readings: 8 proximity (0..1023) and 8 ambient light (0..512)."""

    proximity: tuple[int, ...]
    light: tuple[int, ...]

    def __post_init__(self) -> None:
        for name, values, (lo, hi) in (
            ("proximity", self.proximity, PROXIMITY_RANGE),
            ("light", self.light, LIGHT_RANGE),
        ):
            if len(values) != N_SENSORS:
                raise ValueError(f"{name}: expected {N_SENSORS} readings, got {len(values)}")
            for i, v in enumerate(values):
                if not isinstance(v, int) or isinstance(v, bool):
                    raise ValueError(f"{name}[{i}] = {v!r} is not an integer")
                if not lo <= v <= hi:
                    raise ValueError(f"{name}[{i}] = {v} is outside [{lo}, {hi}]")


@dataclass(frozen=True, slots=True)
class ReadingCheck:
    """When a reading that parsed is read again before use: a fall no sensor makes in a tick.

    A light reading is suspect when it is below ``(1 - light_fall)`` times its value in the
    last good reading; a proximity reading when it was at least ``proximity_from`` there and
    is now below ``(1 - proximity_fall)`` times it.  A fall fraction of 0 turns that kind's
    check off.  Only falls are checked: a lost digit divides a number by 10 or more, and a
    reading that rose is no cut one.
    """

    light_fall: float = 0.8
    proximity_fall: float = 0.0
    proximity_from: int = 400

    def __post_init__(self) -> None:
        for name in ("light_fall", "proximity_fall"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"reading check: {name} must be in [0, 1), got {value}")

    @property
    def enabled(self) -> bool:
        return self.light_fall > 0 or self.proximity_fall > 0

    def suspect(self, last: Readings, new: Readings) -> str | None:
        """What makes ``new`` implausible after ``last`` (``"light[7] 500 -> 5"``), or None."""
        if self.light_fall > 0:
            keep = 1.0 - self.light_fall
            for i, (before, now) in enumerate(zip(last.light, new.light, strict=True)):
                if now < keep * before:
                    return f"light[{i}] {before} -> {now}"
        if self.proximity_fall > 0:
            keep = 1.0 - self.proximity_fall
            floor = self.proximity_from
            for i, (before, now) in enumerate(zip(last.proximity, new.proximity, strict=True)):
                if before >= floor and now < keep * before:
                    return f"proximity[{i}] {before} -> {now}"
        return None


@dataclass
class LinkHealth:
    """Fault counters of one client; ``ok`` while the last exchange succeeded."""

    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FAULT_KINDS, 0))
    consecutive_failures: int = 0
    reopens: int = 0
    exchanges: int = 0
    """Exchanges that succeeded, in total."""
    last_error: str = ""
    rereads: int = 0
    """Readings read a second time because the first failed the plausibility check."""
    rereads_corrected: int = 0
    """Re-reads that passed it: the first reading was wrong, the second was used."""
    confirm_reads: int = 0
    """Second readings taken with no last good reading to check against (after an open, a
    goal's reset or a failed check), to be compared with the first."""

    @property
    def ok(self) -> bool:
        return self.consecutive_failures == 0

    @property
    def faults(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "counts": dict(self.counts),
            "faults": self.faults,
            "consecutive_failures": self.consecutive_failures,
            "reopens": self.reopens,
            "exchanges": self.exchanges,
            "last_error": self.last_error,
            "rereads": self.rereads,
            "rereads_corrected": self.rereads_corrected,
            "confirm_reads": self.confirm_reads,
        }


# How long the line must stay silent before a drain (after a fault) or the open flush ends,
# and the most either may take: a banner is ~80 characters, 23 ms at 38400 baud.
_QUIET_S: Final = 0.02
_FLUSH_CAP_S: Final = 0.25


def _junk_kind(junk: Junk) -> str:
    # A line that starts like a reply ("n,12,3" or "o...") but does not parse is a reply
    # cut short or run into the next one; anything else is noise.
    line = junk.line
    letter = line[:1].decode("ascii", "replace")
    if letter in REPLY_ARITY and (len(line) == 1 or line[1:2] == b","):
        return "truncated"
    return "junk"


class RobotClient:
    """The Khepera protocol over a transport: sensors, motors, and the simulator's extras.

    Not safe for concurrent use: one exchange at a time (the tick loop is sequential).
    """

    def __init__(
        self,
        transport: Transport,
        *,
        reply_timeout: float = 0.05,
        on_fault: Callable[[str, str], None] | None = None,
    ) -> None:
        if not reply_timeout > 0:
            raise ValueError(f"reply_timeout: must be > 0 s, got {reply_timeout}")
        self.transport = transport
        self.reply_timeout = reply_timeout
        self.on_fault = on_fault
        self.health = LinkHealth()
        self._codec = HostCodec()
        self._events: list[HostEvent] = []
        self._needs_drain = False
        self._banner_in_drain: str | None = None
        """A reset banner seen while draining after a fault: the next exchange reports it."""
        self._banner_reported = False
        """The fault being drained was itself the banner: its other lines are not a second."""
        self.position_profile: tuple[int, int] | None = None
        """Position mode's (top speed, acceleration) for ``J`` (None: the robot's own)."""
        self._profile_due = True
        """Send ``J`` before the next move: after an open or a failed exchange, the robot
        may have reset to its default profile."""
        self.reading_check: ReadingCheck | None = None
        """The plausibility check of :meth:`read_sensors` (None: every reading that parses)."""
        self._last_good: Readings | None = None
        """The reading the check compares with: the last one handed out; None after an open,
        a failed check or :meth:`forget_readings`."""

    # --- opening and closing --------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self.transport.is_open

    async def open(self) -> None:
        """Open the transport and flush stale input, including a reset banner."""
        try:
            await self.transport.open()
        except LinkError as exc:
            self._fault(exc)
            raise
        await self._flush(_QUIET_S, _FLUSH_CAP_S)
        self._banner_in_drain = None  # a banner at open is expected: the robot was reset
        self._last_good = None
        self._profile_due = True

    async def close(self) -> None:
        self._codec.reset()
        self._events.clear()
        await self.transport.close()

    async def reopen(self) -> None:
        """Close and open again (the caller waits between attempts: :func:`backoff_delays`)."""
        self.health.reopens += 1
        await self.close()
        await self.open()

    # --- commands -------------------------------------------------------------------------

    async def read_sensors(self) -> Readings:
        """Proximity and light, pipelined: ``N`` and ``O`` written together, both replies read.

        With a :attr:`reading_check` (see the module docstring): a reading that fails it
        against the last good reading is read once more, and the second is used if it passes;
        if it fails too, :class:`BadReply` ``implausible`` (the tick is lost).  With no last
        good reading (after an open, a failed check or :meth:`forget_readings`) the sensors
        are read twice and the second is used only if the two agree.
        """
        readings = await self._read_once()
        check, last = self.reading_check, self._last_good
        if check is None:
            return readings
        health = self.health
        if last is None:
            health.confirm_reads += 1
            again = await self._read_once()
            why = check.suspect(readings, again) or check.suspect(again, readings)
            if why is not None:
                raise self._implausible(f"two readings disagree: {why}")
            self._last_good = again
            return again
        first = check.suspect(last, readings)
        if first is None:
            self._last_good = readings
            return readings
        health.rereads += 1
        again = await self._read_once()
        second = check.suspect(last, again)
        if second is not None:
            raise self._implausible(f"{first}, then {second}")
        health.rereads_corrected += 1  # the first reading was off, this one is in line
        self._last_good = again
        return again

    def _implausible(self, why: str) -> LinkError:
        # Both replies parsed: the line itself is fine, so no drain.  Neither reading is kept
        # to check the next against (either may be the wrong one): the next tick reads twice
        # and uses a reading only if the two agree, so a real fall costs one lost tick.
        self._last_good = None
        exc = BadReply(f"reading failed the plausibility check twice: {why}", "implausible")
        self._fault(exc)
        return exc

    def forget_readings(self) -> None:
        """The robot is somewhere else now (put back at the start after a goal): check its
        next reading against a second one, not against the last good reading."""
        self._last_good = None

    async def _read_once(self) -> Readings:
        n, o = await self._exchange(b"N\nO\n", ("N", "O"))
        try:
            readings = Readings(tuple(n.values), tuple(o.values))  # type: ignore[arg-type]
        except ValueError as exc:
            raise self._failed(BadReply(f"reading rejected: {exc}", "out_of_range")) from None
        self._succeeded()
        return readings

    async def set_speed(self, left: int, right: int) -> None:
        """``D,l,r`` and wait for its ``d``; speeds in pulses per 10 ms, -127..127."""
        for name, v in (("left", left), ("right", right)):
            if not -SPEED_LIMIT <= v <= SPEED_LIMIT:
                raise ValueError(f"{name} wheel speed {v} is outside [-127, 127]")
        await self._exchange(self._codec.request("D", left, right), ("D",))
        self._succeeded()

    async def move_by(self, left: int, right: int) -> None:
        """Position mode: move each wheel by this many pulses from where it is now (``G,0,0``
        then ``C,left,right``, both acknowledged); the robot's motion controller accelerates,
        brakes and stops at the target by itself.  ``J`` with :attr:`position_profile` goes
        first after an open or a failed exchange.  At most +-(2**23 - 2) pulses a wheel."""
        limit = 2**23 - 2
        for name, v in (("left", left), ("right", right)):
            if not -limit <= v <= limit:
                raise ValueError(f"{name} wheel move {v} is outside [{-limit}, {limit}]")
        request = self._codec.request("G", 0, 0) + self._codec.request("C", left, right)
        expected: tuple[str, ...] = ("G", "C")
        profile = self.position_profile
        if profile is not None and self._profile_due:
            speed, acc = profile
            request = self._codec.request("J", speed, acc, speed, acc) + request
            expected = ("J", *expected)
        await self._exchange(request, expected)
        self._profile_due = False
        self._succeeded()

    async def read_version(self) -> tuple[int | float, ...]:
        """``B``: the BIOS and protocol versions (``b,5.02,5.01`` on a Khepera II)."""
        (reply,) = await self._exchange(self._codec.request("B"), ("B",))
        self._succeeded()
        return reply.values

    async def read_speed(self) -> tuple[int, int]:
        """``E``: the (left, right) wheel speeds the robot holds now, pulses per 10 ms."""
        return await self._read_pair("E")

    async def read_position(self) -> tuple[int, int]:
        """``H``: the (left, right) position counters, pulses (32-bit)."""
        return await self._read_pair("H")

    async def _read_pair(self, command: str) -> tuple[int, int]:
        (reply,) = await self._exchange(self._codec.request(command), (command,))
        left, right = reply.values
        if not isinstance(left, int) or not isinstance(right, int):
            raise self._failed(
                BadReply(f"{command.lower()!r} reply {reply.values} is not two integers", "junk")
            )
        self._succeeded()
        return left, right

    async def stop_motors(self, attempts: int = 3) -> bool:
        """Send ``D,0,0`` until acknowledged, at most ``attempts`` times; True once acked."""
        for _ in range(max(attempts, 1)):
            if not self.transport.is_open:
                return False
            try:
                await self.set_speed(0, 0)
            except LinkClosed:
                return False
            except LinkError:
                continue
            return True
        return False

    async def sim_reset(self) -> bool:
        """Put the simulated robot back at its start; False on a real robot (it answers
        ``Command not found``: the operator must carry the robot back)."""
        return await self._sim_command("@RESET") is not None

    async def sim_pose(self) -> tuple[int, int, int] | None:
        """The simulated robot's pose as the simulator reports it (``@POSE``); None on a
        real robot."""
        reply = await self._sim_command("@POSE")
        if reply is None:
            return None
        x, y, heading = (int(v) for v in reply.values)
        return x, y, heading

    async def sim_place(self, x_mm: float, y_mm: float, heading_deg: float) -> bool:
        """Put the simulated robot down at a pose, wheels stopped (``@PLACE``), as a hand
        would; False on a real robot.  A spot inside a wall is refused (``protocol_error``)."""
        args = (round(x_mm), round(y_mm), round(heading_deg * 1000))
        return await self._sim_command("@PLACE", *args) is not None

    async def _sim_command(self, command: str, *args: int) -> Reply | None:
        request = self._codec.request(command, *args)
        replies = await self._exchange(request, (command,), unknown_ok=True)
        self._succeeded()
        # a real robot answers Command not found: an expected answer, not a link fault
        return replies[0] if replies else None

    # --- the exchange ---------------------------------------------------------------------

    async def _exchange(
        self, request: bytes, expected: Sequence[str], *, unknown_ok: bool = False
    ) -> list[Reply]:
        """Write ``request``, then collect one reply per ``expected`` command, in order.

        ``unknown_ok``: a single request the robot may not know; ``Command not found`` in
        place of its reply returns ``[]`` instead of failing.
        """
        if self._needs_drain:
            # the last exchange failed (or was cancelled): its late replies may still be on
            # their way, and must not be taken for the answers to this one
            await self.drain()
            if self._banner_in_drain is not None:
                # the robot reset while the line was drained (its speeds and counters are
                # zero now): that is a fault of its own, never to be swallowed by the drain
                line, self._banner_in_drain = self._banner_in_drain, None
                raise self._failed(
                    BadReply(f"the robot printed its reset banner {line!r}", "banner")
                )
        self._events.clear()
        self._needs_drain = True  # until this exchange completes cleanly
        try:
            await self.transport.write(request)
        except LinkError as exc:
            raise self._failed(exc) from None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.reply_timeout
        looked_late = False
        replies: list[Reply] = []
        while len(replies) < len(expected):
            while self._events and len(replies) < len(expected):
                event = self._events.pop(0)
                want = expected[len(replies)]
                if isinstance(event, Reply) and event.command == want:
                    replies.append(event)
                    continue
                if unknown_ok and event == ErrorReply(COMMAND_NOT_FOUND):
                    self._events.clear()
                    self._needs_drain = False
                    return []
                raise self._failed(self._unexpected(event, want))
            if len(replies) == len(expected):
                break
            remaining = deadline - loop.time()
            if remaining <= 0:
                # Past the deadline the transport gets one more look, without waiting: a reply
                # that is here when this host looks (late: it was descheduled, or its loop was
                # busy) was not late itself, and calling it a timeout made results depend on
                # the machine's load.  One look only, so a stream of bytes cannot hold it.
                if looked_late:
                    raise self._failed(self._timed_out(expected[len(replies) :]))
                looked_late, remaining = True, 0.0
            try:
                data = await self.transport.read(remaining)
            except LinkError as exc:
                raise self._failed(exc) from None
            if not data:
                raise self._failed(self._timed_out(expected[len(replies) :]))
            self._events.extend(self._codec.receive(data))
        if self._events:
            # more lines than we asked for: noise after the replies.  The replies stand, but
            # the extra lines are a fault of the link, counted; the next exchange drains.
            extra = self._events.pop(0)
            self._events.clear()
            self._count(self._unexpected(extra, None))
        else:
            self._needs_drain = False
        return replies

    def _timed_out(self, missing: Sequence[str]) -> LinkError:
        names = ", ".join(missing)
        if self._codec.pending:
            # part of a line came and then nothing: a reply cut short
            return BadReply(f"reply to {names} cut off mid-line", "truncated")
        return ReplyTimeout(f"no reply to {names} within {self.reply_timeout * 1000:.0f} ms")

    @staticmethod
    def _unexpected(event: HostEvent, want: str | None) -> LinkError:
        expect = f"expected {want.lower()!r}" if want else "after the replies"
        if isinstance(event, ErrorReply):
            kind = "command_not_found" if event.message == COMMAND_NOT_FOUND else "protocol_error"
            return BadReply(f"{expect}, the robot answered {event.message!r}", kind)
        if isinstance(event, Banner):
            return BadReply(f"{expect}, got the reset banner {event.line!r}", "banner")
        if isinstance(event, Junk):
            return BadReply(f"{expect}, got {event.line[:40]!r}: {event.reason}", _junk_kind(event))
        return BadReply(f"{expect}, got a {event.command.lower()!r} reply", "junk")

    def _count(self, exc: LinkError) -> None:
        kind = exc.kind if exc.kind in self.health.counts else "junk"
        self.health.counts[kind] += 1
        self.health.last_error = f"{kind}: {exc}"
        if self.on_fault is not None:
            self.on_fault(kind, str(exc))

    def _fault(self, exc: LinkError) -> None:
        self._count(exc)
        self.health.consecutive_failures += 1

    def _failed(self, exc: LinkError) -> LinkError:
        """Count a failed exchange; returns ``exc`` for the caller to raise.

        What is buffered goes at once; the quiet-period drain runs at the start of the next
        exchange, so a failing tick returns to the tick loop without waiting for the line.
        """
        self._fault(exc)
        self._codec.reset()
        self._events.clear()
        self._profile_due = True
        self._banner_reported = exc.kind == "banner"
        self._notice_banner(self.transport.discard_input())
        self._needs_drain = True
        return exc

    def _notice_banner(self, discarded: bytes) -> None:
        """Look for a reset banner in bytes about to be thrown away."""
        if not discarded or self._banner_reported:
            return
        for event in HostCodec().receive(discarded):
            if isinstance(event, Banner):
                self._banner_in_drain = event.line
                return

    def _succeeded(self) -> None:
        self.health.consecutive_failures = 0
        self.health.exchanges += 1

    async def drain(self) -> None:
        """Discard input until the line is quiet (bounded); the client does this itself
        before the next exchange after a fault."""
        await self._flush(_QUIET_S, max(_FLUSH_CAP_S, 2 * self.reply_timeout), discard=False)

    async def _flush(self, quiet: float, cap: float, *, discard: bool = True) -> None:
        """Read and drop input until the line is quiet for ``quiet`` s (at most ``cap`` s).

        ``discard``: first drop what the OS holds unseen (at open). A drain after a fault
        reads everything instead, so that a reset banner among it is noticed.
        """
        self._needs_drain = False
        self._codec.reset()
        self._events.clear()
        if not self.transport.is_open:
            return
        if discard:
            self._notice_banner(self.transport.discard_input())
        loop = asyncio.get_running_loop()
        end = loop.time() + cap
        while (remaining := end - loop.time()) > 0:
            try:
                data = await self.transport.read(min(quiet, remaining))
            except LinkError:
                return  # the next exchange reports the vanished port
            if not data:
                break
            self._notice_banner(data)  # drained means discarded, but a reset is noticed
        self._banner_reported = False
        self._codec.reset()


def reading_check(config: SerialConfig) -> ReadingCheck | None:
    """The plausibility check of ``[serial]`` (None when both kinds are off)."""
    check = ReadingCheck(
        light_fall=config.reread_light_fall,
        proximity_fall=config.reread_proximity_fall,
        proximity_from=config.reread_proximity_from,
    )
    return check if check.enabled else None


# --- actions --------------------------------------------------------------------------------

ACTION_NAMES: Final = ("forward", "backward", "turn_right", "turn_left")
"""The paper's action set A, by index."""


def action_speeds(config: ActionConfig) -> tuple[tuple[int, int], ...]:
    """(left, right) wheel speeds of each action index, from the config."""
    f, b, t = config.forward_speed, config.backward_speed, config.turn_speed
    return ((f, f), (-b, -b), (t, -t), (-t, t))


ACTION_SPEEDS: Final = action_speeds(ActionConfig())
"""The default action table (forward 8, backward 2, turn 8 pulses per 10 ms)."""

SPEED_PERIOD_S: Final = 0.01
"""The speed unit's period: a wheel speed is pulses per 10 ms."""


def action_moves(config: ActionConfig, tick_period: float) -> tuple[tuple[int, int], ...]:
    """(left, right) wheel moves of each action in position mode, pulses: what its speeds
    cover in one tick (forward 80 pulses, 6.4 mm, at the defaults and a 0.1 s tick)."""
    per_tick = tick_period / SPEED_PERIOD_S
    speeds = action_speeds(config)
    return tuple((round(left * per_tick), round(right * per_tick)) for left, right in speeds)


# --- reopening ------------------------------------------------------------------------------


def backoff_delays(rng: np.random.Generator, min_s: float, max_s: float) -> Iterator[float]:
    """Delays before successive reopen attempts: jittered exponential, without end.

    The n-th delay (n = 0, 1, ...) is drawn uniformly from ``[b/2, b]`` with
    ``b = min(max_s, min_s * 2**n)``: doubling spreads the attempts out, the jitter keeps
    several hosts from retrying in lock-step, and no delay exceeds ``max_s``.
    """
    if not min_s > 0:
        raise ValueError(f"backoff min: must be > 0 s, got {min_s}")
    if max_s < min_s:
        raise ValueError(f"backoff max {max_s} s is below the min {min_s} s")
    n = 0
    while True:
        base = min(max_s, min_s * 2.0**n) if n < 64 else max_s
        yield float(rng.uniform(base / 2, base))
        n += 1


# --- the serial budget ----------------------------------------------------------------------

BITS_PER_CHAR: Final = 11
"""8N2: a start bit, 8 data bits, 2 stop bits."""


def _digits(lo: int, hi: int) -> int:
    return max(len(str(lo)), len(str(hi)))


def tick_chars(
    action_speeds: Sequence[tuple[int, int]] | None = None,
    moves: Sequence[tuple[int, int]] | None = None,
    profile: tuple[int, int] | None = None,
) -> int:
    """Characters on the wire in one tick: ``N``, ``O`` and the action's requests and their
    worst-case replies (every reading at its widest).  Speed mode: ``D`` at the widest of
    ``action_speeds`` and a stop (``None``: ``D,-127,-127``).  Position mode (``moves``, the
    pulses of each action): ``G,0,0`` and the widest ``C``, and ``J`` with ``profile`` (top
    speed, acceleration; ``None``: the widest), which a tick sends after a failed one."""
    # requests end in "\n", replies in "\r\n"
    n_req = o_req = len("N\n")
    n_rep = len("n") + N_SENSORS * (1 + _digits(*PROXIMITY_RANGE)) + 2
    o_rep = len("o") + N_SENSORS * (1 + _digits(*LIGHT_RANGE)) + 2
    if moves is not None:
        speed, acc = profile if profile is not None else (SPEED_LIMIT, 255)
        act = len(f"J,{speed},{acc},{speed},{acc}\n") + len("j\r\n")
        act += len("G,0,0\n") + len("g\r\n") + len("c\r\n")
        act += max(len(f"C,{left},{right}\n") for left, right in moves)
        return n_req + n_rep + o_req + o_rep + act
    speeds = [(-SPEED_LIMIT, -SPEED_LIMIT)] if action_speeds is None else [*action_speeds, (0, 0)]
    d_req = max(len(f"D,{left},{right}\n") for left, right in speeds)
    d_rep = len("d\r\n")
    return n_req + n_rep + o_req + o_rep + d_req + d_rep


def tick_wire_time(
    baud: int,
    action_speeds: Sequence[tuple[int, int]] | None = None,
    moves: Sequence[tuple[int, int]] | None = None,
    profile: tuple[int, int] | None = None,
) -> float:
    """Seconds one tick's requests and worst-case replies take on the wire at ``baud``, 8N2."""
    if baud <= 0:
        raise ValueError(f"baud must be positive, got {baud}")
    return tick_chars(action_speeds, moves, profile) * BITS_PER_CHAR / baud


BAUD_RATES: Final = (9600, 19200, 38400, 57600, 115200)
"""The Khepera's line speeds (Khepera I up to 38400), the values ``serial.baud`` takes."""


@dataclass(frozen=True, slots=True)
class SerialBudget:
    """One tick's traffic against the tick period at one baud (:func:`serial_budget`)."""

    baud: int
    tick_period: float
    margin: float
    names: str
    """The requests of a tick: ``"N, O, D"`` (speed mode) or ``"N, O, J, G, C"``."""
    chars: int
    wire_s: float
    """Wire time of the requests and their worst-case replies at :attr:`baud`, 8N2."""
    allowed_s: float
    """``margin * tick_period``: what the wire may take."""
    lowest_baud: int | None
    """The lowest of :data:`BAUD_RATES` whose wire time fits (None: none does)."""
    lowest_wire_s: float | None
    min_period: float
    """The shortest tick period (ms resolution) whose budget the wire time at :attr:`baud` fits."""

    @property
    def fits(self) -> bool:
        return self.wire_s <= self.allowed_s


def serial_budget(
    baud: int,
    tick_period: float,
    margin: float = 0.8,
    action_speeds: Sequence[tuple[int, int]] | None = None,
    actions: ActionConfig | None = None,
) -> SerialBudget:
    """The serial budget of a tick at ``baud`` (see :func:`check_serial_budget`)."""
    if not tick_period > 0:
        raise ValueError(f"tick period must be > 0 s, got {tick_period}")
    if not 0 < margin <= 1:
        raise ValueError(f"serial budget margin must be in (0, 1], got {margin}")
    moves = profile = None
    names = "N, O, D"
    if actions is not None and actions.mode == "position":
        moves = action_moves(actions, tick_period)
        profile = (actions.position_max_speed, actions.position_acceleration)
        names = "N, O, J, G, C"

    def wire_time(b: int) -> float:
        return tick_wire_time(b, action_speeds, moves, profile)

    wire = wire_time(baud)
    allowed = margin * tick_period
    fits = [b for b in BAUD_RATES if wire_time(b) <= allowed]
    return SerialBudget(
        baud=baud,
        tick_period=tick_period,
        margin=margin,
        names=names,
        chars=tick_chars(action_speeds, moves, profile),
        wire_s=wire,
        allowed_s=allowed,
        lowest_baud=fits[0] if fits else None,
        lowest_wire_s=wire_time(fits[0]) if fits else None,
        min_period=math.ceil(wire / margin * 1000) / 1000,
    )


def check_serial_budget(
    baud: int,
    tick_period: float,
    margin: float = 0.8,
    action_speeds: Sequence[tuple[int, int]] | None = None,
    actions: ActionConfig | None = None,
) -> None:
    """Refuse a baud whose tick traffic cannot fit in the tick period.

    The wire time may take at most ``margin`` of the period: the rest is left for the
    robot's reply latency, a USB adapter's latency and the host's own work.  Raises
    ``ValueError`` with the figures (9600 baud at a 0.1 s tick: 111 ms of traffic).
    ``actions`` in position mode counts its ``J``, ``G`` and ``C`` instead of ``D``.
    """
    b = serial_budget(baud, tick_period, margin, action_speeds, actions)
    if b.fits:
        return
    hint = "no supported baud fits"
    if b.lowest_baud is not None and b.lowest_wire_s is not None:
        hint = f"use serial.baud = {b.lowest_baud} or more ({b.lowest_wire_s * 1e3:.1f} ms)"
    chars, wire, allowed, names, margin = b.chars, b.wire_s, b.allowed_s, b.names, b.margin
    min_period = b.min_period
    raise ValueError(
        f"serial budget: one tick's {names} requests and replies are {chars} characters "
        f"({chars * BITS_PER_CHAR} bits at 8N2), {wire * 1e3:.1f} ms at {baud} baud, more than "
        f"{margin:.0%} of the {tick_period * 1e3:.1f} ms tick ({allowed * 1e3:.1f} ms); {hint}, "
        f"or runtime.tick_period = {min_period:g} s or more"
    )
