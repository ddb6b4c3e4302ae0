"""The paper's experiment (Section V, Tables 3 and 4) as one command: ``khepera-rt experiment``.

Each run is exactly what ``khepera-rt serve --fast`` runs - the same agent, reward detector,
robot client, codec and in-process simulated robot on a virtual clock
(:func:`khepera_rt.runtime.build_fast_loop`) - so the experiment measures the product, not a
second implementation of it.  Runs are spread over processes; each run's seed is derived from
``--seed`` and the run's index alone, so the results do not depend on ``--jobs``.

Seeds: run *r* of every method uses the same run seed ``SeedSequence([seed, r])``, so the
three methods of run *r* meet the same start poses and sensor noise stream (common random
numbers: a paired comparison with less variance, and still an honest one, since each method's
own choices decide what it sees).

Statistics: mean, sample standard deviation and a 95 % confidence interval of the mean from
Student's t; the difference partition - profit_sharing also as a paired 95 % interval.

States: "states" in the tables and in results.json is the number of states the learner has
actually used: base states (Table 1) entered at least once plus parted states.  The learner's
``n_states`` (162 + parted, whether visited or not) is kept as ``states_total``.

Parameters: ``--set`` and ``--sweep`` take a dotted config field (``learner.vigilance=2.5``)
or one of the paper's symbols from Table 2: ``p``, ``tau``, ``w0``, ``N``, ``c``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from khepera_rt import __version__
from khepera_rt import config as config_mod
from khepera_rt.config import PAPER_SYMBOLS, Config, config_key, parse_override

__all__ = ["PAPER_SYMBOLS", "config_key", "parse_override"]  # re-exported: --set and --sweep

METHODS: tuple[str, ...] = ("random", "profit_sharing", "partition")
METHOD_LABELS = {
    "random": "Random Search",
    "profit_sharing": "On-line PS (without partition)",
    "partition": "On-line PS (with partition)",
}
PAPER_TABLE3 = {"random": 140.0, "profit_sharing": 2930.0, "partition": 3320.0}
"""Total reward at 5000 steps, mean of 20 runs (paper Table 3)."""
PAPER_TABLE4 = {1000: 1.8, 2000: 10.7, 3000: 14.1, 4000: 15.2, 5000: 16.0}
"""Parted states at each 1000 steps, mean of 20 runs (paper Table 4); converges near 18.3."""
# Student's t 0.975 quantiles for 1..30 degrees of freedom (standard tables).
_T975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def t975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom."""
    if dof < 1:
        return math.nan
    if dof <= len(_T975):
        return _T975[dof - 1]
    z = 1.959964
    # Cornish-Fisher expansion; within 1e-3 of the exact value above 30 dof.
    return z + (z**3 + z) / (4 * dof) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * dof**2)


def ci_half_width(samples: np.ndarray) -> np.ndarray:
    """Half-width of the 95 % t confidence interval of the mean, over axis 0 (the runs)."""
    n = samples.shape[0]
    return t975(n - 1) * samples.std(axis=0, ddof=1) / math.sqrt(n)


@dataclass(frozen=True)
class Summary:
    """Mean, sample sd and 95 % t confidence interval of a sample."""

    n: int
    mean: float
    sd: float
    ci_low: float
    ci_high: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Summary:
        arr = np.asarray(values, dtype=float)
        n = int(arr.size)
        if n == 0:
            return cls(0, math.nan, math.nan, math.nan, math.nan)
        mean = float(arr.mean())
        if n == 1:
            return cls(1, mean, math.nan, math.nan, math.nan)
        sd = float(arr.std(ddof=1))
        half = float(ci_half_width(arr))
        return cls(n, mean, sd, mean - half, mean + half)


# --- one run ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run: a method, its index among the runs, and everything it needs."""

    method: str
    index: int
    seed: int
    steps: int
    config: dict[str, Any]
    """The run's whole config as builtins (picklable, exact)."""
    every: int = 1000
    """Record the counters every this many steps."""
    curve_every: int = 50
    """Record the total reward every this many steps (the reward plot)."""
    trajectory: bool = False
    """Record the robot's pose every step (for the trajectory plot)."""


