"""The learners of many runs stepped together (the batched experiment path).

Each run keeps its own :class:`~khepera_rt.learn.agent.Agent`: its partition bookkeeping,
its trace and weights and its random stream are exactly those of the reference path, so a
run learns the same on both paths.  What is done for all runs at once is the encoding of the
readings (Table 1: the group means and their intervals, as array operations over robots),
handed to each Agent through its encoding (:class:`_StagedEncoding`), so ``Agent.step`` is
the one implementation of a learner's step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from khepera_rt.config import LearnerConfig
from khepera_rt.learn.agent import Agent
from khepera_rt.learn.encoding import TABLE1, StateEncoding


class _StagedEncoding:
    """A run's encoding whose next :meth:`encode` returns what the batch staged for it.

    Readings from the simulator engine are in range by construction (it clips them), so the
    batch's encoding skips the validation; anything not staged is encoded as usual."""

    def __init__(self, encoding: StateEncoding) -> None:
        self._encoding = encoding
        self.staged: tuple[int, tuple[int, ...], tuple[float, ...]] | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._encoding, name)

    def encode(
        self, proximity: Sequence[int], light: Sequence[int]
    ) -> tuple[int, tuple[int, ...], tuple[float, ...]]:
        staged, self.staged = self.staged, None
        return staged if staged is not None else self._encoding.encode(proximity, light)


class BatchEncoder:
    """:meth:`StateEncoding.encode` of many readings at once: the same means (an integer
    sum over the group's sensors divided by their count), intervals (right-closed edges, as
    ``bisect_right``) and state numbers, bit for bit."""

    def __init__(self, encoding: StateEncoding) -> None:
        self.columns = [
            np.asarray(g.indices) + (0 if g.sensor == "proximity" else encoding.n_proximity)
            for g in encoding.groups
        ]
        self.edges = [np.asarray(g.edges, dtype=float) for g in encoding.groups]
        self.places = np.asarray(encoding._places, dtype=np.int64)

    def encode(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``samples`` (k, 16): 8 proximity then 8 light; returns states (k,), interval
        vectors (k, groups) and group means (k, groups)."""
        means = np.stack(
            [samples[:, c].sum(axis=1) / len(c) for c in self.columns], axis=1
        )
        y = np.stack(
            [np.searchsorted(e, means[:, g], side="right") for g, e in enumerate(self.edges)],
            axis=1,
        )
        return y @ self.places, y, means


class BatchedAgents:
    """One :class:`Agent` a run, driven for many runs at once."""

    def __init__(
        self,
        configs: Sequence[LearnerConfig],
        rngs: Sequence[np.random.Generator],
        encoding: StateEncoding = TABLE1,
    ) -> None:
        self._staged = [_StagedEncoding(encoding) for _ in configs]
        self.agents = [
            Agent(c, r, cast(StateEncoding, e))
            for c, r, e in zip(configs, rngs, self._staged, strict=True)
        ]
        self.encoder = BatchEncoder(encoding)
        self._rows: list[tuple[int, tuple[int, ...], tuple[float, ...]]] = []

    def encode(self, samples: np.ndarray) -> None:
        """Encode every robot's readings of this tick at once (``samples`` (R, 16): 8
        proximity then 8 light), for the :meth:`step` calls that follow."""
        base, y, means = self.encoder.encode(samples)
        self._rows = list(zip(base.tolist(), map(tuple, y.tolist()),
                              map(tuple, means.tolist()), strict=True))  # fmt: skip

    def step(self, i: int, reward: float) -> int:
        """One tick of robot ``i``'s learner on its readings of the last :meth:`encode`;
        ``reward`` is the reward of its previous action.  Returns its next action."""
        self._staged[i].staged = self._rows[i]
        return self.agents[i].step((), (), reward).action

    def end_episode(self, i: int, reward: float) -> None:
        self.agents[i].end_episode(reward)

    def interrupt(self, i: int) -> None:
        self.agents[i].interrupt()

    def n_states(self, i: int) -> int:
        return self.agents[i].n_states

    def n_parted(self, i: int) -> int:
        return self.agents[i].n_parted

    def states_entered(self, i: int) -> int:
        """Base states entered at least once plus parted states (the reference's count)."""
        agent: Agent = self.agents[i]
        return int((agent.visits[: agent.n_base_states] > 0).sum()) + agent.n_parted
