"""``khepera-rt experiment``: Ctrl-C keeps the finished runs, ``--resume`` finishes with the
numbers of an uninterrupted run, the progress on stderr, a sweep runs a shared run once.

The Ctrl-C tests run the real command as a subprocess in its own session, send SIGINT (to the
command alone, or to its whole process group as a terminal's Ctrl-C does) as soon as the first
run file is on disk, then run the resume command it printed and compare the reports with an
uninterrupted experiment's, byte for byte but the timing fields.  Every wait polls a file or
a process with a deadline.
"""

from __future__ import annotations

import io
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from khepera_rt.cli import build_parser, main_entry
from khepera_rt.experiment import ExperimentSpec, build_spec, make_specs, run_one, run_record
from khepera_rt.experiment.progress import RunProgress
from khepera_rt.experiment.store import MANIFEST, RunStore, describe

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]
# 18 runs of 800 steps: a run takes a fraction of a second, all of them a few seconds, so the
# interrupt (sent a few ms after the first run file appears) always finds runs still to do.
# The reference path finishes its runs one by one; the batched path finishes a batch's runs
# together (its Ctrl-C: tests/test_experiment_batched.py)
FLAGS = ["--runs", "6", "--steps", "800", "--no-plots", "--engine", "serve"]
TOTAL = 18
DEADLINE = 120.0


def timing_free(path: Path) -> list[str]:
    """A report's lines but its timing: results.json's wall_seconds, results.md's line 3."""
    lines = path.read_text().splitlines()
    if path.name == "results.md":
        return lines[:2] + lines[3:]
    return [line for line in lines if not line.startswith(' "wall_seconds": ')]


def run_files(out: Path) -> list[Path]:
    runs = out / "runs"
    if not runs.is_dir():
        return []
    return sorted(p for p in runs.iterdir() if p.name != MANIFEST and not p.name.startswith("."))


def start_and_interrupt(out: Path, flags: list[str], whole_group: bool) -> tuple[int, str]:
    """Start the experiment, SIGINT it once a run file is on disk; (exit code, stderr)."""
    proc = subprocess.Popen(
        [*KHEPERA_RT, "experiment", *flags, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the test can signal all of it
    )
    try:
        deadline = time.monotonic() + DEADLINE
        while not run_files(out):
            assert proc.poll() is None, "the experiment ended before its first run file"
            assert time.monotonic() < deadline, "no run file within the deadline"
            time.sleep(0.005)
        if whole_group:
            os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: parent and workers
        else:
            proc.send_signal(signal.SIGINT)  # the parent alone must stop its workers
        _, err = proc.communicate(timeout=DEADLINE)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=DEADLINE)
    # no worker outlives the command
    deadline = time.monotonic() + DEADLINE
    while True:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "a worker process outlived the command"
        time.sleep(0.01)
    return proc.returncode, err


def resume_command(err: str) -> list[str]:
    m = re.search(r"finish the experiment with:\n  (khepera-rt experiment .*)\n", err)
    assert m, err
    words = shlex.split(m.group(1))
    return [*KHEPERA_RT, *words[1:]]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("uninterrupted")
    assert main_entry(["experiment", *FLAGS, "--jobs", "2", "--quiet", "--out", str(out)]) == 0
    assert not (out / "runs").exists()  # removed once the reports are written
    return out


