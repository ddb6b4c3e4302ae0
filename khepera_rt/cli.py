"""`khepera-rt` and its subcommands.

Each subcommand lives with the code it runs: this file only names them and imports a module
when its subcommand is chosen (so ``khepera-rt --help`` stays fast and a service never loads
the runtime).  A subcommand module has ``add_arguments(parser)`` and ``main(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import Any

from khepera_rt import __version__

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("khepera_rt.serve", "run the robot: 0.1 s control loop, learner, zenoh publishing"),
    "sim": ("khepera_rt.sim.cli", "the simulated Khepera behind a pseudo-terminal; arena plots"),
    "experiment": ("khepera_rt.experiment", "reproduce the paper's Tables 3 and 4"),
    "router": ("khepera_rt.router", "the zenoh router that robots and services join as clients"),
    "fleet": ("khepera_rt.fleet", "N simulated robots on one router, with the services"),
    "checkpoint": ("services.checkpoint", "the checkpoint service: store learner snapshots"),
    "monitor": ("services.monitor", "the live dashboard of every robot on the bus"),
    "replay": ("services.replay", "publish a record (MCAP or JSON lines) back onto the bus"),
    "plot": ("khepera_rt.plot", "draw a run's learning curves from a record or results.json"),
    "dashboard": ("services.dashboard", "a web page of every robot on the bus: map, curves"),
    "ping": ("khepera_rt.toolkit.ping", "a real robot: version, sensors, round trip, baud needed"),
    "drive": ("khepera_rt.toolkit.drive", "a real robot: drive it from the keyboard"),
    "calibrate": ("khepera_rt.toolkit.calibrate", "a real robot: measure the [reward] thresholds"),
    "demo": ("khepera_rt.learn.demo", "a short learner demo on a toy aliased corridor"),
    "schemas": ("khepera_rt.schemas", "write or check the JSON Schemas of the messages"),
    "config": ("khepera_rt.cli", "print a commented config file with every default"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``khepera-rt config``."""
    parser.add_argument("--check", metavar="FILE", help="validate FILE instead of printing")


def main(args: argparse.Namespace) -> int:
    """``khepera-rt config``: print the default config, or validate one."""
    from khepera_rt import config

    if args.check:
        try:
            config.load(args.check)
        except config.ConfigError as exc:
            print(f"khepera-rt: {exc}", file=sys.stderr)
            return 2
        print(f"{args.check}: ok")
        return 0
    print(config.default_toml())
    return 0


class _SubcommandParser(argparse.ArgumentParser):
    """A subcommand's parser: it refuses an unknown flag itself, with its own usage line
    (argparse leaves that to the top-level parser, which shows ``khepera-rt``'s usage)."""

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> tuple[Any, list[str]]:
        parsed, extra = super().parse_known_args(args, namespace)
        if extra:
            self.error("unrecognized arguments: " + " ".join(extra))
        return parsed, extra


def build_parser(load_modules: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser; subcommand modules in ``load_modules`` get their arguments added."""
    parser = argparse.ArgumentParser(
        prog="khepera-rt",
        description="Learn light-seeking navigation on a Khepera robot "
        "(On-line Profit Sharing with a State Partition Method).",
    )
    parser.add_argument("--version", action="version", version=f"khepera-rt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_SubcommandParser)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if load_modules is not None and name in load_modules:
            importlib.import_module(module_name).add_arguments(p)
    return parser


def main_entry(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser([chosen] if chosen in SUBCOMMANDS else [])
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(SUBCOMMANDS[args.command][0])
    try:
        return int(module.main(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # the reader went away (``| head``): not an error of ours; silence the final flush
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main_entry())


if __name__ == "__main__":
    run()
