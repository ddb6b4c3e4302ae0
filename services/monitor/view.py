"""How the monitor draws a :class:`~services.monitor.model.BusModel`: rich for the live
dashboard, plain text for ``--once`` (over ssh, in a log, in a test).

Bars: a proximity bar grows as the obstacle gets nearer (reading / 1023); a light bar grows as
the light gets brighter ((512 - reading) / 512, since a lower light reading is brighter).
"""

from __future__ import annotations

import datetime as _dt
import time

from rich import box
from rich.console import Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from services.monitor.model import BusModel, RobotView

ACTIONS = ("forward", "backward", "turn right", "turn left")
PROX_MAX = 1023
LIGHT_MAX = 512
BAR = 20


def _bar(fraction: float, width: int = BAR, fill: str = "#", empty: str = ".") -> str:
    n = round(max(0.0, min(1.0, fraction)) * width)
    return fill * n + empty * (width - n)


def _clock(t: float) -> str:
    return _dt.datetime.fromtimestamp(t, _dt.UTC).strftime("%H:%M:%S")


def _duration(seconds: float) -> str:
    """``42 s``, ``12 min 5 s``, ``3 h 2 min``: a robot runs for hours."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s"
    return f"{s // 3600} h {s % 3600 // 60} min"


def _action(a: int) -> str:
    return ACTIONS[a] if 0 <= a < len(ACTIONS) else f"action {a}"


def _status(view: RobotView, now: float) -> str:
    if view.alive:
        if view.stale(now):
            ago = "never" if view.last_seen is None else f"{now - view.last_seen:.0f} s ago"
            return f"ALIVE, STALLED (last message {ago})"
        # how long it has run, counted from its start event when the monitor saw one; else
        # only how long this monitor has seen it, and said so: a robot that was running
        # before the monitor started may have run for hours
        if view.started_at is not None:
            return f"ALIVE, running for {_duration(now - view.started_at)}"
        if view.alive_since is not None:
            return f"ALIVE, seen for {_duration(now - view.alive_since)}"
        return "ALIVE"
    if view.left_at is not None:
        return f"GONE since {_clock(view.left_at)} UTC"
    return "NO LIVELINESS TOKEN (messages only)"


def _header(model: BusModel, now: float) -> str:
    stamp = _dt.datetime.fromtimestamp(now, _dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    alive = sum(v.alive for v in model.robots.values())
    who = f"robot {model.robot_id}" if model.robot_id else "all robots"
    return f"khepera-rt monitor  {stamp}  {who}: {len(model.robots)} seen, {alive} alive"


def no_robot_text(model: BusModel, where: str) -> str:
    key = f"khepera/{model.robot_id or '*'}"
    return (
        f"No robot: nothing publishes on {key}/** and no {key}/alive token ({where}).\n"
        "Start one with `khepera-rt serve`; this view follows robots as they come and go."
    )


def _showing(model: BusModel, now: float) -> list[RobotView]:
    """Robots worth a section: alive ones, or ones that published in the last minute."""
    return [
        v
        for _k, v in sorted(model.robots.items())
        if v.alive or (v.last_seen is not None and now - v.last_seen < 60)
    ]


# --------------------------------------------------------------------------- plain text


def render_text(model: BusModel, where: str = "", now: float | None = None) -> str:
    """One plain-text snapshot of every robot (what ``--once`` prints)."""
    now = time.time() if now is None else now
    with model.lock:
        lines = [_header(model, now)]
        shown = _showing(model, now)
        if not shown:
            lines.append(no_robot_text(model, where))
            for v in sorted(model.robots.values(), key=lambda v: v.robot_id):
                lines.append(f"  {v.robot_id}: {_status(v, now)}")
        for view in shown:
            lines.extend(_robot_text(view, now))
        if model.bad_messages:
            lines.append(f"undecodable messages: {model.bad_messages} (last: {model.last_error})")
    return "\n".join(lines) + "\n"


def _robot_text(view: RobotView, now: float) -> list[str]:
    out = ["", f"== {view.robot_id}  {_status(view, now)}"]
    st, se = view.state, view.sensors
    if st is not None:
        out.append(
            f"step {st.step}  link {'ok' if st.link_ok else 'DOWN'}  "
            f"lateness {st.lateness * 1000:.1f} ms  missed ticks {st.missed_ticks}"
        )
    if se is not None:
        out.append("sensor  proximity (nearer ->)        light (brighter ->)")
        for i in range(max(len(se.proximity), len(se.light))):
            p = se.proximity[i] if i < len(se.proximity) else 0
            li = se.light[i] if i < len(se.light) else LIGHT_MAX
            out.append(
                f"  {i}     [{_bar(p / PROX_MAX)}] {p:4d}  "
                f"[{_bar((LIGHT_MAX - li) / LIGHT_MAX)}] {li:3d}"
            )
    if st is not None:
        parted = "" if st.state == st.base_state else " (parted)"
        out.append(
            f"base state {st.base_state}  state {st.state}{parted}  action {_action(st.action)}  "
            f"reward {st.reward:g}  total reward {st.total_reward:g}"
        )
        out.append(
            f"goals {st.goals}  collisions {st.collisions}  "
            f"states {st.n_states} ({st.n_parted} parted)"
        )
        window = view.goals_last_window()
        if window is not None:
            out.append(f"goals this 1000 ticks: {window[0]} in {window[1]} ticks")
    if se is None and st is None:
        out.append("no sensors or state received yet")
    if view.growth:
        out.append("steps   states  parted  goals/1000  total reward")
        for g in view.growth[-10:]:
            mark = "*" if g.partial else ""
            out.append(
                f"{g.step:<7d} {g.n_states:<7d} {g.n_parted:<7d} {f'{g.goals}{mark}':<11} "
                f"{g.total_reward:g}"
            )
        if any(g.partial for g in view.growth):
            out.append("  * the monitor joined within that window: partial count")
    if view.events:
        out.append("recent events:")
        for e in view.events:
            detail = f"  {e.detail}" if e.detail else ""
            out.append(f"  step {e.step:<7d} {e.kind}{detail}")
    return out


# --------------------------------------------------------------------------- rich


def render_rich(model: BusModel, where: str = "", now: float | None = None) -> RenderableType:
    """The live dashboard: one panel a robot, or the "no robot" panel."""
    now = time.time() if now is None else now
    with model.lock:
        shown = _showing(model, now)
        parts: list[RenderableType] = [Text(_header(model, now), style="bold")]
        if not shown:
            body = Text(no_robot_text(model, where))
            for v in sorted(model.robots.values(), key=lambda v: v.robot_id):
                body.append(f"\n  {v.robot_id}: {_status(v, now)}", style="dim")
            parts.append(Panel(body, title="no robot", border_style="yellow"))
        for view in shown:
            parts.append(_robot_panel(view, now))
        if model.bad_messages:
            parts.append(Text(f"undecodable messages: {model.bad_messages}", style="red"))
    return Group(*parts)


def _robot_panel(view: RobotView, now: float) -> Panel:
    st, se = view.state, view.sensors
    sensors = Table(box=None, pad_edge=False, show_header=True, header_style="bold")
    sensors.add_column("#", justify="right")
    sensors.add_column("proximity (nearer →)")
    sensors.add_column("", justify="right")
    sensors.add_column("light (brighter →)")
    sensors.add_column("", justify="right")
    if se is not None:
        for i in range(max(len(se.proximity), len(se.light))):
            p = se.proximity[i] if i < len(se.proximity) else 0
            li = se.light[i] if i < len(se.light) else LIGHT_MAX
            sensors.add_row(
                str(i),
                Text(_bar(p / PROX_MAX, fill="█", empty="·"), style="red" if p > 800 else "cyan"),
                str(p),
                Text(_bar((LIGHT_MAX - li) / LIGHT_MAX, fill="█", empty="·"), style="yellow"),
                str(li),
            )
    info = Table(box=None, show_header=False, pad_edge=False)
    info.add_column(style="bold")
    info.add_column()
    if st is not None:
        parted = "" if st.state == st.base_state else " (parted)"
        info.add_row("step", str(st.step))
        info.add_row("state", f"base {st.base_state} → {st.state}{parted}")
        info.add_row("action", _action(st.action))
        info.add_row("reward", f"{st.reward:g}   total {st.total_reward:g}")
        info.add_row("goals", f"{st.goals}   collisions {st.collisions}")
        window = view.goals_last_window()
        if window is not None:
            info.add_row("goals/1000", f"{window[0]} in the last {window[1]} ticks")
        info.add_row("states", f"{st.n_states} ({st.n_parted} parted)")
        info.add_row(
            "tick",
            Text(
                f"lateness {st.lateness * 1000:.1f} ms, missed {st.missed_ticks}",
                style="red" if st.lateness > 0.02 else "",
            ),
        )
        info.add_row(
            "link", Text("ok" if st.link_ok else "DOWN", style="green" if st.link_ok else "red")
        )
    else:
        info.add_row("", "no state received yet")
    growth = Table(title="states over time (Table 4)", box=None, header_style="bold")
    for col in ("steps", "states", "parted", "goals/1000", "total reward"):
        growth.add_column(col, justify="right")
    for g in view.growth[-8:]:
        growth.add_row(
            str(g.step),
            str(g.n_states),
            str(g.n_parted),
            f"{g.goals}{'*' if g.partial else ''}",
            f"{g.total_reward:g}",
        )
    events = Text()
    for e in view.events:
        style = {"goal": "green", "collision": "red", "link_lost": "red", "partition": "magenta"}
        events.append(f"{e.step:>7} {e.kind} {e.detail}\n", style=style.get(e.kind, ""))
    top = Table.grid(padding=(0, 3))
    top.add_row(sensors, info)
    bottom = Table.grid(padding=(0, 3))
    bottom.add_row(growth, Panel(events or Text("none"), title="recent events", box=box.SIMPLE))
    status = _status(view, now)
    colour = "green" if view.alive and not view.stale(now) else "yellow" if view.alive else "red"
    return Panel(
        Group(top, bottom),
        title=f"[bold]{view.robot_id}[/]  {status}",
        border_style=colour,
    )