@pytest.mark.parametrize(
    ("jobs", "whole_group"),
    [("2", True), ("2", False), ("1", False)],
    ids=["pool-ctrl-c", "pool-sigint-to-parent", "in-process"],
)
def test_ctrl_c_keeps_finished_runs_and_resume_gives_the_same_results(
    jobs: str, whole_group: bool, uninterrupted: Path, tmp_path: Path
) -> None:
    out = tmp_path / "exp"
    code, err = start_and_interrupt(out, [*FLAGS, "--jobs", jobs], whole_group)
    assert code == 130, err
    assert "Traceback" not in err and "\x1b" not in err, err  # plain stderr, no escape codes
    kept = run_files(out)
    assert 1 <= len(kept) < TOTAL
    assert f"interrupted: {len(kept)} of {TOTAL} runs finished and are kept in {out}/runs/" in err
    assert not (out / "results.json").exists()
    command = resume_command(err)
    assert command[-2:] == ["--resume", str(out)]
    assert "--runs" in command and "--steps" in command and "--no-plots" in command
    # every kept run file is whole JSON with the experiment's fingerprint
    manifest = json.loads((out / "runs" / MANIFEST).read_text())
    for path in kept:
        assert json.loads(path.read_text())["fingerprint"] == manifest["fingerprint"]

    if jobs == "1":
        command[-2:-2] = ["--jobs", "2"]  # the last --jobs counts: the runs do not depend on it
    done = subprocess.run(command, capture_output=True, text=True, timeout=DEADLINE)
    assert done.returncode == 0, done.stderr
    assert f"resuming {out}: {len(kept)} of {TOTAL} runs are done" in done.stderr
    # the same numbers as the uninterrupted experiment, whichever runs were kept
    for name in ("results.json", "results.md"):
        assert timing_free(out / name) == timing_free(uninterrupted / name), name
    assert "interrupted session" in (out / "results.md").read_text().splitlines()[2]
    assert not (out / "runs").exists()


