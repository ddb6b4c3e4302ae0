"""Arena plots: walls, lamp, goal, start, the robot's sensors and a trajectory (matplotlib).

The light map shows what the front light sensors read facing the lamp from each point
(noise-free, with the walls' shadows): the 100 contour is the runtime's goal rule, the 400
contour the light split of the learner's state encoding.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any, Final

import numpy as np

from khepera_rt.sim.arena import BODY_RADIUS_MM, Arena
from khepera_rt.sim.engine import _N_IR_RAYS, _RAY_ANGLE, _S_ALL
from khepera_rt.sim.robot import MM_PER_PULSE, SUBSTEP_S, SimulatedKhepera

MAX_SPEED_MM_S: Final = 127 * MM_PER_PULSE / SUBSTEP_S
"""The fastest the robot drives (127 pulses a 10 ms sub-step): 1016 mm/s."""


def load_trajectory(path: str | Path) -> np.ndarray:
    """Read a trajectory: CSV rows ``x,y`` or ``t,x,y,theta`` (mm, rad); header lines skipped."""
    rows: list[list[float]] = []
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        parts = [p.strip() for p in line.replace(";", ",").split(",") if p.strip()]
        if not parts:
            continue
        try:
            values = [float(p) for p in parts]
        except ValueError:
            if rows:
                raise ValueError(f"{path}:{n}: not a row of numbers: {line[:60]!r}") from None
            continue  # a header
        if len(values) not in (2, 4):
            raise ValueError(f"{path}:{n}: expected 2 (x,y) or 4 (t,x,y,theta) values")
        rows.append(values if len(values) == 4 else [math.nan, values[0], values[1], math.nan])
    if not rows:
        raise ValueError(f"{path}: no trajectory rows")
    return np.asarray(rows)


def write_trajectory(path: str | Path, rows: np.ndarray) -> Path:
    """Write (t, x, y, theta) rows (e.g. ``fw.robot.trajectory``) as CSV for ``--trajectory``."""
    path = Path(path)
    lines = ["t_s,x_mm,y_mm,theta_rad"]
    lines += [f"{t:.2f},{x:.2f},{y:.2f},{th:.5f}" for t, x, y, th in np.asarray(rows)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def break_at_jumps(rows: np.ndarray) -> np.ndarray:
    """(x, y) of trajectory ``rows`` (t, x, y, theta) with a NaN row wherever the robot moved
    farther than it can drive in the time between two rows, so the line breaks there.

    A simulator record holds a row for every advance and one for every placement: after a
    goal ``@RESET`` puts the robot back at the start at the same instant, which a plain line
    draws as a long straight segment across the arena that the robot never drove.  Rows
    without a time (an ``x,y`` file) are never broken: nothing tells a jump from a fast move.
    """
    xy = np.asarray(rows, dtype=float)[:, 1:3]
    if len(xy) < 2:
        return xy
    t = np.asarray(rows, dtype=float)[:, 0]
    step = np.hypot(*np.diff(xy, axis=0).T)
    # 1.5 x the top speed covers the wheel noise; 1 mm covers rounding in a CSV
    jump = step > 1.5 * MAX_SPEED_MM_S * np.abs(np.diff(t)) + 1.0
    jump &= np.isfinite(np.diff(t))
    if not jump.any():
        return xy
    cut = np.flatnonzero(jump) + 1
    return np.insert(xy, cut, np.nan, axis=0)


def _light_map(arena: Arena, step: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = np.asarray(arena.boundary.points)
    xs = np.arange(pts[:, 0].min() + step / 2, pts[:, 0].max(), step)
    ys = np.arange(pts[:, 1].min() + step / 2, pts[:, 1].max(), step)
    robot = SimulatedKhepera(arena, noise=False)
    z = np.full((len(ys), len(xs)), np.nan)
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            if arena.where_blocked(float(x), float(y), radius=1.0) is not None:
                continue
            heading = math.atan2(arena.lamp[1] - y, arena.lamp[0] - x)
            _, light = robot._model(float(x), float(y), heading)
            z[j, i] = 0.5 * (light[2] + light[3])
    return xs, ys, z


def draw_arena(ax: Any, arena: Arena, *, light_map: bool = False) -> None:
    """Draw the arena (walls, obstacles by reflectance, lamp, goal, start, landmarks) on ``ax``.

    For figures of one's own (the experiment's trajectories); :func:`plot_arena` makes a
    whole figure.  ``light_map`` adds the light map with its 100 and 400 contours.
    """
    from matplotlib.patches import Circle, Polygon, Rectangle

    if light_map:
        xs, ys, z = _light_map(arena)
        mesh = ax.pcolormesh(xs, ys, z, cmap="cividis_r", vmin=50, vmax=512, shading="auto")
        ax.figure.colorbar(
            mesh, ax=ax, label="front light reading facing the lamp (lower = brighter)"
        )
        ax.contour(xs, ys, z, levels=[100, 400], colors=["gold", "white"], linewidths=1)
    ax.add_patch(Polygon(np.asarray(arena.boundary.points), fill=False, lw=2, ec="black"))
    for poly in arena.obstacles:
        grey = 0.3 + 0.4 * (1 - poly.reflectance)
        ax.add_patch(Polygon(np.asarray(poly.points), fc=(grey, grey, grey), ec="black"))
    ax.add_patch(Circle(arena.goal_center, arena.goal_radius, fill=False, ls="--", ec="gold",
                        lw=1.5, label="goal area"))  # fmt: skip
    ax.plot(*arena.lamp, marker="*", ms=16, color="yellow", mec="black", ls="", label="lamp")
    if arena.start_region is not None:
        r = arena.start_region
        ax.add_patch(Rectangle((r.x[0], r.y[0]), r.x[1] - r.x[0], r.y[1] - r.y[0], fill=False,
                               ec="tab:green", ls=":", lw=1.5, label="start region"))  # fmt: skip
    elif arena.start_pose is not None:
        ax.plot(*arena.start_pose[:2], marker="o", color="tab:green", ls="", label="start")
    for lm in arena.landmarks:
        x, y, h = lm.pose
        tip = (x + 30 * math.cos(math.radians(h)), y + 30 * math.sin(math.radians(h)))
        ax.annotate("", tip, (x, y), arrowprops={"arrowstyle": "->", "color": "tab:purple"})
        ax.text(x, y - 18, lm.name, fontsize=7, color="tab:purple", ha="center")
    ax.set_aspect("equal")
    # the frame holds the walls and the whole goal circle, which may reach past the walls
    pts = np.asarray(arena.boundary.points)
    (gx, gy), gr = arena.goal_center, arena.goal_radius
    ax.set_xlim(min(pts[:, 0].min(), gx - gr) - 20, max(pts[:, 0].max(), gx + gr) + 20)
    ax.set_ylim(min(pts[:, 1].min(), gy - gr) - 20, max(pts[:, 1].max(), gy + gr) + 20)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def plot_arena(
    arena: Arena,
    out: str | Path,
    *,
    trajectory: np.ndarray | None = None,
    pose: tuple[float, float, float] | None = None,
    light_map: bool = True,
) -> Path:
    """Draw ``arena`` to ``out`` (PNG, SVG or PDF by suffix); return the path.

    ``pose`` (x mm, y mm, theta rad) places the robot with its IR rays (default: the start
    pose, or the start region's centre); ``trajectory`` rows are (t, x, y, theta).
    """
    fig = arena_figure(arena, trajectory=trajectory, pose=pose, light_map=light_map)
    import matplotlib.pyplot as plt

    out = Path(out)
    try:
        fig.savefig(out, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out


def arena_figure(
    arena: Arena,
    *,
    trajectory: np.ndarray | None = None,
    pose: tuple[float, float, float] | None = None,
    light_map: bool = True,
) -> Any:
    """The figure :func:`plot_arena` saves (a matplotlib Figure on the Agg backend; the
    caller closes it), apart so that a test can measure where its parts landed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # constrained layout keeps the title, the colour bar and the legend below inside the figure
    fig, ax = plt.subplots(figsize=(8, 6.5), dpi=110, layout="constrained")
    draw_arena(ax, arena, light_map=light_map)
    if trajectory is not None and len(trajectory):
        xy = break_at_jumps(trajectory)
        ax.plot(xy[:, 0], xy[:, 1], color="tab:red", lw=1, label="trajectory")
        ax.plot(trajectory[-1, 1], trajectory[-1, 2], "x", color="tab:red", ls="",
                label="trajectory end")  # fmt: skip
    if pose is None:
        if arena.start_pose is not None:
            sx, sy, sh = arena.start_pose
            pose = (sx, sy, math.radians(sh))
        else:
            r2 = arena.start_region
            assert r2 is not None
            pose = (sum(r2.x) / 2, sum(r2.y) / 2, math.radians(sum(r2.heading_deg) / 2))
    _draw_robot(ax, pose)
    # a description is a sentence: wrapped, it stays over the axes instead of running under
    # the colour bar and off the figure
    title = f"arena {arena.name!r}" + (f": {arena.description}" if arena.description else "")
    ax.set_title(textwrap.fill(title, 75), fontsize=9)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=6, fontsize=7)
    return fig


def _draw_robot(ax: Any, pose: tuple[float, float, float]) -> None:
    """The body, its heading, the 24 IR rays (60 mm shown) and the sensor numbers."""
    from matplotlib.patches import Circle

    x, y, th = pose
    ax.add_patch(Circle((x, y), BODY_RADIUS_MM, fc="white", ec="tab:blue", lw=1.5))
    rot = complex(math.cos(th), math.sin(th))
    origins = complex(x, y) + rot * _S_ALL[:_N_IR_RAYS]
    for k in range(_N_IR_RAYS):
        o = origins[k]
        ang = th + float(_RAY_ANGLE[k])
        end = o + 60.0 * complex(math.cos(ang), math.sin(ang))
        ax.plot([o.real, end.real], [o.imag, end.imag], color="tab:red", lw=0.5, alpha=0.6)
    for i in range(8):
        o = origins[3 * i + 1]
        ax.text(o.real, o.imag, str(i), fontsize=6, ha="center", va="center", color="tab:blue")
    tip = (x + BODY_RADIUS_MM * math.cos(th), y + BODY_RADIUS_MM * math.sin(th))
    ax.plot([x, tip[0]], [y, tip[1]], color="tab:blue", lw=1.5)
