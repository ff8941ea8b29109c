"""
Reports over training runs: the thesis' episode statistics (4.4: Tables 4.1/4.2), Markdown/CSV tables and plots
(Figures 4.7-4.11), on SB3's ``Monitor`` logs and ``results_plotter`` helpers.

* :mod:`~sb3_branching.report.monitor`: :func:`load_episodes` reads a run's ``*.monitor.csv`` files (merged in time
  order, as SB3's ``load_results``), naming any file it cannot read (:class:`MonitorFileError`).
* :mod:`~sb3_branching.report.statistics`: :func:`episode_statistics`, :func:`best_window_average`, per run
  (:func:`run_statistics`) and across seeds (:func:`aggregate_statistics`); learning per env step: the mean reward
  per part of a run's env steps (:func:`per_part_means`), mean over seeds (:func:`run_part_means`).
* :mod:`~sb3_branching.report.runs`: :func:`find_runs` walks rl-zoo3 log folders and labels runs generically
  (algorithm + wrappers/callbacks + differing hyperparameters); ``labels=`` gives them other names.
* :mod:`~sb3_branching.report.progress`: :func:`read_progress_log` reads a run's SB3 logger records
  (``progress.csv``, ``progress.csv.gz``), for the plots of the policy std and the losses on the demonstrations.
* :mod:`~sb3_branching.report.tables`, :mod:`~sb3_branching.report.plots`, :func:`write_report` (the report folder,
  what ``python -m sb3_branching report`` writes).

Evaluating a model (playing episodes) is :mod:`sb3_branching.common.evaluation`.
"""

from sb3_branching.report.monitor import MonitorFileError, load_episodes, read_monitor_file
from sb3_branching.report.plots import (
    plot_bc_losses,
    plot_policy_std,
    plot_reduced_comparison,
    plot_test_results,
    plot_training_curves,
)
from sb3_branching.report.progress import ProgressLogError, progress_log_file, read_progress_log
from sb3_branching.report.runs import RunInfo, find_runs
from sb3_branching.report.statistics import (
    STAT_COLUMNS,
    aggregate_statistics,
    best_window_average,
    episode_statistics,
    per_part_means,
    run_part_means,
    run_statistics,
    run_total_steps,
)
from sb3_branching.report.tables import failed_runs_table, markdown_tables, per_part_table
from sb3_branching.report.write import write_report

__all__ = [
    "STAT_COLUMNS",
    "MonitorFileError",
    "ProgressLogError",
    "RunInfo",
    "aggregate_statistics",
    "best_window_average",
    "episode_statistics",
    "failed_runs_table",
    "find_runs",
    "load_episodes",
    "markdown_tables",
    "per_part_means",
    "per_part_table",
    "plot_bc_losses",
    "plot_policy_std",
    "plot_reduced_comparison",
    "plot_test_results",
    "plot_training_curves",
    "progress_log_file",
    "read_monitor_file",
    "read_progress_log",
    "run_part_means",
    "run_statistics",
    "run_total_steps",
    "write_report",
]
