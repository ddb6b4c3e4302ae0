"""The simulated robot's firmware: the Khepera serial protocol served over :class:`RobotCodec`.

:class:`SimulatedFirmware` is the whole robot as a client sees it at the serial line, with
no I/O of its own: :meth:`~SimulatedFirmware.advance_to` moves simulated time on (the
physics), :meth:`~SimulatedFirmware.receive` takes request bytes and returns the reply
bytes.  The in-process transport drives it with a virtual clock; the pty process
(:mod:`khepera_rt.sim.pty`) drives the same object with the wall clock.

Commands (``shared/khepera-protocol.md``): ``A B C D E F G H I J K L N O P``; a bad
argument list gets ``z,Protocol error``, an unknown letter ``Command not found``.  Position
mode: ``C,l,r`` drives each wheel's counter to its target with the profile ``J`` sets (top
speed, acceleration; the physics in :mod:`khepera_rt.sim.robot`), ``G`` sets the counters
(the targets stay where they are), ``K`` answers per wheel ``on target`` (1: on target, or
at rest in speed mode; 0: moving), the mode (1 speed, 0 position, as K-Team's kMatlab reads
it) and the position error in pulses (0 in speed mode).  A reset (the banner) brings the
profile and the PIDs back to their defaults.

:meth:`SimulatedFirmware.since_last_motion` says how far the robot went since the last
command that set its wheels (``D``, ``C``, ``P``, a reset): the measure of what a robot does
once its host is gone (the ``sim`` process logs it when it stops).

Simulator-only commands (a real robot answers both ``Command not found``, so a client can
probe for them safely and they never lie on the real protocol's path):

* ``@RESET`` -> ``@reset``: the episode reset. The robot is put back at the arena's start
  (its fixed pose, or a pose drawn from the start region with the simulator's seeded start
  stream) with its wheels stopped; the position counters are kept (the wheels did not turn).
* ``@POSE`` -> ``@pose,x_mm,y_mm,theta_millideg``: the true pose, integers, theta in
  (-180000, 180000].

Fault injection (:class:`FaultPlan`, for tests of a client's recovery): junk lines before
replies, dropped replies, truncated replies (cut short with no line end, so the next line
arrives garbled), replies cut inside their last number with the line end kept (``500``
arriving as ``5``: the reply still parses, one value is wrong), a reset banner at given
simulated times (the robot really resets: wheels stop, counters clear), and the device
vanishing after a time (:class:`DeviceVanished`, an ``OSError`` as a pulled USB adapter
gives).  Faults draw from their own seeded stream; :attr:`SimulatedFirmware.injected` counts
what was injected, by kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from khepera_rt import protocol
from khepera_rt.sim.arena import Arena, load_arena
from khepera_rt.sim.robot import MM_PER_PULSE, SUBSTEP_S, SimulatedKhepera

_STREAM_START = 3
_START_DRAWS = 200
"""Start poses drawn at most for one ``@RESET`` in a shared arena (each clear of walls)."""
_STREAM_FAULTS = 4

BIOS_VERSION = (5.02, 5.01)
"""``B`` reply: BIOS and protocol versions of a Khepera II."""

AD_CHANNELS = (512, 620, 480, 300, 300, 300)
"""Fixed readings of the six A/D channels (``I``): no extension turret is simulated."""

INJECTED_KINDS = ("junk", "drop", "truncate", "cut_last")
"""The reply faults :attr:`SimulatedFirmware.injected` counts."""

SPEED_PID = (3800, 800, 100)
POSITION_PID = (3000, 20, 4000)
"""The speed (``A``) and position (``F``) PID gains after a reset."""


_FAULT_KEYS = {
    "junk": "junk_rate",
    "drop": "drop_rate",
    "truncate": "truncate_rate",
    "cut-last": "cut_last_rate",
    "banner-at": "banner_at",
    "banner-every": "banner_every",
    "vanish-after": "vanish_after",
    "reappear-after": "reappear_after",
}
"""The compact ``--faults`` keys and the :class:`FaultPlan` fields they set."""


class DeviceVanished(OSError):
    """The simulated device is gone (the fault plan's ``vanish_after`` passed)."""


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """Faults the simulated robot injects; rates are probabilities per reply, times in sim s.

    ``FaultPlan.parse("junk=0.05,drop=0.01,truncate=0.01,cut-last=0.01,banner-every=30,
    banner-at=5;12,vanish-after=60,reappear-after=2")`` builds one from the compact
    ``--faults`` form.
    """

    junk_rate: float = 0.0
    """Probability of a junk line (random printable characters) before a reply."""
    drop_rate: float = 0.0
    """Probability that a reply is not sent at all."""
    truncate_rate: float = 0.0
    """Probability that a reply is cut short, without its line end."""
    cut_last_rate: float = 0.0
    """Probability that a reply whose last value is a number of two or more digits loses the
    end of that number but keeps its line end (``n,...,500`` arrives as ``n,...,5`` or
    ``n,...,50``): a well-formed reply with one wrong value, which no parser can tell."""
    banner_at: tuple[float, ...] = ()
    """Simulated times at which the robot resets and prints its banner."""
    banner_every: float | None = None
    """A reset banner every this many simulated seconds."""
    vanish_after: float | None = None
    """Simulated time after which the device is gone."""
    reappear_after: float | None = None
    """pty only: seconds after vanishing that a new pty appears (at the same ``--link``)."""

    def __post_init__(self) -> None:
        for name in ("junk_rate", "drop_rate", "truncate_rate", "cut_last_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"faults: {name} must be in [0, 1], got {value}")
        for name in ("banner_every", "vanish_after", "reappear_after"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"faults: {name} must be > 0 seconds, got {value}")
        if any(t < 0 for t in self.banner_at):
            raise ValueError(f"faults: banner_at times must be >= 0, got {self.banner_at}")

    @property
    def any_reply_faults(self) -> bool:
        return (
            self.junk_rate > 0
            or self.drop_rate > 0
            or self.truncate_rate > 0
            or self.cut_last_rate > 0
        )

    @classmethod
    def parse(cls, spec: str) -> FaultPlan:
        """Parse ``key=value,...`` (keys: junk, drop, truncate, cut-last, banner-at (times
        joined by ``;``), banner-every, vanish-after, reappear-after)."""
        values: dict[str, Any] = {}
        for item in filter(None, (p.strip() for p in spec.split(","))):
            key, sep, raw = item.partition("=")
            key = key.strip()
            if not sep or key not in _FAULT_KEYS:
                raise ValueError(
                    f"faults: {item!r}: expected KEY=VALUE with KEY one of {', '.join(_FAULT_KEYS)}"
                )
            try:
                if key == "banner-at":
                    values["banner_at"] = tuple(float(v) for v in raw.split(";") if v.strip())
                else:
                    values[_FAULT_KEYS[key]] = float(raw)
            except ValueError:
                raise ValueError(f"faults: {key}: {raw!r} is not a number") from None
        return cls(**values)

    def describe(self) -> str:
        parts = []
        for f in fields(self):
            value = getattr(self, f.name)
            if value not in (0.0, (), None):
                parts.append(f"{f.name}={value}")
        return ", ".join(parts) or "none"


def start_stream(seed: int) -> np.random.Generator:
    """The seeded stream the episode resets draw their start poses from (``@RESET``)."""
    return np.random.Generator(
        np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(_STREAM_START,)))
    )


