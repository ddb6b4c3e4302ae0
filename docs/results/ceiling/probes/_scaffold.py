"""What the probes of section 11 share: their run flags, and the experiment's run specs.

A probe measures the experiment's own runs (its loop, its seeds), so it takes the flags that
pick them, ``--arena``, ``--runs``, ``--steps`` and ``--set`` (and ``--method`` unless the
probe fixes it), and hands them to ``khepera_rt.experiment`` as ``khepera-rt experiment``
would.
"""

from __future__ import annotations

import argparse

from khepera_rt import experiment


def add_run_flags(parser: argparse.ArgumentParser, method: str | None = None) -> None:
    """The flags that pick the experiment's runs; ``--method`` (default ``method``) only when
    ``method`` is given."""
    if method is not None:
        parser.add_argument("--method", default=method)
    parser.add_argument("--arena", default=None, help="arena name or TOML file")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")


def run_specs(args: argparse.Namespace, method: str | None = None) -> list[experiment.RunSpec]:
    """The experiment's runs for the flags of :func:`add_run_flags` (``method`` overrides
    ``--method``)."""
    parser = argparse.ArgumentParser()
    experiment.add_arguments(parser)
    argv = ["--runs", str(args.runs), "--steps", str(args.steps)]
    argv += ["--methods", method or args.method]
    argv += ["--arena", args.arena] if args.arena else []
    for item in args.set:
        argv += ["--set", item]
    return experiment.make_specs(experiment.build_spec(parser.parse_args(argv)))
