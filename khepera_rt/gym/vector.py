""":class:`KheperaVectorEnv`: N simulated Kheperas stepped in one engine, as a Gymnasium
``VectorEnv`` (issue 11, item 4: "a vector env over the batched engine").

``gymnasium.make_vec("khepera_rt/Khepera-v0", num_envs=N)`` builds it (the registration's
``vector_entry_point``, which ``make_vec`` takes by default, or with
``vectorization_mode="vector_entry_point"``); ``"sync"`` and ``"async"`` still build Gymnasium's
vectors of single :class:`~khepera_rt.gym.env.KheperaEnv`, the reference this one equals.  The
keyword arguments are the single env's (``config``, ``arena``, ``obs``, ``dtype``) and
``max_episode_steps`` (the registration's 1000 by default; None: no time limit).

What is batched: the N robots are the N robots of one :class:`~khepera_rt.sim.engine.Engine`,
each in its own copy of the arena (``shared=False``: they never meet), so one call integrates
every robot's 0.1 s and one call reads every robot's 16 sensors.  What stays per robot: its
:class:`~khepera_rt.task.RewardDetector` (the paper's R, the single env's detector) and its
start stream.  Sub-env ``i`` is therefore the single env, step for step:

* ``reset(seed=s)`` (an int: robot ``i`` gets ``s + i``, as ``SyncVectorEnv`` seeds its
  sub-envs; or a list of N ints) builds a fresh engine whose robot ``i`` has the simulator
  seed and start stream of ``KheperaEnv.reset(seed=s + i)``, at time 0;
* each ``step`` moves the one clock by the tick period (the same float sum as the single
  env's), and every robot spends that tick either on its action or, the step after its
  episode ended, on the single env's unseeded ``reset()``: ``@RESET`` (a start from its
  start stream, wheels stopped), the tick with the wheels stopped, the detector reset and the
  readings assessed with no action.  Both of the single env's calls take one tick, which is
  why one clock for all robots can give every robot the single env's time and so its noise
  (counter-based on the sub-step);
* the same observations (the 16 readings as ``dtype``, or the Table 1 state through the
  batch encoder, :class:`~khepera_rt.learn.batched.BatchEncoder`, equal to the single
  encoder), the same rewards, terminated at a goal, truncated after ``max_episode_steps``
  steps of an episode (as ``TimeLimit`` counts them; both flags when both hold).

Autoreset: Gymnasium's ``NEXT_STEP`` mode (``metadata["autoreset_mode"]``), as
``SyncVectorEnv``'s default: the step after a sub-env returns ``terminated`` or ``truncated``,
its action is ignored and that step returns the first observation of its new episode, with
reward 0 and both flags False.  ``tests/test_gym_vector.py`` checks all of it against
``SyncVectorEnv`` of single envs and against the single env, across goals and time limits.

Infos are ``SyncVectorEnv``'s layout: each single-env key (``readings``, ``kind``, ``goal``,
``collision``, ``turning``, ``time``) as an array over the robots with its ``_key`` mask (all
True: every robot reports every key on every step).

What it does not do, because the robots share one clock: a reset of some robots only
(``options={"reset_mask": ...}``) or an unseeded ``reset()`` of some only; a seed list with
None entries on a running vector (its robots cannot restart at time 0 while the others go
on).  ``reset()`` without a seed resets every robot as the single env's unseeded ``reset()``
does (the first one draws the N run seeds from :attr:`np_random`).  Rendering is not
offered (the single env renders one robot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from khepera_rt.config import Config
from khepera_rt.gym.env import _SEED_DRAW, MAX_EPISODE_STEPS, KheperaEnv
from khepera_rt.learn.batched import BatchEncoder
from khepera_rt.sim.arena import Arena
from khepera_rt.sim.engine import SUBSTEP_S, Engine
from khepera_rt.sim.firmware import start_stream
from khepera_rt.task import N_ACTIONS, RewardDetector

__all__ = ["KheperaVectorEnv"]


class _Tick(NamedTuple):
    """What the reward detector reads of one robot's readings (the engine's are in range by
    construction, so without :class:`~khepera_rt.client.Readings`' checks)."""

    proximity: list[int]
    light: list[int]


