"""The paper's experiment (Section V, Tables 3 and 4) as one command: ``khepera-rt experiment``.

Two paths give the same results run for run.  ``--engine batched`` (the default,
:mod:`~khepera_rt.experiment.batched`) steps the runs of a batch in lockstep on one simulator
engine, each run with its own agent and reward detector, a batch a process.  ``--engine
serve`` runs each run exactly as ``khepera-rt serve --fast`` does - the same agent and reward
detector behind the robot client, the codec and the in-process simulated robot on a virtual
clock (:func:`khepera_rt.runtime.build_fast_loop`) - the reference, about 10 times slower.
Each run's seed is derived from ``--seed`` and the run's index alone, so the results do not
depend on ``--jobs`` or the path.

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

Interruptions: each finished run is written to ``OUT/runs/`` at once; Ctrl-C keeps them and
prints the command that finishes the experiment (``--resume OUT``), which reads them back,
runs the others and writes the reports of an uninterrupted experiment (see ``store``).

Rooms: ``paper`` (the methods and the paper's numbers), ``run`` (one run, many runs),
``batched`` (the lockstep batches),
``progress`` (the progress on stderr), ``store`` (the run folder, ``--resume``), ``stats``
(t intervals), ``report`` (results.md, results.json, sweep.md), ``plots`` (the PNGs),
``sweep`` (``--sweep``), ``cli`` (the command).
"""

from __future__ import annotations

from khepera_rt.config import PAPER_SYMBOLS, config_key, parse_override
from khepera_rt.experiment.cli import SET_BY_EXPERIMENT, add_arguments, build_spec, main
from khepera_rt.experiment.paper import METHOD_LABELS, METHODS, PAPER_TABLE3, PAPER_TABLE4
from khepera_rt.experiment.plots import (
    plot_parted,
    plot_reward,
    plot_sweep,
    plot_trajectories,
    showcase_run,
)
from khepera_rt.experiment.report import results_json, results_markdown, run_record
from khepera_rt.experiment.run import (
    PARTITION_ONLY,
    ExperimentSpec,
    RunResult,
    RunSpec,
    RunStopped,
    by_method,
    make_specs,
    run_all,
    run_identity,
    run_one,
    run_seed,
)
from khepera_rt.experiment.stats import Summary, ci_half_width, paired_difference, t975
from khepera_rt.experiment.sweep import parse_sweep

__all__ = [
    "METHODS",
    "METHOD_LABELS",
    "PAPER_SYMBOLS",
    "PAPER_TABLE3",
    "PAPER_TABLE4",
    "PARTITION_ONLY",
    "SET_BY_EXPERIMENT",
    "ExperimentSpec",
    "RunResult",
    "RunSpec",
    "RunStopped",
    "Summary",
    "add_arguments",
    "build_spec",
    "by_method",
    "ci_half_width",
    "config_key",
    "main",
    "make_specs",
    "paired_difference",
    "parse_override",
    "parse_sweep",
    "plot_parted",
    "plot_reward",
    "plot_sweep",
    "plot_trajectories",
    "results_json",
    "results_markdown",
    "run_all",
    "run_identity",
    "run_one",
    "run_record",
    "run_seed",
    "showcase_run",
    "t975",
]