@dataclass
class RunResult:
    method: str
    index: int
    seed: int
    steps: int
    total_reward: float
    goals: int
    collisions: int
    states: int
    """Base states entered at least once plus parted states (see the module docstring)."""
    states_total: int
    """The learner's n_states: 162 base states + parted states."""
    parted_states: int
    missed_ticks: int
    link_faults: int
    obstacle_penalties: int = 0
    """Ticks whose reward was the obstacle penalty."""
    turn_penalties: int = 0
    """Ticks whose reward was the turning penalty."""
    at: list[dict[str, float]] = field(default_factory=list)
    """Counters at each ``every`` steps and at the last step: step, total_reward, goals,
    collisions, obstacle_penalties, turn_penalties, states, parted_states."""
    curve: list[float] = field(default_factory=list)
    """Total reward at steps curve_every, 2*curve_every, ..."""
    trajectory: list[list[float]] | None = None
    """(x mm, y mm) a step of the last complete episode, start to goal (or the last 600 steps)."""
    trajectory_complete: bool = False
    """The trajectory ends in a goal."""
    seconds: float = 0.0


def run_seed(seed: int, index: int) -> int:
    """The seed of run ``index``: same for every method (common random numbers)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint32)[0])


def run_one(spec: RunSpec) -> RunResult:
    """Run one method for ``spec.steps`` ticks through ``build_fast_loop`` (a worker process)."""
    return asyncio.run(_run(spec))


async def _run(spec: RunSpec) -> RunResult:
    from khepera_rt.runtime import build_fast_loop

    t0 = time.perf_counter()
    config = msgspec.convert(spec.config, Config)
    loop, firmware = await build_fast_loop(config)
    at: list[dict[str, float]] = []
    curve: list[float] = []
    poses: list[list[float]] = []
    episode_starts: list[int] = [0]
    goals_seen = 0
    robot = firmware.robot
    agent = loop.agent
    every, curve_every, last = spec.every, spec.curve_every, spec.steps

    def on_step(step: int) -> None:
        nonlocal goals_seen
        if spec.trajectory:
            # the pose at this tick's readings (its action moves the robot until the next
            # tick); after a goal the new start, so the goal's own pose is not kept and an
            # episode's path ends one 0.1 s move before the goal was read
            poses.append([round(robot.x, 1), round(robot.y, 1)])
            if loop.goals != goals_seen:
                goals_seen = loop.goals
                episode_starts.append(len(poses) - 1)
        if step % curve_every == 0:
            curve.append(loop.total_reward)
        if step % every == 0 or step == last:
            at.append(
                {
                    "step": step,
                    "total_reward": loop.total_reward,
                    "goals": loop.goals,
                    "collisions": loop.collisions,
                    "obstacle_penalties": loop.obstacle_penalties,
                    "turn_penalties": loop.turn_penalties,
                    "states": loop.states_entered(),
                    "parted_states": agent.n_parted,
                }
            )

    loop.on_step = on_step
    await loop.run(steps=spec.steps)
    await loop.shutdown("experiment run done")
    trajectory = None
    complete = False
    if spec.trajectory and poses:
        if len(episode_starts) >= 2:
            # the last complete episode: from the start after the second-to-last goal (or the
            # run's start) to the tick before the reset of the last goal
            a, b = episode_starts[-2], episode_starts[-1]
            trajectory = poses[a:b]
            complete = True
        else:
            trajectory = poses[-600:]
    return RunResult(
        method=spec.method,
        index=spec.index,
        seed=spec.seed,
        steps=loop.steps,
        total_reward=loop.total_reward,
        goals=loop.goals,
        collisions=loop.collisions,
        states=loop.states_entered(),
        states_total=agent.n_states,
        parted_states=agent.n_parted,
        missed_ticks=loop.missed_ticks,
        link_faults=loop.link_faults,
        obstacle_penalties=loop.obstacle_penalties,
        turn_penalties=loop.turn_penalties,
        at=at,
        curve=curve,
        trajectory=trajectory,
        trajectory_complete=complete,
        seconds=time.perf_counter() - t0,
    )


# --- many runs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExperimentSpec:
    methods: tuple[str, ...] = METHODS
    runs: int = 20
    steps: int = 5000
    seed: int = 0
    jobs: int = 0
    """Worker processes (0: one per CPU core)."""
    config: Config = field(default_factory=Config)


def make_specs(spec: ExperimentSpec) -> list[RunSpec]:
    base = msgspec.to_builtins(spec.config)
    out = []
    for index in range(spec.runs):
        seed = run_seed(spec.seed, index)
        for method in spec.methods:
            cfg = json.loads(json.dumps(base))
            cfg["learner"]["method"] = method
            cfg["runtime"]["seed"] = seed
            out.append(RunSpec(method, index, seed, spec.steps, cfg, trajectory=True))
    return out


def run_all(
    specs: Sequence[RunSpec], jobs: int, *, progress: bool = True, label: str = "runs"
) -> list[RunResult]:
    """Run every spec over ``jobs`` processes (1: in this process), in a stable order."""
    # never more workers than runs: a fork pool starts all of its workers at once
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(specs)))
    results: list[RunResult | None] = [None] * len(specs)
    bar = _Progress(len(specs), label) if progress else None
    if jobs == 1:
        for i, s in enumerate(specs):
            results[i] = run_one(s)
            if bar:
                bar.advance()
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_one, s): i for i, s in enumerate(specs)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                if bar:
                    bar.advance()
    if bar:
        bar.close()
    return [r for r in results if r is not None]


class _Progress:
    """A rich progress bar on a terminal; a line every 10 % otherwise (logs, CI)."""

    def __init__(self, total: int, label: str) -> None:
        self.total = total
        self.done = 0
        self._rich: Any = None
        if sys.stderr.isatty():
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self._rich = Progress(
                TextColumn(label),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                transient=False,
            )
            self._rich.start()
            self._task = self._rich.add_task(label, total=total)

    def advance(self) -> None:
        self.done += 1
        if self._rich is not None:
            self._rich.advance(self._task)
        elif self.total and (self.done * 10 // self.total) != ((self.done - 1) * 10 // self.total):
            print(f"  {self.done}/{self.total} runs", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._rich is not None:
            self._rich.stop()


# --- results ----------------------------------------------------------------------------------


def by_method(results: Sequence[RunResult]) -> dict[str, list[RunResult]]:
    out: dict[str, list[RunResult]] = {}
    for r in results:
        out.setdefault(r.method, []).append(r)
    for runs in out.values():
        runs.sort(key=lambda r: r.index)
    return out


def _fmt(x: float, digits: int = 1) -> str:
    return "n/a" if x != x else f"{x:.{digits}f}"


def _ci(s: Summary, digits: int = 1) -> str:
    return f"[{_fmt(s.ci_low, digits)}, {_fmt(s.ci_high, digits)}]"


def paired_difference(a: Sequence[RunResult], b: Sequence[RunResult]) -> Summary:
    """Summary of (b - a) total reward over runs with the same index (same seed)."""
    ai = {r.index: r.total_reward for r in a}
    diffs = [r.total_reward - ai[r.index] for r in b if r.index in ai]
    return Summary.of(diffs)


def _checkpoints(steps: int) -> list[int]:
    """The steps the counters are recorded at: every 1000 and the last."""
    points = list(range(1000, steps + 1, 1000))
    if not points or points[-1] != steps:
        points.append(steps)
    return points


def _at(runs: Sequence[RunResult], step: int, key: str) -> list[float]:
    return [float(a[key]) for r in runs for a in r.at if a["step"] == step]


def _row(s: Summary, digits: int = 1) -> str:
    return f"{_fmt(s.mean, digits)} | {_fmt(s.sd, digits)} | {_ci(s, digits)}"


def results_markdown(
    results: Sequence[RunResult], spec: ExperimentSpec, arena: str, seconds: float
) -> str:
    """results.md: Tables 3 and 4 in the paper's layout, ours beside the paper's."""
    groups = by_method(results)
    steps = spec.steps
    jobs = spec.jobs or os.cpu_count()
    paper_note = "" if steps == 5000 else f" (the paper's are at 5000 steps, ours at {steps})"
    lines = [
        f"# Results: {spec.runs} runs x {steps} steps, arena `{arena}`, seed {spec.seed}",
        "",
        f"khepera-rt {__version__}; {len(results)} runs ({len(results) * steps} control steps) "
        f"in {seconds:.1f} s wall time with {jobs} worker processes.  Mean, sample sd and "
        "95 % confidence interval of the mean (Student's t) over the runs.",
        "",
        f"## Table 3: total reward at {steps} steps",
        "",
        f"| method | total reward mean | sd | 95 % CI | paper{paper_note} "
        "| goals mean [95 % CI] | contact ticks mean |",
        "|---|---:|---:|---|---:|---|---:|",
    ]
    for method in spec.methods:
        runs = groups.get(method, [])
        s = Summary.of([r.total_reward for r in runs])
        goals = Summary.of([r.goals for r in runs])
        coll = Summary.of([r.collisions for r in runs])
        lines.append(
            f"| {METHOD_LABELS.get(method, method)} | {_row(s)} "
            f"| {PAPER_TABLE3[method]:.0f} | {_fmt(goals.mean, 2)} {_ci(goals, 2)} "
            f"| {_fmt(coll.mean)} |"
        )
    if "partition" in groups and "profit_sharing" in groups:
        d = paired_difference(groups["profit_sharing"], groups["partition"])
        verdict = (
            "the interval excludes 0"
            if d.ci_low == d.ci_low and (d.ci_low > 0 or d.ci_high < 0)
            else "the interval includes 0: no difference shown"
        )
        lines += [
            "",
            f"With partition minus without, paired by run seed: mean {_fmt(d.mean)}, "
            f"95 % CI {_ci(d)} (n = {d.n}; {verdict}); the paper's difference is "
            f"{PAPER_TABLE3['partition'] - PAPER_TABLE3['profit_sharing']:.0f}.",
        ]
    rcfg = spec.config.reward
    lines += [
        "",
        f"## Total reward by case (reward readings: obstacle per {rcfg.obstacle_rule}, "
        f"turning runs in {rcfg.turn_rule.replace('_', ' ')})",
        "",
        "Mean a run: the count of ticks that earned each case of R, and what it adds up to.",
        "",
        "| method | goals | goal reward | obstacle penalties | obstacle reward "
        "| turning penalties | turning reward | contact ticks |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for method in spec.methods:
        runs = groups.get(method, [])
        g = Summary.of([r.goals for r in runs]).mean
        o = Summary.of([r.obstacle_penalties for r in runs]).mean
        t = Summary.of([r.turn_penalties for r in runs]).mean
        c = Summary.of([r.collisions for r in runs]).mean
        lines.append(
            f"| {METHOD_LABELS.get(method, method)} | {_fmt(g, 2)} | {_fmt(g * rcfg.goal_reward)} "
            f"| {_fmt(o)} | {_fmt(o * rcfg.obstacle_penalty)} | {_fmt(t)} "
            f"| {_fmt(t * rcfg.turn_penalty)} | {_fmt(c)} |"
        )
    blocks = _checkpoints(steps)
    lines += [
        "",
        "## Goals per block of steps (mean a run)",
        "",
        "| method | " + " | ".join(
            f"{a}-{b}" for a, b in zip([0, *blocks[:-1]], blocks, strict=True)
        ) + " |",
        "|---|" + "---:|" * len(blocks),
    ]
    for method in spec.methods:
        runs = groups.get(method, [])
        cells = []
        prev = [0.0] * len(runs)
        for c in blocks:
            now = _at(runs, c, "goals")
            cells.append(_fmt(Summary.of([b - a for a, b in zip(prev, now, strict=True)]).mean, 2))
            prev = now
        lines.append(f"| {METHOD_LABELS.get(method, method)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Table 4: number of parted states (On-line PS with partition)",
        "",
        "| steps | parted states mean | sd | 95 % CI | paper |",
        "|---:|---:|---:|---|---:|",
    ]
    part = groups.get("partition", [])
    for c in _checkpoints(steps):
        s = Summary.of(_at(part, c, "parted_states"))
        paper = PAPER_TABLE4.get(c)
        lines.append(f"| {c} | {_row(s)} | {_fmt(paper, 1) if paper else '-'} |")
    if not part:
        lines += ["", "(partition was not run)"]
    lines += [
        "",
        "## Number of states used (base states entered at least once + parted states)",
        "",
        "| steps | " + " | ".join(METHOD_LABELS.get(m, m) for m in spec.methods) + " |",
        "|---:|" + "---|" * len(spec.methods),
    ]
    for c in _checkpoints(steps):
        cells = []
        for m in spec.methods:
            s = Summary.of(_at(groups.get(m, []), c, "states"))
            cells.append(f"{_fmt(s.mean)} {_ci(s)}")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Contact ticks count the ticks on which a proximity reading was at the obstacle "
        "threshold, penalised or not (see the reward readings above); the paper's total reward "
        "2930 is about 15 goals.",
    ]
    return "\n".join(lines) + "\n"


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu,
        "cpus": os.cpu_count(),
    }


def results_json(
    results: Sequence[RunResult], spec: ExperimentSpec, arena: str, seconds: float
) -> dict[str, Any]:
    """results.json: every run's counters (at every 1000 steps too), parameters, seed, version."""
    return {
        "package_version": __version__,
        "seed": spec.seed,
        "runs": spec.runs,
        "steps": spec.steps,
        "methods": list(spec.methods),
        "arena": arena,
        "config": msgspec.to_builtins(spec.config),
        "run_seeds": [run_seed(spec.seed, i) for i in range(spec.runs)],
        "states_definition": "base states entered at least once + parted states",
        "paper": {"table3": PAPER_TABLE3, "table4": {str(k): v for k, v in PAPER_TABLE4.items()}},
        "wall_seconds": seconds,
        "jobs": spec.jobs or os.cpu_count(),
        "machine": _machine(),
        "results": [run_record(r) for r in results],
    }


