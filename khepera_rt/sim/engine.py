"""The simulator's engine: R Khepera II robots stepped at once, the one model of the physics.

Units are the robot's own: wheel speeds in pulses per 10 ms (8 mm/s a unit, 0.08 mm a pulse),
positions in mm, headings in radians counter-clockwise, the body a disc of
:data:`~khepera_rt.sim.arena.BODY_RADIUS_MM`.  Time is quantised into sub-steps of 10 ms (the
firmware's speed-control period): a speed set at time ``t`` takes effect at the next sub-step
boundary, and each sub-step moves the robot along the exact arc of its two (noisy) wheel
travels.

Position mode (the firmware's ``C``) drives each wheel's counter to its target with the
motion controller's trapezoidal profile (``J``: a top speed in pulses / 10 ms and an
acceleration in 1/256 pulse / 10 ms per 10 ms, default 20 and 64): every sub-step the
wheel's speed moves by at most the acceleration toward the fastest speed from which it can
still stop on the target, so it speeds up, cruises, brakes and stops there by itself.  The
sub-steps then move the robot exactly as in speed mode, through the same integration.

Walls stop the robot: each sub-step's translation is swept against the nearby wall segments
(a moving disc against a segment, solved exactly) and cut at first contact, so the robot
cannot pass through or tunnel through a wall of any thickness at any speed (at 127 pulses /
10 ms a sub-step moves 10.2 mm, and the test is a sweep anyway).  Rotation is never blocked
(the body is round).  Against a wall the wheels slip: the position counters keep counting
what the wheels turned, as the real robot's encoders do.

Sensors, eight at the real poses (``shared/khepera-protocol.md``):

* IR proximity: three rays per sensor over +-10 degrees (weights 1/4, 1/2, 1/4), each mapped
  through the K-Team manual's response to white paper (1023 at <= 8 mm, 1000 at 10 mm, 450
  at 20, ... 80 at 100 mm, fading to 0 at 150 mm) times the surface's reflectance; Gaussian
  noise of sd ``4 + 3 %``.
* Ambient light: ``500 - (500 - L(d)) * intensity * max(0, cos a)`` with ``L`` the manual's
  table for a 50 W lamp (400 at 550 mm, 250 at 200 mm, 100 at 100 mm, 75 at 75 mm), ``d`` the
  sensor-lamp distance and ``a`` the angle off the sensor's axis; a wall between the sensor
  and the lamp leaves it dark (500); floor 50; Gaussian noise of sd ``2 + 2 %``.
  Other robots (``shared=True``) cast no shadows: the lamp stands above them, and the
  light sensors see past them (a simplification, stated here).
* Readings refresh every 20 ms as on the robot: requests within one refresh period get the
  same reading.

Randomness: wheel and sensor noise come from counter-based streams, one block of 256
sub-steps (or refresh periods) at a time, each block a generator seeded by
``SeedSequence(seed, spawn_key=(stream, block))``.  A reading therefore depends only on the
seed, the pose and the refresh period it is taken in, never on how many requests came
before it, nor on which other robots share the engine.

:class:`Engine` holds the robots as arrays; :class:`~khepera_rt.sim.robot.SimulatedKhepera`
is one robot's view of an engine of one (what the firmware, the pty process and the
in-process transport drive).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

import numba
import numpy as np
from numpy.typing import ArrayLike

from khepera_rt.sim.arena import BODY_RADIUS_MM, SENSOR_HEIGHT_MM, Arena
from khepera_rt.sim.noise import entropy_words, fill_blocks

SUBSTEP_S: Final = 0.01
"""Integration and speed-control period, seconds."""
REFRESH_SUBSTEPS: Final = 2
"""Sensor readings refresh every this many sub-steps (20 ms)."""
MM_PER_PULSE: Final = 0.08
WHEEL_BASE_MM: Final = 53.0

SENSOR_POSES: Final = (
    (10.0, 24.0, 90.0),
    (19.0, 17.0, 45.0),
    (25.0, 6.0, 0.0),
    (25.0, -6.0, 0.0),
    (19.0, -17.0, -45.0),
    (10.0, -24.0, -90.0),
    (-24.0, -10.0, 180.0),
    (-24.0, 10.0, 180.0),
)
"""Sensor (x mm, y mm, heading deg) in the robot's frame: x forward, y to the left."""

IR_TABLE_MM: Final = (0.0, 8.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0, 150.0)
IR_TABLE: Final = (1023.0, 1023.0, 1000.0, 450.0, 275.0, 190.0, 150.0, 125.0, 100.0, 80.0, 0.0)
"""Proximity reading against white paper at each distance (K-Team manual; 0 past 150 mm)."""
IR_RAY_OFFSETS_DEG: Final = (-10.0, 0.0, 10.0)
IR_RAY_WEIGHTS: Final = (0.25, 0.5, 0.25)
IR_NOISE_SD: Final = (4.0, 0.03)
"""Proximity noise sd = a + b * reading."""

DARK_LEVEL: Final = 500.0
LIGHT_FLOOR: Final = 50.0
LIGHT_TABLE_MM: Final = (0.0, 75.0, 100.0, 200.0, 400.0, 550.0, 900.0, 1500.0, 3000.0)
LIGHT_TABLE: Final = (50.0, 75.0, 100.0, 250.0, 375.0, 400.0, 450.0, 480.0, 500.0)
"""Light reading facing a 50 W lamp at each distance (manual's table; fades to dark far off)."""
LIGHT_NOISE_SD: Final = (2.0, 0.02)
"""Light noise sd = a + b * reading."""

WHEEL_NOISE_SD: Final = 0.05
"""Relative sd of each wheel's travel in a sub-step (clipped to [0.5, 1.5])."""
_WHEEL_CLIP: Final = 1.5

NOISE_BLOCK: Final = 256
_STREAM_WHEEL: Final = 1
_STREAM_SENSOR: Final = 2

