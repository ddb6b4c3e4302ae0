"""Arenas: walls, obstacles, the lamp, the start and the goal, read from small TOML files.

Coordinates are millimetres in the table's frame: x to the right, y up, headings in degrees
counter-clockwise from +x.  A file looks like this (every key is documented in
``arenas/default.toml``)::

    name = "default"
    description = "one block between the start corner and the lamp"

    [boundary]                  # the outer wall: the robot stays inside it
    points = [[0, 0], [800, 0], [800, 600], [0, 600], [0, 0]]   # closed: last == first

    [[obstacle]]                # any number; each a closed simple polygon
    name = "block"
    points = [[330, 220], [450, 220], [450, 380], [330, 380], [330, 220]]
    reflectance = 1.0           # optional: IR reflectance relative to white paper (0..1]
    height = 40                 # optional, mm: unset, the obstacle is taller than the lamp

    [lamp]
    position = [680, 480]
    intensity = 1.0             # optional: 1.0 is the manual's 50 W lamp
    height = 100                # optional, mm above the floor: unset, at the sensors' height

    [start]                     # either a pose ...
    pose = [120, 120, 45]       # x mm, y mm, heading deg
    # ... or a region a pose is drawn from (with the simulator's seeded generator):
    # region = { x = [80, 160], y = [80, 160], heading_deg = [0, 90] }

    [goal]
    center = [680, 480]
    radius = 120

    [[landmark]]                # optional named poses, for documentation, plots and tests
    name = "..."
    pose = [x, y, heading_deg]
    note = "..."

Every number is finite and inside a documented range: coordinates (points, positions, centres,
poses, start regions) within +-:data:`COORD_MAX_MM`, headings within +-:data:`HEADING_MAX_DEG`,
``lamp.intensity`` in (0, :data:`LAMP_INTENSITY_MAX`], ``goal.radius`` in
(0, :data:`GOAL_RADIUS_MAX_MM`], heights in [0, :data:`HEIGHT_MAX_MM`], reflectances in (0, 1].

A malformed file raises :class:`ArenaError` naming the file, the field and what is wrong, e.g.
``arena.toml: obstacle[1].points: polygon is open: last point [330, 380] is not the first``.
Polygons must be closed (the first point repeated at the end) so that a truncated point list
is caught rather than silently closed.  Polygons that contain the lamp (a lamp stand) block
the robot and the IR sensors but cast no shadow.

Shadows: a wall stands between a light sensor and the lamp when it crosses the line from the
sensor to the lamp *and* is taller than that line where it crosses: the line rises from
:data:`SENSOR_HEIGHT_MM` at the sensor to ``lamp.height`` at the lamp, so at the fraction
``t`` of the way it is ``h_s + (h_lamp - h_s) * t`` high.  An obstacle without ``height`` is
taller than any lamp, and a lamp without ``height`` stands at the sensors' height: then every
obstacle in the way shadows the lamp, as in the arenas written before heights existed.  The
boundary always shadows (it is the room's wall).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

BODY_RADIUS_MM = 28.0
"""Radius of the robot's round body, mm (Khepera I: 55-58 mm across)."""
SENSOR_HEIGHT_MM = 20.0
"""Height of the light sensors above the floor, mm (the Khepera I body is about 30 mm high)."""
HEIGHT_MAX_MM = 10_000.0
"""Largest obstacle or lamp height an arena file may give, mm."""
COORD_MAX_MM = 100_000.0
"""Largest magnitude of a coordinate an arena file may give, mm (a 200 m square: every squared
distance of the geometry stays far from overflow)."""
HEADING_MAX_DEG = 360.0
"""Largest magnitude of a heading an arena file may give, degrees (one turn either way)."""
LAMP_INTENSITY_MAX = 100.0
"""Largest lamp intensity, relative to the manual's 50 W lamp (1.0); the light sensors
saturate long before."""
GOAL_RADIUS_MAX_MM = COORD_MAX_MM
"""Largest goal radius, mm."""

ARENAS_PACKAGE = "khepera_rt.sim"


class ArenaError(ValueError):
    """An arena file that cannot be used; the message names the file, the field and why."""


