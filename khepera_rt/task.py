"""The task: the paper's reward R(s, a) detected from the readings, and when an episode ends.

After every action the runtime reads the sensors and asks :meth:`RewardDetector.assess` what
that action earned.  The rules (Section V of the paper; every threshold in
:class:`~khepera_rt.config.RewardConfig`, section ``[reward]``):

The paper gives only words for each case, so each has readings to choose from (the defaults
are the ones calibrated on the paper's Random Search, ``docs/results/calibration/``):

* **goal** (``goal_reward``, +200), "reaches the goal area": the ``goal_light_sensors``
  (default all 8) combined by ``goal_light_combine`` - ``"min"`` (default: the brightest
  sensor, so the robot is near the lamp whatever its heading) or ``"mean"`` (with sensors 2
  and 3: the robot faces the lamp) - read at or below ``goal_light_max`` (default 150; lower
  is brighter: 150 within about 134 mm facing a 50 W lamp, 100 within 101 mm).
  ``goal_reached_by``: ``"move"`` (default): only a forward or backward action reaches the
  goal (a turn on the spot changes which sensor faces the lamp, not where the robot is), or
  ``"any_action"``.  The episode ends.
* **obstacle** (``obstacle_penalty``, -5), "access or crush to the obstacle": a contact is a
  proximity reading at or above ``obstacle_proximity_min`` (default 1000, about 10 mm from
  white paper).  ``obstacle_rule``: ``"onset"`` (default) penalises a contact once, when it
  begins, and the contact lasts until every reading is below ``obstacle_clear_below`` (the
  robot got clear); ``"tick"`` penalises every tick in contact; ``"access_or_crush"`` is the
  onset plus every tick whose action drives further into the contact (forward with a front
  sensor, backward with a rear one at the contact level).
* **turning in place** (``turn_penalty``, -4), "keep turning at the same place": the last
  action was a turn that makes the run of turns longer than ``turn_run_length`` (default 12,
  i.e. 1.2 s at the paper's 0.1 s tick, 166 degrees).  ``turn_rule``: ``"place"`` (default)
  counts turns in both directions and lets a reverse neither end nor lengthen the run: only
  forward, no action (``last_action=None``: the first tick, or one after a lost tick when the
  motors were stopped) or a goal's reset ends it.  That reads "at the same place" for a
  reverse that barely moves the robot (the calibrated 1 pulse / 10 ms: 0.8 mm an action),
  where turns broken by reverses keep the robot where it was.  ``"either"`` counts
  consecutive turns in both directions, since turning right and left by turns also stays at
  the same place, and any other action ends the run; ``"same_direction"`` counts turns in
  one direction, so the other turn starts a new run.  Every further turn of the run is
  penalised again, and only a turn is (a reverse inside a long ``"place"`` run is not).
  ``tests/benchmarks/still_spells.py`` measures how much turning a reading misses.
* otherwise 0.

How they combine: as in the paper's R, which is a list of cases, **rewards never add**; the
first case that holds gives the reward, in the order goal, obstacle, turning.  So a goal
reached while touching the lamp's stand is +200, and a turn in place against a wall is -5,
not -9.  :class:`Outcome` still reports every condition that held (``collision`` and
``turning`` flags), so the events and the monitor show them all.

After a goal the robot is put back at the start:

* simulated robot: the runtime sends ``@RESET`` (:meth:`khepera_rt.client.RobotClient.sim_reset`
  returns True) and learning goes on at once;
* real robot: ``sim_reset`` returns False (the firmware answers ``Command not found``).  The
  reset is then an **operator step**: the runtime stops the motors (``D,0,0``), publishes the
  goal event, and waits for the operator to carry the robot back to the start and confirm;
  then learning goes on.

Either way the runtime calls :meth:`RewardDetector.reset` so neither a run of turns nor a
contact carries over into the new episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

from khepera_rt.client import N_SENSORS, Readings
from khepera_rt.config import RewardConfig

__all__ = ["N_ACTIONS", "TURN_ACTIONS", "Outcome", "RewardDetector"]

N_ACTIONS: Final = 4
"""forward, backward, turn right, turn left (see ``khepera_rt.client.ACTION_NAMES``)."""
TURN_ACTIONS: Final = frozenset({2, 3})
"""Action indices that turn the robot on the spot."""
MOVE_ACTIONS: Final = frozenset({0, 1})
"""Action indices that move the robot (forward, backward)."""
BACKWARD_ACTION: Final = 1
"""The reverse's action index."""


