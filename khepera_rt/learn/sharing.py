"""Learning together: robots share their goal credit and merge each other's (issue 13, item 4).

What is shared
    At a goal, On-line Profit Sharing adds ``goal_reward * e(s, a)`` to every rule on the
    trace (:mod:`khepera_rt.learn.profit_sharing`).  The robot publishes that increment for
    the rules of Table 1's **base** states (a :class:`~khepera_rt.messages.ShareCredit` on
    ``khepera/<id>/share/credit``); every other robot with ``share.enabled`` adds it, times
    ``share.fraction``, into its own weights of the same base states (:func:`merge_share`).

Why the goal credit of base states, and nothing else
    * The 162 base states and the 4 actions mean the same on every robot of a fleet (the same
      body, sensors, encoding and task), so a rule credited on a peer's route to the goal is
      the rule this robot would take in that place: the increment is the Profit Sharing credit
      of a goal episode, and adding it is Profit Sharing over more episodes.  Rationality
      (Miyazaki) is a property of each episode's credit, so it holds for the sum.
    * Parted states are not sent.  A parted state exists only in its robot's table (its
      transition records and ART pattern made it), and folding its credit back into the
      parent base state would give the shared state exactly the credit the partition took
      out of it (the aliasing it resolved).  A receiver that has parted a base state merges
      into the base row, which stands for the places it has not told apart.
    * Penalties are not sent: an obstacle or a turn in place is credited at once on the
      robot's own trace; the goal credit is what carries a route, and it is one message a
      goal (a few hundred bytes), where penalties come many a minute.
    * Weights, not the trace or the partition, are changed, so a checkpoint taken after a
      merge restores like any other (``Agent.snapshot``), and the merge needs no agreement
      on partitions between robots.

Untrusted input
    A share comes from the bus: :func:`check_share` refuses it unless it is a well-formed
    share of another robot (key and id agree, not this robot's id, the same encoding digest,
    162 base states and 4 actions, states distinct and in range, one row of 4 finite numbers a
    state, each with the goal reward's sign and at most what one goal can give a rule, so no
    message can push a weight further than one goal of this robot could), and
    :class:`ShareInbox` refuses a goal of a sender's run it has merged already (a duplicate or
    a replay).  Who may publish on ``khepera/<id>/...`` at all is the router's access control
    (``deploy/zenoh/``): a robot cannot tell a lying peer from an honest one.

One merge function
    :func:`merge_share` is used by ``serve`` (through :class:`ShareInbox`, between ticks) and by
    the measurement (``tests/benchmarks/bench_sharing.py``), which passes the encoded bytes
    through the same inbox.
"""

from __future__ import annotations

import collections
import hashlib
import math
import threading
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from khepera_rt import messages
from khepera_rt.config import Config
from khepera_rt.learn.agent import ACTIONS, Agent, _encoding_json
from khepera_rt.learn.encoding import StateEncoding

TOPIC = messages.TOPIC_OF[messages.ShareCredit]
"""``share/credit``: a robot's shares go on ``khepera/<id>/share/credit``."""
SUBSCRIBE_KEY = f"{messages.KEY_PREFIX}/*/{TOPIC}"
"""What a sharing robot subscribes to: every robot's shares."""
INBOX_MAX = 256
"""Shares waiting for the loop at most; more are dropped and counted (a flood cannot grow
memory, nor make one tick merge without end)."""
_SHARE = msgspec.msgpack.Decoder(messages.ShareCredit)


def encoding_digest(encoding: StateEncoding) -> str:
    """A short digest of a state encoding (groups, sensors, interval edges, ranges): two
    robots share rules only if their digests are equal."""
    return hashlib.sha256(_encoding_json(encoding).encode()).hexdigest()[:16]


def increment_bound(config: Config) -> float:
    """The most one goal's credit can add to one rule, weight units: ``|goal_reward|`` times
    the trace's largest value (1 for a replacing or loop-free trace, ``1/(1 - decay)`` for an
    accumulating one).  A share whose increment is larger is refused."""
    learner = config.learner
    trace_max = 1.0 if learner.trace in ("replacing", "loop_free") else 1.0 / (1.0 - learner.decay)
    return abs(config.reward.goal_reward) * trace_max * (1.0 + 1e-9)


def share_of(
    agent: Agent, robot_id: str, *, step: int, time: float, goal: int, run_id: str = ""
) -> messages.ShareCredit | None:
    """The share of ``agent``'s last goal (what its credit gave the base states' rules), or
    None when it gave nothing (Random Search, a goal reward of 0)."""
    credit = agent.last_goal_credit
    if credit is None:
        return None
    rows = np.flatnonzero((credit != 0.0).any(axis=1))
    if rows.size == 0:
        return None
    return messages.ShareCredit(
        robot_id=robot_id, step=step, time=time, goal=goal, run_id=run_id,
        encoding=encoding_digest(agent.encoding), n_base_states=agent.n_base_states,
        n_actions=len(ACTIONS), states=rows.tolist(), increments=credit[rows].tolist(),
    )  # fmt: skip


@dataclass(frozen=True)
class Receiver:
    """What a receiving robot checks a share against (all fixed for a run: safe to read on
    zenoh's threads)."""

    robot_id: str
    encoding: str
    """:func:`encoding_digest` of its encoding."""
    n_base_states: int
    max_increment: float
    """:func:`increment_bound` of its config."""
    goal_sign: float
    """The sign of its goal reward: a goal's credit has it (0: any sign refused but 0)."""

    @classmethod
    def of(cls, agent: Agent, config: Config, robot_id: str) -> Receiver:
        reward = config.reward.goal_reward
        return cls(
            robot_id=robot_id,
            encoding=encoding_digest(agent.encoding),
            n_base_states=agent.n_base_states,
            max_increment=increment_bound(config),
            goal_sign=math.copysign(1.0, reward) if reward else 0.0,
        )


