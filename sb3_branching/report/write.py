"""The report folder: tables (Markdown, CSV) and plots across runs and seeds."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

from sb3_branching.report.plots import (
    plot_bc_losses,
    plot_policy_std,
    plot_reduced_comparison,
    plot_test_results,
    plot_training_curves,
)
from sb3_branching.report.runs import find_runs
from sb3_branching.report.statistics import aggregate_statistics, run_statistics
from sb3_branching.report.tables import failed_runs_table, markdown_tables

__all__ = ["write_report"]


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text).strip("-")


def write_report(
    paths: Iterable[str],
    out_dir: str,
    window: int = 100,
    smooth: int = 100,
    last: int | None = None,
    labels: Mapping[str, str] | None = None,
    on_error: str = "skip",
) -> dict[str, Any]:
    """
    Tables and plots across runs and seeds: ``runs.csv`` (one row per run and phase), ``summary.csv`` and
    ``summary.md`` (mean ± std across seeds per model; failed runs listed at the end), ``training_<env>.png``,
    ``test_<env>.png`` (when runs have test episodes), ``reduced_<env>.png`` (when models have original and
    reduced runs), and from the runs' progress logs (``progress.csv(.gz)``; runs without one are left out)
    ``std_<env>.png`` (the policy std per branch, :func:`~sb3_branching.report.plots.plot_policy_std`) and
    ``bc_loss_<env>.png`` (the losses on the demonstrations, :func:`~sb3_branching.report.plots.plot_bc_losses`)
    when some run logged them.

    :param paths: run folders or folders above them (``logs/``)
    :param out_dir: output folder (created)
    :param window: window of the best moving average
    :param smooth: moving-average window of the training curves
    :param last: statistics over the last ``last`` training episodes only (``None``: all, as the thesis)
    :param labels: model names instead of the generic ones, by run folder or by generic model name (see
        :func:`~sb3_branching.report.runs.find_runs`)
    :param on_error: an unreadable ``*.monitor.csv``: ``"skip"`` it with a warning naming it, or ``"raise"``
        :class:`~sb3_branching.report.monitor.MonitorFileError`
    :return: ``{"runs": [...], "failed": [runs without episodes], "stats": DataFrame, "summary": DataFrame,
        "files": [written paths]}``
    """
    found = find_runs(paths, labels, on_error=on_error, include_failed=True)
    runs = [r for r in found if not r.failed]
    failed = [r for r in found if r.failed]
    os.makedirs(out_dir, exist_ok=True)
    stats = run_statistics(runs, window=window, last=last)
    summary = aggregate_statistics(stats)
    files = []
    for name, frame in (("runs.csv", stats), ("summary.csv", summary)):
        frame.to_csv(os.path.join(out_dir, name), index=False)
        files.append(os.path.join(out_dir, name))
    md = os.path.join(out_dir, "summary.md")
    title = f"# Episode rewards ({len(runs)} runs" + (f", {len(failed)} failed)" if failed else ")")
    with open(md, "w") as fh:
        fh.write(title + "\n\n" + markdown_tables(summary, window) + failed_runs_table(failed))
    files.append(md)
    for env in sorted({r.env for r in runs}):
        env_runs = [r for r in runs if r.env == env]
        slug = _slug(env)
        files.append(plot_training_curves(env_runs, os.path.join(out_dir, f"training_{slug}.png"), smooth=smooth))
        for maybe in (
            plot_test_results(env_runs, os.path.join(out_dir, f"test_{slug}.png")),
            plot_reduced_comparison(env_runs, os.path.join(out_dir, f"reduced_{slug}.png"), smooth=smooth),
            plot_policy_std(env_runs, os.path.join(out_dir, f"std_{slug}.png")),
            plot_bc_losses(env_runs, os.path.join(out_dir, f"bc_loss_{slug}.png")),
        ):
            if maybe is not None:
                files.append(maybe)
    return {"runs": runs, "failed": failed, "stats": stats, "summary": summary, "files": files}
