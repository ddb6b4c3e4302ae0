"""One simulated Khepera II: a view of an :class:`~khepera_rt.sim.engine.Engine` of one robot.

The physics (kinematics, swept collisions, the IR and light models, the noise streams) is the
engine's, described in :mod:`khepera_rt.sim.engine`; this class gives one robot the scalar
interface the firmware (:mod:`khepera_rt.sim.firmware`) and the tools use: a pose in floats,
the wheels and counters by name, readings as lists, a trajectory, and a JSON state.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Final

import numpy as np

from khepera_rt.sim.arena import BODY_RADIUS_MM, Arena
from khepera_rt.sim.engine import (
    ACC_UNIT,
    DARK_LEVEL,
    IR_NOISE_SD,
    IR_RAY_OFFSETS_DEG,
    IR_RAY_WEIGHTS,
    IR_TABLE,
    IR_TABLE_MM,
    LIGHT_FLOOR,
    LIGHT_NOISE_SD,
    LIGHT_TABLE,
    LIGHT_TABLE_MM,
    MM_PER_PULSE,
    NOISE_BLOCK,
    PROFILE_DEFAULT,
    REFRESH_SUBSTEPS,
    SENSOR_POSES,
    SUBSTEP_S,
    WHEEL_BASE_MM,
    WHEEL_NOISE_SD,
    Engine,
    light_response,
    proximity_response,
)

__all__ = [
    "ACC_UNIT",
    "DARK_LEVEL",
    "IR_NOISE_SD",
    "IR_RAY_OFFSETS_DEG",
    "IR_RAY_WEIGHTS",
    "IR_TABLE",
    "IR_TABLE_MM",
    "LIGHT_FLOOR",
    "LIGHT_NOISE_SD",
    "LIGHT_TABLE",
    "LIGHT_TABLE_MM",
    "MM_PER_PULSE",
    "NOISE_BLOCK",
    "PROFILE_DEFAULT",
    "REFRESH_SUBSTEPS",
    "SENSOR_POSES",
    "SUBSTEP_S",
    "TRAJECTORY_LIMIT",
    "WHEEL_BASE_MM",
    "WHEEL_NOISE_SD",
    "SimulatedKhepera",
    "light_response",
    "proximity_response",
]

TRAJECTORY_LIMIT: Final = 200_000
"""Most trajectory samples kept (the oldest are dropped)."""

class SimulatedKhepera:
    """One simulated robot in an arena: pose, wheels, counters, sensors.

    Drive it with :meth:`set_speeds` and :meth:`advance_to_step`; read it with
    :meth:`read_sensors`.  The firmware (:mod:`khepera_rt.sim.firmware`) wraps it in the
    serial protocol.  The state lives in :attr:`engine`: robot 0 of an engine of one, or
    (``engine`` and ``index`` given) robot ``index`` of an engine of several, such as the
    robots of one shared arena (``Engine(shared=True)``), each behind its own firmware.
    """

    def __init__(
        self,
        arena: Arena,
        *,
        seed: int = 0,
        noise: bool = True,
        engine: Engine | None = None,
        index: int = 0,
    ) -> None:
        self.arena = arena
        if engine is None:
            engine = Engine(arena, [int(seed)], noise=noise)
            index = 0
        elif engine.arena is not arena or not 0 <= index < engine.n:
            raise ValueError(f"no robot {index} in this engine of {engine.n} in that arena")
        else:
            # the engine's seed and noise are the robot's: one source of truth
            seed, noise = engine.seeds[index], engine.noise
        self.seed = int(seed)
        self.noise = noise
        self.engine = engine
        self.index = int(index)
        self._me = np.array([self.index], dtype=np.int64)
        """The robot's index in its engine, as the engine's calls take robots."""
        self._trajectory: deque[tuple[float, float, float, float]] = deque(
            maxlen=TRAJECTORY_LIMIT
        )

    # --- the engine's state, by name --------------------------------------------------------

    @property
    def x(self) -> float:
        """mm."""
        return float(self.engine.x[self.index])

    @x.setter
    def x(self, value: float) -> None:
        self.engine.x[self.index] = value

    @property
    def y(self) -> float:
        """mm."""
        return float(self.engine.y[self.index])

    @y.setter
    def y(self, value: float) -> None:
        self.engine.y[self.index] = value

    @property
    def theta(self) -> float:
        """rad, kept within about +-pi."""
        return float(self.engine.theta[self.index])

    @theta.setter
    def theta(self, value: float) -> None:
        self.engine.theta[self.index] = value

    @property
    def step(self) -> int:
        """Sub-steps integrated since the start; the simulated time is ``step * SUBSTEP_S``."""
        return self.engine.step

    @step.setter
    def step(self, value: int) -> None:
        self.engine.step = int(value)

    @property
    def speed_l(self) -> int:
        """Left wheel speed, pulses / 10 ms."""
        return int(self.engine.speed[self.index, 0])

    @property
    def speed_r(self) -> int:
        """Right wheel speed, pulses / 10 ms."""
        return int(self.engine.speed[self.index, 1])

    @property
    def counter_l(self) -> float:
        """Left wheel counter, pulses."""
        return float(self.engine.counter[self.index, 0])

    @counter_l.setter
    def counter_l(self, value: float) -> None:
        self.engine.counter[self.index, 0] = value

    @property
    def counter_r(self) -> float:
        """Right wheel counter, pulses."""
        return float(self.engine.counter[self.index, 1])

    @counter_r.setter
    def counter_r(self, value: float) -> None:
        self.engine.counter[self.index, 1] = value

    @property
    def position_target(self) -> tuple[float, float] | None:
        """Counter targets of position mode (``C``), pulses; ``None`` in speed mode."""
        e = self.engine
        if not e.position_mode[self.index]:
            return None
        target = e.position_target[self.index]
        return float(target[0]), float(target[1])

    @property
    def position_max_speed(self) -> tuple[int, int]:
        """Largest wheel speeds in position mode (``J``), pulses / 10 ms."""
        v = self.engine.position_max_speed[self.index]
        return int(v[0]), int(v[1])

    @property
    def position_acc(self) -> tuple[int, int]:
        """Accelerations of position mode (``J``), 1/256 pulse / 10 ms per 10 ms."""
        v = self.engine.position_acc[self.index]
        return int(v[0]), int(v[1])

    @property
    def profile_speed(self) -> tuple[float, float]:
        """The wheels' speeds of position mode's profile, pulses / 10 ms (not rounded)."""
        v = self.engine.profile_speed[self.index]
        return float(v[0]), float(v[1])

    @property
    def blocked(self) -> bool:
        """A wall stopped the last moving sub-step."""
        return bool(self.engine.blocked[self.index])

    # --- pose -------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated seconds since the start."""
        return self.engine.step * SUBSTEP_S

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x mm, y mm, theta rad in (-pi, pi])."""
        th = self.theta
        return self.x, self.y, math.atan2(math.sin(th), math.cos(th))

    def place(self, x: float, y: float, theta: float) -> None:
        """Put the robot at a pose (mm, mm, rad), as a hand would; refuses a blocked spot
        (a wall, or in a shared arena another robot's body)."""
        why = self.arena.where_blocked(x, y) or self.robot_in_the_way(x, y)
        if why is not None:
            raise ValueError(f"cannot place the robot at ({x:.1f}, {y:.1f}): {why}")
        self.engine.place(self.index, x, y, theta)
        self._record()

    def robot_in_the_way(self, x: float, y: float) -> str | None:
        """In a shared arena, the other robot a body at (x, y) would overlap (``None``: none)."""
        e = self.engine
        if not e.shared:
            return None
        gap = np.hypot(e.x - x, e.y - y)
        gap[self.index] = np.inf
        j = int(np.argmin(gap))
        if gap[j] < 2 * BODY_RADIUS_MM:
            return f"robot {j + 1}'s body is there ({gap[j]:.1f} mm between the centres)"
        return None

    @property
    def in_goal(self) -> bool:
        """The body's centre is inside the arena's goal area."""
        return self.arena.in_goal(self.x, self.y)

    @property
    def clearance(self) -> float:
        """Gap between the body and the nearest wall, mm."""
        return self.arena.clearance(self.x, self.y) - BODY_RADIUS_MM

    @property
    def in_contact(self) -> bool:
        """Touching a wall: stopped by one, or within 0.5 mm of one."""
        return self.blocked or self.clearance <= 0.5

    @property
    def trajectory(self) -> np.ndarray:
        """Recorded (t s, x mm, y mm, theta rad) rows, one per advance (at most the last 200k)."""
        if not self._trajectory:
            return np.zeros((0, 4))
        return np.asarray(self._trajectory, dtype=float)

    def clear_trajectory(self) -> None:
        self._trajectory.clear()
        self._record()

    def _record(self) -> None:
        self._trajectory.append((self.time, self.x, self.y, self.theta))

    # --- motion -----------------------------------------------------------------------------

    def set_speeds(self, left: int, right: int) -> None:
        """Speed mode: wheel speeds in pulses / 10 ms, from the next sub-step on."""
        self.engine.set_speeds(int(left), int(right), robots=self._me)

    def set_position_target(self, left: float, right: float) -> None:
        """Position mode (``C``): drive each wheel's counter to its target, pulses.

        The profile starts from the wheels' present speeds (a move ordered while the robot
        runs brakes or speeds up from there, it does not jump)."""
        self.engine.set_position_target(self.index, left, right)

    def set_profile(self, max_speed: tuple[int, int], acc: tuple[int, int]) -> None:
        """``J``: position mode's top speeds (pulses / 10 ms) and accelerations (1/256 pulse
        / 10 ms per 10 ms) of the left and right wheels; 0 is taken as 1."""
        e, i = self.engine, self.index
        e.position_max_speed[i] = (max(int(max_speed[0]), 1), max(int(max_speed[1]), 1))
        e.position_acc[i] = (max(int(acc[0]), 1), max(int(acc[1]), 1))

    def reset_profile(self) -> None:
        """Position mode's profile back to the defaults (what a reset of the robot does)."""
        self.set_profile((PROFILE_DEFAULT[0],) * 2, (PROFILE_DEFAULT[1],) * 2)

    @property
    def on_target(self) -> tuple[bool, bool]:
        """Per wheel: in position mode within half a pulse of its target and at rest; in
        speed mode at rest."""
        target = self.position_target
        if target is None:
            return self.speed_l == 0, self.speed_r == 0
        out = []
        for t, counter, v in zip(
            target, (self.counter_l, self.counter_r), self.profile_speed, strict=True
        ):
            out.append(abs(t - counter) < 0.5 and abs(v) < 0.5)
        return out[0], out[1]

    def advance_to_step(self, target: int) -> None:
        """Integrate sub-steps until ``self.step == target`` (no-op if already there)."""
        if target - self.engine.step <= 0:
            return
        self.engine.advance_to_step(target)
        self._record()

    # --- sensors ----------------------------------------------------------------------------

    def read_sensors(self) -> tuple[list[int], list[int]]:
        """(proximity 0..1023, light 0..512) of the 8 sensors, as of this refresh period."""
        values = self.engine.read_sensors(self._me)[0].tolist()
        return values[:8], values[8:]

    def noise_free_readings(self) -> tuple[np.ndarray, np.ndarray]:
        """The sensor model without noise at the current pose (floats; for tests and plots)."""
        return self._model(self.x, self.y, self.theta)

    def _model(self, x: float, y: float, th: float) -> tuple[np.ndarray, np.ndarray]:
        prox, light = self.engine.model(np.array([x]), np.array([y]), np.array([th]))
        return prox[0], light[0]

    # --- state ------------------------------------------------------------------------------

    def get_state(self) -> dict[str, Any]:
        """JSON-able state: with the seed and arena, enough to continue exactly."""
        e = self.engine
        target = self.position_target
        index = int(e.sample_index[self.index])
        sample = e.sample[self.index].tolist() if index >= 0 else []
        return {
            "x": self.x,
            "y": self.y,
            "theta": self.theta,
            "step": self.step,
            "speed": [self.speed_l, self.speed_r],
            "counter": [self.counter_l, self.counter_r],
            "position_target": None if target is None else list(target),
            "position_max_speed": list(self.position_max_speed),
            "position_acc": list(self.position_acc),
            "profile_speed": list(self.profile_speed),
            "blocked": self.blocked,
            # The reading of the current refresh period, if taken: a request later in the
            # same period must get it back after a resume too.
            "sample": [index, sample[:8], sample[8:]],
        }

    def set_state(self, state: dict[str, Any]) -> None:
        e = self.engine
        e.x[self.index] = float(state["x"])
        e.y[self.index] = float(state["y"])
        e.theta[self.index] = float(state["theta"])
        e.step = int(state["step"])
        e.speed[self.index] = [int(v) for v in state["speed"]]
        e.drive[self.index] = e.speed[self.index]
        e.counter[self.index] = [float(v) for v in state["counter"]]
        target = state.get("position_target")
        e.position_mode[self.index] = target is not None
        if target is not None:
            e.position_target[self.index] = (float(target[0]), float(target[1]))
        e.position_max_speed[self.index] = [int(v) for v in
                                   state.get("position_max_speed", (PROFILE_DEFAULT[0],) * 2)]
        e.position_acc[self.index] = [int(v) for v in
                                      state.get("position_acc", (PROFILE_DEFAULT[1],) * 2)]
        e.profile_speed[self.index] = [float(v) for v in state.get("profile_speed", (0.0, 0.0))]
        if target is not None:
            # position mode integrates the profile's speeds, not the rounded ones
            e.drive[self.index] = e.profile_speed[self.index]
        e.blocked[self.index] = bool(state.get("blocked", False))
        index, prox, light = state.get("sample", (-1, [], []))
        e.sample_index[self.index] = int(index)
        if int(index) >= 0:
            e.sample[self.index] = [int(v) for v in (*prox, *light)]
        self._record()
