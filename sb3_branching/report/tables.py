"""Markdown tables like the thesis' Tables 4.1/4.2 (mean ± std across seeds), the mean training reward per part of
the runs' env steps, and the list of failed runs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from sb3_branching.report.statistics import STAT_COLUMNS, part_columns

if TYPE_CHECKING:
    import pandas as pd

    from sb3_branching.report.runs import RunInfo

__all__ = ["failed_runs_table", "markdown_tables", "per_part_table"]

_STAT_TITLES = {
    "mean": "Mean reward",
    "median": "Median reward",
    "min": "Min reward",
    "max": "Max reward",
    "best_100": "Best average reward over {window} episodes",
    "success_rate": "Success rate",
    "episodes": "Episodes",
}


def format_mean_std(mean: float, std: float, seeds: int, percent: bool = False) -> str:
    """
    A table cell: ``mean ± std`` across seeds (just the mean for one seed, ``-`` for a missing value).

    :param mean: mean across seeds
    :param std: standard deviation across seeds
    :param seeds: number of seeds
    :param percent: a fraction shown as a percentage
    """
    if not np.isfinite(mean):
        return "-"
    scale, unit = (100.0, "%") if percent else (1.0, "")
    text = f"{mean * scale:.2f}{unit}"
    if seeds > 1:
        text += f" ± {std * scale:.2f}"
    return text


def markdown_tables(summary: pd.DataFrame, window: int = 100) -> str:
    """
    Markdown tables like the thesis' Tables 4.1/4.2: one table per ``(env, phase)``, one row per model,
    ``mean ± std`` across seeds (just the value for a single seed).

    :param summary: the output of :func:`~sb3_branching.report.statistics.aggregate_statistics`
    :param window: the window of the best moving average (for the column title)
    :return: Markdown text (empty for an empty summary)
    """
    if summary.empty:
        return ""
    lines: list[str] = []
    titles = [_STAT_TITLES[c].format(window=window) for c in STAT_COLUMNS if c != "episodes"]
    pairs = {(str(env), str(phase)) for env, phase in zip(summary["env"], summary["phase"])}
    keys = sorted(pairs, key=lambda k: (k[0], k[1] != "train", k[1]))
    for env, phase in keys:
        group = summary[(summary["env"] == env) & (summary["phase"] == phase)]
        what = "training episodes" if phase == "train" else f"test episodes ({phase.split(':', 1)[1]})"
        lines += [f"### {env}: {what}", ""]
        lines.append("| Model | " + " | ".join(titles) + " | Episodes | Seeds |")
        lines.append("|---" * (len(titles) + 3) + "|")
        for _, row in group.iterrows():
            cells = [
                format_mean_std(row[f"{c}_mean"], row[f"{c}_std"], int(row["seeds"]), percent=c == "success_rate")
                for c in STAT_COLUMNS
                if c != "episodes"
            ]
            lines.append(f"| {row['label']} | " + " | ".join(cells) + f" | {row['episodes_mean']:.0f} | {int(row['seeds'])} |")
        lines.append("")
    return "\n".join(lines)


def per_part_table(parts_frame: pd.DataFrame) -> str:
    """
    Markdown tables of learning per env step: one table per env, one row per model, the mean training reward over
    seeds in each part of the runs' env steps (``part 1/5`` ... ``part 5/5``), to one decimal (``-`` for a part no
    seed has an episode in).

    :param parts_frame: the output of :func:`~sb3_branching.report.statistics.run_part_means`
    :return: Markdown text (empty for an empty frame)
    """
    if parts_frame.empty:
        return ""
    columns = part_columns(parts_frame)
    titles = [f"part {k}/{len(columns)}" for k in range(1, len(columns) + 1)]
    lines: list[str] = []
    for env in sorted({str(env) for env in parts_frame["env"]}):
        group = parts_frame[parts_frame["env"] == env]
        lines += [f"### {env}: mean training reward in each 1/{len(columns)} of the env steps", ""]
        lines.append("| Model | Seeds | " + " | ".join(titles) + " |")
        lines.append("|---" * (len(titles) + 2) + "|")
        for _, row in group.iterrows():
            cells = [f"{row[c]:.1f}" if np.isfinite(row[c]) else "-" for c in columns]
            lines.append(f"| {row['label']} | {int(row['seeds'])} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def failed_runs_table(failed: Sequence[RunInfo]) -> str:
    """
    :param failed: runs without a finished training episode (:attr:`~sb3_branching.report.runs.RunInfo.failed`)
    :return: a Markdown table of their folders, models and what was wrong (empty when there are none)
    """
    if not failed:
        return ""
    lines = ["### Failed runs (no finished episode; not in the tables above)", "", "| Run | Model | Why |", "|---|---|---|"]
    for run in failed:
        lines.append(f"| {run.path} | {run.label} | {run.failure.replace('|', '/')} |")
    return "\n".join(lines) + "\n"
