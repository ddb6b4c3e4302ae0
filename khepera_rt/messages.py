"""Everything khepera-rt publishes or stores, as frozen msgspec Structs (MessagePack on the wire).

This module is the contract between the runtime and every other process: the monitor and the
checkpoint service import this module (or read ``schemas/``) and nothing else of the runtime.
It has no I/O and imports nothing of the project.

Evolution follows msgspec's rules: a new field gets a default and goes at the end, a field is
never renamed, retyped or removed; :data:`SCHEMA_VERSION` goes up by one on every change, so a
reader can tell what a writer knew.  ``schemas/*.json`` are generated from these Structs by
``khepera-rt schemas`` and a test fails when they are out of date.

Key expressions (``<id>`` is the robot id):

=========================================  ========================  ====================
key                                        message                   when
=========================================  ========================  ====================
``khepera/<id>/sensors``                   :class:`SensorSnapshot`   every tick
``khepera/<id>/state``                     :class:`StateSnapshot`    every tick
``khepera/<id>/weights``                   :class:`WeightsSnapshot`  every K ticks, on demand
``khepera/<id>/events``                    :class:`Event`            as they happen
``khepera/<id>/alive``                     liveliness token          while serve runs
``khepera/<id>/checkpoint/latest``         queryable: WeightsSnapshot  checkpoint service
``khepera/<id>/sim/pose``                  :class:`SimPose`          every ``sim.pose_every``
                                                                     ticks (simulator only)
``khepera/<id>/sim/arena``                 :class:`SimArena`         at start; a ``get``
                                                                     returns it (simulator)
``khepera/<id>/share/credit``              :class:`ShareCredit`      at each goal, with
                                                                     ``share.enabled`` only
=========================================  ========================  ====================
"""

from __future__ import annotations

import re
from typing import Literal, TypeVar

import msgspec

SCHEMA_VERSION = 4
"""Version of every message below; bumped on any change to any of them."""

KEY_PREFIX = "khepera"


ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
"""A robot id as it may stand in a key (the config's ``bus.robot_id`` pattern, at most 64)."""


def key(robot_id: str, topic: str) -> str:
    """The key expression of ``topic`` for ``robot_id``: ``khepera/<robot_id>/<topic>``."""
    return f"{KEY_PREFIX}/{robot_id}/{topic}"


def split_key(key_expr: str) -> tuple[str, str] | None:
    """``khepera/<robot_id>/<topic>`` -> (robot_id, topic); None for any other key, or one
    whose robot id is not :data:`ROBOT_ID` (a key from the bus is untrusted)."""
    prefix, sep, rest = key_expr.partition("/")
    robot_id, sep2, topic = rest.partition("/")
    if prefix != KEY_PREFIX or not sep or not sep2 or not topic or not ROBOT_ID.match(robot_id):
        return None
    return robot_id, topic


def robot_of(key_expr: str, topic: str) -> str | None:
    """The robot id of ``khepera/<id>/<topic>`` (``alive``, ``weights``, ...), else None."""
    parts = split_key(key_expr)
    return parts[0] if parts is not None and parts[1] == topic else None


class SensorSnapshot(msgspec.Struct, frozen=True, kw_only=True, tag="sensors"):
    """One tick's raw readings."""

    schema_version: int = SCHEMA_VERSION
    robot_id: str
    step: int
    """Tick number since the learner began (survives a resume)."""
    time: float
    """Seconds on the runtime's clock (monotonic real time, or the virtual clock)."""
    proximity: list[int]
    """The 8 IR proximity readings, 0..1023, higher is nearer."""
    light: list[int]
    """The 8 ambient light readings, 0..512, lower is brighter."""
    group_means: list[float]
    """Means of the state encoding's sensor groups (Table 1: 4 proximity, 1 light)."""


class StateSnapshot(msgspec.Struct, frozen=True, kw_only=True, tag="state"):
    """What the learner saw and did on one tick."""

    schema_version: int = SCHEMA_VERSION
    robot_id: str
    step: int
    time: float
    base_state: int
    """State of Table 1, 0..161."""
    state: int
    """State after partition (equals base_state unless a parted state was chosen)."""
    action: int
    """Chosen action: 0 forward, 1 backward, 2 turn right, 3 turn left."""
    reward: float
    """Reward of the previous action, observed on this tick."""
    total_reward: float
    goals: int
    collisions: int
    n_states: int
    """Base plus parted states."""
    n_parted: int
    lateness: float
    """How late this tick started against its deadline, seconds."""
    missed_ticks: int
    """Ticks skipped by overruns so far."""
    link_ok: bool
    # schema version 3 (fields added at the end, with defaults, by msgspec's rules):
    obstacle_penalties: int = 0
    """Ticks whose reward was the obstacle penalty, since this serve started (0 from writers
    before version 3)."""
    turn_penalties: int = 0
    """Ticks whose reward was the turning penalty, since this serve started."""
    episode_steps: int = 0
    """Ticks of the current episode including this one (0 on a goal tick: the episode ended)."""
    last_episode_steps: int = -1
    """Length in ticks of the last episode that ended in a goal (-1: none yet, this serve)."""


class Event(msgspec.Struct, frozen=True, kw_only=True, tag="event"):
    """Something that happened: a goal, a collision, a partition, a link fault, start, stop."""

    schema_version: int = SCHEMA_VERSION
    robot_id: str
    step: int
    time: float
    kind: Literal[
        "start",
        "stop",
        "goal",
        "collision",
        "partition",
        "link_lost",
        "link_regained",
        "link_fault",
        "overrun",
        "motors_stopped",
        "resumed",
        # schema version 4: learning together (``[share]``)
        "share_merged",
        "share_refused",
    ]
    detail: str = ""
    """Human-readable specifics (the fault, the parted state, the resume source)."""


class TransitionRecord(msgspec.Struct, frozen=True, array_like=True):
    """A row of the state transition table: (s_t, a_t, s_{t+1}) with the history D_{s_t}."""

    state: int
    action: int
    next_state: int
    history: list[float]
    """D = [y(t-1), ..., y(t-c)] flattened, c*5 interval values."""


class LearnerState(msgspec.Struct, frozen=True, kw_only=True):
    """Everything a learner needs to continue bit-for-bit where it stopped.

    Arrays are row-major lists so that any MessagePack reader can use them; floats are
    float64 on the wire, so a round trip is exact.
    """

    method: str
    """'random', 'profit_sharing' or 'partition'."""
    params: dict[str, float | int | bool | str]
    """The learner config the state was made with (tau, w0, vigilance, ...)."""
    step: int
    """Learner steps taken."""
    n_actions: int
    n_base_states: int
    weights: list[list[float]]
    """w(s, a), one row a state (base states first, then parted ones in creation order)."""
    trace: list[list[float]]
    """On-line PS eligibility trace, same shape as weights, stored scaled: the true trace is
    ``trace * extra["trace_scale"]`` (the learner decays the trace lazily by one scale)."""
    visits: list[int]
    """Transitions into each state."""
    parent: list[int]
    """For each state the base state it was parted from (itself for a base state)."""
    patterns: list[list[float]]
    """ART memory pattern of each parted state (row i belongs to state n_base_states+i)."""
    transitions: list[TransitionRecord]
    history: list[list[int]]
    """The last c interval vectors y, newest first (may be shorter right after a start)."""
    previous_state: int
    """State of the previous step (-1 before the first)."""
    previous_action: int
    """Action of the previous step (-1 before the first)."""
    rng_state: str
    """numpy bit generator state as JSON (its integers exceed MessagePack's 64 bits)."""
    extra: dict[str, float | int | bool | str | list[float]] = {}
    """Anything else a learner keeps (e.g. the previous base state); must round-trip."""


class WeightsSnapshot(msgspec.Struct, frozen=True, kw_only=True, tag="weights"):
    """The full learner snapshot a checkpoint needs, with the run's counters."""

    schema_version: int = SCHEMA_VERSION
    robot_id: str
    step: int
    time: float
    total_reward: float
    goals: int
    collisions: int
    learner: LearnerState
    package_version: str = ""
    run_id: str = ""
    """Id of the learning run: random at a fresh start, carried on by a resume from a folder
    or zenoh (a resume from a named file starts a new one).  The checkpoint store keeps runs
    apart by it; ``""`` from writers that had none."""
    task_state: dict[str, int | float | bool | str] = {}
    """The reward detector's running state (e.g. the current run of turns)."""
    sim_state: str = ""
    """JSON state of the in-process simulated robot (pose, speeds, counters, RNG, time), so a
    resumed simulated run continues exactly; empty for a real robot or the pty simulator."""
    clock_time: float = 0.0
    """The runtime clock at the snapshot (the virtual clock resumes from it)."""
    last_action: int = -1
    """Action sent on the last tick (-1: none); the next tick's reward is credited to it."""
    missed_ticks: int = 0
    """Ticks skipped by overruns or spent reopening the port, so far."""
    link_faults: int = 0
    """Failed exchanges with the robot so far."""


class SimPose(msgspec.Struct, frozen=True, kw_only=True, tag="sim_pose"):
    """The simulated robot's true pose (a real robot has none, so never sends this)."""

    schema_version: int = SCHEMA_VERSION
    robot_id: str
    step: int
    """The tick it was taken on: after that tick's action was sent."""
    time: float
    x_mm: float
    y_mm: float
    """Position in the arena's frame (x to the right, y up), millimetres."""
    heading_deg: float
    """Counter-clockwise from +x, degrees."""


class ArenaShape(msgspec.Struct, frozen=True, kw_only=True):
    """A closed polygon of the arena: the boundary or an obstacle."""

    name: str
    points: list[tuple[float, float]]
    """Vertices in mm, closed (the last equals the first)."""
    height_mm: float | None = None
    """Height above the floor (None: taller than the lamp)."""


