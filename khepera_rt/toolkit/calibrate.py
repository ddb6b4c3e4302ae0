"""``khepera-rt calibrate``: measure the ``[reward]`` thresholds of a room on the robot.

An interactive procedure: each step asks the operator to put the robot somewhere and press
Enter, then reads ``--samples`` readings (``N`` and ``O``) and keeps each sensor's median.
The steps, and the rule that turns them into thresholds:

* **goal** - the robot at the edge of the goal area facing the lamp, then turned on the spot
  to the left, away from the lamp and to the right.  With the default goal rule (the brightest
  of the 8 light sensors, ``goal_light_combine = "min"``) the goal must hold at every heading,
  so ``goal_light_max`` = the dimmest of the four brightest-sensor readings + ``--goal-margin``
  (default 10 light units; lower is brighter).
* **start** - the robot at the start: its brightest reading must be above ``goal_light_max``,
  or the start would count as the goal (refused, with the numbers).
* **contact** - the robot touching a wall with its front, its left side, its right side and
  its back.  ``obstacle_proximity_min`` = ``--contact-fraction`` (default 0.9) of the weakest
  of the four nearest-sensor readings, so every kind of contact is seen.
* **clear** - the robot facing a wall about 80 mm away, nothing else nearer.
  ``obstacle_clear_below`` = its highest reading there: a contact ends once every reading is
  below what 80 mm of clearance gives.  It must be below ``obstacle_proximity_min`` (refused
  otherwise: the robot was nearer than 80 mm, or not touching in the contact steps).

The ``[reward]`` block goes to stdout as TOML, with comments giving every measured value
(``khepera-rt calibrate --port /dev/ttyUSB0 > room.toml``; it loads with ``khepera-rt config
--check``); the prompts and progress go to stderr.  Enter presses are lines of stdin, so a
script may pipe them in; ``--yes`` does not wait at all.  ``--sim-arena NAME`` is for the
simulator only: the robot is put at each step's spot with ``@PLACE`` (the tests use it).
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import math
import os
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Final

from khepera_rt.client import N_SENSORS, Readings, RobotClient
from khepera_rt.config import Config
from khepera_rt.toolkit import ToolError, add_link_arguments, config_or_exit, run_on_robot, say
from khepera_rt.transport import LinkClosed, LinkError

CLEAR_MM: Final = 80.0
"""How far from the wall the clear step puts the robot's front."""
SAMPLE_GAP_S: Final = 0.03
"""Between two samples: the robot refreshes its readings about every 20 ms."""
SAMPLE_REPLY_TIMEOUT_S: Final = 0.5
"""A sample's reply budget, at least: ``serial.reply_timeout`` (50 ms) is set by serve's 0.1 s
tick, which calibration does not have, and N and O with their replies already take 27 ms of
it at 38400 baud, so a host busy for the rest would fail a step that has time to wait."""


@dataclass(frozen=True)
class Step:
    """One placement: what to ask, and what the simulator does (``kind``, ``angle``)."""

    name: str
    prompt: str
    kind: str
    """``goal``, ``start``, ``contact`` or ``clear``."""
    angle: float
    """Goal: the turn from facing the lamp; contact: the side against the wall (0 front,
    90 left, -90 right, 180 back), degrees."""