def run_record(r: RunResult) -> dict[str, Any]:
    """One run as JSON: everything but the trajectory and the timing (both vary or are big)."""
    return {k: v for k, v in asdict(r).items() if k not in ("trajectory", "seconds")}


# --- plots ------------------------------------------------------------------------------------


def _pyplot() -> Any:
    """matplotlib's pyplot on the headless Agg backend (no screen on a robot host or in CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: Path, dpi: int) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_reward(results: Sequence[RunResult], path: Path, curve_every: int = 50) -> None:
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for method, runs in by_method(results).items():
        curves = np.array([r.curve for r in runs if r.curve], dtype=float)
        if curves.size == 0:
            continue
        x = np.arange(1, curves.shape[1] + 1) * curve_every
        mean = curves.mean(axis=0)
        ax.plot(x, mean, label=METHOD_LABELS.get(method, method))
        if curves.shape[0] > 1:
            half = ci_half_width(curves)
            ax.fill_between(x, mean - half, mean + half, alpha=0.2)
    ax.set_xlabel("steps (0.1 s actions)")
    ax.set_ylabel("total reward")
    ax.set_title("Cumulative reward (mean, 95 % CI band)")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(plt, fig, path, dpi=120)


def plot_parted(results: Sequence[RunResult], path: Path) -> None:
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(6, 4))
    part = by_method(results).get("partition", [])
    if part:
        steps = [a["step"] for a in part[0].at]
        vals = np.array([[a["parted_states"] for a in r.at] for r in part], dtype=float)
        mean = vals.mean(axis=0)
        ax.plot(steps, mean, "o-", label="khepera-rt (mean)")
        if vals.shape[0] > 1:
            half = ci_half_width(vals)
            ax.errorbar(steps, mean, yerr=half, fmt="none", capsize=3)
    ax.plot(list(PAPER_TABLE4), list(PAPER_TABLE4.values()), "s--", label="paper Table 4")
    ax.set_xlabel("steps")
    ax.set_ylabel("parted states")
    ax.set_title("Parted states (On-line PS with partition)")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(plt, fig, path, dpi=120)


def showcase_run(runs: Sequence[RunResult]) -> RunResult | None:
    """The run whose trajectory is drawn: the most goals, then the lowest index."""
    with_path = [r for r in runs if r.trajectory]
    if not with_path:
        return None
    return min(with_path, key=lambda r: (-r.goals, r.index))


def plot_trajectories(results: Sequence[RunResult], arena_name: str, path: Path) -> None:
    """The showcase run's path of each method on the arena, one dot a tick.

    The poses are every tick's (``_run`` records each one), and the drawn episode holds no
    reset: it runs from the start after a goal to the tick before the next goal's reset.  A
    long straight segment is the robot driving forward for many ticks (6.4 mm a tick at the
    default speed), which the dots show; it is neither down-sampling nor a jump.
    """
    plt = _pyplot()

    from khepera_rt.sim.arena import load_arena
    from khepera_rt.sim.plot import draw_arena

    def count(n: int, noun: str) -> str:
        return f"{n} {noun}" if n == 1 else f"{n} {noun}s"  # "1 goal", "0 goals"

    arena = load_arena(arena_name)
    groups = by_method(results)
    methods = [m for m in METHODS if m in groups]
    fig, axes = plt.subplots(1, len(methods), figsize=(4.6 * len(methods) + 1.4, 4.4),
                             squeeze=False)  # fmt: skip
    for ax, method in zip(axes[0], methods, strict=True):
        draw_arena(ax, arena)
        run = showcase_run(groups[method])
        if run is not None and run.trajectory:
            xy = np.array(run.trajectory, dtype=float)
            ax.plot(xy[:, 0], xy[:, 1], ".-", lw=0.8, ms=2.0, color="tab:blue",
                    label="path, a dot a tick")  # fmt: skip
            ax.plot(xy[0, 0], xy[0, 1], "o", color="tab:green", label="start of the path")
            ax.plot(
                xy[-1, 0], xy[-1, 1], "x", color="tab:red", ms=8, mew=2, label="end of the path"
            )
            what = (
                f"its last episode, start to goal, {count(len(xy), 'step')}"
                if run.trajectory_complete
                else f"its last {count(len(xy), 'step')}"
            )
            ax.set_title(
                f"{METHOD_LABELS[method]}\nrun {run.index} ({count(run.goals, 'goal')}): {what}",
                fontsize=9,
            )
    # one legend for the row (every panel draws the same things), right of the last panel;
    # the panel with the most entries gives it, so a panel without a path does not shorten it
    handles, labels = max(
        (ax.get_legend_handles_labels() for ax in axes[0]), key=lambda h: len(h[1])
    )
    axes[0][-1].legend(handles, labels, loc="center left", bbox_to_anchor=(1.03, 0.5),
                       fontsize=8)  # fmt: skip
    _save(plt, fig, path, dpi=110)


# --- sweep ------------------------------------------------------------------------------------


def parse_sweep(text: str) -> tuple[str, list[Any]]:
    """``learner.vigilance=1,2,3`` -> ("learner.vigilance", [1, 2, 3])."""
    key, sep, raw = text.partition("=")
    if not sep or not raw:
        raise config_mod.ConfigError(
            f"--sweep {text!r}: expected FIELD=V1,V2,..., e.g. learner.vigilance=1,2,3,4,5"
        )
    key = config_key(key)
    values = [config_mod.parse_assignment(f"{key}={v}")[1] for v in raw.split(",") if v.strip()]
    if not values:
        raise config_mod.ConfigError(f"--sweep {text!r}: no values after '='")
    return key, values


def plot_sweep(rows: list[dict[str, Any]], key: str, path: Path) -> None:
    plt = _pyplot()

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for method in METHODS:
        sel = [r for r in rows if r["method"] == method]
        if not sel:
            continue
        xs = [r["value"] for r in sel]
        ax1.errorbar(
            xs,
            [r["reward_mean"] for r in sel],
            yerr=[r["reward_half"] for r in sel],
            marker="o",
            capsize=3,
            label=METHOD_LABELS[method],
        )
        ax2.errorbar(
            xs,
            [r["states_mean"] for r in sel],
            yerr=[r["states_half"] for r in sel],
            marker="o",
            capsize=3,
            label=METHOD_LABELS[method],
        )
    ax1.set_xlabel(key)
    ax1.set_ylabel("total reward (mean, 95 % CI)")
    ax2.set_xlabel(key)
    ax2.set_ylabel("number of states (mean, 95 % CI)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save(plt, fig, path, dpi=120)


def _half(s: Summary) -> float:
    return 0.0 if s.ci_high != s.ci_high else (s.ci_high - s.mean)


# --- the command ------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # every help says its default in words: a bare ArgumentDefaultsHelpFormatter would print
    # "(default: None)" for --arena and --config and "(default: [])" for --set, which tell a
    # new user nothing; %(default)s keeps the numbers in step with the defaults below
    parser.add_argument(
        "--runs", type=int, default=20, help="runs per method (default: %(default)s, the paper's)"
    )
    parser.add_argument(
        "--steps", type=int, default=5000, help="steps per run (default: %(default)s, the paper's)"
    )
    parser.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma-separated subset of " + ",".join(METHODS) + " (default: all three)",
    )
    parser.add_argument(
        "--arena",
        default=None,
        help="arena name or TOML file (default: the config's sim.arena, itself 'default')",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="experiment seed (default: %(default)s)"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=0,
        help="worker processes (default: %(default)s, one per core)",
    )
    parser.add_argument(
        "--out", default="out/experiment", help="output folder (default: %(default)s)"
    )
    parser.add_argument(
        "--config", default=None, help="TOML config file (default: none, the built-in defaults)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a config field, e.g. learner.vigilance=2.5 or p=2.5 (the paper's "
        "symbols p, tau, w0, N, c are accepted; repeatable; default: none)",
    )
    parser.add_argument(
        "--sweep",
        default=None,
        metavar="FIELD=V1,V2,...",
        help="run the comparison across values of one field, e.g. p=1,2,3,4,5 (default: no "
        "sweep, one comparison)",
    )
    parser.add_argument(
        "--no-plots", action="store_true", help="skip the PNG plots (default: draw them)"
    )
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no progress output (default: a progress bar, or a line every 10 %% of the runs "
        "when stderr is no terminal)",
    )


SET_BY_EXPERIMENT = ("learner.method", "runtime.seed")
"""Config fields every run sets itself (from --methods and --seed)."""


def _refuse_experiment_field(flag: str, key: str) -> None:
    if key in SET_BY_EXPERIMENT:
        raise config_mod.ConfigError(
            f"{flag} {key}: set by the experiment itself; use --methods or --seed"
        )


def build_spec(args: argparse.Namespace) -> ExperimentSpec:
    config = config_mod.load(args.config)
    overrides = dict(parse_override(a) for a in args.overrides)
    for key in overrides:
        _refuse_experiment_field("--set", key)
    if args.arena:
        overrides["sim.arena"] = args.arena
    if overrides:
        config = config_mod.with_overrides(config, overrides, "--set")
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise config_mod.ConfigError(
            f"--methods: unknown method(s) {', '.join(bad) or '(none given)'}; "
            f"choose from {', '.join(METHODS)}"
        )
    if len(set(methods)) != len(methods):
        raise config_mod.ConfigError(f"--methods: a method is named twice in {args.methods!r}")
    if args.runs < 1:
        raise config_mod.ConfigError(f"--runs: must be at least 1, got {args.runs}")
    if args.steps < 1:
        raise config_mod.ConfigError(f"--steps: must be at least 1, got {args.steps}")
    if args.jobs < 0:
        raise config_mod.ConfigError(f"--jobs: must be 0 (one per core) or more, got {args.jobs}")
    from khepera_rt.sim.arena import ArenaError, load_arena

    try:
        load_arena(config.sim.arena)
    except ArenaError as exc:
        raise config_mod.ConfigError(f"--arena: {exc}") from None
    return ExperimentSpec(methods, args.runs, args.steps, args.seed, args.jobs, config)


def main(args: argparse.Namespace) -> int:
    try:
        spec = build_spec(args)
        sweep = parse_sweep(args.sweep) if args.sweep else None
        if sweep is not None:
            _refuse_experiment_field("--sweep", sweep[0])
            for value in sweep[1]:
                config_mod.with_overrides(spec.config, {sweep[0]: value}, "--sweep")
    except config_mod.ConfigError as exc:
        print(f"khepera-rt experiment: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        # before any run: a bad --out must not cost the whole experiment
        print(f"khepera-rt experiment: --out {out}: cannot make the folder: {exc}",
              file=sys.stderr)  # fmt: skip
        return 2
    if sweep is not None:
        return _sweep(spec, sweep, out, args)
    t0 = time.perf_counter()
    results = run_all(make_specs(spec), spec.jobs, progress=not args.quiet)
    seconds = time.perf_counter() - t0
    arena = spec.config.sim.arena
    (out / "results.json").write_text(
        json.dumps(results_json(results, spec, arena, seconds), indent=1) + "\n"
    )
    md = results_markdown(results, spec, arena, seconds)
    (out / "results.md").write_text(md)
    if not args.no_plots:
        plot_reward(results, out / "reward.png")
        plot_parted(results, out / "parted_states.png")
        plot_trajectories(results, arena, out / "trajectories.png")
    print(md)
    print(f"wrote {out}/results.json, results.md" + ("" if args.no_plots else ", *.png"))
    return 0


PARTITION_ONLY = ("vigilance", "min_visits", "history_length", "history", "child_weights",
                  "max_states")  # fmt: skip
"""Learner fields that only the State Partition Method reads."""


def _run_identity(spec: RunSpec) -> str:
    """What decides a run's outcome: fields its method does not read are left out."""
    cfg = json.loads(json.dumps(spec.config))
    learner = cfg["learner"]
    if spec.method == "random":
        cfg["learner"] = {"method": "random"}  # Random Search reads no learner parameter
    elif spec.method == "profit_sharing":
        for name in PARTITION_ONLY:
            learner.pop(name, None)
    return json.dumps([spec.method, spec.index, spec.seed, spec.steps, cfg], sort_keys=True)


