"""``khepera-rt experiment``: its flags, their checks, and the command itself."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from khepera_rt import config as config_mod
from khepera_rt.config import parse_override
from khepera_rt.experiment.paper import METHODS
from khepera_rt.experiment.plots import plot_parted, plot_reward, plot_sweep, plot_trajectories
from khepera_rt.experiment.report import results_json, results_markdown, sweep_markdown
from khepera_rt.experiment.run import ExperimentSpec, RunResult, RunSpec, make_specs, run_all
from khepera_rt.experiment.store import RunStore, StoreError, describe
from khepera_rt.experiment.sweep import parse_sweep, sweep_points, sweep_specs

DEFAULT_OUT = "out/experiment"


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
        "--out",
        default=None,
        help=f"output folder; its runs/ holds each finished run until the reports are written "
        f"(default: {DEFAULT_OUT})",
    )
    parser.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="finish the interrupted experiment in DIR (its --out): the runs kept in DIR/runs/ "
        "are read back, the others run, and the reports are those of an uninterrupted run; "
        "give the flags it was started with (default: none, a new experiment)",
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
        "--engine",
        choices=("batched", "serve"),
        default="batched",
        help="batched: the runs in lockstep on the simulator engine, a batch a core; serve: "
        "each run through the bytes, the codec and the client of `serve --fast` (the "
        "reference; the same results, about 10x slower) (default: %(default)s)",
    )
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no progress output (default: on stderr a progress bar a method with its elapsed "
        "time and ETA, or a line every 10 %% of the runs when stderr is no terminal)",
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


def _out_folder(args: argparse.Namespace) -> Path:
    if args.resume is None:
        return Path(args.out or DEFAULT_OUT)
    if args.out is not None and Path(args.out) != Path(args.resume):
        raise config_mod.ConfigError(
            f"--resume {args.resume} writes into that folder; leave out --out {args.out}"
        )
    return Path(args.resume)


def resume_command(args: argparse.Namespace, out: Path) -> str:
    """The command that finishes this experiment: its flags that are not the defaults."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    defaults = vars(parser.parse_args([]))
    words = ["khepera-rt", "experiment"]
    for flag, dest in (("--runs", "runs"), ("--steps", "steps"), ("--methods", "methods"),
                       ("--arena", "arena"), ("--seed", "seed"), ("--config", "config"),
                       ("--sweep", "sweep"), ("--jobs", "jobs"),
                       ("--engine", "engine")):  # fmt: skip
        value = getattr(args, dest)
        if value != defaults[dest]:
            words += [flag, str(value)]
    for override in args.overrides:
        words += ["--set", override]
    words += [flag for flag, dest in (("--no-plots", "no_plots"), ("--quiet", "quiet"))
              if getattr(args, dest)]  # fmt: skip
    words += ["--resume", str(out)]
    return shlex.join(words)


def _say(text: str) -> None:
    print(f"khepera-rt experiment: {text}", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    try:
        spec = build_spec(args)
        sweep = parse_sweep(args.sweep) if args.sweep else None
        if sweep is not None:
            _refuse_experiment_field("--sweep", sweep[0])
            for value in sweep[1]:
                config_mod.with_overrides(spec.config, {sweep[0]: value}, "--sweep")
        out = _out_folder(args)
    except config_mod.ConfigError as exc:
        _say(str(exc))
        return 2
    if args.resume is not None and not out.is_dir():
        _say(f"--resume {out}: no such folder, nothing to resume")
        return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        # before any run: a bad --out must not cost the whole experiment
        _say(f"--out {out}: cannot make the folder: {exc}")
        return 2
    doc = describe(spec, sweep[0] if sweep is not None else None)
    try:
        store = RunStore.resume(out, doc) if args.resume else RunStore.create(out, doc)
    except StoreError as exc:
        _say(str(exc))
        return 2
    except OSError as exc:
        _say(f"--out {out}: cannot write its run folder: {exc}")
        return 2
    if sweep is not None:
        return _sweep(spec, sweep, out, store, args)
    specs = make_specs(spec)

    def report(results: list[RunResult], seconds: float, resumed: int) -> None:
        arena = spec.config.sim.arena
        (out / "results.json").write_text(
            json.dumps(results_json(results, spec, arena, seconds), indent=1) + "\n"
        )
        md = results_markdown(results, spec, arena, seconds, resumed=resumed)
        (out / "results.md").write_text(md)
        if not args.no_plots:
            plot_reward(results, out / "reward.png")
            plot_parted(results, out / "parted_states.png")
            plot_trajectories(results, arena, out / "trajectories.png")
        print(md)
        print(f"wrote {out}/results.json, results.md" + ("" if args.no_plots else ", *.png"))

    return _run_and_report(specs, spec, store, args, "", report)


def _run_and_report(
    specs: Sequence[RunSpec],
    spec: ExperimentSpec,
    store: RunStore,
    args: argparse.Namespace,
    label: str,
    report: Callable[[list[RunResult], float, int], None],
) -> int:
    """Run what the run folder lacks, writing each run there; then the reports, then remove
    the folder.  Ctrl-C keeps the finished runs and says how to finish (exit 130)."""
    t0 = time.perf_counter()
    try:
        done: dict[int, RunResult] = {}
        if args.resume is not None:
            done, warnings = store.load(specs)
            for warning in warnings:
                _say(warning)
            _say(f"resuming {store.out}: {len(done)} of {len(specs)} runs are done, "
                 f"{len(specs) - len(done)} to run")  # fmt: skip
        results = run_all(
            specs,
            spec.jobs,
            progress=not args.quiet,
            label=label,
            done=done,
            on_result=lambda i, r: store.save(specs[i], r),
            engine=args.engine,
        )
        seconds = store.seconds_before + time.perf_counter() - t0
        report(results, seconds, len(done))
    except KeyboardInterrupt:
        store.interrupted(time.perf_counter() - t0)
        kept = sum((store.dir / store.name_of(s)).is_file() for s in specs)
        _say(f"interrupted: {kept} of {len(specs)} runs finished and are kept in {store.dir}/; "
             f"finish the experiment with:\n  {resume_command(args, store.out)}")  # fmt: skip
        return 130
    store.remove()
    return 0


def _sweep(
    spec: ExperimentSpec,
    sweep: tuple[str, list[Any]],
    out: Path,
    store: RunStore,
    args: argparse.Namespace,
) -> int:
    key, values = sweep
    per_point, unique = sweep_specs(spec, key, values)
    specs = list(unique.values())

    def report(results: list[RunResult], seconds: float, resumed: int) -> None:
        done = dict(zip(unique, results, strict=True))
        rows, all_results = sweep_points(key, values, per_point, done)
        (out / "sweep.json").write_text(json.dumps(all_results, indent=1) + "\n")
        md = sweep_markdown(rows, key, spec)
        (out / "sweep.md").write_text(md)
        if not args.no_plots:
            plot_sweep(rows, key, out / "sweep.png")
        print(md)

    total = sum(map(len, per_point))
    label = (
        f"sweep of {key} = {', '.join(map(str, values))}: {len(specs)} distinct runs for "
        f"{total} (a run whose method does not read {key} is run once for every value)"
    )
    return _run_and_report(specs, spec, store, args, label, report)