STEPS: Final = (
    Step("goal, facing the lamp", "put the robot at the edge of the goal area, facing the "
         "lamp", "goal", 0.0),
    Step("goal, turned left", "turn it on the spot a quarter turn to the left", "goal", 90.0),
    Step("goal, turned away", "turn it on the spot to face away from the lamp", "goal", 180.0),
    Step("goal, turned right", "turn it on the spot to face right of the lamp", "goal", -90.0),
    Step("start", "put the robot at the start", "start", 0.0),
    Step("front contact", "put the robot against a wall, its front touching it", "contact", 0.0),
    Step("left contact", "put it with its left side touching a wall", "contact", 90.0),
    Step("right contact", "put it with its right side touching a wall", "contact", -90.0),
    Step("rear contact", "put it with its back touching a wall", "contact", 180.0),
    Step("clear", f"put it facing a wall, its front about {CLEAR_MM:g} mm away, nothing else "
         "nearer", "clear", 0.0),
)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_link_arguments(parser)
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__.split("\n\n", 1)[1]
    parser.add_argument("--samples", type=int, default=10, metavar="N",
                        help="readings a step, each sensor's median kept (default 10)")  # fmt: skip
    parser.add_argument("--goal-margin", type=int, default=10, metavar="L",
                        help="added to the goal's dimmest reading (default 10)")  # fmt: skip
    parser.add_argument("--contact-fraction", type=float, default=0.9, metavar="F",
                        help="of the weakest wall contact reading (default 0.9)")  # fmt: skip
    parser.add_argument("--yes", action="store_true", help="do not wait for Enter at each step")
    parser.add_argument("--sim-arena", metavar="NAME|FILE",
                        help="simulator only: place the robot at each step's spot (@PLACE) in "
                        "this arena, the one the simulator runs")  # fmt: skip


def main(args: argparse.Namespace) -> int:
    problem = ""
    if not 1 <= args.samples <= 1000:
        problem = f"--samples: must be 1..1000, got {args.samples}"
    elif not 0 <= args.goal_margin <= 512:
        problem = f"--goal-margin: must be 0..512 light units, got {args.goal_margin}"
    elif not 0 < args.contact_fraction <= 1:
        problem = f"--contact-fraction: must be in (0, 1], got {args.contact_fraction}"
    if problem:
        say(f"khepera-rt calibrate: {problem}")
        return 2
    config = config_or_exit(args, "calibrate")
    if config is None:
        return 2
    spots: dict[Step, tuple[float, float, float]] | None = None
    if args.sim_arena:
        from khepera_rt.sim.arena import ArenaError, load_arena

        try:
            spots = sim_spots(load_arena(args.sim_arena))
        except (ArenaError, ValueError) as exc:
            say(f"khepera-rt calibrate: --sim-arena: {exc}")
            return 2

    async def job(client: RobotClient, version: tuple[int | float, ...]) -> int:
        del version
        enter = None if args.yes else EnterKey(sys.stdin)
        try:
            measured = await measure(client, args.samples, enter, spots)
        finally:
            if enter is not None:
                enter.close()
        text = reward_toml(measured, args.goal_margin, args.contact_fraction, config)
        sys.stdout.write(text)
        sys.stdout.flush()
        return 0

    return run_on_robot("calibrate", config, job, out=sys.stderr)


class EnterKey:
    """Enter presses: lines of stdin, read on the event loop (a signal ends the wait)."""

    def __init__(self, stream: object) -> None:
        self.fd = stream.fileno()  # type: ignore[attr-defined]
        self.lines: asyncio.Queue[bool] = asyncio.Queue()
        self._buffer = b""
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.fd, self._readable)
        self._open = True

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 1024)
        except OSError:
            data = b""
        if not data:
            self.close()
            self.lines.put_nowait(False)
            return
        self._buffer += data
        while b"\n" in self._buffer:
            _, self._buffer = self._buffer.split(b"\n", 1)
            self.lines.put_nowait(True)

    async def wait(self) -> bool:
        """True on Enter, False when stdin has ended."""
        return await self.lines.get()

    def close(self) -> None:
        if self._open:
            self._open = False
            self._loop.remove_reader(self.fd)


@dataclass(frozen=True)
class Measured:
    """Each sensor's median reading at one step."""

    step: Step
    proximity: tuple[int, ...]
    light: tuple[int, ...]
    samples: int