@dataclass(frozen=True, slots=True)
class Polygon:
    """A closed polygon (``points[0] == points[-1]``), mm."""

    name: str
    points: tuple[tuple[float, float], ...]
    reflectance: float = 1.0
    height: float | None = None
    """mm above the floor; ``None``: taller than the lamp (it shadows whatever is behind it)."""

    def contains(self, x: float, y: float) -> bool:
        """Even-odd point-in-polygon test."""
        inside = False
        pts = self.points
        for (x1, y1), (x2, y2) in itertools.pairwise(pts):
            if (y1 > y) != (y2 > y):
                xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
                if xc > x:
                    inside = not inside
        return inside


@dataclass(frozen=True, slots=True)
class StartRegion:
    """An axis-aligned box of start positions and a range of headings (deg)."""

    x: tuple[float, float]
    y: tuple[float, float]
    heading_deg: tuple[float, float]


@dataclass(frozen=True, slots=True)
class Landmark:
    """A named pose documented in the arena file (e.g. the two ends of an aliased pair)."""

    name: str
    pose: tuple[float, float, float]
    """x mm, y mm, heading deg."""
    note: str = ""


@dataclass(frozen=True, eq=False)
class Arena:
    """A validated arena, with its walls as segment arrays ready for vectorised geometry."""

    name: str
    source: str
    description: str
    boundary: Polygon
    obstacles: tuple[Polygon, ...]
    lamp: tuple[float, float]
    lamp_intensity: float
    start_pose: tuple[float, float, float] | None
    """x mm, y mm, heading deg; ``None`` when a region is given."""
    start_region: StartRegion | None
    goal_center: tuple[float, float]
    goal_radius: float
    landmarks: tuple[Landmark, ...] = ()
    lamp_height: float | None = None
    """mm above the floor; ``None``: at the light sensors' height (:data:`SENSOR_HEIGHT_MM`)."""
    # Every wall as segment arrays (a -> b), built in __post_init__ for vectorised geometry.
    seg_a: np.ndarray = field(init=False, repr=False)
    seg_b: np.ndarray = field(init=False, repr=False)
    seg_d: np.ndarray = field(init=False, repr=False)
    seg_len2: np.ndarray = field(init=False, repr=False)
    seg_reflectance: np.ndarray = field(init=False, repr=False)
    seg_occludes_light: np.ndarray = field(init=False, repr=False)
    """Whether each segment can shadow the lamp from some sensor position."""
    seg_height: np.ndarray = field(init=False, repr=False)
    """Each segment's height for the shadow test, mm: inf for the boundary and untold heights,
    -inf for a lamp stand (never shadows)."""

    def __post_init__(self) -> None:
        starts: list[np.ndarray] = []
        ends: list[np.ndarray] = []
        refl: list[float] = []
        occludes: list[bool] = []
        heights: list[float] = []
        lowest_line = min(SENSOR_HEIGHT_MM, self.light_line_height(1.0))
        for poly in (self.boundary, *self.obstacles):
            pts = np.asarray(poly.points, dtype=float)
            starts.append(pts[:-1])
            ends.append(pts[1:])
            n = len(pts) - 1
            refl += [poly.reflectance] * n
            # A polygon around the lamp is its stand: it blocks the robot, not the light.
            if poly is self.boundary:
                h = math.inf
            elif poly.contains(*self.lamp):
                h = -math.inf
            else:
                h = math.inf if poly.height is None else poly.height
            heights += [h] * n
            occludes += [h > lowest_line] * n
        a = np.concatenate(starts)
        b = np.concatenate(ends)
        object.__setattr__(self, "seg_a", a)
        object.__setattr__(self, "seg_b", b)
        object.__setattr__(self, "seg_d", b - a)
        object.__setattr__(self, "seg_len2", np.maximum(np.einsum("ij,ij->i", b - a, b - a), 1e-12))
        object.__setattr__(self, "seg_reflectance", np.asarray(refl))
        object.__setattr__(self, "seg_occludes_light", np.asarray(occludes, dtype=bool))
        object.__setattr__(self, "seg_height", np.asarray(heights, dtype=float))

    def light_line_height(self, t: float) -> float:
        """Height of the sensor-to-lamp line at the fraction ``t`` of the way to the lamp, mm."""
        lamp = SENSOR_HEIGHT_MM if self.lamp_height is None else self.lamp_height
        return SENSOR_HEIGHT_MM + (lamp - SENSOR_HEIGHT_MM) * t

    @property
    def n_segments(self) -> int:
        return len(self.seg_a)

    def segment_distances(self, x: float, y: float) -> np.ndarray:
        """Distance from (x, y) to every wall segment, mm."""
        px = x - self.seg_a[:, 0]
        py = y - self.seg_a[:, 1]
        dx = self.seg_d[:, 0]
        dy = self.seg_d[:, 1]
        t = np.clip((px * dx + py * dy) / self.seg_len2, 0.0, 1.0)
        ex = px - t * dx
        ey = py - t * dy
        return np.sqrt(ex * ex + ey * ey)

    def clearance(self, x: float, y: float) -> float:
        """Distance from (x, y) to the nearest wall, mm."""
        return float(self.segment_distances(x, y).min())

    def where_blocked(self, x: float, y: float, radius: float = BODY_RADIUS_MM) -> str | None:
        """Why a body of ``radius`` cannot stand at (x, y), or ``None`` when it can."""
        if not self.boundary.contains(x, y):
            return "outside the boundary"
        for i, poly in enumerate(self.obstacles):
            if poly.contains(x, y):
                return f"inside obstacle[{i}] {poly.name!r}"
        gap = self.clearance(x, y)
        if gap < radius:
            return f"{gap:.1f} mm from a wall, closer than the body radius {radius:g} mm"
        return None

    def in_goal(self, x: float, y: float) -> bool:
        return math.hypot(x - self.goal_center[0], y - self.goal_center[1]) <= self.goal_radius

    def draw_start_clear(
        self,
        rng: np.random.Generator,
        taken: Callable[[float, float], bool],
        draws: int = 200,
    ) -> tuple[float, float, float] | None:
        """A start pose after a goal in a shared arena: from :meth:`draw_start` until
        ``taken(x, y)`` (another robot's body there) is False, at most ``draws`` times.

        When the start region stays full (the other robots stand in or around it), a pose
        anywhere in the boundary's box, clear of the walls and of the others and at least two
        goal radii from the goal's centre, as a hand puts a robot down beside the crowd (at
        most ``5 * draws`` draws).  Never the pose the robot had: left in the goal area, it
        would score a goal on every tick until the start frees up (seen in the sharing
        measurement before this fallback: 249 goals in 5000 steps).  None only when the arena
        holds no free pose for it at all."""
        for _ in range(draws):
            x, y, theta = self.draw_start(rng)
            if not taken(x, y):
                return x, y, theta
        xs = [p[0] for p in self.boundary.points]
        ys = [p[1] for p in self.boundary.points]
        far = 2.0 * self.goal_radius
        for _ in range(5 * draws):
            x = float(rng.uniform(min(xs), max(xs)))
            y = float(rng.uniform(min(ys), max(ys)))
            theta = float(rng.uniform(-math.pi, math.pi))
            gx, gy = self.goal_center
            if (
                math.hypot(x - gx, y - gy) >= far
                and self.where_blocked(x, y) is None
                and not taken(x, y)
            ):
                return x, y, theta
        return None

    def draw_start(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A start pose (x mm, y mm, heading rad): the fixed pose, or one drawn from the region."""
        if self.start_pose is not None:
            x, y, h = self.start_pose
            return x, y, math.radians(h)
        region = self.start_region
        assert region is not None
        for _ in range(1000):
            x = float(rng.uniform(*region.x))
            y = float(rng.uniform(*region.y))
            h = float(rng.uniform(*region.heading_deg))
            if self.where_blocked(x, y) is None:
                return x, y, math.radians(h)
        raise ArenaError(f"{self.source}: start.region: no free pose found in 1000 draws")


# --- loading --------------------------------------------------------------------------------


def shipped_arenas() -> list[str]:
    """Names of the arenas shipped with the package."""
    root = resources.files(ARENAS_PACKAGE) / "arenas"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def arena_path(name_or_path: str | Path) -> Path:
    """The file of a shipped arena name, or the given path."""
    text = str(name_or_path)
    if "/" not in text and not text.endswith(".toml"):
        path = Path(str(resources.files(ARENAS_PACKAGE) / "arenas" / f"{text}.toml"))
        if not path.is_file():
            raise ArenaError(
                f"{text}: no such shipped arena (shipped: {', '.join(shipped_arenas())}); "
                "give a path to a .toml file for your own"
            )
        return path
    return Path(text)


def load_arena(name_or_path: str | Path = "default") -> Arena:
    """Load and validate an arena: a shipped name (``"default"``, ``"aliased"``) or a file."""
    path = arena_path(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ArenaError(f"{path}: no such arena file") from None
    except (OSError, UnicodeDecodeError) as exc:  # a folder, no permission, not UTF-8 text
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ArenaError(f"{path}: cannot read the arena file: {reason}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ArenaError(f"{path}: not valid TOML: {exc}") from None
    return parse_arena(data, str(path), default_name=path.stem)


_TOP_KEYS = {"name", "description", "boundary", "obstacle", "lamp", "start", "goal", "landmark"}


class _Checker:
    """Field-by-field validation with errors that name the file and the field."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> ArenaError:
        return ArenaError(f"{self.source}: {where}: {what}")

    def table(self, value: Any, where: str, allowed: set[str], required: set[str]) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected a table, got {type(value).__name__}")
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise self.fail(
                f"{where}.{unknown[0]}" if where else unknown[0],
                f"unknown key (allowed: {', '.join(sorted(allowed))})",
            )
        missing = sorted(required - set(value))
        if missing:
            also = f" (also missing: {', '.join(missing[1:])})" if len(missing) > 1 else ""
            raise self.fail(f"{where}.{missing[0]}" if where else missing[0], "missing" + also)
        return value

    def number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(where, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(where, f"expected a finite number, got {value!r}")
        return float(value)

    def bounded(self, value: Any, where: str, limit: float, unit: str) -> float:
        """A number within +-``limit``."""
        v = self.number(value, where)
        if not -limit <= v <= limit:
            raise self.fail(where, f"must be in [-{limit:g}, {limit:g}] {unit}, got {v:g}")
        return v

    def coord(self, value: Any, where: str) -> float:
        return self.bounded(value, where, COORD_MAX_MM, "mm")

    def pair(self, value: Any, where: str, n: int = 2) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(where, f"expected a list of {n} numbers, got {value!r}")
        return tuple(self.number(v, f"{where}[{i}]") for i, v in enumerate(value))

    def point(self, value: Any, where: str) -> tuple[float, float]:
        """``[x, y]``, mm, each within +-:data:`COORD_MAX_MM`."""
        x, y = self.pair(value, where)
        return self.coord(x, f"{where}[0]"), self.coord(y, f"{where}[1]")

    def pose(self, value: Any, where: str) -> tuple[float, float, float]:
        """``[x mm, y mm, heading deg]``, within +-:data:`COORD_MAX_MM` and +-360 deg."""
        x, y, h = self.pair(value, where, 3)
        return (
            self.coord(x, f"{where}[0]"),
            self.coord(y, f"{where}[1]"),
            self.bounded(h, f"{where}[2]", HEADING_MAX_DEG, "deg"),
        )

    def range_(
        self, value: Any, where: str, limit: float = COORD_MAX_MM, unit: str = "mm"
    ) -> tuple[float, float]:
        if isinstance(value, int | float) and not isinstance(value, bool):
            v = self.bounded(value, where, limit, unit)
            return v, v
        lo, hi = self.pair(value, where)
        lo = self.bounded(lo, f"{where}[0]", limit, unit)
        hi = self.bounded(hi, f"{where}[1]", limit, unit)
        if lo > hi:
            raise self.fail(where, f"range [{lo:g}, {hi:g}] is empty (min > max)")
        return lo, hi

    def string(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise self.fail(where, f"expected a string, got {value!r}")
        return value

    def polygon(self, value: Any, where: str, name: str) -> Polygon:
        t = self.table(value, where, {"name", "points", "reflectance", "height"}, {"points"})
        raw = t["points"]
        if not isinstance(raw, list):
            raise self.fail(f"{where}.points", "expected a list of [x, y] points")
        pts = tuple(self.point(p, f"{where}.points[{i}]") for i, p in enumerate(raw))
        if len(pts) < 4:
            raise self.fail(
                f"{where}.points",
                f"a closed polygon needs at least 3 corners and the first repeated, got "
                f"{len(pts)} points",
            )
        if pts[0] != pts[-1]:
            raise self.fail(
                f"{where}.points",
                f"polygon is open: last point {list(pts[-1])} is not the first {list(pts[0])} "
                "(repeat the first point to close it)",
            )
        for i in range(len(pts) - 1):
            if pts[i] == pts[i + 1]:
                raise self.fail(f"{where}.points[{i + 1}]", "repeats the previous point")
        crossing = _self_intersection(pts)
        if crossing is not None:
            raise self.fail(
                f"{where}.points", f"polygon crosses itself (edges {crossing[0]} and {crossing[1]})"
            )
        refl = 1.0
        if "reflectance" in t:
            refl = self.number(t["reflectance"], f"{where}.reflectance")
            if not 0.0 < refl <= 1.0:
                raise self.fail(f"{where}.reflectance", f"must be in (0, 1], got {refl:g}")
        height = self.height(t["height"], f"{where}.height") if "height" in t else None
        label = self.string(t["name"], f"{where}.name") if "name" in t else name
        return Polygon(label, pts, refl, height)

    def height(self, value: Any, where: str) -> float:
        h = self.number(value, where)
        if not 0.0 <= h <= HEIGHT_MAX_MM:
            raise self.fail(where, f"must be in [0, {HEIGHT_MAX_MM:g}] mm, got {h:g}")
        return h


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def _segments_cross(p1: tuple, p2: tuple, q1: tuple, q2: tuple) -> bool:
    d1 = _cross(q2[0] - q1[0], q2[1] - q1[1], p1[0] - q1[0], p1[1] - q1[1])
    d2 = _cross(q2[0] - q1[0], q2[1] - q1[1], p2[0] - q1[0], p2[1] - q1[1])
    d3 = _cross(p2[0] - p1[0], p2[1] - p1[1], q1[0] - p1[0], q1[1] - p1[1])
    d4 = _cross(p2[0] - p1[0], p2[1] - p1[1], q2[0] - p1[0], q2[1] - p1[1])
    return ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and 0 not in (d1, d2, d3, d4)


def _self_intersection(pts: tuple) -> tuple[int, int] | None:
    n = len(pts) - 1
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # neighbours through the closing point
            if _segments_cross(pts[i], pts[i + 1], pts[j], pts[j + 1]):
                return i, j
    return None


def parse_arena(data: dict[str, Any], source: str, default_name: str = "arena") -> Arena:
    """Validate a parsed TOML mapping into an :class:`Arena`."""
    c = _Checker(source)
    c.table(data, "", _TOP_KEYS, {"boundary", "lamp", "start", "goal"})
    name = c.string(data.get("name", default_name), "name")
    description = c.string(data.get("description", ""), "description")
    boundary = c.polygon(data["boundary"], "boundary", "boundary")

    raw_obstacles = data.get("obstacle", [])
    if not isinstance(raw_obstacles, list):
        raise c.fail("obstacle", "expected an array of tables ([[obstacle]])")
    obstacles = tuple(
        c.polygon(o, f"obstacle[{i}]", f"obstacle {i}") for i, o in enumerate(raw_obstacles)
    )

    lamp_t = c.table(data["lamp"], "lamp", {"position", "intensity", "height"}, {"position"})
    lamp_height = c.height(lamp_t["height"], "lamp.height") if "height" in lamp_t else None
    lamp = c.point(lamp_t["position"], "lamp.position")
    intensity = c.number(lamp_t.get("intensity", 1.0), "lamp.intensity")
    if intensity <= 0:
        raise c.fail("lamp.intensity", f"must be > 0, got {intensity:g}")
    if intensity > LAMP_INTENSITY_MAX:
        raise c.fail(
            "lamp.intensity",
            f"must be at most {LAMP_INTENSITY_MAX:g} (1.0 is the 50 W lamp), got {intensity:g}",
        )
    if not boundary.contains(*lamp):
        raise c.fail("lamp.position", f"{list(lamp)} is outside the boundary")

    goal_t = c.table(data["goal"], "goal", {"center", "radius"}, {"center", "radius"})
    goal_center = c.point(goal_t["center"], "goal.center")
    goal_radius = c.number(goal_t["radius"], "goal.radius")
    if goal_radius <= 0:
        raise c.fail("goal.radius", f"must be > 0, got {goal_radius:g}")
    if goal_radius > GOAL_RADIUS_MAX_MM:
        raise c.fail(
            "goal.radius", f"must be at most {GOAL_RADIUS_MAX_MM:g} mm, got {goal_radius:g}"
        )
    if not boundary.contains(*goal_center):
        raise c.fail("goal.center", f"{list(goal_center)} is outside the boundary")

    start_t = c.table(data["start"], "start", {"pose", "region"}, set())
    if ("pose" in start_t) == ("region" in start_t):
        raise c.fail("start", "give exactly one of start.pose or start.region")
    start_pose: tuple[float, float, float] | None = None
    start_region: StartRegion | None = None
    landmarks_raw = data.get("landmark", [])
    if not isinstance(landmarks_raw, list):
        raise c.fail("landmark", "expected an array of tables ([[landmark]])")
    landmarks: list[Landmark] = []
    for i, lm in enumerate(landmarks_raw):
        t = c.table(lm, f"landmark[{i}]", {"name", "pose", "note"}, {"name", "pose"})
        pose = c.pose(t["pose"], f"landmark[{i}].pose")
        landmarks.append(
            Landmark(
                c.string(t["name"], f"landmark[{i}].name"),
                pose,
                c.string(t.get("note", ""), f"landmark[{i}].note"),
            )
        )
    arena = Arena(
        name=name,
        source=source,
        description=description,
        boundary=boundary,
        obstacles=obstacles,
        lamp=(lamp[0], lamp[1]),
        lamp_intensity=intensity,
        start_pose=None,
        start_region=None,
        goal_center=(goal_center[0], goal_center[1]),
        goal_radius=goal_radius,
        landmarks=tuple(landmarks),
        lamp_height=lamp_height,
    )
    # Start checks need the geometry, so they run on the built arena.
    if "pose" in start_t:
        p = c.pose(start_t["pose"], "start.pose")
        start_pose = p
        why = arena.where_blocked(p[0], p[1])
        if why is not None:
            raise c.fail("start.pose", f"the robot cannot start at {list(p[:2])}: {why}")
    else:
        r = c.table(start_t["region"], "start.region", {"x", "y", "heading_deg"}, {"x", "y"})
        start_region = StartRegion(
            c.range_(r["x"], "start.region.x"),
            c.range_(r["y"], "start.region.y"),
            c.range_(
                r.get("heading_deg", [-180.0, 180.0]),
                "start.region.heading_deg",
                HEADING_MAX_DEG,
                "deg",
            ),
        )
        # The whole box must be free: check a 5 x 5 grid over it.
        for gx in np.linspace(*start_region.x, 5):
            for gy in np.linspace(*start_region.y, 5):
                why = arena.where_blocked(float(gx), float(gy))
                if why is not None:
                    raise c.fail(
                        "start.region",
                        f"the robot cannot start at [{gx:g}, {gy:g}] inside the region: {why}",
                    )
    for i, lm in enumerate(arena.landmarks):
        why = arena.where_blocked(lm.pose[0], lm.pose[1])
        if why is not None:
            raise c.fail(f"landmark[{i}].pose", f"the robot cannot stand there: {why}")
    object.__setattr__(arena, "start_pose", start_pose)
    object.__setattr__(arena, "start_region", start_region)
    return arena
