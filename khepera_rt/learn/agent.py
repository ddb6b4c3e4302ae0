"""The learner: Table 1 encoding -> state partition -> On-line PS with Boltzmann selection.

One :class:`Agent` class serves the paper's three methods (``LearnerConfig.method``):

``random``          Random Search: uniform actions from the rng, learns nothing, reports states.
``profit_sharing``  On-line PS over the 162 base states.
``partition``       On-line PS over base states plus states parted off by the State Partition
                    Method (:mod:`khepera_rt.learn.partition`).

One :meth:`Agent.step` does, in order: validate and encode the readings (a bad reading raises
before anything changes); credit the previous action's reward through the trace; on entering a
new base state push the old ``y`` into the history, classify the new state (revisit rule) and
count the visit; record the transition ``(previous state, previous action) -> state`` and maybe
part the previous state; select the next action (Eq. 1) and mark it in the trace.

Weights of a parted state
    ``child_weights="parent"`` (default) copies the row of the state it was parted from: that
    row holds everything learned about the place so far, which is right for at least one of the
    confused places, and the child then refines it; ``"w0"`` starts it fresh, which forgets
    useful credit (the child would act randomly until rewarded again).

Cost: every step is O(1) in the number of steps taken (see :mod:`profit_sharing`); the only
O(n_states) work is ``w += r*e`` on steps with a reward, and a rare trace renormalisation.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Sequence
from itertools import chain
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from khepera_rt.config import LearnerConfig, Method
from khepera_rt.learn.encoding import TABLE1, SensorGroup, StateEncoding
from khepera_rt.learn.partition import History, StatePartition
from khepera_rt.learn.profit_sharing import OnlineProfitSharing
from khepera_rt.messages import LearnerState, TransitionRecord

ACTIONS: tuple[str, ...] = ("forward", "backward", "turn right", "turn left")
"""Action names in index order: 0 forward, 1 backward, 2 turn right, 3 turn left."""

METHODS: tuple[Method, ...] = ("random", "profit_sharing", "partition")


class Decision(msgspec.Struct, frozen=True):
    """What one learner step saw and chose."""

    base_state: int
    """State of the encoding (Table 1), 0..161."""
    state: int
    """State after partition classification (== base_state unless a parted state)."""
    action: int
    """0 forward, 1 backward, 2 turn right, 3 turn left."""
    parted: bool
    """A new state was created on this step."""
    y: tuple[int, ...]
    """Interval index of each sensor group."""
    group_means: tuple[float, ...]
    """Mean reading of each sensor group."""


class Agent:
    """A learner of one method over one encoding; see the module docstring."""

    def __init__(
        self,
        config: LearnerConfig,
        rng: np.random.Generator,
        encoding: StateEncoding = TABLE1,
    ) -> None:
        if config.method not in METHODS:
            raise ValueError(f"unknown learner method {config.method!r}; expected {METHODS}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.config = config
        self.encoding = encoding
        self._rng = rng
        self._random = rng.random  # bound once: this is on the per-step path
        self._method = config.method
        self._learns = config.method != "random"
        self._parts = config.method == "partition"
        self._history_by_step = config.history == "steps"
        self._c = config.history_length
        n = encoding.n_states
        self._ps = OnlineProfitSharing(
            n,
            len(ACTIONS),
            config.w0,
            config.decay,
            config.tau,
            config.trace == "replacing",
            config.decay_on == "every_step",
            config.trace == "loop_free",
        )
        self._part = StatePartition(
            n, config.vigilance, config.min_visits, config.max_states, config.novelty_check
        )
        self._cut_at_reward = config.trace_cut == "reward"
        self._history: deque[tuple[int, ...]] = deque(maxlen=self._c)
        self._history_vec: History | None = None
        self._steps = 0
        self._episodes = 0
        self._after_gap = False
        self._prev_state = -1
        self._prev_action = -1
        self._cur_base = -1
        self._cur_state = -1
        self._cur_y: tuple[int, ...] = ()
        self._goal_credit: npt.NDArray[np.float64] | None = None

    # --- the per-step interface -------------------------------------------------------------
    def step(self, proximity: Sequence[int], light: Sequence[int], reward: float) -> Decision:
        """One tick: ``reward`` is the reward of the previous action, observed now."""
        base, y, means = self.encoding.encode(proximity, light)
        self._steps += 1
        if self._after_gap:
            self._after_gap = False  # the reward after a gap belongs to no known rule
        elif self._learns and reward:
            self._ps.credit(reward)
            if self._cut_at_reward:
                # classic PS: every reward ends an episode; the next rule starts a new one
                self._ps.reset_trace()
        parted = False
        arrived = base != self._cur_base
        if arrived or self._history_by_step:
            recorded_history = self._history_vec
            if self._cur_base >= 0:
                self._history.appendleft(self._cur_y)
                if len(self._history) == self._c:
                    self._history_vec = tuple(chain.from_iterable(self._history))
        else:
            recorded_history = self._history_vec
        part = self._part
        if arrived:
            state = part.classify(base, self._history_vec) if self._parts else base
            part.visits[state] += 1
            if self._parts and self._prev_state >= 0:
                new = part.observe(self._prev_state, self._prev_action, state, recorded_history)
                if new >= 0:
                    parted = True
                    init = (
                        self._ps.weights[self._prev_state].tolist()
                        if self.config.child_weights == "parent"
                        else None
                    )
                    self._ps.add_state(init)
                    # "s_u" becomes the new state j' (Section IV.B): the rule just taken there
                    # is the new state's, and so is its place in the trace
                    self._ps.relabel(self._prev_state, new, self._prev_action)
        else:
            state = self._cur_state
        if self._learns:
            action = self._ps.select(state, self._random())
        else:
            action = int(self._random() * 4.0)
        self._prev_state = state
        self._prev_action = action
        self._cur_base = base
        self._cur_state = state
        self._cur_y = y
        return Decision(base, state, action, parted, y, means)

    def end_episode(self, reward: float) -> None:
        """The goal was reached: credit ``reward``, end the episode.

        The trace is cleared if ``reset_trace_on_goal``; the history and the previous
        state/action are cleared (the robot is put back at the start: no transition from the
        goal to the start).
        """
        self._goal_credit = None
        if self._learns and reward:
            # what this goal gives the base states' rules, kept for sharing (a copy, made
            # before the trace is cleared)
            self._goal_credit = self._ps.credit_increments(reward, self._part.n_base_states)
            self._ps.credit(reward)
        if self.config.reset_trace_on_goal or self._cut_at_reward:
            self._ps.reset_trace()
        self._episodes += 1
        self._after_gap = False
        self._forget_place()

    def interrupt(self) -> None:
        """A tick was lost (readings or the action's command): no credit across the gap.

        The previous state and action are forgotten, so no transition is recorded across the
        gap, and the reward passed to the next :meth:`step` is not credited (it cannot be told
        which action earned it).  The trace and weights are kept; a later goal still credits the
        rules before the gap through the trace.
        """
        self._prev_state = -1
        self._prev_action = -1
        self._after_gap = True

    def _forget_place(self) -> None:
        self._prev_state = -1
        self._prev_action = -1
        self._cur_base = -1
        self._cur_state = -1
        self._cur_y = ()
        self._history.clear()
        self._history_vec = None

    # --- learning together (khepera_rt.learn.sharing) ---------------------------------------
    @property
    def last_goal_credit(self) -> npt.NDArray[np.float64] | None:
        """What the last :meth:`end_episode` credit added to each base state's rules, shape
        (n_base_states, 4), weight units; None before a goal, or for Random Search."""
        return self._goal_credit

    def add_base_weights(self, states: Sequence[int], increments: npt.NDArray[np.float64]) -> None:
        """Add ``increments`` (one row of 4 a state) into the weights of the base ``states``
        (distinct, each < n_base_states): another robot's credit, checked by the caller
        (:func:`khepera_rt.learn.sharing.merge_share`).  The trace, the partition and the rng
        are untouched, so a snapshot taken after it restores as any other."""
        n = self._part.n_base_states
        if any(not 0 <= s < n for s in states):
            raise ValueError(f"add_base_weights: a state outside the base states 0..{n - 1}")
        inc = np.asarray(increments, dtype=np.float64).reshape(len(states), len(ACTIONS))
        self._ps.add_weights(states, inc)

    # --- what a monitor needs ---------------------------------------------------------------
    @property
    def method(self) -> str:
        return self._method

    @property
    def steps(self) -> int:
        """Steps taken (calls of :meth:`step`)."""
        return self._steps

    @property
    def episodes(self) -> int:
        """Episodes ended by :meth:`end_episode`."""
        return self._episodes

    @property
    def n_base_states(self) -> int:
        return self._part.n_base_states

    @property
    def n_states(self) -> int:
        """Base plus parted states."""
        return self._part.n_states

    @property
    def n_parted(self) -> int:
        return self._part.n_parted

    @property
    def visits(self) -> npt.NDArray[np.int64]:
        """Entries into each state (a copy)."""
        return np.array(self._part.visits, dtype=np.int64)

    @property
    def parent(self) -> list[int]:
        """The base state of each state."""
        return list(self._part.parent)

    @property
    def weights(self) -> npt.NDArray[np.float64]:
        """``w(s, a)``, shape (n_states, 4), read-only view."""
        return self._ps.weights

    @property
    def trace(self) -> npt.NDArray[np.float64]:
        """The On-line PS eligibility trace ``e(s, a)`` (a copy)."""
        return self._ps.trace

    @property
    def patterns(self) -> dict[int, tuple[float, ...]]:
        """The ART memory pattern of each parted state."""
        return dict(self._part.patterns)

    @property
    def transitions(self) -> list[TransitionRecord]:
        """The state transition table, in the order the records were made."""
        return [
            TransitionRecord(s, a, n, [float(x) for x in h])
            for (s, a), (n, h) in self._part.table.items()
        ]

    def probabilities(self, state: int) -> list[float]:
        """Eq. 1 action probabilities in ``state`` (uniform for Random Search)."""
        from khepera_rt.learn.profit_sharing import boltzmann_probabilities

        if not self._learns:
            return [1.0 / len(ACTIONS)] * len(ACTIONS)
        return boltzmann_probabilities(self._ps.weights[state].tolist(), self.config.tau)

    # --- checkpoints ------------------------------------------------------------------------
    def snapshot(self) -> LearnerState:
        """Everything needed to continue bit-for-bit, including the RNG state."""
        weights, trace, scale = self._ps.raw_state()
        part = self._part
        patterns = [list(part.patterns[s]) for s in range(part.n_base_states, part.n_states)]
        extra: dict[str, float | int | bool | str | list[float]] = {
            "trace_scale": scale,
            "last_rule": self._ps.last_rule,
            "current_base": self._cur_base,
            "current_state": self._cur_state,
            "current_y": [float(v) for v in self._cur_y],
            "episodes": self._episodes,
            "after_gap": self._after_gap,
            "encoding": _encoding_json(self.encoding),
        }
        return LearnerState(
            method=self._method,
            params=msgspec.to_builtins(self.config),
            step=self._steps,
            n_actions=len(ACTIONS),
            n_base_states=part.n_base_states,
            weights=weights,
            trace=trace,
            visits=list(part.visits),
            parent=list(part.parent),
            patterns=patterns,
            transitions=self.transitions,
            history=[list(y) for y in self._history],
            previous_state=self._prev_state,
            previous_action=self._prev_action,
            rng_state=json.dumps(self._rng.bit_generator.state),
            extra=extra,
        )

    @classmethod
    def from_snapshot(cls, state: LearnerState) -> Agent:
        try:
            config = msgspec.convert(state.params, LearnerConfig)
        except msgspec.ValidationError as exc:
            raise ValueError(f"learner snapshot: bad params: {exc}") from None
        if config.method != state.method:
            raise ValueError(
                f"learner snapshot: method {state.method!r} but params say {config.method!r}"
            )
        enc_json = state.extra.get("encoding")
        encoding = _encoding_from_json(enc_json) if isinstance(enc_json, str) else TABLE1
        if encoding.n_states != state.n_base_states or state.n_actions != len(ACTIONS):
            raise ValueError(
                f"learner snapshot: {state.n_base_states} base states and {state.n_actions} "
                f"actions; this learner has {encoding.n_states} and {len(ACTIONS)}"
            )
        rng = _rng_from_json(state.rng_state)
        agent = cls(config, rng, encoding)
        if len(state.weights) != len(state.parent):
            raise ValueError(
                f"learner snapshot: {len(state.weights)} weight rows for {len(state.parent)} states"
            )
        agent._ps.load_raw_state(
            state.weights,
            state.trace,
            float(state.extra.get("trace_scale", 1.0)),  # type: ignore[arg-type]
        )
        # Snapshots written before last_rule was saved: -1, the rule of no previous step.
        last_rule = state.extra.get("last_rule", -1)
        if not isinstance(last_rule, int) or isinstance(last_rule, bool):
            raise ValueError(f"learner snapshot: last_rule {last_rule!r} is not an integer")
        try:
            agent._ps.load_last_rule(last_rule)
        except ValueError as exc:
            raise ValueError(f"learner snapshot: {exc}") from None
        agent._part.load(
            state.parent,
            state.visits,
            state.patterns,
            [(r.state, r.action, r.next_state, r.history) for r in state.transitions],
        )
        agent._steps = state.step
        agent._episodes = int(state.extra.get("episodes", 0))  # type: ignore[arg-type]
        agent._after_gap = bool(state.extra.get("after_gap", False))
        agent._prev_state = state.previous_state
        agent._prev_action = state.previous_action
        agent._cur_base = int(state.extra.get("current_base", -1))  # type: ignore[arg-type]
        agent._cur_state = int(state.extra.get("current_state", -1))  # type: ignore[arg-type]
        cur_y = state.extra.get("current_y", [])
        agent._cur_y = tuple(int(v) for v in cur_y) if isinstance(cur_y, list) else ()
        for y in state.history:
            agent._history.append(tuple(int(v) for v in y))
        if len(agent._history) == agent._c:
            agent._history_vec = tuple(v for yy in agent._history for v in yy)
        return agent


def make_agent(
    config: LearnerConfig, rng: np.random.Generator, encoding: StateEncoding = TABLE1
) -> Agent:
    """A learner of ``config.method`` drawing every random number from ``rng``."""
    return Agent(config, rng, encoding)


def restore_agent(state: LearnerState) -> Agent:
    """A learner that continues bit-for-bit from a :meth:`Agent.snapshot`."""
    return Agent.from_snapshot(state)


def _rng_from_json(text: str) -> np.random.Generator:
    try:
        st: dict[str, Any] = json.loads(text)
        # Only a BitGenerator class may be called: a name like "seed" would otherwise run
        # numpy.random.seed() and reseed the global state.
        bit_gen_cls = getattr(np.random, st["bit_generator"], None)
        if not (isinstance(bit_gen_cls, type) and issubclass(bit_gen_cls, np.random.BitGenerator)):
            raise ValueError(f"{st['bit_generator']!r} is not a numpy bit generator")
        bit_gen = bit_gen_cls()
        bit_gen.state = st
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"learner snapshot: unusable rng_state: {exc}") from None
    return np.random.Generator(bit_gen)


def _encoding_json(encoding: StateEncoding) -> str:
    return json.dumps(
        {
            "groups": [[g.name, g.sensor, list(g.indices), list(g.edges)] for g in encoding.groups],
            "n_proximity": encoding.n_proximity,
            "n_light": encoding.n_light,
            "proximity_max": encoding.proximity_max,
            "light_max": encoding.light_max,
        }
    )


def _encoding_from_json(text: str) -> StateEncoding:
    try:
        d = json.loads(text)
        return StateEncoding(
            groups=tuple(
                SensorGroup(name, sensor, tuple(idx), tuple(float(e) for e in edges))
                for name, sensor, idx, edges in d["groups"]
            ),
            n_proximity=d["n_proximity"],
            n_light=d["n_light"],
            proximity_max=d["proximity_max"],
            light_max=d["light_max"],
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"learner snapshot: unusable encoding: {exc}") from None