class KheperaVectorEnv(VectorEnv[Any, Any, Any]):
    """N copies of the paper's task on one simulator engine (see the module docstring)."""

    metadata: dict[str, Any] = {  # noqa: RUF012
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": [],
    }

    def __init__(
        self,
        num_envs: int = 1,
        config: Config | None = None,
        *,
        arena: str | Path | Arena | None = None,
        obs: str = "readings",
        dtype: Any = np.float32,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        render_mode: str | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: expected an int >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps: expected an int >= 1 or None, got {max_episode_steps!r}"
            )
        if render_mode is not None:
            raise ValueError(f"render_mode: {render_mode!r} is not supported by the vector env")
        # One single env, never reset, checks the arguments and gives the spaces, the action
        # table and the arena: the vector env is that env's task, not a second description.
        single = KheperaEnv(config, arena=arena, obs=obs, dtype=dtype)
        self.config = single.config
        self.arena = single.arena
        self.obs_kind = single.obs_kind
        self.period = single.period
        self.max_episode_steps = max_episode_steps
        self.num_envs = num_envs
        self.render_mode = None
        self._dtype = single._dtype
        self._speeds = np.array(single.speeds, dtype=np.int64)
        self._encoder = BatchEncoder(single.encoding)
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.single_observation_space = single.observation_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.detectors = [RewardDetector(self.config.reward) for _ in range(num_envs)]
        """Each robot's reward detector (the paper's R, as the single env's)."""
        self.engine: Engine | None = None
        """The N robots (built by the first reset, rebuilt by each seeded one)."""
        self.run_seeds: list[int] | None = None
        """Each robot's ``runtime.seed`` (what ``KheperaEnv.run_seed`` would be)."""
        self._starts: list[np.random.Generator] = []
        self._time = 0.0
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._all = np.arange(num_envs)
        self._ones = np.ones(num_envs, dtype=bool)

    # --- the Gymnasium API ------------------------------------------------------------------

    def reset(
        self,
        *,
        seed: int | Sequence[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """Every robot starts an episode: fresh robots for a seed, else the next start of
        each robot (see the module docstring)."""
        if options:
            raise ValueError(
                f"reset: options are not supported, got {sorted(options)} (the robots share "
                "one clock, so a reset_mask reset of some would move the others' time too)"
            )
        n = self.num_envs
        roots: list[int] | None = None
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
            roots = [int(seed) + i for i in range(n)]
        elif seed is not None:
            given = list(seed) if isinstance(seed, Sequence) else [seed]
            if len(given) != n or not all(
                isinstance(s, int | np.integer) and not isinstance(s, bool) for s in given
            ):
                raise ValueError(
                    f"reset: seed must be an int, None, or a list of {n} ints (one clock for "
                    f"all robots: they restart together), got {seed!r}"
                )
            roots = [int(s) for s in given]
        elif self.engine is None:
            roots = [int(self.np_random.integers(_SEED_DRAW)) for _ in range(n)]
        if roots is not None:
            self._build(roots)
            self._time = 0.0  # the single env's first tick reads at once, at t = 0
        else:
            self._put_back(self._all)
            self._time += self.period
            self._advance()
        assert self.engine is not None
        for detector in self.detectors:
            detector.reset()
        self._elapsed[:] = 0
        self._autoreset[:] = False
        sample = self.engine.read_sensors()
        rows = sample.tolist()
        outcomes = [
            d.assess(_Tick(r[:8], r[8:]), None)  # type: ignore[arg-type]
            for d, r in zip(self.detectors, rows, strict=True)
        ]
        return self._observe(sample), self._infos(sample, outcomes)

    def step(
        self, actions: Any
    ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One 0.1 s tick of every robot: its action, or (the step after its episode ended)
        its reset; rewards of the paper's R; terminated at a goal, truncated at the limit."""
        engine = self.engine
        if engine is None:
            raise ResetNeeded("step() before reset(): call reset() first")
        a = np.asarray(actions)
        if (
            a.shape != (self.num_envs,)
            or not np.issubdtype(a.dtype, np.integer)
            or (a.size and (a.min() < 0 or a.max() >= N_ACTIONS))
        ):
            raise ValueError(
                f"actions: expected {self.num_envs} action indices 0..{N_ACTIONS - 1} "
                f"(an int array of shape ({self.num_envs},)), got {actions!r}"
            )
        resetting = self._autoreset
        if resetting.any():
            self._put_back(np.flatnonzero(resetting))
        movers = np.flatnonzero(~resetting)
        if movers.size:
            pick = self._speeds[a[movers]]
            engine.set_speeds(pick[:, 0], pick[:, 1], movers)
        self._time += self.period  # the single env's sum of periods
        self._advance()
        sample = engine.read_sensors()
        rows = sample.tolist()
        resets = resetting.tolist()
        n = self.num_envs
        outcomes = []
        # one robot at a time, its own detector (plain Python: per-element numpy assignment
        # would cost more than the loop; the arrays are built once below)
        for detector, row, act, fresh in zip(self.detectors, rows, a.tolist(), resets,
                                             strict=True):  # fmt: skip
            if fresh:
                # the single env's unseeded reset(): a new episode, assessed with no action
                detector.reset()
                act = None
            outcomes.append(detector.assess(_Tick(row[:8], row[8:]), act))  # type: ignore[arg-type]
        rewards = np.array([0.0 if f else o.reward for o, f in zip(outcomes, resets, strict=True)])
        terminated = np.array(
            [not f and o.goal for o, f in zip(outcomes, resets, strict=True)], dtype=bool
        )
        self._elapsed[resetting] = 0
        self._elapsed[~resetting] += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(n, dtype=bool)
        else:
            truncated = ~resetting & (self._elapsed >= self.max_episode_steps)
        self._autoreset = terminated | truncated
        return self._observe(sample), rewards, terminated, truncated, self._infos(sample, outcomes)

    # --- inside -----------------------------------------------------------------------------

    def _build(self, roots: list[int]) -> None:
        """Fresh robots: robot ``i`` is the robot of ``KheperaEnv.reset(seed=roots[i])``."""
        from khepera_rt.runtime import seeds

        sim_seeds = [seeds(r)[0] for r in roots]
        self.run_seeds = roots
        self.engine = Engine(self.arena, sim_seeds, noise=self.config.sim.noise)
        self._starts = [start_stream(s) for s in sim_seeds]
        # the firmware's construction ends with its first @RESET
        self._put_back(self._all)

    def _put_back(self, robots: np.ndarray) -> None:
        """``@RESET`` of ``robots`` (the firmware's ``reset_episode`` in an arena of one's own):
        wheels stopped, a start drawn from each robot's start stream."""
        engine = self.engine
        assert engine is not None
        engine.set_speeds(0, 0, robots)
        for i in robots.tolist():
            x, y, theta = self.arena.draw_start(self._starts[i])
            engine.place(i, x, y, theta)

    def _advance(self) -> None:
        """Integrate every robot to the clock (the firmware's ``advance_to``: 10 ms sub-steps,
        the time quantised as there)."""
        assert self.engine is not None
        self.engine.advance_to_step(math.floor(self._time / SUBSTEP_S + 1e-6))

    def _observe(self, sample: np.ndarray) -> Any:
        if self.obs_kind == "state":
            return self._encoder.encode(sample)[0]
        return sample.astype(self._dtype)

    def _infos(self, sample: np.ndarray, outcomes: list[Any]) -> dict[str, Any]:
        n = self.num_envs
        kinds = np.empty(n, dtype=object)
        kinds[:] = [o.kind for o in outcomes]
        infos: dict[str, Any] = {
            "readings": sample.astype(np.int64),
            "kind": kinds,
            "goal": np.array([o.goal for o in outcomes], dtype=bool),
            "collision": np.array([o.collision for o in outcomes], dtype=bool),
            "turning": np.array([o.turning for o in outcomes], dtype=bool),
            "time": np.full(n, self._time),
        }
        for key in list(infos):
            infos[f"_{key}"] = self._ones.copy()
        return infos

    def close_extras(self, **kwargs: Any) -> None:
        self.engine = None
