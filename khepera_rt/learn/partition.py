r"""The State Partition Method with ART vigilance (paper Section IV.B, Eqs. 2-3, Table 2).

Transition table
    A record ``(s_t, a_t) -> s_{t+1}`` is stored when ``s_{t+1} != s_t`` and no record for
    ``(s_t, a_t)`` exists, together with the history ``D_{s_t}`` (Eq. 2): the interval vectors
    ``y`` of the last ``c`` states before ``s_t``, newest first, flattened (c=3: 15 numbers).
    The table is a dict keyed ``(s, a)``, so a lookup is O(1).

    "The last c transition states" (the paper's words) is read as the last ``c`` *distinct*
    states passed through (``history="transitions"``, the default): at 0.1 s a tick the robot
    stays in one state for many ticks, and ``y(t-1) = y(t)`` would make the history say nothing.
    ``history="steps"`` takes the ``y`` of the last ``c`` ticks instead.  Until ``c`` states are
    known (right after the start of an episode) no record is made and no state is parted or
    classified into a parted state.

Contradiction
    A new observation ``(s_u = s_t, a_u = a_t) -> s_{u+1}`` whose *base* state differs from the
    base state of the record's ``s_{t+1}``.  Comparing base states keeps a partition of the next
    state from being mistaken for a contradiction of this one (no cascades).

Partition control (all must hold, else "s_u = s_t" and nothing changes)
    1. ``visits(s_t) > N`` (``min_visits``): the state was entered more than N times;
    2. ART vigilance, Eq. 3: ``T = ||D_{s_t} - D_{s_u}|| >= p`` (``vigilance``);
    3. only with ``novelty_check`` (not in the paper, off by default): ``D_{s_u}`` is at
       distance ``>= p`` from every pattern already parted off the same base state, so two
       parted states never share a neighbourhood;
    4. fewer than ``max_states`` states exist (a memory bound, not in the paper).

    Then a new state ``j'`` with memory pattern ``w_{j'} = D_{s_u}`` is added under the base
    state of ``s_t``, the current occurrence ``s_u`` becomes ``j'`` and ``(j', a_u) -> s_{u+1}``
    is recorded.

Revisits
    The paper says a revisit joins a parted state "if the minimum value is over or equal to p",
    which contradicts Eq. 3 (distance >= p means *different*).  We implement the reading that
    agrees with Eq. 3: on entering a base state that has parted states, the current history is
    compared with their patterns; the nearest pattern at distance ``< p`` gives the state,
    otherwise the agent stays in the base state.

Visits
    ``visits[s]`` counts entries into ``s`` (the steps on which the agent arrives in ``s`` from
    another state, or starts an episode there), "the number of transitions to the state".
"""

from __future__ import annotations

import math
from collections.abc import Sequence

History = tuple[float, ...]
"""A flattened history D = y(t-1) + y(t-2) + ... + y(t-c)."""


class StatePartition:
    """Transition table, ART patterns and visit counts over base and parted states."""

    def __init__(
        self,
        n_base_states: int,
        vigilance: float,
        min_visits: int,
        max_states: int,
        novelty_check: bool = False,
    ) -> None:
        if vigilance <= 0:
            raise ValueError(f"vigilance must be > 0, got {vigilance}")
        self.n_base_states = n_base_states
        self.vigilance = float(vigilance)
        self.min_visits = int(min_visits)
        self.max_states = int(max_states)
        self.novelty_check = bool(novelty_check)
        self.parent: list[int] = list(range(n_base_states))
        self.visits: list[int] = [0] * n_base_states
        self.patterns: dict[int, History] = {}
        """Memory pattern of each parted state."""
        self.children: dict[int, list[int]] = {}
        """Parted states of each base state, in creation order."""
        self.table: dict[tuple[int, int], tuple[int, History]] = {}
        """(s, a) -> (s', D_s)."""

    @property
    def n_states(self) -> int:
        return len(self.parent)

    @property
    def n_parted(self) -> int:
        return len(self.parent) - self.n_base_states

    def classify(self, base: int, history: History | None) -> int:
        """The state of a revisit of ``base`` with ``history`` (see the module docstring)."""
        kids = self.children.get(base)
        if not kids or history is None:
            return base
        best = base
        best_d = self.vigilance
        for k in kids:
            d = math.dist(history, self.patterns[k])
            if d < best_d:
                best, best_d = k, d
        return best

    def observe(self, state: int, action: int, next_state: int, history: History | None) -> int:
        """Record ``(state, action) -> next_state`` seen with ``history`` = D_state.

        Returns the new parted state if this observation parted ``state`` (the caller gives it
        rule weights and treats this occurrence as that state), else -1.
        """
        if history is None:
            return -1
        key = (state, action)
        known = self.table.get(key)
        if known is None:
            self.table[key] = (next_state, history)
            return -1
        known_next, known_history = known
        if self.parent[known_next] == self.parent[next_state]:
            return -1
        if not self.may_part(state, known_history, history):
            return -1
        new = self._add_state(self.parent[state], history)
        self.visits[new] = 1
        self.table[(new, action)] = (next_state, history)
        return new

    def may_part(self, state: int, recorded: History, current: History) -> bool:
        """The paper's partition control (1) and (2), plus the optional (3) and the cap (4)."""
        if self.visits[state] <= self.min_visits:
            return False
        p = self.vigilance
        if math.dist(recorded, current) < p:
            return False
        if self.novelty_check:
            for k in self.children.get(self.parent[state], ()):
                if math.dist(current, self.patterns[k]) < p:
                    return False
        return len(self.parent) < self.max_states

    def _add_state(self, base: int, pattern: History) -> int:
        new = len(self.parent)
        self.parent.append(base)
        self.visits.append(0)
        self.patterns[new] = pattern
        self.children.setdefault(base, []).append(new)
        return new

    def load(
        self,
        parent: Sequence[int],
        visits: Sequence[int],
        patterns: Sequence[Sequence[float]],
        table: Sequence[tuple[int, int, int, Sequence[float]]],
    ) -> None:
        """Replace everything by saved contents (patterns in parted-state order)."""
        n_parted = len(parent) - self.n_base_states
        if n_parted < 0 or len(patterns) != n_parted or len(visits) != len(parent):
            raise ValueError(
                f"inconsistent partition state: {len(parent)} states, {len(visits)} visit "
                f"counts, {len(patterns)} patterns for {self.n_base_states} base states"
            )
        self.parent = [int(p) for p in parent]
        self.visits = [int(v) for v in visits]
        self.patterns = {}
        self.children = {}
        for i, pat in enumerate(patterns):
            s = self.n_base_states + i
            self.patterns[s] = tuple(float(x) for x in pat)
            self.children.setdefault(self.parent[s], []).append(s)
        self.table = {
            (int(s), int(a)): (int(n), tuple(float(x) for x in h)) for s, a, n, h in table
        }
