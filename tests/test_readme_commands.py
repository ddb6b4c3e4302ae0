"""The README's test command is the one CI runs (``.ci/run`` says it runs the README's)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _quick_start_test_command() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```\n(.*?)```", section, re.S)
    assert block, "no code block in the README's Quick start"
    lines = [line for line in block.group(1).splitlines() if line.startswith(".venv/bin/pytest")]
    assert len(lines) == 1, lines
    return lines[0].strip()


def test_ci_runs_the_readme_test_command_and_the_readme_quotes_it_alike() -> None:
    command = _quick_start_test_command()
    assert "-n " in command  # the suite's wall time is measured on workers (pytest-xdist)
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert command in [line.strip() for line in ci], command
    # every other place the README quotes the whole suite's command quotes the same one
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    quoted = re.finditer(r"^(\.venv/bin/pytest -q[^\n#`]*)", readme, re.M)
    whole = [m.group(1).strip() for m in quoted if "tests/" not in m.group(1)]
    assert whole and all(c == command for c in whole), whole
