"""The one typed configuration of khepera-rt, loaded from TOML.

Every field carries its documentation (with its unit) in ``msgspec.Meta(description=...)``,
so the docs, the range checks and the error messages come from one place:
``khepera-rt config`` prints a fully commented default TOML file built from them.
Learner defaults come from the paper's Table 2 (tau=10, p=3, w0=50, N=40, c=3); the rewards
from its Section V (+200 goal, -5 obstacle, -4 turning in place).

A bad field is refused with its dotted path and the reason, e.g.
``config.toml: learner.tau: Expected `float` >= 0.01, got 0`` and nothing starts.

Every number has a finite range (its ``msgspec.Meta`` bounds, printed by ``khepera-rt config``
as ``# range: ...`` under the field), chosen so that no legal value can hang or crash serve,
the experiment or the learner; NaN and infinities are refused everywhere (see
:func:`numeric_ranges`).  A few checks span two fields (the reopen backoffs, the obstacle
thresholds) and run in :func:`from_mapping`, so ``config --check`` refuses what serve would.
"""

from __future__ import annotations

import functools
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple

import msgspec

Method = Literal["random", "profit_sharing", "partition"]
"""The paper's three learners: Random Search, On-line PS, On-line PS with State Partition."""


MAX_ABS_REWARD = 1e6
"""Largest magnitude of a reward and of the initial weight w0, weight units.  The checkpoint
bounds on weights derive from it (``khepera_rt.checkpoint.MAX_ABS_REWARD`` is this constant),
so that a legal config never makes weights every checkpoint refuses as absurd."""
COUNT_MAX = 1_000_000
"""Largest tick or action count a field may give (28 hours of 0.1 s ticks)."""
VISITS_MAX = 1_000_000_000
"""Largest ``min_visits``: more visits than a run can count (``checkpoint.MAX_STEP`` + 1)."""
SEED_MAX = 2**32 - 1
"""Largest seed: a 32-bit unsigned integer, the range of the experiment's run seeds."""


def _doc(text: str, **constraints: Any) -> msgspec.Meta:
    return msgspec.Meta(description=text, **constraints)


class LearnerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """On-line Profit Sharing, Boltzmann selection and the State Partition Method."""

    method: Annotated[
        Method,
        _doc(
            "Which learner acts: 'random' (Random Search), 'profit_sharing' (On-line PS, no "
            "partition) or 'partition' (On-line PS with the State Partition Method)."
        ),
    ] = "partition"
    tau: Annotated[
        float,
        _doc(
            "Boltzmann temperature of Eq. 1, in weight units (Table 2: 10.0).",
            ge=0.01,
            le=MAX_ABS_REWARD,
        ),
    ] = 10.0
    # w0's range, -1e6..1e6, is checked by from_mapping (_LOADER_RANGES), not here: a
    # checkpoint's params convert to LearnerConfig on restore, and a checkpoint with an absurd
    # w0 must be refused by checkpoint.check_learner_bounds, naming params.w0.
    w0: Annotated[float, _doc("Initial rule weight w0(s,a), weight units (Table 2: 50).")] = 50.0
    vigilance: Annotated[
        float,
        _doc(
            "ART vigilance p of Eq. 3: Euclidean distance between two histories at or above "
            "which a contradicted state is parted, in interval units (Table 2: 3).  With "
            "Table 1's intervals (0..2) two histories are at most 2 x sqrt(5 c) apart (36 for "
            "c = 64): a p above that parts nothing.",
            gt=0,
            le=1000,
        ),
    ] = 3.0
    min_visits: Annotated[
        int,
        _doc(
            "N of Table 2: a state is parted only once it has been visited more than this "
            "many times (visits).",
            ge=0,
            le=VISITS_MAX,
        ),
    ] = 40
    history_length: Annotated[
        int,
        _doc(
            "c of Eq. 2: how many previous interval vectors y form the history D (steps; every "
            "parted state keeps a pattern of 5 c numbers).",
            ge=1,
            le=64,
        ),
    ] = 3
    decay: Annotated[
        float,
        _doc(
            "Geometric ratio of the reinforcement function of On-line PS: credit to the rule "
            "k steps back is decay**k times the reward (dimensionless, 0 < decay < 1). "
            "Miyazaki's rationality bound is 1/(L+1) = 0.25 for 4 actions; 0.9 was chosen by "
            "measurement on the aliased toy corridor (tests/benchmarks/bench_learner.py "
            "--decay-sweep): on 19- and 66-step paths whose places last several ticks, as on "
            "the robot, 0.25 carries no credit back (23 and 8 goals with partition) where 0.9 "
            "reaches 316 and 306; only on a 5-step path is 0.25 better (525 against 380).",
            gt=0,
            lt=1,
        ),
    ] = 0.9
    reset_trace_on_goal: Annotated[
        bool,
        _doc("Clear the eligibility trace after a goal reward, so a new episode starts clean."),
    ] = True
    child_weights: Annotated[
        Literal["parent", "w0"],
        _doc(
            "How a parted state's rule weights start: copied from the state it was parted "
            "from ('parent') or fresh at w0 ('w0')."
        ),
    ] = "parent"
    max_states: Annotated[
        int,
        _doc(
            "Hard cap on the number of states (base + parted); no partition beyond it (states; "
            "the largest keeps a checkpoint far below its 1 GiB limit).",
            ge=1,
            le=COUNT_MAX,
        ),
    ] = 4096
    history: Annotated[
        Literal["transitions", "steps"],
        _doc(
            "What the history D of Eq. 2 remembers: the interval vectors y of the last c "
            "distinct states passed through ('transitions', the paper's 'last c transition "
            "states') or of the last c ticks ('steps')."
        ),
    ] = "transitions"
    trace: Annotated[
        Literal["accumulating", "replacing", "loop_free"],
        _doc(
            "On-line PS trace: 'accumulating' credits every occurrence of a rule since the last "
            "reset (off-line PS exactly), 'replacing' credits only its latest occurrence, so a "
            "rule repeated in a loop or while the robot stays in one state is credited once; "
            "'loop_free' credits the episode with its detours removed: one rule per state of "
            "the path, the last one taken there, decay**k for the state k places back."
        ),
    ] = "replacing"
    decay_on: Annotated[
        Literal["every_step", "rule_change"],
        _doc(
            "When the trace decays by 'decay': on every step, or only when the rule taken "
            "differs from the previous step's ('rule_change': the robot repeating one action "
            "in one state for many 0.1 s ticks counts as one step of the rule sequence)."
        ),
    ] = "every_step"
    trace_cut: Annotated[
        Literal["goal", "reward"],
        _doc(
            "Where an episode of Profit Sharing ends and the trace is cleared: at a goal only "
            "('goal', with reset_trace_on_goal), or at every non-zero reward, goal or penalty "
            "('reward', as classic Profit Sharing ends an episode at each reward)."
        ),
    ] = "goal"
    novelty_check: Annotated[
        bool,
        _doc(
            "Not in the paper: refuse a partition whose history D lies within p of a pattern "
            "already parted off the same base state (two parted states never share a "
            "neighbourhood).  Off by default: the paper's control is N and Eq. 3 alone."
        ),
    ] = False


class ActionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Wheel speeds of the four actions {forward, backward, turn right, turn left}."""

    forward_speed: Annotated[
        int, _doc("Both wheels for 'forward', pulses per 10 ms (8 mm/s a unit).", ge=1, le=127)
    ] = 8
    backward_speed: Annotated[
        int,
        _doc(
            "Both wheels for 'backward' (sent negated), pulses per 10 ms.  1, an eighth of the "
            "forward speed (0.8 mm a 0.1 s action), is calibrated with goal_light_max on the "
            "paper's Random Search (+140 at 5000 steps, seldom reaching the goal) over a "
            "family of 16 Fig. 3-like rooms each scaled to a ~60-step route: with 150 it gives "
            "Random's median +132.8 (1.15 goals), the nearest to +140 of the pairs tried "
            "(2 with 100: +66.0, docs/results/room_family; the others in its "
            "calibration_motion).  At 8 a random walk of the four actions has no drift, seldom "
            "comes near the lamp in such a room (0.00-0.15 goals a run) and totals -54 to -6 "
            "(docs/results/calibration).",
            ge=1,
            le=127,
        ),
    ] = 1
    turn_speed: Annotated[
        int,
        _doc(
            "Wheels in opposite senses for a turn on the spot, pulses per 10 ms. 8, the "
            "forward speed, turns 13.8 degrees a 0.1 s action, so the turning penalty (after "
            "reward.turn_run_length = 12 turns) starts past 166 degrees; at 4 (6.9 degrees an "
            "action) and a run length of 8, every turn beyond 55 degrees, even a right-angle "
            "turn, counted as the paper's 'keep turning at the same place'.",
            ge=1,
            le=127,
        ),
    ] = 8
    mode: Annotated[
        Literal["speed", "position"],
        _doc(
            "How an action reaches the wheels.  'speed' (the paper's): D,l,r at the speeds "
            "above, held until the next action; a robot whose host dies or whose link is gone "
            "for good keeps that speed (the Khepera has no command timeout).  'position': "
            "G,0,0 and C,l,r, a move of each wheel by the distance its speed covers in one "
            "tick (forward 6.4 mm, a turn 13.8 degrees at the defaults), with the motion "
            "controller's profile (position_max_speed, position_acceleration); the robot "
            "stops by itself at the end of each move, so it goes at most one action further "
            "once its host is gone."
        ),
    ] = "speed"
    position_max_speed: Annotated[
        int,
        _doc(
            "Position mode: the motion controller's top wheel speed (J), pulses per 10 ms.  "
            "20 is K-Team's default; a one-tick move at the actions' speeds stays below 10.",
            ge=1,
            le=127,
        ),
    ] = 20
    position_acceleration: Annotated[
        int,
        _doc(
            "Position mode: the motion controller's acceleration (J), in 1/256 pulse per "
            "10 ms per 10 ms (K-Team's default 64 is 0.25 pulse per 10 ms per 10 ms).  255, "
            "the largest, keeps a run of forward moves closest to speed mode: 5.7 mm a tick "
            "against 6.4 (64: 3.8 mm).",
            ge=1,
            le=255,
        ),
    ] = 255


class RewardConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Reward detection from the readings (the paper's R(s,a), Section V)."""

    goal_reward: Annotated[
        float,
        _doc(
            "Reward when the robot reaches the goal, weight units.",
            ge=-MAX_ABS_REWARD,
            le=MAX_ABS_REWARD,
        ),
    ] = 200.0
    obstacle_penalty: Annotated[
        float,
        _doc(
            "Reward on a tick that ends in contact or near-contact with an obstacle, weight units.",
            ge=-MAX_ABS_REWARD,
            le=MAX_ABS_REWARD,
        ),
    ] = -5.0
    turn_penalty: Annotated[
        float,
        _doc(
            "Reward on a tick that continues a run of turns in place, weight units.",
            ge=-MAX_ABS_REWARD,
            le=MAX_ABS_REWARD,
        ),
    ] = -4.0
    goal_light_max: Annotated[
        int,
        _doc(
            "Goal: the goal_light_sensors' reading, combined by goal_light_combine (default: "
            "the brightest of all 8), at or below this (lower is brighter; 150 is read within "
            "about 134 mm facing a 50 W lamp, 100 within 101 mm), light units 0..512.  150 is "
            "calibrated with actions.backward_speed on Random Search alone over the room "
            "family (docs/results/room_family/calibration_motion); alone, a larger area "
            "raises the family's Random only to about +110 (calibration_goal_light).",
            ge=0,
            le=512,
        ),
    ] = 150
    goal_light_sensors: Annotated[
        tuple[Annotated[int, msgspec.Meta(ge=0, le=7)], ...],
        _doc(
            "Light sensor indices whose readings decide the goal (goal_light_combine): at "
            "least one, each 0..7.",
            min_length=1,
        ),
    ] = (0, 1, 2, 3, 4, 5, 6, 7)
    obstacle_proximity_min: Annotated[
        int,
        _doc(
            "Obstacle: any proximity reading at or above this (1000 is about 10 mm from white "
            "paper), proximity units 0..1023.",
            ge=0,
            le=1023,
        ),
    ] = 1000
    turn_run_length: Annotated[
        int,
        _doc(
            "Turning in place: the penalty is given on every turn action that makes the run of "
            "turns (as turn_rule counts it) longer than this (actions).  12 (166 degrees at "
            "turn_speed 8) is the shortest run length at which Random Search keeps the paper's "
            "fact (b) (total in [0, 350], at most 2 goals a run) in all 16 rooms of the "
            "family under turn_rule 'place' (8 to 11 keep it in 0, 1, 6 and 14), calibrated "
            "on Random alone (docs/results/README.md, 17.6 and 18); 8 was the calibration "
            "under 'either'.",
            ge=1,
            le=COUNT_MAX,
        ),
    ] = 12
    obstacle_rule: Annotated[
        Literal["onset", "tick", "access_or_crush"],
        _doc(
            "Reading of the paper's 'access or crush to the obstacle': 'onset' gives the "
            "obstacle penalty once per contact (on the tick a proximity reading first reaches "
            "obstacle_proximity_min), 'tick' on every tick in contact, 'access_or_crush' at the "
            "onset and on every tick whose action drives further into the contact (forward "
            "with a front sensor 1-4, backward with a rear sensor 6-7 at the contact level)."
        ),
    ] = "onset"
    obstacle_clear_below: Annotated[
        int,
        _doc(
            "With obstacle_rule = 'onset': a contact ends when every proximity reading is "
            "below this, and only then can the next one be penalised (400 is Table 1's 'nothing "
            "near' interval edge; 100, the default, is about 80 mm from white paper: the robot "
            "must get well clear), proximity units 0..1023, at most obstacle_proximity_min.  "
            "Calibrated on Random Search's total (docs/results/calibration).",
            ge=0,
            le=1023,
        ),
    ] = 100
    turn_rule: Annotated[
        Literal["same_direction", "either", "place"],
        _doc(
            "Reading of the paper's 'keep turning at the same place': a run is turns in "
            "either direction that a reverse does not end ('place', the default: a reverse, "
            "0.8 mm an action at the calibrated backward_speed 1, leaves the robot at the "
            "same place and neither ends nor lengthens the run; forward, no action or a "
            "goal's reset ends it), or consecutive turns in either direction ('either': any "
            "other action ends the run), or in one direction ('same_direction': right after "
            "left starts a new run).  'place' because under 'either' On-line PS turned at "
            "the same place with reverses between the turns, unpenalised: in the default "
            "room 712 turns a run past a spell's 8th, 2 % of them paid "
            "(docs/results/README.md, 17.5; the default since section 18, with "
            "turn_run_length 12 calibrated on Random alone).  'either' before it because "
            "under 'same_direction' a robot turning right and left by turns paid nothing: in "
            "rooms/wall over 20,000 steps PS spent 4518 ticks a run in runs of 20 or more "
            "turns (section 8)."
        ),
    ] = "place"
    goal_light_combine: Annotated[
        Literal["mean", "min"],
        _doc(
            "How the goal_light_sensors' readings are combined before the goal_light_max test: "
            "'mean' (the front pair must face the lamp) or 'min' (the brightest sensor: the "
            "robot is near the lamp whatever its heading)."
        ),
    ] = "min"
    goal_reached_by: Annotated[
        Literal["any_action", "move"],
        _doc(
            "Which actions can reach the goal: 'move' (the default: only forward or backward; "
            "the paper's robot 'reaches the goal area', and a turn on the spot reaches no "
            "area, so a turn that brings the reading under the threshold is rewarded by the "
            "next move, if the reading still holds) or 'any_action' (the goal reading holding "
            "after any action, a turn in place too).  Under 'any_action' two thirds of PS's "
            "goals in the default room were reached by a turn or a reverse, and a goal reached "
            "by a turn gives that turn +200 in the lamp-ahead state, so the robot learns to "
            "turn away from the lamp it sees; Random Search's goals are the same under both "
            "(0.90 a run under the previous calibration; docs/results/README.md, section 6)."
        ),
    ] = "move"


class SerialConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The serial link to the robot."""

    port: Annotated[
        str | None,
        _doc("Serial device of a real robot (e.g. /dev/ttyUSB0); unset: the simulated robot."),
    ] = None
    baud: Annotated[
        Literal[9600, 19200, 38400, 57600, 115200],
        _doc("Line speed in baud (8N2, 11 bits a character)."),
    ] = 38400
    reply_timeout: Annotated[
        float,
        _doc(
            "How long to wait for a tick's replies before the tick fails, seconds (serve also "
            "wants it shorter than runtime.tick_period).",
            ge=0.001,
            le=10,
        ),
    ] = 0.05
    reopen_backoff_min: Annotated[
        float, _doc("First delay before reopening a lost port, seconds.", ge=0.001, le=60)
    ] = 0.1
    reopen_backoff_max: Annotated[
        float,
        _doc(
            "Longest delay between reopen attempts (jittered exponential), seconds, at least "
            "reopen_backoff_min.",
            ge=0.001,
            le=3600,
        ),
    ] = 5.0
    budget_margin: Annotated[
        float,
        _doc(
            "Serial budget: the wire time of one tick's N, O, D requests and worst-case "
            "replies (8N2, 11 bits a character) may take at most this fraction of the tick "
            "period; serve refuses to start otherwise (fraction, 0 < x <= 1).",
            gt=0,
            le=1,
        ),
    ] = 0.8
    reread_light_fall: Annotated[
        float,
        _doc(
            "Plausibility check of the readings (the protocol has no checksum: a reply cut "
            "inside its last number with its line end kept, 500 arriving as 5, parses): when a "
            "light reading falls below (1 - this) times its value in the last good reading, N "
            "and O are read once more, and a second failure loses the tick.  0.8, a fall to a "
            "fifth, re-read nothing in 60,000 clean simulated ticks, while a lost digit divides "
            "a reading by 10 or more: at 2 % cut replies it took the false goals from 1164 to 0 "
            "(tests/benchmarks/bench_cut_replies.py); 0 turns it off (fraction of the last "
            "good reading, 0 <= x < 1).",
            ge=0,
            lt=1,
        ),
    ] = 0.8
    reread_proximity_fall: Annotated[
        float,
        _doc(
            "The same check for proximity readings that were at least reread_proximity_from "
            "in the last good reading; 0 (the default) turns it off (fraction of the last good "
            "reading, 0 <= x < 1).  Off because proximity readings really do fall that fast "
            "when the robot leaves a wall: at 0.8 from 400 it lost 695 of 60,000 clean ticks "
            "(1.2 %), to take the wrong states of 2 % cut replies from 38 to 8 in 60,000.",
            ge=0,
            lt=1,
        ),
    ] = 0.0
    reread_proximity_from: Annotated[
        int,
        _doc(
            "With reread_proximity_fall on, proximity readings below this in the last good "
            "reading are not checked (400 is Table 1's first interval edge; from 100 the check "
            "lost 2686 of 60,000 clean ticks) (proximity units 0..1023).",
            ge=0,
            le=1023,
        ),
    ] = 400


class RuntimeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The control loop."""

    tick_period: Annotated[
        float,
        _doc(
            "Control period: one action every this many seconds (paper: 0.1).  At least the "
            "simulator's 10 ms sub-step; at most 10 s, so a simulated tick integrates at most "
            "1000 sub-steps.",
            ge=0.01,
            le=10,
        ),
    ] = 0.1
    max_missed_ticks: Annotated[
        int,
        _doc(
            "Consecutive failed ticks after which the motors are stopped (ticks).",
            ge=1,
            le=COUNT_MAX,
        ),
    ] = 3
    weights_every: Annotated[
        int,
        _doc(
            "Publish the full learner snapshot every this many ticks (ticks).",
            ge=1,
            le=COUNT_MAX,
        ),
    ] = 100
    seed: Annotated[
        int,
        _doc(
            "Seed of every random generator of a run (a 32-bit unsigned integer, as the "
            "experiment's run seeds).",
            ge=0,
            le=SEED_MAX,
        ),
    ] = 0


class BusConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Eclipse Zenoh publishing."""

    robot_id: Annotated[
        str,
        _doc("Robot name in key expressions khepera/<robot_id>/...", pattern=r"^[A-Za-z0-9_-]+$"),
    ] = "khepera"
    endpoint: Annotated[
        str,
        _doc(
            "Loopback endpoint that serve listens on and the services connect to when no "
            "zenoh_config is given (peer mode, multicast scouting off)."
        ),
    ] = "tcp/127.0.0.1:7447"
    zenoh_config: Annotated[
        str | None, _doc("A full zenoh configuration file (JSON5); overrides endpoint.")
    ] = None


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The simulated robot, used when no serial port is given."""

    arena: Annotated[
        str,
        _doc(
            "Arena: a shipped name ('default', 'aliased', 'open', 'fleet') or a path to a TOML "
            "file (`khepera-rt sim --list` lists the shipped ones)."
        ),
    ] = "default"
    noise: Annotated[
        bool, _doc("Sensor and wheel noise on (off only for tests of exact geometry).")
    ] = True
    pose_every: Annotated[
        int,
        _doc(
            "Publish the simulated robot's true pose on khepera/<id>/sim/pose every this many "
            "ticks while a subscriber wants it, for the dashboard's map (0: never; a real robot "
            "has no pose) (ticks).",
            ge=0,
            le=COUNT_MAX,
        ),
    ] = 2


class ShareConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Learning together: robots on one bus share their goal credit (issue 13, item 4)."""

    enabled: Annotated[
        bool,
        _doc(
            "Share what this robot learns with the other robots on the bus, and merge what "
            "they share: at each goal it publishes on khepera/<id>/share/credit the weight "
            "increments its goal credit gave its base-state rules (Table 1's 162 states; "
            "parted states are its own), and it adds each other robot's increments, after "
            "checking them, times 'fraction' into its own weights.  Off by default: a robot "
            "learns alone, as in the paper."
        ),
    ] = False
    fraction: Annotated[
        float,
        _doc(
            "How much of another robot's goal credit is added into this robot's weights "
            "(dimensionless, 0 < fraction <= 1).  1 (default) counts a peer's goal episode as "
            "one of this robot's own: the same body, sensors, Table 1 states, actions and "
            "task, so a rule credited on the peer's route is credited as Profit Sharing would "
            "credit it had this robot lived that episode; a smaller value trusts a peer less "
            "than itself.  Chosen by that argument, not tuned on the measured score "
            "(docs/results/sharing).",
            gt=0,
            le=1,
        ),
    ] = 1.0


class Config(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Everything a run of khepera-rt is configured by."""

    learner: LearnerConfig = LearnerConfig()
    actions: ActionConfig = ActionConfig()
    reward: RewardConfig = RewardConfig()
    serial: SerialConfig = SerialConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    bus: BusConfig = BusConfig()
    sim: SimConfig = SimConfig()
    share: ShareConfig = ShareConfig()


class ConfigError(ValueError):
    """A configuration file, field or override that cannot be used; says which and why."""


