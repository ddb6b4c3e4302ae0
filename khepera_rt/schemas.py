"""``khepera-rt schemas``: the JSON Schema files of the published messages.

``schemas/<tag>.json`` is generated from each Struct of :data:`khepera_rt.messages.MESSAGES`
with :func:`msgspec.json.schema`; a subscriber in any language decodes the MessagePack
payloads with these files alone (every message is a map; its ``type`` field holds the tag).
``--check`` compares instead of writing and fails, naming the files that are missing and
those that are out of date (they differ) - the test suite runs it, so a message change
without regenerated schemas fails.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import msgspec

from khepera_rt import messages

DEFAULT_DIR = Path(__file__).resolve().parent.parent / "schemas"
"""``schemas/`` at the root of the source checkout."""


def render(tag: str) -> str:
    """The JSON Schema text of message ``tag``, stable (sorted keys) so diffs stay small."""
    schema = msgspec.json.schema(messages.MESSAGES[tag])
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"khepera-rt {tag} message (MessagePack), schema version "
        f"{messages.SCHEMA_VERSION}",
        **schema,
    }
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def compare(directory: Path = DEFAULT_DIR) -> tuple[list[str], list[str]]:
    """(missing, out of date): file names under ``directory`` that do not exist, and those
    that exist but differ from the messages - told apart, because a missing file means a
    wrong ``--dir`` or a first run far more often than a message change."""
    missing, differ = [], []
    for tag in messages.MESSAGES:
        path = directory / f"{tag}.json"
        if not path.is_file():
            missing.append(path.name)
        elif path.read_text(encoding="utf-8") != render(tag):
            differ.append(path.name)
    return missing, differ


def stale(directory: Path = DEFAULT_DIR) -> list[str]:
    """File names under ``directory`` that are missing or differ from the messages."""
    missing, differ = compare(directory)
    return missing + differ


def write(directory: Path = DEFAULT_DIR) -> list[Path]:
    """Write every schema file; returns their paths."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for tag in messages.MESSAGES:
        path = directory / f"{tag}.json"
        path.write_text(render(tag), encoding="utf-8")
        paths.append(path)
    return paths


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--check", action="store_true", help="fail if a schema file is missing or out of date"
    )
    parser.add_argument(
        "--dir", type=Path, default=DEFAULT_DIR, help=f"schema directory (default {DEFAULT_DIR})"
    )


def main(args: argparse.Namespace) -> int:
    directory: Path = args.dir
    if args.check:
        missing, differ = compare(directory)
        if missing or differ:
            problems = []
            if missing:
                folder = "" if directory.is_dir() else " (no such folder)"
                problems.append(f"missing in {directory}{folder}: {', '.join(missing)}")
            if differ:
                problems.append(f"out of date in {directory}: {', '.join(differ)}")
            again = "" if directory == DEFAULT_DIR else f" --dir {directory}"
            print(
                f"khepera-rt schemas: {'; '.join(problems)}; "
                f"run `khepera-rt schemas{again}` to regenerate",
                file=sys.stderr,
            )
            return 1
        print(f"{directory}: {len(messages.MESSAGES)} schemas up to date")
        return 0
    for path in write(directory):
        print(path)
    return 0
