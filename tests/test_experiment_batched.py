"""The batched experiment path gives the reference path's results, run for run."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from khepera_rt.config import Config
from khepera_rt.experiment.batched import plan_batches, run_batch, unsupported
from khepera_rt.experiment.run import ExperimentSpec, RunResult, make_specs, run_all, run_one
from khepera_rt.experiment.store import MANIFEST

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]


def _fields(result: RunResult) -> dict:
    out = dataclasses.asdict(result)
    out.pop("seconds")  # wall time, the one field that may differ
    return out


def _specs(runs: int, steps: int, seed: int, **sets: object) -> list:
    specs = make_specs(ExperimentSpec(runs=runs, steps=steps, seed=seed, config=Config()))
    for spec in specs:
        for key, value in sets.items():
            section, name = key.split("__")
            spec.config[section][name] = value
    return specs


@pytest.mark.parametrize("seed", [0, 7])
def test_a_batch_equals_the_reference_run_for_run(seed: int) -> None:
    specs = _specs(2, 600, seed)
    batched = run_batch(specs)
    assert [_fields(r) for r in batched] == [_fields(run_one(s)) for s in specs]
    # the comparison covered rewards and trajectories, not only empty counters
    assert any(r.obstacle_penalties for r in batched) and any(r.collisions for r in batched)
    assert all(r.trajectory for r in batched)


def test_lost_ticks_of_the_reading_check_are_lost_on_both_paths() -> None:
    # a tight check loses many ticks: the learner's interrupt and the re-checked next tick
    specs = _specs(1, 400, 3, serial__reread_light_fall=0.05)
    batched = run_batch(specs)
    assert all(r.link_faults > 0 for r in batched)
    assert [_fields(r) for r in batched] == [_fields(run_one(s)) for s in specs]


def test_runs_the_batch_cannot_take_go_through_the_reference_path() -> None:
    specs = _specs(1, 120, 1)
    specs[1].config["actions"]["mode"] = "position"
    assert unsupported(specs[1]) is not None and unsupported(specs[0]) is None
    batches, rest = plan_batches(specs, range(len(specs)), jobs=2)
    assert rest == [1] and sorted(i for b in batches for i in b) == [0, 2]
    results = run_all(specs, 1, progress=False, engine="batched")
    assert [_fields(r) for r in results] == [_fields(run_one(s)) for s in specs]


def test_batches_are_balanced_and_keep_every_run() -> None:
    specs = _specs(5, 10, 0)
    batches, rest = plan_batches(specs, range(len(specs)), jobs=2)
    assert rest == [] and [len(b) for b in batches] == [8, 7]
    assert sorted(i for b in batches for i in b) == list(range(15))
    # each batch holds every method (the specs are run-major), so the batches cost alike
    assert all({specs[i].method for i in b} == {"random", "profit_sharing", "partition"}
               for b in batches)  # fmt: skip
    json.dumps([specs[i].config for i in batches[0]])  # a batch travels to a worker as builtins


def _children(pid: int) -> list[str]:
    """The processes ``pid`` has started (Linux)."""
    try:
        return Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []


def test_ctrl_c_stops_a_batched_experiment_and_resume_finishes_it(tmp_path: Path) -> None:
    # 120,000 steps in 2 batches of about a second: the interrupt, sent as soon as the
    # command has started its worker processes, lands while they run; what finished is
    # kept, the rest resumes
    flags = ["--runs", "10", "--steps", "4000", "--no-plots", "--quiet", "--jobs", "2"]
    out = tmp_path / "exp"
    proc = subprocess.Popen(
        [*KHEPERA_RT, "experiment", *flags, "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not ((out / "runs" / MANIFEST).exists() and _children(proc.pid)):
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: parent and workers
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    m = re.search(r"finish the experiment with:\n  (khepera-rt experiment .*)\n", err)
    assert m, err
    command = [*KHEPERA_RT, *shlex.split(m.group(1))[1:]]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    whole = tmp_path / "whole"
    again = subprocess.run([*KHEPERA_RT, "experiment", *flags, "--out", str(whole)],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert again.returncode == 0, again.stderr
    results = json.loads((out / "results.json").read_text())["results"]
    assert results == json.loads((whole / "results.json").read_text())["results"]