def test_a_sweep_runs_a_shared_run_once_and_resumes(tmp_path: Path) -> None:
    flags = ["--runs", "3", "--steps", "600", "--no-plots", "--sweep", "p=1,5", "--engine", "serve"]
    whole = tmp_path / "whole"
    done = subprocess.run(
        [*KHEPERA_RT, "experiment", *flags, "--out", str(whole)],
        capture_output=True, text=True, timeout=DEADLINE,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    # p is read by partition alone: Random and plain PS run once for both values
    assert "12 distinct runs for 18" in done.stderr, done.stderr
    assert "/12 runs (random 3/3, profit_sharing 3/3, partition 6/6)" in done.stderr

    out = tmp_path / "interrupted"
    code, err = start_and_interrupt(out, flags, whole_group=True)
    assert code == 130, err
    kept = run_files(out)
    assert 1 <= len(kept) < 12
    assert f"interrupted: {len(kept)} of 12 runs finished" in err
    command = resume_command(err)
    assert "--sweep" in command
    again = subprocess.run(command, capture_output=True, text=True, timeout=DEADLINE)
    assert again.returncode == 0, again.stderr
    for name in ("sweep.json", "sweep.md"):
        assert (out / name).read_bytes() == (whole / name).read_bytes(), name


# --------------------------------------------------------------------------- refusals


def interrupted_folder(out: Path, flags: list[str]) -> RunStore:
    """A run folder as an interrupted experiment leaves it: a manifest and one run."""
    args = build_parser(["experiment"]).parse_args(["experiment", *flags, "--out", str(out)])
    spec = build_spec(args)
    store = RunStore.create(out, describe(spec))
    first = make_specs(spec)[0]
    store.save(first, run_one(first))
    return store


SHORT = ["--runs", "2", "--steps", "300", "--no-plots", "--quiet"]


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--steps", "400"], "--steps (300 there, 400 here)"),
        (["--seed", "1"], "--seed (0 there, 1 here)"),
        (["--set", "p=2"], "learner.vigilance (3.0 there, 2.0 here)"),
        (["--arena", "open"], 'the arena (--arena, sim.arena) ("default" there, "open" here)'),
        (["--sweep", "p=1,2"], '--sweep (none there, "learner.vigilance" here)'),
    ],
)
def test_resume_refuses_other_settings_naming_what_differs(
    flags: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    interrupted_folder(out, SHORT)
    before = sorted(p.name for p in (out / "runs").iterdir())
    # the last of a repeated flag counts: --steps 400 after SHORT's --steps 300
    assert main_entry(["experiment", *SHORT, *flags, "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"khepera-rt experiment: --resume {out}: "), err
    assert named in err, err
    assert sorted(p.name for p in (out / "runs").iterdir()) == before  # nothing touched


def test_a_new_experiment_refuses_a_folder_with_finished_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    interrupted_folder(out, SHORT)
    assert main_entry(["experiment", *SHORT, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds 1 finished run(s) of an interrupted experiment" in err
    assert f"--resume {out}" in err
    assert len(run_files(out)) == 1


@pytest.mark.parametrize("what", ["missing", "empty", "finished"])
def test_resume_with_nothing_to_resume_exits_2(
    what: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "exp"
    if what != "missing":
        out.mkdir()
    if what == "finished":
        (out / "results.json").write_text("{}\n")
    assert main_entry(["experiment", *SHORT, "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nothing to resume" in err, err
    if what == "finished":
        assert "finished experiment" in err


def test_resume_and_out_elsewhere_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main_entry(["experiment", *SHORT, "--resume", str(tmp_path / "a"),
                       "--out", str(tmp_path / "b")])  # fmt: skip
    assert code == 2
    assert "leave out --out" in capsys.readouterr().err


def test_resume_with_more_runs_and_a_damaged_file_gives_the_uninterrupted_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run's seed depends on --seed and its index alone: a resume may add runs; a run file
    that cannot be read is run again, with a warning."""
    out = tmp_path / "exp"
    store = interrupted_folder(out, SHORT)
    second = make_specs(build_spec(build_parser(["experiment"]).parse_args(
        ["experiment", *SHORT]
    )))[1]  # fmt: skip
    (store.dir / store.name_of(second)).write_text('{"fingerprint": "trunc')
    more = ["--runs", "3", *SHORT[2:]]
    assert main_entry(["experiment", *more, "--resume", str(out), "--jobs", "1"]) == 0
    err = capsys.readouterr().err
    assert "not usable" in err and "resuming" in err and "1 of 9 runs are done" in err
    ref = tmp_path / "ref"
    assert main_entry(["experiment", *more, "--out", str(ref), "--jobs", "1"]) == 0
    assert timing_free(out / "results.json") == timing_free(ref / "results.json")


def test_resume_reads_the_kept_runs_back_and_does_not_run_them_again(tmp_path: Path) -> None:
    out = tmp_path / "exp"
    store = interrupted_folder(out, SHORT)
    (path,) = run_files(out)
    data = json.loads(path.read_text())
    data["result"]["total_reward"] = -12345.5  # a mark no run gives
    path.write_text(json.dumps(data))
    assert main_entry(["experiment", *SHORT, "--resume", str(out), "--jobs", "1"]) == 0
    runs = json.loads((out / "results.json").read_text())["results"]
    first = make_specs(build_spec(build_parser(["experiment"]).parse_args(
        ["experiment", *SHORT]
    )))[0]  # fmt: skip
    marked = [r for r in runs if (r["method"], r["index"]) == (first.method, first.index)]
    assert [r["total_reward"] for r in marked] == [-12345.5]
    assert not store.dir.exists()


def test_a_run_depends_on_the_seed_and_its_index_alone_not_on_what_ran_before() -> None:
    specs = make_specs(ExperimentSpec(methods=("random", "partition"), runs=3, steps=200))
    other = make_specs(ExperimentSpec(methods=("partition", "random"), runs=5, steps=200))
    assert {(s.method, s.index): s for s in specs} == {
        (s.method, s.index): s for s in other if s.index < 3
    }
    last = specs[-1]  # partition, run 2
    alone = run_record(run_one(last))
    for s in specs[:-1]:
        run_one(s)  # other runs in this process first
    assert run_record(run_one(last)) == alone


# --------------------------------------------------------------------------- progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_off_a_terminal_is_a_plain_line_every_10_percent() -> None:
    stream = io.StringIO()
    bar = RunProgress({"random": 10, "partition": 10}, {"random": 4}, stream=stream)
    for _ in range(6):
        bar.advance("random")
    for _ in range(10):
        bar.advance("partition")
    bar.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 8  # 4 done before, then a line at 6/20, 8/20, ..., 20/20
    assert lines[-1].startswith("  20/20 runs (random 10/10, partition 10/10), 0:00:")
    assert " elapsed, ETA 0:00:00" in lines[-1]
    assert all("ETA" in line for line in lines) and "\x1b" not in stream.getvalue()


def test_progress_on_a_terminal_is_a_rich_row_a_method_with_elapsed_and_eta() -> None:
    stream = Terminal()
    bar = RunProgress({"random": 2, "profit_sharing": 2}, title="a title", stream=stream)
    bar.advance("random")
    bar.advance("random")
    bar.close()
    text = stream.getvalue()
    assert "a title" in text and "\x1b[" in text  # drawn, with colours
    for shown in ("Random Search", "On-line PS (without partition)", "2/2", "0/2", "ETA",
                  "elapsed"):  # fmt: skip
        assert shown in text, text


def test_quiet_prints_no_progress(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main_entry(["experiment", *SHORT, "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().err == ""


def test_resume_command_names_every_flag_that_is_not_a_default(tmp_path: Path) -> None:
    from khepera_rt.experiment.cli import resume_command as make

    parser = build_parser(["experiment"])
    args: Any = parser.parse_args(
        ["experiment", "--runs", "3", "--set", "p=2", "--set", "c=2", "--arena", "my room.toml",
         "--no-plots", "--out", "x"]
    )  # fmt: skip
    text = make(args, Path("out dir"))
    assert text == ("khepera-rt experiment --runs 3 --arena 'my room.toml' --set p=2 --set c=2 "
                    "--no-plots --resume 'out dir'")  # fmt: skip


@pytest.mark.parametrize(
    ("key", "values"),
    [
        ("learner.vigilance", [2.0, 3.0]),
        ("learner.novelty_check", [False, True]),
        ("learner.child_weights", ["parent", "w0"]),
    ],
)
def test_a_sweep_of_a_partition_field_runs_plain_ps_and_random_once(
    key: str, values: list[Any]
) -> None:
    from khepera_rt.experiment.sweep import sweep_specs

    spec = ExperimentSpec(runs=3, steps=100)
    per_point, unique = sweep_specs(spec, key, values)
    assert sum(len(p) for p in per_point) == 3 * 3 * len(values)
    methods = [s.method for s in unique.values()]
    assert methods.count("random") == 3 and methods.count("profit_sharing") == 3
    assert methods.count("partition") == 3 * len(values)


def test_ctrl_c_in_process_stops_the_run_at_a_step_not_inside_asyncio(tmp_path: Path) -> None:
    """With --jobs 1 a Ctrl-C must not raise KeyboardInterrupt wherever it lands: inside
    asyncio.run's making or closing of its loop it printed that loop's teardown errors (1 of 12
    interrupted in-process experiments did).  It sets the stop flag, the run ends at a step,
    and the interrupt is raised by the experiment itself."""
    script = tmp_path / "interrupt.py"
    script.write_text(
        "import os, signal, threading, traceback\n"
        "from khepera_rt.experiment import ExperimentSpec, make_specs, run_all\n"
        "specs = make_specs(ExperimentSpec(methods=('profit_sharing',), runs=3, steps=200000))\n"
        "threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
        "try:\n"
        "    run_all(specs, 1, progress=False)\n"
        "except KeyboardInterrupt as exc:\n"
        "    frames = traceback.extract_tb(exc.__traceback__)\n"
        "    print('raised in', frames[-1].name)\n"
    )
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert "raised in _run_here" in done.stdout, done.stdout + done.stderr
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr
