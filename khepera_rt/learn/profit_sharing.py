r"""On-line Profit Sharing with Boltzmann action selection (paper Section III, Eq. 1).

Profit Sharing (PS)
    An episode is the rule sequence ``(s_0,a_0), ..., (s_T,a_T)`` ended by a reward ``r``.
    Off-line PS credits the rule ``k`` steps before the reward with a reinforcement function
    ``f_k``: ``w(s_{T-k}, a_{T-k}) += f_k`` (a rule that occurs several times gets the credit of
    each occurrence).  Here ``f_k = r * lambda^k`` with ``lambda`` = ``LearnerConfig.decay``.

On-line PS (Matsui, Inuzuka and Seki, "On-Line Profit Sharing Works Efficiently", KES 2003)
    shows that off-line PS with such a function equals an on-line update with an
    eligibility-style trace, so no episode buffer is kept.  We could not read the paper's text
    (only its abstract, which states this equivalence); the equations below are the on-line form
    derived from the geometric ``f_k`` above, and reproduce off-line PS exactly (tested):

    .. math::

        e(s,a) &\leftarrow \lambda\, e(s,a) \quad \forall (s,a)
            &&\text{when a rule is selected at step } t \\
        e(s_t,a_t) &\leftarrow e(s_t,a_t) + 1 \\
        w(s,a) &\leftarrow w(s,a) + r_{t+1}\, e(s,a) \quad \forall (s,a)
            &&\text{when the reward } r_{t+1} \ne 0 \text{ of } a_t \text{ arrives}

    So ``e(s,a) = sum over past occurrences of lambda^(steps since)`` and every reward, goal
    (+200) or penalty (-5 obstacle, -4 turning), is spread back along the same trace.  The trace
    is cleared after a goal when ``reset_trace_on_goal`` is set (the episode ends there, as in
    off-line PS); otherwise credit of a goal also reaches the previous episode's rules.

Variants (``LearnerConfig``)
    ``trace="replacing"`` (default) sets ``e(s_t,a_t) = 1`` instead of adding 1, i.e. off-line PS
    that credits only the latest occurrence of a rule: at 0.1 s a tick the robot repeats one rule
    for many ticks, and adding would multiply its credit by up to ``1/(1-lambda)`` (measured on
    the toy corridor, 19-step path, 6000 steps, 12 seeds, decay 0.9: partition 148 goals with
    replacing, 86 with accumulating).  ``decay_on="rule_change"`` decays only when the rule
    differs from the previous step's (default ``"every_step"``, the equations above).
    ``trace="loop_free"`` credits the episode with its detours removed (Miyazaki's ineffective
    rules are those that lie only on detours): one entry per state of the path, the rule last
    taken there, ``f_k = r * lambda^k`` for the state ``k`` places back.  Coming back to a
    state on the path drops everything since its previous entry.  Measured in the default room
    (``docs/results/options/learner_trace_loop_free/``): no better than ``"replacing"``.

Choice of lambda
    Miyazaki, Yamamura and Kobayashi (1994) prove PS *rational* (it never learns an ineffective
    rule that loops) when ``L * sum_{j>=k} f_j < f_{k-1}``; a geometric ``f`` with ratio at most
    ``1/(L+1)`` satisfies it, ``L`` being the number of competing rules (actions - 1 = 3 here,
    so ``lambda <= 0.25``).  With 0.25 the credit 60 steps back is ``0.25^60 ~ 1e-36`` of the
    reward: nothing reaches the start of the paper's 60-step path.  Measured on the aliased toy
    corridor (``tests/benchmarks/bench_learner.py --decay-sweep``, 10 seeds), goals with partition:
    5-step path 525 (0.25) / 380 (0.9); 19-step path 23 / 316; 66-step path 8 / 306.  Larger
    ratios do credit detours (we saw learners stall in zero-reward D <-> C loops), which is the
    price Miyazaki's bound avoids; on robot-like paths that price is worth paying, so the
    default is 0.9.

Boltzmann selection (Eq. 1)
    ``P(a|s) = exp(w(s,a)/tau) / sum_b exp(w(s,b)/tau)``, computed as
    ``exp((w - max w)/tau)`` so large weights cannot overflow.  One uniform draw ``u`` from the
    caller's ``numpy.random.Generator`` picks the action by the cumulative distribution.

Cost
    The decay of the whole trace is O(1): the table stores ``E = e / g`` with one global scale
    ``g`` that is multiplied by ``lambda`` each step; ``E`` is renormalised (``E *= g; g = 1``)
    only when ``g`` falls below ``1e-100``, i.e. every few thousand steps.  The reward update
    ``w += (r*g) * E`` touches the table only on steps with a non-zero reward.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

_RENORMALISE_BELOW = 1e-100


def boltzmann_probabilities(weights: Sequence[float], tau: float) -> list[float]:
    """Eq. 1: the probability of each action from its weight, stable for any weights."""
    if tau <= 0:
        raise ValueError(f"tau must be > 0, got {tau}")
    top = max(weights)
    exps = [math.exp((w - top) / tau) for w in weights]
    total = sum(exps)
    return [x / total for x in exps]


def boltzmann_choice(weights: Sequence[float], tau: float, u: float) -> int:
    """The action whose cumulative Eq. 1 probability first exceeds ``u`` in [0, 1)."""
    top = max(weights)
    exps = [math.exp((w - top) / tau) for w in weights]
    threshold = u * sum(exps)
    acc = 0.0
    for a, x in enumerate(exps):
        acc += x
        if threshold < acc:
            return a
    # Rounding can leave threshold == acc at the very end: take the last possible action.
    return max(a for a, x in enumerate(exps) if x > 0)


class OnlineProfitSharing:
    """Rule weights ``w(s,a)`` and the On-line PS trace for a growing set of states."""

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        w0: float,
        decay: float,
        tau: float,
        replacing: bool = False,
        decay_on_repeat: bool = True,
        loop_free: bool = False,
    ):
        if not 0 < decay < 1:
            raise ValueError(f"decay must be in (0, 1), got {decay}")
        if tau <= 0:
            raise ValueError(f"tau must be > 0, got {tau}")
        self.n_actions = n_actions
        self.w0 = float(w0)
        self.decay = float(decay)
        self.tau = float(tau)
        self.replacing = replacing
        self.decay_on_repeat = decay_on_repeat
        self.loop_free = loop_free
        self._top_state = -1  # loop-free trace: the state of the path's latest entry
        self._last_rule = -1  # state * n_actions + action of the last marked rule
        self._n = n_states
        capacity = max(16, n_states * 2)
        self._w = np.full((capacity, n_actions), self.w0)
        self._e = np.zeros((capacity, n_actions))
        self._scale = 1.0

    @property
    def n_states(self) -> int:
        return self._n

    @property
    def weights(self) -> npt.NDArray[np.float64]:
        """A read-only view of ``w``, shape (n_states, n_actions)."""
        view = self._w[: self._n]
        view.flags.writeable = False
        return view

    @property
    def trace(self) -> npt.NDArray[np.float64]:
        """The true trace ``e`` (a copy), shape (n_states, n_actions)."""
        return self._e[: self._n] * self._scale

    def add_state(self, initial: Sequence[float] | None = None) -> int:
        """Append a state with weights ``initial`` (default w0) and an empty trace."""
        if self._n == self._w.shape[0]:
            grow = self._w.shape[0]
            self._w = np.concatenate([self._w, np.full((grow, self.n_actions), self.w0)])
            self._e = np.concatenate([self._e, np.zeros((grow, self.n_actions))])
        s = self._n
        self._w[s] = self.w0 if initial is None else initial
        self._e[s] = 0.0
        self._n += 1
        return s

    def select(self, state: int, u: float) -> int:
        """Eq. 1 choice in ``state`` for the uniform draw ``u``, and the trace update."""
        a = boltzmann_choice(self._w[state].tolist(), self.tau, u)
        self.mark(state, a)
        return a

    def mark(self, state: int, action: int) -> None:
        """The rule (state, action) is taken now: decay the trace, add 1 to the rule.

        Without ``decay_on_repeat``, taking the same rule again on the next step does not
        decay the trace (the robot is still doing the same thing in the same state).
        """
        if self.loop_free:
            self._mark_loop_free(state, action)
            return
        rule = state * self.n_actions + action
        if rule == self._last_rule and not self.decay_on_repeat:
            if not self.replacing:
                self._e[state, action] += 1.0 / self._scale
            return
        self._last_rule = rule
        scale = self._scale * self.decay
        if scale < _RENORMALISE_BELOW:
            self._e[: self._n] *= scale
            scale = 1.0
        self._scale = scale
        if self.replacing:
            self._e[state, action] = 1.0 / scale
        else:
            self._e[state, action] += 1.0 / scale

    def _mark_loop_free(self, state: int, action: int) -> None:
        """The loop-free trace: the episode with its detours removed, ``e = lambda^depth``.

        The trace holds one entry per state of the episode's path, at true value
        ``lambda^k`` for the entry ``k`` states back.  Taking a rule in the path's latest
        state replaces that state's entry (the robot stayed: a detour of length 0).  Coming
        back to a state already on the path removes the detour: every entry since that
        state's previous one is dropped, and the rest move up.  Otherwise the rule is a new
        entry and the others move one place back.
        """
        e = self._e
        if state != self._top_state:
            n = self._n
            previous = float(e[state].max()) * self._scale
            if previous > 0.0:
                # a detour back to ``state``: drop it, re-base the rest on lambda^0
                live = e[:n]
                live *= self._scale
                live[live >= previous * (1.0 - 1e-9)] = 0.0
                live /= previous
                self._scale = 1.0
            else:
                scale = self._scale * self.decay
                if scale < _RENORMALISE_BELOW:
                    e[:n] *= scale
                    scale = 1.0
                self._scale = scale
            self._top_state = state
        e[state] = 0.0
        e[state, action] = 1.0 / self._scale
        self._last_rule = state * self.n_actions + action

    def relabel(self, src: int, dst: int, action: int) -> None:
        """The latest occurrence of rule ``(src, action)`` was state ``dst`` after all (a
        partition): move its trace entry to ``(dst, action)``, so later rewards credit the
        parted state's rule, not its parent's."""
        n = self.n_actions
        self._e[dst, action] += self._e[src, action]
        self._e[src, action] = 0.0
        if self._last_rule == src * n + action:
            self._last_rule = dst * n + action
        if self._top_state == src:
            self._top_state = dst

    def credit(self, reward: float) -> None:
        """Spread a reward back along the trace: ``w += reward * e``."""
        if reward != 0.0:
            n = self._n
            self._w[:n] += (reward * self._scale) * self._e[:n]

    def credit_increments(self, reward: float, rows: int) -> npt.NDArray[np.float64]:
        """What :meth:`credit` of ``reward`` adds to the first ``rows`` states' rules (a new
        array, the same floats as the update: ``(reward * g) * E``)."""
        return (reward * self._scale) * self._e[: min(rows, self._n)]

    def add_weights(self, states: Sequence[int], increments: npt.NDArray[np.float64]) -> None:
        """``w[states] += increments`` (one row of ``n_actions`` a state, states distinct)."""
        self._w[np.asarray(states, dtype=np.intp)] += increments

    def reset_trace(self) -> None:
        self._e[: self._n] = 0.0
        self._scale = 1.0
        self._last_rule = -1
        self._top_state = -1

    # --- exact state, for snapshots -------------------------------------------------------
    def raw_state(self) -> tuple[list[list[float]], list[list[float]], float]:
        """``(weights, stored trace E, scale g)``; the true trace is ``E * g``."""
        n = self._n
        return self._w[:n].tolist(), self._e[:n].tolist(), self._scale

    @property
    def last_rule(self) -> int:
        """``state * n_actions + action`` of the last marked rule, -1 after a reset.

        Part of the exact state: without ``decay_on_repeat`` the next mark decays the trace
        only if it differs from this rule.
        """
        return self._last_rule

    def load_last_rule(self, rule: int) -> None:
        if not -1 <= rule < self._n * self.n_actions:
            raise ValueError(f"last rule {rule} not in -1..{self._n * self.n_actions - 1}")
        self._last_rule = int(rule)
        # the loop-free trace's latest entry is the last rule's (after a reset: none)
        self._top_state = int(rule) // self.n_actions if rule >= 0 else -1

    def load_raw_state(
        self, weights: Sequence[Sequence[float]], trace: Sequence[Sequence[float]], scale: float
    ) -> None:
        w = np.asarray(weights, dtype=np.float64).reshape(-1, self.n_actions)
        e = np.asarray(trace, dtype=np.float64).reshape(-1, self.n_actions)
        if w.shape != e.shape:
            raise ValueError(f"weights {w.shape} and trace {e.shape} differ in shape")
        n = w.shape[0]
        capacity = max(16, n * 2)
        self._w = np.full((capacity, self.n_actions), self.w0)
        self._e = np.zeros((capacity, self.n_actions))
        self._w[:n] = w
        self._e[:n] = e
        self._n = n
        self._scale = float(scale)