class Range(NamedTuple):
    """The legal values of one number of the config: ``lo <= x <= hi`` (``<`` where open)."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, value: float) -> bool:
        """Whether ``value`` is legal (never for NaN)."""
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return bool(above and below)

    def text(self, name: str = "x") -> str:
        """``0.01 <= tick_period <= 10``."""
        lo_op = "<" if self.lo_open else "<="
        hi_op = "<" if self.hi_open else "<="
        return f"{_number(self.lo)} {lo_op} {name} {hi_op} {_number(self.hi)}"


_LOADER_RANGES: dict[str, Range] = {
    "learner.w0": Range(-MAX_ABS_REWARD, MAX_ABS_REWARD),
}
"""Ranges checked by :func:`from_mapping` rather than by the field's ``msgspec.Meta`` (w0: see
the comment at :attr:`LearnerConfig.w0`)."""


@functools.cache
def numeric_ranges() -> dict[str, Range]:
    """The range of every int and float field, by dotted name (``runtime.tick_period``).

    Taken from the fields' ``msgspec.Meta`` bounds (and :data:`_LOADER_RANGES`); a field
    without a bound on one side would show an infinite end (none has)."""
    out: dict[str, Range] = {}
    for section in msgspec.structs.fields(Config):
        info = msgspec.inspect.type_info(section.type)
        assert isinstance(info, msgspec.inspect.StructType)
        for f in info.fields:
            dotted = f"{section.name}.{f.name}"
            t = f.type.type if isinstance(f.type, msgspec.inspect.Metadata) else f.type
            if not isinstance(t, msgspec.inspect.IntType | msgspec.inspect.FloatType):
                continue
            if dotted in _LOADER_RANGES:
                out[dotted] = _LOADER_RANGES[dotted]
                continue
            lo = t.ge if t.ge is not None else t.gt
            hi = t.le if t.le is not None else t.lt
            out[dotted] = Range(
                -math.inf if lo is None else lo,
                math.inf if hi is None else hi,
                lo_open=t.ge is None and t.gt is not None,
                hi_open=t.le is None and t.lt is not None,
            )
    return out


def from_mapping(data: dict[str, Any], source: str = "config") -> Config:
    """Validate a parsed mapping into a :class:`Config`, naming the bad field on error."""
    try:
        config = msgspec.convert(data, Config, strict=False)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {_readable(exc, data)}") from None
    problem = _problem(config)
    if problem:
        raise ConfigError(f"{source}: {problem}")
    return config


def _problem(config: Config) -> str | None:
    """What is wrong with a converted config beyond its fields' own bounds, or ``None``."""
    for dotted, legal in numeric_ranges().items():
        section, name = dotted.split(".")
        value = getattr(getattr(config, section), name)
        if isinstance(value, float) and not math.isfinite(value):
            return f"{dotted}: expected a finite number ({legal.text(name)}), got {_number(value)}"
        if not legal.contains(value):
            return f"{dotted}: expected {legal.text(name)}, got {_number(value)}"
    serial, reward = config.serial, config.reward
    if serial.reopen_backoff_max < serial.reopen_backoff_min:
        return (
            f"serial.reopen_backoff_max: {_number(serial.reopen_backoff_max)} s is below "
            f"serial.reopen_backoff_min {_number(serial.reopen_backoff_min)} s"
        )
    if reward.obstacle_clear_below > reward.obstacle_proximity_min:
        return (
            f"reward.obstacle_clear_below: {reward.obstacle_clear_below} is above "
            f"reward.obstacle_proximity_min {reward.obstacle_proximity_min}: a contact could "
            "end while it still holds"
        )
    return None


def load(path: str | Path | None) -> Config:
    """Load a TOML config file (``None``: the defaults)."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a config file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}): not a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return from_mapping(data, str(path))


def with_overrides(config: Config, overrides: dict[str, Any], source: str = "flag") -> Config:
    """Return ``config`` with dotted-path overrides applied (``{"learner.tau": 5.0}``)."""
    data = msgspec.to_builtins(config)
    for dotted, value in overrides.items():
        section, _, name = dotted.partition(".")
        if not name or section not in data or not isinstance(data[section], dict):
            raise ConfigError(f"{source}: unknown config field {dotted!r}")
        if name not in data[section]:
            raise ConfigError(f"{source}: unknown config field {dotted!r}")
        data[section][name] = value
    return from_mapping(data, source)


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse ``learner.tau=5`` (a TOML value; bare words are strings) for ``--set``."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected FIELD=VALUE, e.g. learner.vigilance=2.5")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.strip(), value


PAPER_SYMBOLS = {
    "p": "learner.vigilance",
    "tau": "learner.tau",
    "w0": "learner.w0",
    "N": "learner.min_visits",
    "c": "learner.history_length",
}
"""The paper's Table 2 symbols, which ``--set`` (serve and experiment) and ``--sweep`` take."""