class SimArena(msgspec.Struct, frozen=True, kw_only=True, tag="sim_arena"):
    """The geometry of the simulated robot's arena, for drawing its map."""

    schema_version: int = SCHEMA_VERSION
    robot_id: str
    name: str
    description: str = ""
    boundary: ArenaShape
    obstacles: list[ArenaShape]
    lamp: tuple[float, float]
    """Lamp position, mm."""
    lamp_height_mm: float | None = None
    goal_center: tuple[float, float]
    goal_radius_mm: float
    start_pose: tuple[float, float, float] | None = None
    """A fixed start (x mm, y mm, heading deg), or None when drawn from ``start_region``."""
    start_region: tuple[tuple[float, float], tuple[float, float]] | None = None
    """((x_min, x_max), (y_min, y_max)) mm the start is drawn from, or None."""
    body_radius_mm: float = 28.0


class ShareCredit(msgspec.Struct, frozen=True, kw_only=True, tag="share_credit"):
    """What one goal's credit gave the sender's base-state rules (schema version 4).

    At a goal, On-line Profit Sharing adds ``goal_reward * e(s, a)`` to every rule on the
    trace.  This message carries that increment for the rules of Table 1's base states that
    got one, so that the other robots of a fleet can add it (scaled by their
    ``share.fraction``) into their own weights (``khepera_rt.learn.sharing``).  Parted states
    are the sender's own (its transition table and ART patterns made them) and are not sent.
    A receiver trusts nothing in it: see ``khepera_rt.learn.sharing.check_share``.
    """

    schema_version: int = SCHEMA_VERSION
    robot_id: str
    step: int
    """The sender's tick of the goal."""
    time: float
    goal: int
    """The sender's goal count including this one (1, 2, ...): increases message by message,
    so a replay or a duplicate is told apart."""
    run_id: str = ""
    """The sender's run id (:class:`WeightsSnapshot`'s): goals count per run."""
    encoding: str
    """Digest of the sender's state encoding (Table 1's groups and interval edges): a rule
    means the same on two robots only if they encode states alike."""
    n_base_states: int
    """Base states of the encoding (162 for Table 1)."""
    n_actions: int
    """Actions (4: forward, backward, turn right, turn left)."""
    states: list[int]
    """The base states whose rules got credit, each once."""
    increments: list[list[float]]
    """Weight increment of each of those states' rules, one row of ``n_actions`` per state,
    weight units (the goal reward times the trace)."""


MESSAGES: dict[str, type[msgspec.Struct]] = {
    "sensors": SensorSnapshot,
    "state": StateSnapshot,
    "weights": WeightsSnapshot,
    "event": Event,
    "sim_pose": SimPose,
    "sim_arena": SimArena,
    "share_credit": ShareCredit,
}
"""Every published message by its tag; ``schemas/<tag>.json`` is generated from each."""

AnyMessage = (
    SensorSnapshot | StateSnapshot | WeightsSnapshot | Event | SimPose | SimArena | ShareCredit
)

TOPIC_OF: dict[type[msgspec.Struct], str] = {
    SensorSnapshot: "sensors",
    StateSnapshot: "state",
    Event: "events",
    WeightsSnapshot: "weights",
    SimPose: "sim/pose",
    SimArena: "sim/arena",
    ShareCredit: "share/credit",
}
"""The topic each message is published on: ``khepera/<robot_id>/<topic>`` (see :func:`key`)."""


def key_mismatch(key_expr: str, message: msgspec.Struct) -> str | None:
    """Why ``message`` cannot have come on ``key_expr`` (another robot's key, or another
    topic than its kind's), or None if it fits."""
    parts = split_key(key_expr)
    if parts is None:
        robot_id = key_expr.split("/")[1] if key_expr.startswith(KEY_PREFIX + "/") else ""
        if robot_id and not ROBOT_ID.match(robot_id):
            return f"robot id {robot_id[:40]!r} in the key is not [A-Za-z0-9_-], at most 64"
        return f"{key_expr[:80]!r} is not a khepera/<id>/<topic> key"
    robot_id, topic = parts
    sender = getattr(message, "robot_id", None)
    if sender != robot_id:
        return f"message of robot {str(sender)[:40]!r} on robot {robot_id!r}'s key"
    if TOPIC_OF.get(type(message)) != topic:
        return f"a {type(message).__name__} on topic {topic!r}"
    return None

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(AnyMessage)


def encode(message: msgspec.Struct) -> bytes:
    """MessagePack bytes of a message."""
    return _encoder.encode(message)


def decode(data: bytes) -> AnyMessage:
    """Decode any message by its tag; raises ``msgspec.ValidationError`` on bad input."""
    return _decoder.decode(data)


T = TypeVar("T")


def decode_as(data: bytes, kind: type[T]) -> T:
    """Decode bytes that must be a ``kind`` message."""
    return msgspec.msgpack.decode(data, type=kind)