def _rng_state(rng: np.random.Generator) -> dict[str, Any]:
    state = rng.bit_generator.state
    return {"state": dict(state["state"]), "has_uint32": state["has_uint32"],
            "uinteger": state["uinteger"]}  # fmt: skip


def _set_rng_state(rng: np.random.Generator, saved: dict[str, Any]) -> None:
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {k: int(v) for k, v in saved["state"].items()},
        "has_uint32": int(saved["has_uint32"]),
        "uinteger": int(saved["uinteger"]),
    }


class SimulatedFirmware:
    """The simulated Khepera at its serial line: time in, bytes in, bytes out."""

    def __init__(
        self,
        arena: Arena,
        *,
        seed: int = 0,
        noise: bool = True,
        faults: FaultPlan | None = None,
        lockstep: float | None = None,
        robot: SimulatedKhepera | None = None,
    ) -> None:
        if lockstep is not None and lockstep <= 0:
            raise ValueError(f"lockstep must be > 0 seconds, got {lockstep}")
        self.arena = arena
        self.seed = int(seed)
        self.faults = faults or FaultPlan()
        self._reply_faults = self.faults.any_reply_faults
        self._banner_times = sorted(self.faults.banner_at)
        self.lockstep = lockstep
        """Lockstep clock: advance this many simulated seconds after each ``D`` request,
        instead of following a clock (the pty process's reproducible mode)."""
        # ``robot``: one robot of a shared engine (``khepera-rt sim --robots N``), built by the
        # caller with its own seed; by default a robot alone in its arena
        self.robot = robot if robot is not None else SimulatedKhepera(arena, seed=seed, noise=noise)
        self.codec = protocol.RobotCodec(sim_extensions=True)
        self._parsed: dict[bytes, list[protocol.RobotEvent]] = {}
        self._line_clean = True
        self._start_rng = start_stream(seed)
        self._fault_rng = np.random.Generator(
            np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(_STREAM_FAULTS,)))
        )
        self.leds = [0, 0]
        self.speed_pid = SPEED_PID
        self.position_pid = POSITION_PID
        self._last_motion: dict[str, Any] | None = None
        self._banner_count = 0
        self._pending = bytearray()
        self.vanished = False
        self.resets = 0
        """How many reset banners the fault plan has fired."""
        self.injected = dict.fromkeys(INJECTED_KINDS, 0)
        """Reply faults injected so far, by kind (``junk``, ``drop``, ``truncate``,
        ``cut_last``): what a test or a benchmark compares the client's counts with."""
        self.reset_episode()

    # --- time -------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated seconds since the start (a whole number of 10 ms sub-steps)."""
        return self.robot.time

    def advance_to(self, t: float) -> None:
        """Integrate the physics up to simulated time ``t`` (seconds, quantised to 10 ms).

        Earlier times than the current one by less than a sub-step are a no-op; clearly
        earlier ones are an error (time is monotone).
        """
        if not math.isfinite(t):
            raise ValueError(f"advance_to: time must be finite, got {t}")
        target = math.floor(t / SUBSTEP_S + 1e-6)
        if target < self.robot.step and self.robot.engine.shared:
            # One clock for the robots of a shared arena, moved on by whichever firmware
            # asks first: a request that arrives while another robot's already moved the
            # clock past it is handled at the clock's present time (never backwards).
            target = self.robot.step
        if target < self.robot.step - 1:
            raise ValueError(f"advance_to({t}): time went backwards from {self.time:.2f} s")
        while True:
            due = self._next_banner_time()
            if due is None or due > target * SUBSTEP_S + 1e-9:
                break
            self.robot.advance_to_step(max(self.robot.step, math.floor(due / SUBSTEP_S + 1e-6)))
            self._fire_banner()
        self.robot.advance_to_step(target)
        vanish = self.faults.vanish_after
        if vanish is not None and self.time >= vanish:
            self.vanished = True

    def _next_banner_time(self) -> float | None:
        plan = self.faults
        times = self._banner_times
        k = self._banner_count
        if k < len(times):
            return times[k]
        if plan.banner_every is not None:
            return plan.banner_every * (k - len(times) + 1)
        return None

    def _fire_banner(self) -> None:
        # A real reset: the motors stop, the counters clear, LEDs go off, the banner prints.
        self._banner_count += 1
        self.resets += 1
        self.robot.set_speeds(0, 0)
        self.robot.counter_l = self.robot.counter_r = 0.0
        self.robot.reset_profile()
        self.speed_pid, self.position_pid = SPEED_PID, POSITION_PID
        self.leds = [0, 0]
        self._note_motion("reset banner")
        self._pending += self.banner()

    # --- bytes ------------------------------------------------------------------------------

    @staticmethod
    def banner() -> bytes:
        """What the robot prints after a reset."""
        return protocol.encode_banner()

    def poll(self) -> bytes:
        """Unsolicited output due by now (a reset banner), for a transport that polls."""
        out = bytes(self._pending)
        self._pending.clear()
        return out

    def receive(self, data: bytes) -> bytes:
        """Handle request bytes at the current simulated time; return the reply bytes.

        Partial lines are kept for the next call.  Raises :class:`DeviceVanished` once the
        device has vanished.
        """
        if self.vanished:
            raise DeviceVanished(5, "simulated Khepera vanished (fault plan)")
        out = self.poll() if self._pending else b""
        for event in self._parse(data):
            if isinstance(event, protocol.BadRequest):
                reply = protocol.encode_text_line(event.reply)
            else:
                reply = self._handle(event)
            out += self._inject(reply) if self._reply_faults else reply
            if self.lockstep is not None and isinstance(event, protocol.Request) and (
                event.command == "D"
            ):
                self.advance_to(self.time + self.lockstep)
                out += self.poll()
        return out

    def _parse(self, data: bytes) -> list[protocol.RobotEvent]:
        # The runtime sends the same few request lines every tick: memoise the codec's answer
        # for whole lines.  Exact only when no partial line is buffered before them (the
        # previous call ended at a line end) and none after (this one does too).
        whole = data[-1:] in (b"\n", b"\r")
        if self._line_clean and whole and len(data) <= 64:
            events = self._parsed.get(data)
            if events is None:
                events = self.codec.receive(data)
                if len(self._parsed) < 4096:
                    self._parsed[data] = events
        else:
            events = self.codec.receive(data)
        if data:
            self._line_clean = whole
        return events

    def _inject(self, reply: bytes) -> bytes:
        plan = self.faults
        rng = self._fault_rng
        u = rng.random(3)
        out = b""
        injected = self.injected
        if u[0] < plan.junk_rate:
            length = int(rng.integers(1, 40))
            chars = rng.integers(33, 127, size=length).astype(np.uint8).tobytes()
            out += chars + b"\r\n"
            injected["junk"] += 1
        if u[1] < plan.drop_rate:
            injected["drop"] += 1
            return out
        if u[2] < plan.truncate_rate and len(reply) > 3:
            cut = int(rng.integers(1, len(reply) - 2))
            injected["truncate"] += 1
            return out + reply[:cut]
        # Drawn only when the fault is on, so that the other faults' streams are unchanged.
        if plan.cut_last_rate > 0 and rng.random() < plan.cut_last_rate:
            cut_reply = _cut_last_number(reply, rng)
            if cut_reply is not None:
                injected["cut_last"] += 1
                return out + cut_reply
        return out + reply

    # --- commands ---------------------------------------------------------------------------

    def _handle(self, req: protocol.Request) -> bytes:
        robot = self.robot
        cmd, args = req.command, req.args
        enc = protocol.encode_reply
        if cmd == "N":
            return b"n," + ",".join(map(str, robot.read_sensors()[0])).encode() + b"\r\n"
        if cmd == "O":
            return b"o," + ",".join(map(str, robot.read_sensors()[1])).encode() + b"\r\n"
        if cmd == "D":
            robot.set_speeds(args[0], args[1])
            self._note_motion(f"D,{args[0]},{args[1]}")
            return b"d\r\n"
        if cmd == "E":
            return enc("E", robot.speed_l, robot.speed_r)
        if cmd == "H":
            return enc("H", _wrap32(robot.counter_l), _wrap32(robot.counter_r))
        if cmd == "G":
            last = self._last_motion
            if last is not None:  # the wheels did not turn: keep measuring their travel
                left, right = last["counters"]
                shift = (args[0] - robot.counter_l, args[1] - robot.counter_r)
                last["counters"] = (left + shift[0], right + shift[1])
            robot.counter_l, robot.counter_r = float(args[0]), float(args[1])
            return enc("G")
        if cmd == "B":
            return enc("B", *BIOS_VERSION)
        if cmd == "L":
            led, action = args
            if led < len(self.leds):
                self.leds[led] = 1 - self.leds[led] if action == 2 else action
            return enc("L")
        if cmd == "C":
            robot.set_position_target(args[0], args[1])
            self._note_motion(f"C,{args[0]},{args[1]}")
            return enc("C")
        if cmd == "J":
            robot.set_profile((args[0], args[2]), (args[1], args[3]))
            return enc("J")
        if cmd == "K":
            return enc("K", *self._motion_status())
        if cmd == "A":
            self.speed_pid = (args[0], args[1], args[2])
            return enc("A")
        if cmd == "F":
            self.position_pid = (args[0], args[1], args[2])
            return enc("F")
        if cmd == "I":
            return enc("I", AD_CHANNELS[args[0]])
        if cmd == "P":
            # Open loop: full PWM is about full speed.
            robot.set_speeds(round(args[0] * 127 / 255), round(args[1] * 127 / 255))
            self._note_motion(f"P,{args[0]},{args[1]}")
            return enc("P")
        if cmd == "@RESET":
            self.reset_episode()
            self._note_motion("@RESET")
            return enc("@RESET")
        if cmd == "@PLACE":
            # A hand puts the robot down here (x mm, y mm, heading millidegrees), wheels
            # stopped; a spot inside a wall is refused like a bad argument.
            px, py, pdeg = args
            try:
                robot.place(px, py, math.radians(pdeg / 1000.0))
            except ValueError:
                return protocol.encode_text_line(protocol.PROTOCOL_ERROR)
            robot.set_speeds(0, 0)
            self._note_motion("@PLACE")
            return enc("@PLACE")
        if cmd == "@POSE":
            x, y, theta = robot.pose
            millideg = round(math.degrees(theta) * 1000)
            if millideg <= -180000:
                millideg += 360000
            return enc("@POSE", round(x), round(y), millideg)
        return protocol.encode_text_line(protocol.COMMAND_NOT_FOUND)  # pragma: no cover

    def _motion_status(self) -> tuple[int, ...]:
        # Per wheel: on target (1) or moving (0); the mode (1 speed, 0 position: how K-Team's
        # kMatlab kStatus reads it); the position error in pulses (0 in speed mode).
        robot = self.robot
        on = robot.on_target
        if robot.position_target is None:
            return (int(on[0]), 1, 0, int(on[1]), 1, 0)
        out: list[int] = []
        for target, counter, ok in zip(
            robot.position_target, (robot.counter_l, robot.counter_r), on, strict=True
        ):
            out += [int(ok), 0, round(target - counter)]
        return tuple(out)

    def _note_motion(self, command: str) -> None:
        robot = self.robot
        self._last_motion = {
            "command": command,
            "time": robot.time,
            "pose": robot.pose,
            "counters": (robot.counter_l, robot.counter_r),
        }

    def since_last_motion(self) -> dict[str, Any] | None:
        """How far the robot went since the last command that set its wheels (None before
        the first): ``command``, ``at`` and ``elapsed`` (simulated s), ``wheels_mm`` (the
        mean of the two wheels' travel, mm: what the wheels did, against a wall too),
        ``moved_mm`` (the body's displacement) and ``turned_deg``."""
        last = self._last_motion
        if last is None:
            return None
        robot = self.robot
        left, right = last["counters"]
        x0, y0, th0 = last["pose"]
        x, y, th = robot.pose
        turned = math.degrees(math.atan2(math.sin(th - th0), math.cos(th - th0)))
        return {
            "command": last["command"],
            "at": last["time"],
            "elapsed": robot.time - last["time"],
            "wheels_mm": 0.5 * (abs(robot.counter_l - left) + abs(robot.counter_r - right))
            * MM_PER_PULSE,
            "moved_mm": math.hypot(x - x0, y - y0),
            "turned_deg": turned,
        }

    def reset_episode(self) -> None:
        """Put the robot back at the start, wheels stopped (what ``@RESET`` does)."""
        self.robot.set_speeds(0, 0)
        # in a shared arena the start may be taken by another robot: draw again, and when
        # the region stays full put it down elsewhere, never left in the goal area
        pose = self.arena.draw_start_clear(
            self._start_rng, lambda x, y: self.robot.robot_in_the_way(x, y) is not None,
            _START_DRAWS,
        )  # fmt: skip
        if pose is not None:
            self.robot.place(*pose)
        # else the arena holds no free pose: it stays where it is, stopped, rather than on
        # top of another robot

    def reappear(self) -> None:
        """Undo a vanish (the pty process's ``reappear_after``): the device is back."""
        self.vanished = False
        self.faults = replace(self.faults, vanish_after=None)

    # --- state ------------------------------------------------------------------------------

    def get_state(self) -> dict[str, Any]:
        """JSON-able full state (pose, speeds, counters, RNG streams, sim time, LEDs, PIDs).

        A half-received request line is not part of it: take it between requests.
        """
        return {
            "version": 1,
            "arena": self.arena.name,
            "seed": self.seed,
            "robot": self.robot.get_state(),
            "leds": list(self.leds),
            "speed_pid": list(self.speed_pid),
            "position_pid": list(self.position_pid),
            "start_rng": _rng_state(self._start_rng),
            "fault_rng": _rng_state(self._fault_rng),
            "banner_count": self._banner_count,
            "resets": self.resets,
            "injected": dict(self.injected),
            "last_motion": self._last_motion,
            "pending": self._pending.decode("latin-1"),
            "vanished": self.vanished,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue exactly from a :meth:`get_state` of a firmware with the same seed and arena."""
        if state.get("version") != 1:
            raise ValueError(f"simulator state: unknown version {state.get('version')!r}")
        if state.get("seed") != self.seed or state.get("arena") != self.arena.name:
            raise ValueError(
                f"simulator state: saved for arena {state.get('arena')!r} seed "
                f"{state.get('seed')!r}, this firmware is arena {self.arena.name!r} seed "
                f"{self.seed}"
            )
        self.robot.set_state(state["robot"])
        self.leds = [int(v) for v in state["leds"]]
        self.speed_pid = tuple(int(v) for v in state["speed_pid"])  # type: ignore[assignment]
        self.position_pid = tuple(int(v) for v in state["position_pid"])  # type: ignore[assignment]
        _set_rng_state(self._start_rng, state["start_rng"])
        _set_rng_state(self._fault_rng, state["fault_rng"])
        self._banner_count = int(state["banner_count"])
        self.resets = int(state["resets"])
        saved = state.get("injected", {})
        self.injected = {kind: int(saved.get(kind, 0)) for kind in INJECTED_KINDS}
        last = state.get("last_motion")
        self._last_motion = None if last is None else {
            "command": str(last["command"]),
            "time": float(last["time"]),
            "pose": tuple(float(v) for v in last["pose"]),
            "counters": tuple(float(v) for v in last["counters"]),
        }
        self._pending = bytearray(str(state["pending"]).encode("latin-1"))
        self.vanished = bool(state["vanished"])


def _cut_last_number(reply: bytes, rng: np.random.Generator) -> bytes | None:
    """``reply`` with its last value cut to a shorter prefix of its digits, line end kept
    (``b"o,...,500\\r\\n"`` -> ``b"o,...,5\\r\\n"`` or ``b"o,...,50\\r\\n"``); None when
    the last value is not a number of two or more digits (nothing to cut inside)."""
    body = reply.removesuffix(b"\r\n")
    head, comma, last = body.rpartition(b",")
    if not comma:
        return None
    digits = last.removeprefix(b"-")
    if len(digits) < 2 or not digits.isdigit():
        return None
    sign = last[: len(last) - len(digits)]
    keep = int(rng.integers(1, len(digits)))  # at least one digit kept, at least one lost
    return head + comma + sign + digits[:keep] + b"\r\n"


def _wrap32(value: float) -> int:
    v = math.floor(value)
    return (v + 2**31) % 2**32 - 2**31


def make_firmware(
    arena: str | Path | Arena = "default",
    seed: int = 0,
    noise: bool = True,
    faults: FaultPlan | None = None,
    lockstep: float | None = None,
) -> SimulatedFirmware:
    """A simulated Khepera in ``arena`` (a shipped name, a TOML path or an :class:`Arena`)."""
    loaded = arena if isinstance(arena, Arena) else load_arena(arena)
    return SimulatedFirmware(loaded, seed=seed, noise=noise, faults=faults, lockstep=lockstep)