@dataclass(frozen=True, slots=True)
class Outcome:
    """What the last action earned: the reward and every condition seen."""

    reward: float
    goal: bool
    collision: bool
    """In contact this tick (a proximity reading at or above the obstacle threshold)."""
    turning: bool
    """This turn makes the run of turns longer than ``turn_run_length``."""
    kind: str = ""
    """Which case of R gave :attr:`reward`: "goal", "obstacle", "turning", or "" for 0."""


FRONT_SENSORS: Final = (1, 2, 3, 4)
"""Proximity sensors that face the way 'forward' drives (45, 10, -10, -45 degrees)."""
REAR_SENSORS: Final = (6, 7)
"""Proximity sensors that face the way 'backward' drives."""


def _drives_into(proximity: Sequence[int], action: int | None, level: int) -> bool:
    """Whether ``action`` pushes towards a sensor that reads ``level`` or more."""
    if action == 0:
        return any(proximity[i] >= level for i in FRONT_SENSORS)
    if action == 1:
        return any(proximity[i] >= level for i in REAR_SENSORS)
    return False


class RewardDetector:
    """The paper's R(s, a) from the readings after each action (rules: module docstring)."""

    def __init__(self, config: RewardConfig) -> None:
        if not config.goal_light_sensors:
            raise ValueError("reward.goal_light_sensors: needs at least one sensor index")
        for i in config.goal_light_sensors:
            if not 0 <= i < N_SENSORS:
                raise ValueError(
                    f"reward.goal_light_sensors: index {i} is outside 0..{N_SENSORS - 1}"
                )
        if config.obstacle_clear_below > config.obstacle_proximity_min:
            raise ValueError(
                f"reward.obstacle_clear_below: {config.obstacle_clear_below} is above "
                f"reward.obstacle_proximity_min {config.obstacle_proximity_min}: a contact "
                "could end while it still holds"
            )
        self.config = config
        self._goal_sensors = tuple(config.goal_light_sensors)
        self._goal_all = self._goal_sensors == tuple(range(N_SENSORS))
        self._goal_min = config.goal_light_combine == "min"
        self._goal_by_move = config.goal_reached_by == "move"
        self._onset = config.obstacle_rule in ("onset", "access_or_crush")
        self._crush = config.obstacle_rule == "access_or_crush"
        self._same_direction = config.turn_rule == "same_direction"
        self._reverse_keeps_run = config.turn_rule == "place"
        self._turn_run = 0
        self._turn_action = -1
        self._in_contact = False

    @property
    def turn_run(self) -> int:
        """Consecutive turn actions so far (in one direction with the same_direction rule; with
        the place rule, reverses between them do not break the run)."""
        return self._turn_run

    def goal_light(self, light: Sequence[float]) -> float:
        """The goal rule's light reading: the ``goal_light_sensors`` of ``light`` (8 readings,
        lower is brighter) combined by ``goal_light_combine``; the goal needs it at or below
        ``goal_light_max``.  The one place that combination is made
        (:func:`khepera_rt.sim.route.shortest_route` reads it here too)."""
        # all 8 sensors (the default): the readings themselves, without a copy
        values = light if self._goal_all else [light[i] for i in self._goal_sensors]
        return min(values) if self._goal_min else sum(values) / len(values)

    def assess(self, readings: Readings, last_action: int | None) -> Outcome:
        """The reward of ``last_action`` given the ``readings`` taken after it."""
        if last_action is not None and not 0 <= last_action < N_ACTIONS:
            raise ValueError(f"last_action: {last_action} is not an action index 0..3")
        cfg = self.config
        if last_action in TURN_ACTIONS:
            if self._same_direction and last_action != self._turn_action:
                self._turn_run = 1
            else:
                self._turn_run += 1
            self._turn_action = last_action
        elif last_action == BACKWARD_ACTION and self._reverse_keeps_run:
            pass  # "place": the reverse leaves the robot where it was turning
        else:
            self._turn_run = 0
            self._turn_action = -1
        goal = self.goal_light(readings.light) <= cfg.goal_light_max
        if self._goal_by_move and last_action not in MOVE_ACTIONS:
            # a turn on the spot (or no action) reaches no area: the next move may
            goal = False
        nearest = max(readings.proximity)
        collision = nearest >= cfg.obstacle_proximity_min
        # "access or crush to the obstacle": with the onset reading one penalty per contact,
        # on the tick it begins; the contact lasts until every reading is below
        # obstacle_clear_below (the robot got clear), so a robot jittering at the threshold
        # is not penalised again and again for one approach.  With the tick reading one
        # penalty per tick in contact.
        if self._onset:
            obstacle = collision and not self._in_contact
            if self._crush and collision and not obstacle:
                # "crush": the action drove the robot further into what it touches
                obstacle = _drives_into(readings.proximity, last_action, cfg.obstacle_proximity_min)
            if collision:
                self._in_contact = True
            elif nearest < cfg.obstacle_clear_below:
                self._in_contact = False
        else:
            obstacle = collision
            self._in_contact = collision
        # only a turn is penalised (under "place" a reverse keeps a long run but is no turn)
        turning = last_action in TURN_ACTIONS and self._turn_run > cfg.turn_run_length
        if goal:
            reward, kind = cfg.goal_reward, "goal"
        elif obstacle:
            reward, kind = cfg.obstacle_penalty, "obstacle"
        elif turning:
            reward, kind = cfg.turn_penalty, "turning"
        else:
            reward, kind = 0.0, ""
        return Outcome(
            reward=float(reward), goal=goal, collision=collision, turning=turning, kind=kind
        )

    def reset(self) -> None:
        """Start a new episode (after a goal): forget the run of turns and the contact."""
        self._turn_run = 0
        self._turn_action = -1
        self._in_contact = False

    def get_state(self) -> dict[str, Any]:
        """JSON-able state for a checkpoint."""
        return {
            "turn_run": self._turn_run,
            "turn_action": self._turn_action,
            "in_contact": self._in_contact,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state`'s output; refuses anything else by name.

        A state written before the two readings existed (only ``turn_run``) is accepted: the
        turn direction is then unknown (-1) and the robot taken as not in contact.
        """
        expected = "{'turn_run': int, 'turn_action': -1, 2 or 3, 'in_contact': bool}"
        if not isinstance(state, dict) or "turn_run" not in state or not set(state) <= {
            "turn_run", "turn_action", "in_contact"
        }:
            raise ValueError(f"reward detector state: expected {expected}, got {state!r}")
        run = state["turn_run"]
        if not isinstance(run, int) or isinstance(run, bool) or run < 0:
            raise ValueError(f"reward detector state: turn_run must be an int >= 0, got {run!r}")
        action = state.get("turn_action", -1)
        if (
            not isinstance(action, int)
            or isinstance(action, bool)
            or (action != -1 and action not in TURN_ACTIONS)
        ):
            raise ValueError(
                f"reward detector state: turn_action must be -1 or a turn action, got {action!r}"
            )
        contact = state.get("in_contact", False)
        if not isinstance(contact, bool):
            raise ValueError(f"reward detector state: in_contact must be a bool, got {contact!r}")
        self._turn_run = run
        self._turn_action = action
        self._in_contact = contact