def _sweep(
    spec: ExperimentSpec, sweep: tuple[str, list[Any]], out: Path, args: argparse.Namespace
) -> int:
    key, values = sweep
    rows: list[dict[str, Any]] = []
    all_results: dict[str, Any] = {"key": key, "values": values, "points": []}
    # Every point's runs, made up front; a run whose method ignores the swept field (plain PS
    # and vigilance, say) is the same run at every value, so each distinct run goes once
    # into one pool.
    per_point = []
    for value in values:
        cfg = config_mod.with_overrides(spec.config, {key: value}, "--sweep")
        point = ExperimentSpec(spec.methods, spec.runs, spec.steps, spec.seed, spec.jobs, cfg)
        per_point.append(make_specs(point))
    unique: dict[str, RunSpec] = {}
    for specs in per_point:
        for s in specs:
            unique.setdefault(_run_identity(s), s)
    done = dict(
        zip(
            unique,
            run_all(list(unique.values()), spec.jobs, progress=not args.quiet, label=key),
            strict=True,
        )
    )
    for value, specs in zip(values, per_point, strict=True):
        results = [done[_run_identity(s)] for s in specs]
        for method, runs in by_method(results).items():
            rs = Summary.of([r.total_reward for r in runs])
            ss = Summary.of([r.states for r in runs])
            ps = Summary.of([r.parted_states for r in runs])
            rows.append(
                {
                    "value": value,
                    "method": method,
                    "reward_mean": rs.mean,
                    "reward_half": _half(rs),
                    "states_mean": ss.mean,
                    "states_half": _half(ss),
                    "parted_mean": ps.mean,
                    "goals_mean": Summary.of([r.goals for r in runs]).mean,
                }
            )
        all_results["points"].append({"value": value, "results": [run_record(r) for r in results]})
    (out / "sweep.json").write_text(json.dumps(all_results, indent=1) + "\n")
    lines = [
        f"# Sweep of {key}: {spec.runs} runs x {spec.steps} steps, seed {spec.seed}",
        "",
        "| value | method | total reward mean +- 95 % | states mean | parted mean | goals mean |",
        "|---:|---|---|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['value']} | {METHOD_LABELS[r['method']]} | {_fmt(r['reward_mean'])} +- "
            f"{_fmt(r['reward_half'])} | {_fmt(r['states_mean'])} | {_fmt(r['parted_mean'])} "
            f"| {_fmt(r['goals_mean'], 2)} |"
        )
    md = "\n".join(lines) + "\n"
    (out / "sweep.md").write_text(md)
    if not args.no_plots:
        plot_sweep(rows, key, out / "sweep.png")
    print(md)
    return 0
