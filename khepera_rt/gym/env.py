""":class:`KheperaEnv`: the simulated Khepera and the paper's task as a Gymnasium environment.

One step is one tick of ``serve --fast`` and of the experiment
(:func:`khepera_rt.runtime.build_fast_loop`), with the same objects doing the same work, minus
the serial protocol between them:

* the robot is :func:`khepera_rt.sim.firmware.make_firmware`'s (the one physics): the action's
  wheel speeds (:func:`khepera_rt.client.action_speeds` of ``[actions]``) are set as the ``D``
  command sets them, the simulated clock moves one ``runtime.tick_period`` (0.1 s) on the same
  float sum as the runtime's :class:`~khepera_rt.runtime.VirtualClock`, and
  :meth:`~khepera_rt.sim.firmware.SimulatedFirmware.advance_to` integrates the 10 ms sub-steps
  with the counter-based wheel and sensor noise;
* the readings are what ``N`` and ``O`` answer (:meth:`SimulatedKhepera.read_sensors`);
* the reward is :meth:`khepera_rt.task.RewardDetector.assess` of those readings and the action
  (the paper's R: +200 goal, -5 obstacle, -4 turning in place, from ``[reward]``);
* a goal ends the episode (``terminated``); ``reset()`` then does what the runtime does after a
  goal: the simulator's ``@RESET`` (:meth:`SimulatedFirmware.reset_episode`: a start pose from
  the arena, drawn from the simulator's seeded start stream, wheels stopped), one tick with the
  wheels stopped, the detector reset, and the readings of that tick (assessed with no last
  action, as the runtime's first tick of an episode is).  ``truncated`` comes from Gymnasium's
  ``TimeLimit`` (``max_episode_steps`` of the registration, or of ``gymnasium.make``).

So the env fed the actions a ``--fast`` run chose gives that run's readings and rewards, tick
for tick (``tests/test_gym.py`` checks it against :func:`build_fast_loop` itself).  What it
leaves out is the link: the codec, the client's reply checks and its plausibility re-read of a
light reading that falls by 80 % in a tick (never in a fault-free simulation that the
equivalence test has seen); position-mode actions (``actions.mode = "position"``) are refused.
One more difference, for arenas whose start reads as the goal: the runtime counts a goal on
the first tick of an episode and resets again, while ``reset()`` cannot end an episode, so it
returns that tick with ``info["goal"]`` True and the first step's reading decides (the shipped
arenas' starts are far from the lamp).

Seeding: ``reset(seed=s)`` seeds Gymnasium's ``np_random`` with ``s`` and builds a fresh simulated
robot whose noise and start streams are the simulator's of a run with ``runtime.seed = s``
(:func:`khepera_rt.runtime.seeds`), so the same seed gives the same episodes.  The first
``reset()`` without a seed draws that run seed from ``np_random`` (entropy-seeded by Gymnasium);
later resets without a seed continue the same robot (its clock and streams go on), which is
how the runtime's episodes follow one another.

Observations: ``obs="readings"``: a ``Box`` of 16, the 8 proximity readings (0..1023) then the 8
light readings (0..512; lower is brighter), ``dtype`` float32 by default (exact: every reading
is an integer) or any numpy integer type; ``obs="state"``: ``Discrete(162)``, the state of the
paper's Table 1 (:data:`khepera_rt.learn.encoding.TABLE1`).  ``info`` holds the readings
(``"readings"``, int64), what the detector saw (``"kind"``: ``"goal"``,
``"obstacle"``, ``"turning"`` or ``""``; ``"goal"``, ``"collision"``, ``"turning"``), and the
simulated ``"time"`` in seconds.

``render_mode="rgb_array"`` draws the arena and the robot with :mod:`khepera_rt.sim.plot`
(matplotlib, on its own Agg canvas: about 0.1 s a frame, for looking at, not for training).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from khepera_rt.client import ACTION_NAMES, LIGHT_RANGE, N_SENSORS, PROXIMITY_RANGE, Readings
from khepera_rt.client import action_speeds as _action_speeds
from khepera_rt.config import Config
from khepera_rt.learn.encoding import TABLE1
from khepera_rt.sim.arena import Arena, load_arena
from khepera_rt.sim.firmware import SimulatedFirmware, make_firmware
from khepera_rt.task import N_ACTIONS, Outcome, RewardDetector

__all__ = ["MAX_EPISODE_STEPS", "OBS_KINDS", "KheperaEnv"]

OBS_KINDS: Final = ("readings", "state")
"""The observation kinds: the 16 raw readings, or the Table 1 state."""

_READING_HIGH: Final = np.array([PROXIMITY_RANGE[1]] * N_SENSORS + [LIGHT_RANGE[1]] * N_SENSORS)
_SEED_DRAW: Final = 2**32
"""A run seed drawn from ``np_random`` is below this (``runtime.seed``'s range)."""
MAX_EPISODE_STEPS: Final = 1000
"""Default episode limit: 100 s of robot time at the paper's 0.1 s tick (``TimeLimit``
truncates there; a learned route of the default arena takes about 60 ticks)."""


class KheperaEnv(gym.Env[Any, Any]):
    """The paper's task on the simulated Khepera: Discrete(4) actions, the readings or the
    Table 1 state, the paper's reward (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        config: Config | None = None,
        *,
        arena: str | Path | Arena | None = None,
        obs: str = "readings",
        dtype: Any = np.float32,
        render_mode: str | None = None,
    ) -> None:
        if config is None:
            config = Config()
        if not isinstance(config, Config):
            raise TypeError(
                f"config: expected a khepera_rt.config.Config, got {type(config).__name__} "
                "(khepera_rt.config.load_config reads a TOML file into one)"
            )
        if config.actions.mode != "speed":
            raise ValueError(
                f"config.actions.mode = {config.actions.mode!r}: the Gymnasium env drives the "
                "robot in speed mode only (the paper's 'D' actions)"
            )
        if obs not in OBS_KINDS:
            raise ValueError(f"obs: {obs!r} is not one of {', '.join(map(repr, OBS_KINDS))}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: {render_mode!r} is not supported (None or 'rgb_array')")
        try:
            self._dtype = np.dtype(dtype)
        except TypeError:
            raise ValueError(f"dtype: {dtype!r} is not a numpy dtype") from None
        if not (
            np.issubdtype(self._dtype, np.floating) or np.issubdtype(self._dtype, np.integer)
        ) or (np.issubdtype(self._dtype, np.integer) and np.iinfo(self._dtype).max < 1023):
            raise ValueError(
                f"dtype: {self._dtype} cannot hold readings 0..1023 (use a float or an integer "
                "type of 16 bits or more)"
            )
        if arena is None:
            arena = config.sim.arena
        if not isinstance(arena, Arena | str | Path):
            raise TypeError(
                f"arena: expected a shipped arena name, a TOML path or an Arena, "
                f"got {type(arena).__name__}"
            )
        self.config = config
        self.arena = arena if isinstance(arena, Arena) else load_arena(arena)
        self.obs_kind = obs
        self.render_mode = render_mode
        self.period = config.runtime.tick_period
        self.speeds = _action_speeds(config.actions)
        self.action_names = ACTION_NAMES
        self.encoding = TABLE1
        self.action_space: spaces.Space[Any] = spaces.Discrete(N_ACTIONS)
        self.observation_space: spaces.Space[Any]
        if obs == "readings":
            self.observation_space = spaces.Box(
                low=np.zeros(2 * N_SENSORS, dtype=self._dtype),
                high=_READING_HIGH.astype(self._dtype),
                dtype=self._dtype,
            )
        else:
            self.observation_space = spaces.Discrete(self.encoding.n_states)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.period)}
        self.detector = RewardDetector(config.reward)
        self.firmware: SimulatedFirmware | None = None
        """The simulated robot (built by the first reset, rebuilt by each seeded one)."""
        self.run_seed: int | None = None
        """The ``runtime.seed`` whose simulator this is (see the module docstring)."""
        self._time = 0.0
        self._done = False

    # --- the Gymnasium API ------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """A new episode: a fresh robot for a seed, else the next start of the same robot."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset: options are not supported, got {sorted(options)}")
        fw = self.firmware
        if seed is not None or fw is None:
            root = seed if seed is not None else int(self.np_random.integers(_SEED_DRAW))
            fw = self._build(root)
            self._time = 0.0  # the runtime's first tick reads at once, at t = 0
        else:
            # the runtime after a goal: @RESET, no action, the next tick's readings
            fw.reset_episode()
            self._time += self.period
            fw.advance_to(self._time)
        self.detector.reset()
        self._done = False
        prox, light = fw.robot.read_sensors()
        outcome = self.detector.assess(Readings(tuple(prox), tuple(light)), None)
        return self._observe(prox, light, outcome)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """One 0.1 s action; the reward of the paper's R for it; terminated at a goal."""
        fw = self.firmware
        if fw is None:
            raise ResetNeeded("step() before reset(): call reset() first")
        if self._done:
            raise ResetNeeded("the episode ended at a goal: call reset() before step()")
        if not (type(action) is int and 0 <= action < N_ACTIONS) and not (
            self.action_space.contains(action)
        ):
            raise ValueError(
                f"action: {action!r} is not an action index 0..{N_ACTIONS - 1} "
                f"({', '.join(ACTION_NAMES)})"
            )
        a = int(action)
        robot = fw.robot
        left, right = self.speeds[a]
        robot.set_speeds(left, right)  # what the firmware's 'D,l,r' does
        self._time += self.period  # the VirtualClock's sum of periods
        fw.advance_to(self._time)
        prox, light = robot.read_sensors()
        outcome = self.detector.assess(Readings(tuple(prox), tuple(light)), a)
        if outcome.goal:
            self._done = True
        obs, info = self._observe(prox, light, outcome)
        return obs, outcome.reward, outcome.goal, False, info

    def render(self) -> np.ndarray | None:
        """An RGB frame of the arena and the robot (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from khepera_rt.sim.plot import _draw_robot, break_at_jumps, draw_arena

        fig = Figure(figsize=(4.8, 3.9), dpi=100, layout="constrained")
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        draw_arena(ax, self.arena)
        if self.firmware is not None:
            robot = self.firmware.robot
            path = robot.trajectory[-600:]
            if len(path) > 1:
                xy = break_at_jumps(path)
                ax.plot(xy[:, 0], xy[:, 1], color="tab:red", lw=1)
            _draw_robot(ax, robot.pose)
            ax.set_title(f"t = {robot.time:.1f} s", fontsize=8)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()

    # --- inside -----------------------------------------------------------------------------

    def _build(self, root: int) -> SimulatedFirmware:
        from khepera_rt.runtime import seeds

        sim_seed, _, _ = seeds(root)
        self.run_seed = root
        self.firmware = make_firmware(arena=self.arena, seed=sim_seed, noise=self.config.sim.noise)
        return self.firmware

    def _observe(
        self, prox: list[int], light: list[int], outcome: Outcome
    ) -> tuple[Any, dict[str, Any]]:
        info: dict[str, Any] = {
            "readings": np.array(prox + light, dtype=np.int64),
            "kind": outcome.kind,
            "goal": outcome.goal,
            "collision": outcome.collision,
            "turning": outcome.turning,
            "time": self._time,
        }
        if self.obs_kind == "state":
            state, _, _ = self.encoding.encode(prox, light)
            return state, info
        return np.array(prox + light, dtype=self._dtype), info