# Precomputed sensor and ray geometry in the robot frame.
_SX = np.array([p[0] for p in SENSOR_POSES])
_SY = np.array([p[1] for p in SENSOR_POSES])
_SH = np.radians([p[2] for p in SENSOR_POSES])
_HX, _HY = np.cos(_SH), np.sin(_SH)
_RAY_SENSOR = np.repeat(np.arange(8), len(IR_RAY_OFFSETS_DEG))
_RAY_ANGLE = _SH[_RAY_SENSOR] + np.radians(np.tile(IR_RAY_OFFSETS_DEG, 8))
_RCX, _RCY = np.cos(_RAY_ANGLE), np.sin(_RAY_ANGLE)
_N_IR_RAYS = len(_RAY_ANGLE)
_RAY_WEIGHTS = np.asarray(IR_RAY_WEIGHTS)
_S_LOCAL = _SX + 1j * _SY
_S_ALL = np.concatenate((_S_LOCAL[_RAY_SENSOR], _S_LOCAL))
"""Origins of the 24 IR rays, then of the 8 light rays, in the robot frame."""
_H_LOCAL = _HX + 1j * _HY
_R_LOCAL = _RCX + 1j * _RCY
_SENSOR_REACH = float(np.max(np.hypot(_SX, _SY))) + 1.0
"""Farthest sensor from the body's centre, mm (plus a margin)."""
_IR_D = np.asarray(IR_TABLE_MM)
_IR_V = np.asarray(IR_TABLE)
_LT_D = np.asarray(LIGHT_TABLE_MM)
_LT_V = np.asarray(LIGHT_TABLE)
_NOISE_A = np.array([IR_NOISE_SD[0]] * 8 + [LIGHT_NOISE_SD[0]] * 8)
_NOISE_B = np.array([IR_NOISE_SD[1]] * 8 + [LIGHT_NOISE_SD[1]] * 8)
_READING_MAX = np.array([1023.0] * 8 + [512.0] * 8)
"""Largest proximity and light readings (0..1023, 0..512)."""

PROFILE_DEFAULT: Final = (20, 64)
"""Position mode's top speed (pulses / 10 ms) and acceleration (1/256 pulse / 10 ms per
10 ms) after a reset, as ``J`` sets them (K-Team's defaults: 20 and 64)."""
ACC_UNIT: Final = 1.0 / 256.0
"""One unit of ``J``'s acceleration, in pulses / 10 ms per 10 ms."""


def proximity_response(distance_mm: float | np.ndarray) -> float | np.ndarray:
    """Noise-free proximity reading of one ray hitting white paper at ``distance_mm``."""
    out = np.interp(distance_mm, _IR_D, _IR_V, right=0.0)
    return float(out) if np.ndim(out) == 0 else out


def light_response(distance_mm: float, angle_rad: float = 0.0, intensity: float = 1.0) -> float:
    """Noise-free light reading at ``distance_mm`` from the lamp, ``angle_rad`` off-axis."""
    drop = (DARK_LEVEL - float(np.interp(distance_mm, _LT_D, _LT_V))) * intensity
    return max(DARK_LEVEL - drop * max(0.0, math.cos(angle_rad)), LIGHT_FLOOR)


def noise_block(seed: int, stream: int, block: int, out: np.ndarray) -> np.ndarray:
    """Standard normals of one noise block, a robot's ``stream`` for ``block`` (counter-based),
    written into ``out`` (a C-contiguous float array of the block's shape) and returned."""
    seq = np.random.SeedSequence(seed, spawn_key=(stream, block))
    return np.random.Generator(np.random.PCG64(seq)).standard_normal(out=out)