def config_key(name: str) -> str:
    """A dotted config field from a field path, a bare learner field or a Table 2 symbol."""
    name = name.strip()
    if name in PAPER_SYMBOLS:
        return PAPER_SYMBOLS[name]
    return name if "." in name else f"learner.{name}"


def parse_override(text: str) -> tuple[str, Any]:
    """``--set`` text (``p=2.5``, ``learner.tau=5``) -> (dotted field, value)."""
    key, value = parse_assignment(text)
    return config_key(key), value


_MISSING = object()


def _readable(exc: msgspec.ValidationError, data: Any = _MISSING) -> str:
    # msgspec says "... - at `$.learner.tau`"; turn that into "learner.tau: ...", and add the
    # value it refused ("..., got 1e+23") when it does not say it.
    text = str(exc)
    message, sep, where = text.rpartition(" - at `")
    if sep:
        path = where.rstrip("`").removeprefix("$").lstrip(".")
        value = _lookup(data, path)
        enum = message.startswith("Invalid enum value")  # it names the value already
        shown_type = isinstance(value, int | float | str | list | tuple)
        if ", got " not in message and not enum and shown_type:
            shown = _number(value) if isinstance(value, int | float) else _toml_value(value)
            message = f"{message}, got {shown}"
        allowed = _allowed_values(path)
        if enum and allowed:
            message += f" (expected one of {', '.join(map(str, allowed))})"
        return f"{path}: {message}"
    return text


def _allowed_values(path: str) -> tuple[Any, ...]:
    """The values a ``Literal`` field at ``section.field`` takes (empty for any other)."""
    import typing

    node: Any = Config
    for part in path.split("."):
        hints = typing.get_type_hints(node, include_extras=True) if isinstance(node, type) else {}
        if part not in hints:
            return ()
        node = hints[part]
        if typing.get_origin(node) is Annotated:
            node = typing.get_args(node)[0]
    return typing.get_args(node) if typing.get_origin(node) is Literal else ()


def _lookup(data: Any, path: str) -> Any:
    """The value at a msgspec path (``reward.goal_light_sensors[2]``) of ``data``, if any."""
    node = data
    for part in re.findall(r"\[\d+\]|[^.\[\]]+", path):
        if part.startswith("["):
            index = int(part[1:-1])
            if not isinstance(node, list | tuple) or index >= len(node):
                return _MISSING
            node = node[index]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            return _MISSING
    return node


def _number(value: float) -> str:
    """A number as short as it reads back exactly: 1e+07, 0.1, 10.000000000000002, nan."""
    if isinstance(value, bool) or not isinstance(value, float):
        return str(value)
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def default_toml() -> str:
    """A complete, commented config file with every default, built from the field docs."""
    lines = ["# khepera-rt configuration: every field, its unit and its default.", ""]
    defaults = msgspec.to_builtins(Config())
    ranges = numeric_ranges()
    for section_name, section_type in Config.__annotations__.items():
        struct = getattr(Config(), section_name)
        lines.append(f"[{section_name}]")
        if struct.__doc__:
            lines.append(f"# {struct.__doc__}")
        info = msgspec.inspect.type_info(type(struct))
        assert isinstance(info, msgspec.inspect.StructType)
        for f in info.fields:
            meta_doc = _field_doc(f.type)
            if meta_doc:
                lines.append(f"# {meta_doc}")
            legal = ranges.get(f"{section_name}.{f.name}")
            if legal is not None:
                lines.append(f"# range: {legal.text(f.name)}")
            value = defaults[section_name][f.name]
            if value is None:
                lines.append(f"# {f.name} =")
            else:
                lines.append(f"{f.name} = {_toml_value(value)}")
        lines.append("")
        del section_type
    return "\n".join(lines)


def _field_doc(t: msgspec.inspect.Type) -> str:
    extra = getattr(t, "extra", None)
    if isinstance(t, msgspec.inspect.Metadata):
        return str(t.extra_json_schema.get("description", "")) if t.extra_json_schema else ""
    if isinstance(t, msgspec.inspect.UnionType):
        for sub in t.types:
            doc = _field_doc(sub)
            if doc:
                return doc
    del extra
    return ""


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)