async def measure(
    client: RobotClient,
    samples: int,
    enter: EnterKey | None,
    spots: dict[Step, tuple[float, float, float]] | None,
) -> list[Measured]:
    """Walk through :data:`STEPS`: prompt, wait for Enter, read ``samples`` readings."""
    results: list[Measured] = []
    for n, step in enumerate(STEPS, 1):
        if spots is not None:
            x, y, heading = spots[step]
            if not await client.sim_place(x, y, heading):
                raise ToolError("--sim-arena: the robot is not the simulator (it does not "
                                "know @PLACE); put a real robot in place by hand")  # fmt: skip
        say(f"[{n}/{len(STEPS)}] {step.name}: {step.prompt}, then press Enter")
        if enter is not None and not await enter.wait():
            raise ToolError(f"stdin ended before step {n} ({step.name}): nothing measured")
        readings = await _sample(client, samples, step)
        result = Measured(
            step,
            tuple(round(statistics.median(r.proximity[i] for r in readings))
                  for i in range(N_SENSORS)),
            tuple(round(statistics.median(r.light[i] for r in readings))
                  for i in range(N_SENSORS)),
            len(readings),
        )  # fmt: skip
        say(f"      IR {list(result.proximity)}  light {list(result.light)}")
        results.append(result)
    return results


async def _sample(client: RobotClient, samples: int, step: Step) -> list[Readings]:
    got: list[Readings] = []
    failed: list[str] = []
    budget = client.reply_timeout
    client.reply_timeout = max(budget, SAMPLE_REPLY_TIMEOUT_S)
    try:
        for k in range(samples):
            if k:
                await asyncio.sleep(SAMPLE_GAP_S)
            try:
                got.append(await client.read_sensors())
            except LinkClosed:
                raise
            except LinkError as exc:
                failed.append(f"{exc.kind}: {exc}")
    finally:
        client.reply_timeout = budget
    if len(got) * 2 < samples or not got:
        raise ToolError(
            f"step {step.name!r}: only {len(got)} of {samples} readings came back whole "
            f"(last fault {failed[-1] if failed else '-'}): is this a Khepera, at this baud?"
        )
    return got


def reward_toml(
    measured: Sequence[Measured], goal_margin: int, contact_fraction: float, config: Config
) -> str:
    """The ``[reward]`` block of the measurements, by the rules of the module docstring;
    :class:`ToolError` when the measurements contradict each other."""
    goal = [m for m in measured if m.step.kind == "goal"]
    start = next(m for m in measured if m.step.kind == "start")
    contacts = [m for m in measured if m.step.kind == "contact"]
    clear = next(m for m in measured if m.step.kind == "clear")

    goal_bright = [min(m.light) for m in goal]
    goal_max = min(512, max(goal_bright) + goal_margin)
    start_bright = min(start.light)
    if start_bright <= goal_max:
        raise ToolError(
            f"the start's brightest light reading {start_bright} is not above the goal "
            f"threshold {goal_max} (the goal's dimmest {max(goal_bright)} + margin "
            f"{goal_margin}): the start would count as the goal; was the robot at the goal's "
            "edge, and is the lamp on?"
        )
    touch = [max(m.proximity) for m in contacts]
    weakest = min(touch)
    contact_min = math.floor(contact_fraction * weakest)
    clear_below = max(clear.proximity)
    if clear_below >= contact_min:
        raise ToolError(
            f"the clear reading {clear_below} ({CLEAR_MM:g} mm from a wall) is not below the "
            f"contact threshold {contact_min} ({contact_fraction:g} x the weakest contact "
            f"{weakest}): was the robot touching the wall in each contact step, and "
            f"{CLEAR_MM:g} mm clear in the last?"
        )
    rc = config.reward
    when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    samples = min(m.samples for m in measured)

    def sensor(values: tuple[int, ...], pick: int) -> str:
        return f"{pick} (sensor {values.index(pick)})"

    lines = [
        f"# khepera-rt calibrate on {config.serial.port} at {config.serial.baud} baud, {when}:",
        f"# each figure is a sensor's median of {samples} or more readings.",
        "[reward]",
        "# goal: the brightest light sensor at the goal's edge read "
        + ", ".join(f"{sensor(m.light, b)} {m.step.name.removeprefix('goal, ')}"
                    for m, b in zip(goal, goal_bright, strict=True)) + ";",
        f"# goal_light_max = the dimmest of these, {max(goal_bright)}, + margin {goal_margin}"
        f" (for goal_light_combine = \"min\" over all 8 sensors; this config: "
        f"{rc.goal_light_combine!r}); the start read {start_bright} (brighter is lower)",
        f"goal_light_max = {goal_max}",
        "# contact: the nearest IR sensor touching a wall read "
        + ", ".join(f"{sensor(m.proximity, t)} {m.step.name.removesuffix(' contact')}"
                    for m, t in zip(contacts, touch, strict=True)) + ";",
        f"# obstacle_proximity_min = {contact_fraction:g} x the weakest, {weakest}",
        f"obstacle_proximity_min = {contact_min}",
        f"# clear: facing a wall {CLEAR_MM:g} mm away the highest IR reading was "
        f"{sensor(clear.proximity, clear_below)}; a contact ends when every reading is below it",
        f"obstacle_clear_below = {clear_below}",
    ]  # fmt: skip
    return "\n".join(lines) + "\n"