def check_share(msg: messages.ShareCredit, receiver: Receiver, key_expr: str) -> str | None:
    """Why ``msg``, received on ``key_expr``, must not be merged, or None when it may."""
    why = messages.key_mismatch(key_expr, msg)
    if why is not None:
        return why
    if msg.robot_id == receiver.robot_id:
        return f"a share in this robot's own id {msg.robot_id!r} (forged: it sends on none)"
    if msg.schema_version < 4:
        return f"schema version {msg.schema_version}: shares exist from version 4"
    if msg.encoding != receiver.encoding:
        return (
            f"state encoding {msg.encoding[:20]!r} is not this robot's {receiver.encoding!r}: "
            "its rules are not ours"
        )
    if msg.n_base_states != receiver.n_base_states or msg.n_actions != len(ACTIONS):
        return (
            f"{msg.n_base_states} base states and {msg.n_actions} actions; this robot has "
            f"{receiver.n_base_states} and {len(ACTIONS)}"
        )
    if msg.goal < 1:
        return f"goal {msg.goal}: goals count from 1"
    n = len(msg.states)
    if n == 0 or n > receiver.n_base_states:
        return f"{n} states: expected 1 to {receiver.n_base_states}"
    if len(msg.increments) != n:
        return f"{len(msg.increments)} rows of increments for {n} states"
    if len(set(msg.states)) != n:
        return "a state listed twice"
    if not all(0 <= s < receiver.n_base_states for s in msg.states):
        return f"a state outside the base states 0..{receiver.n_base_states - 1}"
    if any(len(row) != len(ACTIONS) for row in msg.increments):
        return f"a row of increments without exactly {len(ACTIONS)} numbers"
    inc = np.asarray(msg.increments, dtype=np.float64)
    if not np.isfinite(inc).all():
        return "an increment that is not a finite number"
    top = float(np.abs(inc).max())
    if top > receiver.max_increment:
        return (
            f"an increment of {top:g} exceeds {receiver.max_increment:g}, the most one goal "
            "gives a rule here"
        )
    if (inc * receiver.goal_sign < 0).any() or (receiver.goal_sign == 0 and top > 0):
        return "an increment against the goal reward's sign: a goal's credit has its sign"
    return None


def merge_share(agent: Agent, msg: messages.ShareCredit, fraction: float) -> int:
    """Add ``fraction`` times a checked share's increments into ``agent``'s base-state
    weights; returns the number of rules changed.  The one merge of learning together:
    ``serve`` and the measurement both call it (``msg`` must have passed
    :func:`check_share`)."""
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    inc = np.asarray(msg.increments, dtype=np.float64) * fraction
    agent.add_base_weights(msg.states, inc)
    return int((inc != 0.0).sum())


@dataclass
class Merged:
    """One share merged: from whom, which goal, how many rules."""

    robot_id: str
    goal: int
    rules: int


@dataclass
class Refused:
    """One share refused: the key it came on and why."""

    key: str
    reason: str


@dataclass
class ShareInbox:
    """Shares from the bus, checked where they arrive (a zenoh thread) and merged on the
    loop between ticks (:meth:`drain`), so the learner is never changed mid-step.

    Thread-safe: :meth:`offer` may run on any thread, :meth:`drain` on the loop.
    """

    receiver: Receiver
    fraction: float
    merged: int = 0
    refused: int = 0
    dropped: int = 0
    """Shares not taken because :data:`INBOX_MAX` were waiting."""
    _queue: collections.deque[Refused | messages.ShareCredit] = field(
        default_factory=collections.deque
    )
    _seen: dict[tuple[str, str], int] = field(default_factory=dict)
    """The newest goal merged (or queued) of each (sender, run)."""
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def offer(self, key_expr: str, payload: bytes) -> None:
        """Take one sample of ``khepera/<id>/share/credit``: decode and check it, queue it to
        merge or the refusal to report."""
        try:
            msg = _SHARE.decode(payload)
        except msgspec.DecodeError as exc:  # ValidationError is a DecodeError
            self._put(Refused(key_expr, f"not a share message: {str(exc)[:200]}"))
            return
        why = check_share(msg, self.receiver, key_expr)
        if why is None:
            with self._lock:
                last = self._seen.get((msg.robot_id, msg.run_id), 0)
                if msg.goal <= last:
                    why = (
                        f"goal {msg.goal} of {msg.robot_id} (run {msg.run_id or '-'}) is not "
                        f"after goal {last}, merged already: a duplicate or a replay"
                    )
                else:
                    self._seen[(msg.robot_id, msg.run_id)] = msg.goal
        self._put(msg if why is None else Refused(key_expr, why))

    def _put(self, item: messages.ShareCredit | Refused) -> None:
        with self._lock:
            if len(self._queue) >= INBOX_MAX:
                self.dropped += 1
                return
            self._queue.append(item)

    def drain(self, agent: Agent) -> list[Merged | Refused]:
        """Merge every checked share waiting into ``agent`` (:func:`merge_share`); returns
        what was merged and refused, in arrival order, for the caller to log and publish."""
        out: list[Merged | Refused] = []
        while True:
            with self._lock:
                if not self._queue:
                    return out
                item = self._queue.popleft()
            if isinstance(item, messages.ShareCredit):
                rules = merge_share(agent, item, self.fraction)
                self.merged += 1
                out.append(Merged(item.robot_id, item.goal, rules))
            elif isinstance(item, Refused):
                self.refused += 1
                out.append(item)

    def counts(self) -> dict[str, Any]:
        """For the summary: shares merged, refused and dropped."""
        return {"merged": self.merged, "refused": self.refused, "dropped": self.dropped}