def _point_segment_distance(
    px: np.ndarray, py: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """Distances from points (p,) to segments (s,) as a (p, s) array."""
    d = b - a
    len2 = np.maximum((d * d).sum(axis=1), 1e-12)
    rx = px[:, None] - a[:, 0]
    ry = py[:, None] - a[:, 1]
    t = np.clip((rx * d[:, 0] + ry * d[:, 1]) / len2, 0.0, 1.0)
    return np.hypot(rx - t * d[:, 0], ry - t * d[:, 1])


def _segments_intersect(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether segments p->q (c,) cross segments a->b (s,), as a (c, s) array."""

    def orient(ox: Any, oy: Any, ux: Any, uy: Any, vx: Any, vy: Any) -> Any:
        return (ux - ox) * (vy - oy) - (uy - oy) * (vx - ox)

    px, py = p[:, 0][:, None], p[:, 1][:, None]
    qx, qy = q[:, 0][:, None], q[:, 1][:, None]
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    d1 = orient(ax, ay, bx, by, px, py)
    d2 = orient(ax, ay, bx, by, qx, qy)
    d3 = orient(px, py, qx, qy, ax, ay)
    d4 = orient(px, py, qx, qy, bx, by)
    return (d1 * d2 <= 0) & (d3 * d4 <= 0)


def _padded(
    lists: list[np.ndarray], columns: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Per-cell index lists as (counts, one (cells, longest) array per column)."""
    width = max(max((len(i) for i in lists), default=0), 1)
    counts = np.array([len(i) for i in lists], dtype=np.int64)
    out = []
    for col in columns:
        arr = np.zeros((len(lists), width))
        for c, idx in enumerate(lists):
            arr[c, : len(idx)] = col[idx]
        out.append(arr)
    return counts, out


class _ArenaGrid:
    """Per-cell lists of the walls that matter, precomputed once per arena.

    For each 20 mm cell: a lower bound of the distance to any wall (the motion's broad
    phase), the segments an IR ray from a body in the cell can reach, and the segments that
    can stand between a sensor there and the lamp.
    """

    CELL = 20.0

    def __init__(self, arena: Arena) -> None:
        pts = np.asarray(arena.boundary.points)
        self.x0, self.y0 = float(pts[:, 0].min()), float(pts[:, 1].min())
        self.nx = math.ceil((float(pts[:, 0].max()) - self.x0) / self.CELL) + 1
        self.ny = math.ceil((float(pts[:, 1].max()) - self.y0) / self.CELL) + 1
        half = self.CELL * math.sqrt(0.5)
        ix, iy = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        cx = (self.x0 + (ix.ravel() + 0.5) * self.CELL).astype(float)
        cy = (self.y0 + (iy.ravel() + 0.5) * self.CELL).astype(float)
        a, b = arena.seg_a, arena.seg_b
        dist = _point_segment_distance(cx, cy, a, b)
        self.clear = dist.min(axis=1) - half
        """Per cell, a lower bound of the gap from any point of the cell to the walls, mm."""
        refl = arena.seg_reflectance
        ir_reach = BODY_RADIUS_MM + IR_TABLE_MM[-1] + half
        # A segment can shadow a sensor in the cell only if it comes within (half cell +
        # sensor reach) of the segment from the cell's centre to the lamp.
        lamp = np.asarray(arena.lamp, dtype=float)
        centres = np.stack([cx, cy], axis=1)
        lamps = np.broadcast_to(lamp, centres.shape)
        near = np.minimum.reduce([
            dist,
            np.broadcast_to(_point_segment_distance(lamp[:1], lamp[1:], a, b), dist.shape),
            _point_segment_distance(a[:, 0], a[:, 1], centres, lamps).T,
            _point_segment_distance(b[:, 0], b[:, 1], centres, lamps).T,
        ])
        near[_segments_intersect(centres, lamps, a, b)] = 0.0
        occl = arena.seg_occludes_light
        shadowing = (near < half + _SENSOR_REACH + 1.0) & occl
        # Per cell, padded to the longest list (``*_n`` counts the walls of each cell): the
        # walls an IR ray can reach (any wall farther gives a reading of 0 anyway) and those
        # that can shadow the lamp (no other can cross a sensor-to-lamp line from the cell).
        heights = arena.seg_height
        ir = [np.flatnonzero(row) for row in dist < ir_reach]
        sh = [np.flatnonzero(row) for row in shadowing]
        self.ir_n, (self.ir_ax, self.ir_ay, self.ir_ex, self.ir_ey, self.ir_refl) = _padded(
            ir, (a[:, 0], a[:, 1], b[:, 0] - a[:, 0], b[:, 1] - a[:, 1], refl)
        )
        self.sh_n, (self.sh_ax, self.sh_ay, self.sh_ex, self.sh_ey, self.sh_height) = _padded(
            sh, (a[:, 0], a[:, 1], b[:, 0] - a[:, 0], b[:, 1] - a[:, 1], heights)
        )
        lamp_h = SENSOR_HEIGHT_MM if arena.lamp_height is None else arena.lamp_height
        self.line_base = SENSOR_HEIGHT_MM
        self.line_rise = lamp_h - SENSOR_HEIGHT_MM
        self.lamp = complex(*arena.lamp)
        self.intensity = arena.lamp_intensity
        self.kernel_args = (
            self.x0, self.y0, self.CELL, self.nx, self.ny, self.ir_n, self.ir_ax, self.ir_ay,
            self.ir_ex, self.ir_ey, self.ir_refl, self.sh_n, self.sh_ax, self.sh_ay,
            self.sh_ex, self.sh_ey, self.sh_height, self.lamp.real, self.lamp.imag,
            self.intensity, self.line_base, self.line_rise,
        )
        """The grid as the sensor kernels take it (after the pose)."""

    def cell_of(self, x: float, y: float) -> int:
        """The cell of a point (the kernels compute the same inline)."""
        i = min(max(int((x - self.x0) / self.CELL), 0), self.nx - 1)
        j = min(max(int((y - self.y0) / self.CELL), 0), self.ny - 1)
        return i * self.ny + j


_GRIDS: dict[int, tuple[Arena, _ArenaGrid]] = {}


def grid_for(arena: Arena) -> _ArenaGrid:
    """The arena's grid, built once per arena object."""
    # Keyed by identity (arenas are immutable); the arena is held so its id stays unique.
    hit = _GRIDS.get(id(arena))
    if hit is None or hit[0] is not arena:
        if len(_GRIDS) > 32:
            _GRIDS.clear()
        hit = (arena, _ArenaGrid(arena))
        _GRIDS[id(arena)] = hit
    return hit[1]


class Engine:
    """R simulated robots in one arena, stepped together: the one implementation of the physics.

    The state is a set of arrays over the robots (positions mm, headings rad, wheel speeds in
    pulses / 10 ms, counters in pulses, the noise caches), and one clock: every robot of an
    engine is at the same sub-step :attr:`step`.  Each robot has its own seed, so its noise
    streams, and therefore its motion and readings, are those of a single robot with that
    seed: robot ``i`` of an engine of R robots behaves exactly as the one robot of an engine
    of R = 1 given the same commands (``tests/test_sim_engine.py``).  The in-process firmware
    and the pty process drive R = 1 engines through :class:`~khepera_rt.sim.robot.
    SimulatedKhepera`; the batched experiment drives one engine of many robots.

    Arenas: ``shared=False`` puts every robot in its own copy of the arena (the runs of an
    experiment: they never meet).  ``shared=True`` puts them all in one arena, where they
    meet as discs of :data:`BODY_RADIUS_MM`:

    * each IR ray also hits the other robots' bodies, white (reflectance 1, as a wall of
      the default reflectance), found exactly (a ray against a circle);
    * each sub-step's translation is also swept against the other robots' discs (a moving
      disc against a standing one: contact at centre distance ``2 * BODY_RADIUS_MM``) and
      cut at first contact, as against a wall; rotation is never blocked.  Time then moves
      one sub-step at a time for all robots together (a robot moves against the others'
      poses of that sub-step, in index order), so no two bodies ever overlap;
    * the light sensors do not see the other robots: they cast no shadows.

    :meth:`model` stays the walls-only model (its poses are not the engine's robots).  The
    non-shared path is untouched by this: its bits are those it had before.

    The work is done a call for all robots: the commands and the noise blocks (numpy) in
    Python, the integration, the sweeps and the sensor rays in compiled loops over the robots
    (numba, below), each operation the IEEE one written in the order written, so that the
    bits are those of the scalar model this engine replaced (checked on 18,000 mixed commands
    when it landed: every reading, counter and pose the same).  Time moves in chunks of at
    most 25 sub-steps within one noise block; a chunk's broad phase lists the walls a robot
    could reach, and only its moves that could touch them are swept.
    """

    def __init__(
        self,
        arena: Arena,
        seeds: Sequence[int],
        *,
        noise: bool = True,
        shared: bool = False,
    ) -> None:
        global _WARM
        if not _WARM:
            # the kernels load (or compile) on their first call, 0.2 s or more: at the first
            # engine of a process, not at a real-time robot's first tick
            _WARM = True
            warm_up()
        if len(seeds) == 0:
            raise ValueError("an engine needs at least one robot")
        n = len(seeds)
        self.arena = arena
        self.n = n
        self.seeds = [int(s) for s in seeds]
        self.noise = noise
        self.shared = bool(shared)
        self.grid = grid_for(arena)
        self.step = 0
        """Sub-steps integrated since the start (all robots); time is ``step * SUBSTEP_S``."""
        self.x = np.zeros(n)
        self.y = np.zeros(n)
        self.theta = np.zeros(n)
        self.speed = np.zeros((n, 2), dtype=np.int64)
        """Wheel speeds as the robot reports them (``E``), pulses / 10 ms."""
        self.drive = np.zeros((n, 2))
        """Wheel speeds the integration uses, pulses / 10 ms (position mode: fractions)."""
        self.counter = np.zeros((n, 2))
        """Wheel position counters, pulses."""
        self.blocked = np.zeros(n, dtype=bool)
        """A wall (or, shared, another robot) stopped the robot's last moving sub-step."""
        self.position_mode = np.zeros(n, dtype=bool)
        self.position_target = np.zeros((n, 2))
        """Counter targets of position mode (``C``), pulses."""
        self.position_max_speed = np.full((n, 2), PROFILE_DEFAULT[0], dtype=np.int64)
        self.position_acc = np.full((n, 2), PROFILE_DEFAULT[1], dtype=np.int64)
        self.profile_speed = np.zeros((n, 2))
        """Position mode's profile speeds, pulses / 10 ms (not rounded)."""
        # (without noise no block is drawn, so any seed will do, as before the compiled noise)
        words = [entropy_words(s) if noise else [0] for s in self.seeds]
        self._entropy = np.zeros((n, max(len(w) for w in words)), dtype=np.uint64)
        """Each seed's 32-bit words as SeedSequence takes them (the compiled noise's input)."""
        self._n_entropy = np.array([len(w) for w in words], dtype=np.int64)
        for i, w in enumerate(words):
            self._entropy[i, : len(w)] = w
        self._wheel_block = np.full(n, -1, dtype=np.int64)
        self._wheel = np.ones((n, NOISE_BLOCK, 2))
        self._sensor_block = np.full(n, -1, dtype=np.int64)
        self._sensor_z = np.zeros((n, NOISE_BLOCK, 16))
        self.sample_index = np.full(n, -1, dtype=np.int64)
        """Refresh period of each robot's cached reading (-1: none)."""
        self.sample = np.zeros((n, 16), dtype=np.int64)
        """Cached readings: 8 proximity then 8 light."""
        a, d = arena.seg_a, arena.seg_d
        length = np.sqrt(arena.seg_len2)
        # Unit direction and length of each wall for the sweep.
        self._seg_ax, self._seg_ay = a[:, 0].copy(), a[:, 1].copy()
        self._seg_ux, self._seg_uy = d[:, 0] / length, d[:, 1] / length
        self._seg_len = length
        self._seg_dx, self._seg_dy = d[:, 0].copy(), d[:, 1].copy()
        self._seg_len2 = arena.seg_len2
        self._all = np.arange(n)

    # --- commands ---------------------------------------------------------------------------

    def set_speeds(
        self, left: ArrayLike, right: ArrayLike, robots: np.ndarray | None = None
    ) -> None:
        """Speed mode for ``robots`` (default all): wheel speeds in pulses / 10 ms, from the
        next sub-step on."""
        idx: Any = self._all if robots is None else robots
        self.speed[idx, 0] = left
        self.speed[idx, 1] = right
        self.drive[idx] = self.speed[idx]
        self.position_mode[idx] = False

    def set_position_target(self, robot: int, left: float, right: float) -> None:
        """Position mode (``C``) for one robot: drive each counter to its target, pulses.

        The profile starts from the wheels' present speeds (a move ordered while the robot
        runs brakes or speeds up from there, it does not jump)."""
        if not self.position_mode[robot]:
            self.profile_speed[robot] = self.speed[robot]
        self.position_mode[robot] = True
        self.position_target[robot] = (float(left), float(right))

    def place(self, robot: int, x: float, y: float, theta: float) -> None:
        """Put one robot at a pose (mm, mm, rad), as a hand would (no check here)."""
        self.x[robot], self.y[robot], self.theta[robot] = float(x), float(y), float(theta)
        self.blocked[robot] = False
        if self.shared:
            # the others see this robot where it now stands, from their next reading on
            self.sample_index[:] = -1
        else:
            self.sample_index[robot] = -1

    # --- motion -----------------------------------------------------------------------------

    def advance_to_step(self, target: int) -> None:
        """Integrate every robot until ``self.step == target`` (no-op if already there)."""
        n = target - self.step
        if n <= 0:
            return
        start = self.step
        pos = self.position_mode
        if self.shared:
            # One sub-step at a time for every robot, so that each moves against the others'
            # poses of that sub-step (chunks would let one robot run ahead of the rest).
            pos_list = np.flatnonzero(pos).tolist()
            for s in range(start, target):
                for i in pos_list:
                    self._profile_step(i)
                self._integrate(self._all, s, 1)
            self.step = target
            return
        if not pos.any():
            speed_robots, pos_robots = self._all, None
        else:
            speed_robots, pos_robots = np.flatnonzero(~pos), np.flatnonzero(pos)
        if speed_robots.size:
            s, left = start, n
            while left > 0:
                chunk = min(left, 25, NOISE_BLOCK - s % NOISE_BLOCK)
                self._integrate(speed_robots, s, chunk)
                s += chunk
                left -= chunk
        if pos_robots is not None:
            # Position mode: the profile sets each sub-step's speeds from the counters.
            for s in range(start, target):
                for i in pos_robots.tolist():
                    self._profile_step(i)
                self._integrate(pos_robots, s, 1)
        self.step = target

    def _profile_step(self, i: int) -> None:
        """Position mode: robot ``i``'s wheel speeds for the next sub-step (pulses / 10 ms)."""
        speeds = []
        for w in (0, 1):
            error = float(self.position_target[i, w] - self.counter[i, w])
            v = float(self.profile_speed[i, w])
            a = int(self.position_acc[i, w]) * ACC_UNIT
            gap = abs(error)
            # The fastest speed that still stops on the target when it brakes by ``a`` a
            # sub-step: travelling u, u - a, ... covers about u^2 / 2a + u / 2; and never more
            # than the gap itself in one sub-step (the last one lands on the target).
            brake = min(gap, a * (math.sqrt(0.25 + 2.0 * gap / a) - 0.5))
            want = math.copysign(min(float(self.position_max_speed[i, w]), brake), error)
            speeds.append(min(max(want, v - a), v + a))
        self.profile_speed[i] = speeds
        self.speed[i] = (round(speeds[0]), round(speeds[1]))
        self.drive[i] = speeds

    def _load_wheel_factors(self, robots: np.ndarray, block: int) -> None:
        """Make :attr:`_wheel` hold the wheels' noise factors of ``block`` for ``robots``."""
        stale = robots[self._wheel_block[robots] != block]
        if stale.size:
            # noise_block(seed, _STREAM_WHEEL, block) * WHEEL_NOISE_SD + 1, clipped, for each
            # stale robot in one compiled call (khepera_rt/sim/noise.py: the same bits)
            fill_blocks(
                stale, self._entropy, self._n_entropy, _STREAM_WHEEL, block, self._wheel,
                WHEEL_NOISE_SD, 1.0, 2.0 - _WHEEL_CLIP, _WHEEL_CLIP, True,
            )  # fmt: skip
            self._wheel_block[stale] = block

    def _integrate(self, robots: np.ndarray, s: int, n: int) -> None:
        """Integrate ``n`` sub-steps from sub-step ``s`` (within one noise block) for the
        moving ``robots`` at their :attr:`drive` speeds."""
        if self.noise:
            self._load_wheel_factors(robots, s // NOISE_BLOCK)
        g = self.grid
        _integrate_kernel(
            robots, s % NOISE_BLOCK, n, self.noise, self.x, self.y, self.theta, self.drive,
            self.counter, self.blocked, self._wheel, self._seg_ax, self._seg_ay,
            self._seg_ux, self._seg_uy, self._seg_len, self._seg_dx, self._seg_dy,
            self._seg_len2, g.clear, g.x0, g.y0, g.CELL, g.nx, g.ny, self.shared,
        )  # fmt: skip

    # --- sensors ----------------------------------------------------------------------------

    def read_sensors(self, robots: np.ndarray | None = None) -> np.ndarray:
        """Readings of this refresh period, shape (k, 16) ints: proximity 0..1023 of the 8
        sensors, then light 0..512 (a new array)."""
        idx = self._all if robots is None else robots
        index = self.step // REFRESH_SUBSTEPS
        if self.noise:
            block = index // NOISE_BLOCK
            due = idx[(self._sensor_block[idx] != block) & (self.sample_index[idx] != index)]
            if due.size:
                # noise_block(seed, _STREAM_SENSOR, block) of each due robot, compiled
                fill_blocks(
                    due, self._entropy, self._n_entropy, _STREAM_SENSOR, block,
                    self._sensor_z, 1.0, 0.0, 0.0, 0.0, False,
                )  # fmt: skip
                self._sensor_block[due] = block
        g = self.grid
        # shared: every robot's body is an IR target for the others (the kernel skips self)
        bx, by = (self.x, self.y) if self.shared else (_NO_BODIES, _NO_BODIES)
        _sample_kernel(
            idx, index, self.noise, self.x, self.y, self.theta, self._sensor_z,
            self.sample_index, self.sample, *g.kernel_args, bx, by,
        )  # fmt: skip
        return self.sample[idx]

    def model(
        self, x: np.ndarray, y: np.ndarray, th: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The sensor model without noise at poses (mm, mm, rad; arrays of k): proximity and
        light as floats, shapes (k, 8) each."""
        g = self.grid
        k = len(x)
        out = np.empty((k, 16))
        for i in range(k):
            _model_one(float(x[i]), float(y[i]), float(th[i]), *g.kernel_args, _NO_BODIES,
                       _NO_BODIES, -1, out[i])  # fmt: skip
        return out[:, :8], out[:, 8:]

_WARM = False
"""Whether this process has loaded the kernels (:func:`warm_up`)."""


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel now: a process that forks workers
    calls it first, so that they inherit the compiled code."""
    engine = Engine(_warm_up_arena(), [0])
    engine.place(0, 60.0, 60.0, 0.0)
    engine.set_speeds(8, 8)
    engine.advance_to_step(3)
    engine.read_sensors()
    engine.model(engine.x, engine.y, engine.theta)


def _warm_up_arena() -> Arena:
    from khepera_rt.sim.arena import parse_arena

    square = [[0, 0], [200, 0], [200, 200], [0, 200], [0, 0]]
    return parse_arena({"boundary": {"points": square}, "lamp": {"position": [150, 150]},
                        "start": {"pose": [60, 60, 0]},
                        "goal": {"center": [150, 150], "radius": 20}}, "warm-up")  # fmt: skip


# --- the compiled kernels ---------------------------------------------------------------------
#
# Scalar loops over the robots, compiled by numba (no fastmath: every operation is the IEEE
# operation written, in the order written, as in the scalar Python model they replace, so
# positions and counters are bit for bit those of that model).  numpy over robots was measured
# at 31,000 robot-steps a second at R = 60 (the sweep alone is ~60 tiny array operations per
# sub-step); these loops are what makes a robot-step cost microseconds at any R.

_SA_X = np.ascontiguousarray(_S_ALL.real)
_SA_Y = np.ascontiguousarray(_S_ALL.imag)
_H_X = np.ascontiguousarray(_H_LOCAL.real)
_H_Y = np.ascontiguousarray(_H_LOCAL.imag)
_R_X = np.ascontiguousarray(_R_LOCAL.real)
_R_Y = np.ascontiguousarray(_R_LOCAL.imag)
_NO_BODIES = np.zeros(0)
"""No other robots' centres (an arena of one's own)."""
_BODY_IR_REACH = BODY_RADIUS_MM + _SENSOR_REACH + IR_TABLE_MM[-1]
"""Centre distance beyond which another robot's body gives no IR reading, mm."""


@numba.njit(cache=True, inline="always")
def _circle_hit(fx: float, fy: float, mx: float, my: float, m2: float, r2: float) -> float:
    """Earliest fraction t of the move (mx, my), ``m2`` its squared length, of a point at
    (fx, fy) from a circle's centre at which it reaches the circle of squared radius ``r2``.

    0.0 when the point is already inside and moving further in (the move is blocked at
    once); 2.0 when it misses the circle or moves away from it, so touching bodies may part
    or slide past.  A wall's end point against the body, and one body against another, are
    both this case.
    """
    c = fx * fx + fy * fy - r2
    b = fx * mx + fy * my
    if c <= 0.0:
        return 0.0 if b < 0.0 else 2.0
    if b >= 0.0:
        return 2.0
    disc = b * b - m2 * c
    if disc < 0.0:
        return 2.0
    return (-b - math.sqrt(disc)) / m2


@numba.njit(cache=True)
def _sweep(
    px: float, py: float, mx: float, my: float, near: np.ndarray, m: int, ax: np.ndarray,
    ay: np.ndarray, ux: np.ndarray, uy: np.ndarray, length: np.ndarray,
) -> float:  # fmt: skip
    """Earliest fraction t in [0, 1] of the move (mx, my) at which the body touches one of the
    ``m`` walls ``near``; >= 1 when the whole move is free.

    Only contact that the move drives into counts: a body already touching a wall may move
    along or away from it.
    """
    r = BODY_RADIUS_MM
    r2 = r * r
    best = 2.0
    m2 = mx * mx + my * my
    for kk in range(m):
        k = near[kk]
        sux, suy, sl = ux[k], uy[k], length[k]
        rx = px - ax[k]
        ry = py - ay[k]
        # Face of the segment: signed distance along the normal (-uy, ux).
        s0 = -rx * suy + ry * sux
        w0 = rx * sux + ry * suy
        dn = -mx * suy + my * sux
        if -r <= s0 <= r and 0.0 <= w0 <= sl:
            if s0 * dn < 0.0:
                return 0.0
        else:
            t = 2.0
            if s0 > r and dn < 0.0:
                t = (s0 - r) / -dn
            elif s0 < -r and dn > 0.0:
                t = (-r - s0) / dn
            if t < best:
                w = w0 + t * (mx * sux + my * suy)
                if 0.0 <= w <= sl:
                    best = t
        # The two end points (corners).
        for corner in range(2):
            if corner == 0:
                fx, fy = rx, ry
            else:
                fx, fy = rx - sux * sl, ry - suy * sl
            t = _circle_hit(fx, fy, mx, my, m2, r2)
            if t == 0.0:
                return 0.0
            if t < best:
                best = t
    return best


@numba.njit(cache=True)
def _sweep_bodies(
    i: int, px: float, py: float, mx: float, my: float, xs: np.ndarray, ys: np.ndarray
) -> float:
    """Earliest fraction t in [0, 1] of robot ``i``'s move (mx, my) from (px, py) at which
    its disc touches another robot's (centres ``xs``, ``ys``); >= 1 when the move is free.

    Two discs of radius r touch when their centres are 2r apart: the move of a point against
    a circle of radius 2r (the corners of :func:`_sweep`).  As against a wall, only contact
    the move drives into counts: robots touching may part or slide past each other.
    """
    reach = 2.0 * BODY_RADIUS_MM
    r2 = reach * reach
    m2 = mx * mx + my * my
    step = math.sqrt(m2)
    best = 2.0
    for j in range(len(xs)):
        if j == i:
            continue
        fx = px - xs[j]
        fy = py - ys[j]
        if math.sqrt(fx * fx + fy * fy) > reach + step:
            continue  # out of this move's reach (and so not touching)
        t = _circle_hit(fx, fy, mx, my, m2, r2)
        if t == 0.0:
            return 0.0
        if t < best:
            best = t
    return best


@numba.njit(cache=True)
def _integrate_kernel(
    robots: np.ndarray, start: int, n: int, noise: bool, xs: np.ndarray, ys: np.ndarray,
    ths: np.ndarray, drive: np.ndarray, counter: np.ndarray, blocked_out: np.ndarray,
    wheel: np.ndarray, ax: np.ndarray, ay: np.ndarray, ux: np.ndarray, uy: np.ndarray,
    length: np.ndarray, dx: np.ndarray, dy: np.ndarray, len2: np.ndarray, clear: np.ndarray,
    gx0: float, gy0: float, cell: float, nx: int, ny: int, shared: bool,
) -> None:  # fmt: skip
    """``n`` sub-steps from position ``start`` of the noise block for each robot of ``robots``
    (its wheel factors loaded in ``wheel``), in place.  ``shared``: each move is also swept
    against the other robots' discs at their present poses (``xs``, ``ys``; the caller then
    steps one sub-step at a time, so that those are the poses of the same sub-step)."""
    radius = BODY_RADIUS_MM
    k = MM_PER_PULSE
    inv_b = 1.0 / WHEEL_BASE_MM
    n_seg = len(ax)
    near = np.empty(n_seg, dtype=np.int64)
    for i in robots:
        sl = drive[i, 0]
        sr = drive[i, 1]
        if sl == 0.0 and sr == 0.0:
            continue
        x = xs[i]
        y = ys[i]
        th = ths[i]
        # Broad phase: only walls the body could reach in this chunk need the sweep.  The
        # largest translation of the centre in a sub-step is half the wheels' summed travel,
        # with each wheel's noise factor within 1 +- (clip - 1).
        spread = (_WHEEL_CLIP - 1.0) * (abs(sl) + abs(sr)) if noise else 0.0
        vmax = 0.5 * MM_PER_PULSE * (abs(sl + sr) + spread)
        reach = radius + vmax * n + 1e-6
        ci = min(max(int((x - gx0) / cell), 0), nx - 1)
        cj = min(max(int((y - gy0) / cell), 0), ny - 1)
        m = 0
        margin = 0.0
        if not clear[ci * ny + cj] > reach:
            nearest = np.inf
            for s in range(n_seg):
                px = x - ax[s]
                py = y - ay[s]
                t = min(max((px * dx[s] + py * dy[s]) / len2[s], 0.0), 1.0)
                ex = px - t * dx[s]
                ey = py - t * dy[s]
                d = math.sqrt(ex * ex + ey * ey)
                if d < reach:
                    near[m] = s
                    m += 1
                    if d < nearest:
                        nearest = d
            if m:
                margin = nearest - radius
        travelled = 0.0
        cl = counter[i, 0]
        cr = counter[i, 1]
        blocked = blocked_out[i]
        for j in range(n):
            if noise:
                fl = wheel[i, start + j, 0]
                fr = wheel[i, start + j, 1]
            else:
                fl = fr = 1.0
            pl = sl * fl
            pr = sr * fr
            cl += pl
            cr += pr
            ds = 0.5 * k * (pl + pr)
            dth = k * (pr - pl) * inv_b
            if ds != 0.0:
                half = 0.5 * dth
                chord = ds * (math.sin(half) / half if half != 0.0 else 1.0)
                mx = chord * math.cos(th + half)
                my = chord * math.sin(th + half)
                step_len = abs(chord)
                travelled += step_len
                t = 2.0
                if m and travelled >= margin:
                    t = _sweep(x, y, mx, my, near, m, ax, ay, ux, uy, length)
                if shared:
                    t = min(t, _sweep_bodies(i, x, y, mx, my, xs, ys))
                if t < 1.0:
                    # Stop just short of contact (1e-6 mm) so the next sweep starts clear.
                    back = 1e-6 / step_len
                    t = max(0.0, t - back)
                    blocked = True
                    x += t * mx
                    y += t * my
                else:
                    blocked = False
                    x += mx
                    y += my
            th += dth
        # Keep theta bounded without changing the pose.
        if th > math.pi or th < -math.pi:
            th = math.atan2(math.sin(th), math.cos(th))
        xs[i] = x
        ys[i] = y
        ths[i] = th
        counter[i, 0] = cl
        counter[i, 1] = cr
        blocked_out[i] = blocked


@numba.njit(cache=True)
def _interp(v: float, xp: np.ndarray, fp: np.ndarray, right: float) -> float:
    """``np.interp`` of one value (numpy's formula: a slope times the offset from the left
    knot, plus the left value; exact at the knots)."""
    last = len(xp) - 1
    if v > xp[last]:
        return right
    if v < xp[0]:
        return fp[0]
    if v == xp[last]:
        return fp[last]
    j = 0
    while xp[j + 1] <= v:
        j += 1
    if v == xp[j]:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (v - xp[j]) + fp[j]


@numba.njit(cache=True)
def _model_one(
    x: float, y: float, th: float, gx0: float, gy0: float, cell_mm: float, nx: int, ny: int,
    ir_n: np.ndarray, ir_ax: np.ndarray, ir_ay: np.ndarray, ir_ex: np.ndarray,
    ir_ey: np.ndarray, ir_refl: np.ndarray, sh_n: np.ndarray, sh_ax: np.ndarray,
    sh_ay: np.ndarray, sh_ex: np.ndarray, sh_ey: np.ndarray, sh_height: np.ndarray,
    lamp_x: float, lamp_y: float, intensity: float, line_base: float, line_rise: float,
    bx: np.ndarray, by: np.ndarray, skip: int, out: np.ndarray,
) -> None:  # fmt: skip
    """The noise-free readings at one pose into ``out`` (16: proximity, then light).

    The 24 IR rays and the 8 sensor-to-lamp rays, each cast against the walls the pose's
    arena cell lists (a ray o + t d meets the wall a + u e where t = cross(a - o, e) /
    cross(d, e) and u = cross(a - o, d) / cross(d, e)).  The IR rays also meet the bodies
    centred at ``bx``, ``by`` but the ``skip``-th (the robot's own), white discs of
    :data:`BODY_RADIUS_MM` (a ray o + t d meets the circle at t = -b - sqrt(b^2 - c), with
    f = o - centre, b = f.d, c = f.f - r^2); they cast no shadows."""
    c = math.cos(th)
    s = math.sin(th)
    # the bodies within IR reach of this one (any farther gives a reading of 0 anyway)
    near_bodies = np.empty(len(bx), dtype=np.int64)
    n_bodies = 0
    for j in range(len(bx)):
        if j != skip and math.hypot(bx[j] - x, by[j] - y) < _BODY_IR_REACH:
            near_bodies[n_bodies] = j
            n_bodies += 1
    body_r2 = BODY_RADIUS_MM * BODY_RADIUS_MM
    ci = min(max(int((x - gx0) / cell_mm), 0), nx - 1)
    cj = min(max(int((y - gy0) / cell_mm), 0), ny - 1)
    cell = ci * ny + cj
    m = ir_n[cell]
    m_sh = sh_n[cell]
    for sensor in range(8):
        value_sum = 0.0
        for ray in range(3):
            r = sensor * 3 + ray
            ox = x + (c * _SA_X[r] - s * _SA_Y[r])
            oy = y + (c * _SA_Y[r] + s * _SA_X[r])
            ddx = c * _R_X[r] - s * _R_Y[r]
            ddy = c * _R_Y[r] + s * _R_X[r]
            best = np.inf
            refl = 1.0
            for w in range(m):
                ex = ir_ex[cell, w]
                ey = ir_ey[cell, w]
                den = ddx * ey - ddy * ex
                if den == 0.0:
                    continue  # parallel
                qx = ir_ax[cell, w] - ox
                qy = ir_ay[cell, w] - oy
                num = qx * ey - qy * ex
                # t = num / den is > 0 only if num and den have one sign (the rounded product
                # num * (1 / den) keeps the sign, or is 0): a wall behind the ray is skipped
                # before its division, and the test below sees the same t as before
                if not ((num > 0.0 and den > 0.0) or (num < 0.0 and den < 0.0)):
                    continue
                inv = 1.0 / den
                t = num * inv
                u = (qx * ddy - qy * ddx) * inv
                if t > 1e-9 and 0.0 <= u <= 1.0 and t < best:
                    best = t
                    refl = ir_refl[cell, w]
            for jj in range(n_bodies):
                j = near_bodies[jj]
                fx = ox - bx[j]
                fy = oy - by[j]
                b = fx * ddx + fy * ddy
                disc = b * b - (fx * fx + fy * fy - body_r2)
                if disc >= 0.0:
                    t = -b - math.sqrt(disc)
                    if t > 1e-9 and t < best:
                        best = t
                        refl = 1.0
            value_sum += _interp(best, _IR_D, _IR_V, 0.0) * refl * _RAY_WEIGHTS[ray]
        out[sensor] = value_sum
        r = _N_IR_RAYS + sensor
        ox = x + (c * _SA_X[r] - s * _SA_Y[r])
        oy = y + (c * _SA_Y[r] + s * _SA_X[r])
        tlx = lamp_x - ox
        tly = lamp_y - oy
        dist = math.sqrt(tlx * tlx + tly * tly)
        # cos of the angle off the sensor's axis; never above 1, so only the floor.
        hx = c * _H_X[sensor] - s * _H_Y[sensor]
        hy = c * _H_Y[sensor] + s * _H_X[sensor]
        gain = max((tlx * hx + tly * hy) / (dist + 1e-9), 0.0)
        for w in range(m_sh):
            ex = sh_ex[cell, w]
            ey = sh_ey[cell, w]
            den = tlx * ey - tly * ex
            if den == 0.0:
                continue
            qx = sh_ax[cell, w] - ox
            qy = sh_ay[cell, w] - oy
            num = qx * ey - qy * ex
            if not ((num > 0.0 and den > 0.0) or (num < 0.0 and den < 0.0)):
                continue  # t <= 0: the wall is behind the sensor (as for the IR rays)
            inv = 1.0 / den
            t = num * inv
            u = (qx * tly - qy * tlx) * inv
            # a wall shadows only where it is taller than the sensor-to-lamp line
            if (t > 1e-9 and 0.0 <= u <= 1.0 and t < 1.0 - 1e-9
                    and sh_height[cell, w] > line_base + line_rise * t):
                gain = 0.0
                break
        drop = (DARK_LEVEL - _interp(dist, _LT_D, _LT_V, _LT_V[-1])) * intensity
        out[8 + sensor] = max(DARK_LEVEL - drop * gain, LIGHT_FLOOR)


@numba.njit(cache=True)
def _sample_kernel(
    robots: np.ndarray, index: int, noise: bool, xs: np.ndarray, ys: np.ndarray,
    ths: np.ndarray, sensor_z: np.ndarray, sample_index: np.ndarray, sample: np.ndarray,
    gx0: float, gy0: float, cell_mm: float, nx: int, ny: int, ir_n: np.ndarray,
    ir_ax: np.ndarray, ir_ay: np.ndarray, ir_ex: np.ndarray, ir_ey: np.ndarray,
    ir_refl: np.ndarray, sh_n: np.ndarray, sh_ax: np.ndarray, sh_ay: np.ndarray,
    sh_ex: np.ndarray, sh_ey: np.ndarray, sh_height: np.ndarray, lamp_x: float,
    lamp_y: float, intensity: float, line_base: float, line_rise: float, bx: np.ndarray,
    by: np.ndarray,
) -> None:  # fmt: skip
    """The readings of refresh period ``index`` for the ``robots`` whose cached sample is of
    another period: the model, the noise (sd ``a + b * value``), rounded and clipped.
    ``bx``, ``by``: the robots' centres that the IR rays also meet (empty: none)."""
    values = np.empty(16)
    row = index % NOISE_BLOCK
    for i in robots:
        if sample_index[i] == index:
            continue
        _model_one(xs[i], ys[i], ths[i], gx0, gy0, cell_mm, nx, ny, ir_n, ir_ax, ir_ay,
                   ir_ex, ir_ey, ir_refl, sh_n, sh_ax, sh_ay, sh_ex, sh_ey, sh_height,
                   lamp_x, lamp_y, intensity, line_base, line_rise, bx, by, i,
                   values)  # fmt: skip
        for k in range(16):
            v = values[k]
            if noise:
                v = v + (_NOISE_A[k] + _NOISE_B[k] * v) * sensor_z[i, row, k]
            sample[i, k] = int(min(max(np.rint(v), 0.0), _READING_MAX[k]))
        sample_index[i] = index