def sim_spots(arena: object) -> dict[Step, tuple[float, float, float]]:
    """Where the simulator puts the robot for each step (x mm, y mm, heading deg)."""
    from khepera_rt.sim.arena import BODY_RADIUS_MM, Arena

    assert isinstance(arena, Arena)
    gx, gy = arena.goal_center
    lx, ly = arena.lamp
    if arena.start_pose is not None:
        sx, sy, sh = arena.start_pose
    else:
        region = arena.start_region
        assert region is not None
        sx, sy = sum(region.x) / 2, sum(region.y) / 2
        sh = sum(region.heading_deg) / 2
    # the goal's edge on the way from the start, a little inside
    d = math.hypot(sx - gx, sy - gy) or 1.0
    r = arena.goal_radius * 0.95
    ex, ey = gx + (sx - gx) / d * r, gy + (sy - gy) / d * r
    facing = math.degrees(math.atan2(ly - ey, lx - ex))
    spots: dict[Step, tuple[float, float, float]] = {}
    for step in STEPS:
        if step.kind == "goal":
            spots[step] = (ex, ey, facing + step.angle)
        elif step.kind == "start":
            spots[step] = (sx, sy, sh)
    # a wall: a point of the boundary with the most room around it (the contact), and one
    # with nothing but that wall within CLEAR_MM of the robot (the clear step)
    near = BODY_RADIUS_MM + 1.0
    far = CLEAR_MM + 25.0  # the front sensors sit about 25 mm ahead of the centre
    best: dict[str, tuple[float, float, float, float]] = {}
    pts = arena.boundary.points
    for index, ((ax, ay), (bx, by)) in enumerate(itertools.pairwise(pts)):
        length = math.hypot(bx - ax, by - ay)
        if length < 4 * far:
            continue
        nx, ny = -(by - ay) / length, (bx - ax) / length
        mx, my = (ax + bx) / 2, (ay + by) / 2
        if not arena.boundary.contains(mx + nx, my + ny):
            nx, ny = -nx, -ny  # inward
        wall = math.degrees(math.atan2(-ny, -nx))  # from the robot towards the wall
        for k in range(1, 20):
            t = k / 20
            px, py = ax + (bx - ax) * t, ay + (by - ay) * t
            for kind, gap in (("contact", near), ("clear", far)):
                x, y = px + nx * gap, py + ny * gap
                if arena.where_blocked(x, y) is not None:
                    continue
                distances = arena.segment_distances(x, y)
                room = float(min(d for i, d in enumerate(distances) if i != index))
                if room > best.get(kind, (0.0, 0.0, 0.0, -1.0))[3]:
                    best[kind] = (x, y, wall, room)
    if (
        best.get("contact", (0, 0, 0, 0.0))[3] < CLEAR_MM
        or best.get("clear", (0, 0, 0, 0.0))[3] < CLEAR_MM
    ):
        raise ValueError(f"{arena.name}: no stretch of wall with {CLEAR_MM:g} mm of room around")
    for step in STEPS:
        if step.kind == "contact":
            x, y, wall, _ = best["contact"]
            spots[step] = (x, y, wall - step.angle)
        elif step.kind == "clear":
            x, y, wall, _ = best["clear"]
            spots[step] = (x, y, wall)
    return spots
