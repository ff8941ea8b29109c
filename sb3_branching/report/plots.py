"""
Plots like the thesis' Figures 4.7-4.11 (matplotlib's headless ``Agg`` backend): training curves, test box plots,
original vs reduced action space. Curves are SB3's ``results_plotter`` ones (``ts2xy``, ``window_func``), averaged
across seeds with a +-1 std band. From the runs' SB3 logger records (``progress.csv``,
:mod:`~sb3_branching.report.progress`), for auditing the training: the policy's std per continuous branch and the
losses on the demonstrations, averaged across seeds alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.results_plotter import X_TIMESTEPS, ts2xy, window_func

from sb3_branching.report.statistics import success_flags, successes_of

if TYPE_CHECKING:
    import pandas as pd

    from sb3_branching.report.runs import RunInfo

__all__ = [
    "BC_LOSS_PANELS",
    "STD_KEY",
    "plot_bc_losses",
    "plot_policy_std",
    "plot_reduced_comparison",
    "plot_test_results",
    "plot_training_curves",
    "progress_curve",
    "smoothed_curve",
]

#: BPPO's policy std: ``train/std/<branch>`` per continuous branch, or ``train/std`` (their mean, in older logs)
STD_KEY = "train/std"
#: the env steps of a logger row
TIMESTEPS_KEY = "time/total_timesteps"
#: the panels of :func:`plot_bc_losses`: (title, x key, x label, y key)
BC_LOSS_PANELS = (
    ("Pretraining on the demonstrations", "pretrain/gradient_steps", "Pretraining gradient steps", "pretrain/loss"),
    ("Interleaved behaviour cloning", TIMESTEPS_KEY, "Environment steps", "bc/loss"),
)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def smoothed_curve(episodes: pd.DataFrame, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """
    Episode reward against cumulative env steps (``ts2xy``), as a moving average over ``smooth`` episodes
    (``window_func``); the first ``smooth - 1`` points average the episodes so far, so no episode is left out.

    :param episodes: the episodes of one run, in order
    :param smooth: moving-average window in episodes
    :return: env steps and smoothed rewards, one point per episode
    """
    x, y = ts2xy(episodes, X_TIMESTEPS)
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    window = max(1, min(int(smooth), len(y)))
    head = np.cumsum(y[: window - 1]) / np.arange(1, window)
    _, tail = window_func(x, y, window, np.mean)
    return x, np.concatenate([head, tail])


def _seed_band(curves: list[tuple[np.ndarray, np.ndarray]], n_points: int = 200) -> tuple[np.ndarray, ...]:
    """Mean and std across seeds on a common grid of env steps (up to the shortest run)."""
    if len(curves) == 1:
        x, y = curves[0]
        return x, y, np.zeros_like(y)
    start = max(c[0][0] for c in curves)
    stop = min(c[0][-1] for c in curves)
    if stop <= start:
        stop = start + 1.0
    grid = np.linspace(start, stop, n_points)
    ys = np.stack([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), ys.std(axis=0)


def _draw_curves(ax: Any, groups: dict[str, list[RunInfo]], smooth: int, styles: dict[str, str] | None = None) -> None:
    for i, (label, runs) in enumerate(sorted(groups.items())):
        curves = [smoothed_curve(run.episodes, smooth) for run in runs if len(run.episodes)]
        if not curves:
            continue
        x, mean, std = _seed_band(curves)
        color = f"C{i}"
        seeds = f" ({len(curves)} seeds)" if len(curves) > 1 else ""
        ax.plot(x, mean, color=color, linestyle=(styles or {}).get(label, "-"), label=label + seeds, linewidth=1.6)
        if len(curves) > 1:
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
    ax.set_xlabel("Environment steps")
    ax.set_ylabel(f"Episode reward (moving average of {smooth})")
    ax.grid(alpha=0.3)


def _save(plt: Any, fig: Any, path: str) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_training_curves(runs: Sequence[RunInfo], path: str, smooth: int = 100, title: str | None = None) -> str:
    """
    Training curves like the thesis' Figures 4.7/4.8: episode reward (moving average over ``smooth`` episodes)
    against env steps, one line per model (label), mean across seeds with a +-1 std band.

    :param runs: runs of one env
    :param path: output PNG file
    :param smooth: moving-average window in episodes
    :param title: figure title (default: the env id)
    :return: ``path``
    """
    plt = _pyplot()
    groups: dict[str, list[RunInfo]] = {}
    for run in runs:
        groups.setdefault(run.label, []).append(run)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    _draw_curves(ax, groups, smooth)
    ax.set_title(title or f"Training: {runs[0].env}")
    ax.legend(loc="best", fontsize=9)
    return _save(plt, fig, path)


def plot_test_results(runs: Sequence[RunInfo], path: str, title: str | None = None) -> str | None:
    """
    Test-time results like the thesis' Figure 4.9: a box plot of test episode rewards per model (seeds pooled),
    one panel per test (e.g. the dense and the sparse env), with the success count in the tick label.

    :param runs: runs of one env (their ``tests``)
    :param path: output PNG file
    :param title: figure title
    :return: ``path``, or ``None`` when no run has test episodes
    """
    import pandas as pd

    tests = sorted({name for run in runs for name in run.tests})
    if not tests:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(tests), figsize=(max(7.0, 4.5 * len(tests)), 4.5), squeeze=False)
    for ax, name in zip(axes[0], tests):
        data: dict[str, list[pd.DataFrame]] = {}
        for run in runs:
            if name in run.tests and len(run.tests[name]):
                data.setdefault(run.label, []).append(run.tests[name])
        labels, values = [], []
        for label in sorted(data):
            df = pd.concat(data[label], ignore_index=True)
            tick = f"{label}\nn={len(df)}"
            succ = successes_of(df)
            if succ is not None and success_flags(succ).notna().any():
                tick += f", {int(success_flags(succ).fillna(0).sum())} successes"
            labels.append(tick)
            values.append(df["r"].to_numpy(dtype=np.float64))
        ax.boxplot(values, showmeans=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        for i, v in enumerate(values, start=1):
            ax.scatter(np.full(len(v), i) + np.random.default_rng(i).uniform(-0.08, 0.08, len(v)), v, s=8, alpha=0.4)
        ax.set_title(f"Test: {name}")
        ax.set_xlabel("Model")
        ax.set_ylabel("Episode reward")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title or f"Test episodes: models trained on {runs[0].env}", fontsize=11)
    return _save(plt, fig, path)


def plot_reduced_comparison(runs: Sequence[RunInfo], path: str, smooth: int = 100, title: str | None = None) -> str | None:
    """
    Original vs reduced action space like the thesis' Figures 4.10/4.11: one panel per model with both curves.

    :param runs: runs of one env
    :param path: output PNG file
    :param smooth: moving-average window in episodes
    :param title: figure title
    :return: ``path``, or ``None`` when no model has both kinds of runs
    """
    models = sorted({r.model for r in runs if r.reduced} & {r.model for r in runs if not r.reduced})
    if not models:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(models), figsize=(max(7.5, 4.8 * len(models)), 4.5), squeeze=False)
    for ax, model in zip(axes[0], models):
        groups: dict[str, list[RunInfo]] = {}
        for run in runs:
            if run.model == model:
                groups.setdefault("reduced action space" if run.reduced else "original action space", []).append(run)
        _draw_curves(ax, groups, smooth, styles={"reduced action space": "--"})
        ax.set_title(model)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title or f"Original vs reduced action space: {runs[0].env}", fontsize=11)
    return _save(plt, fig, path)


def progress_curve(progress: pd.DataFrame | None, x_key: str, y_key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """
    One key of a run's progress log against another: the rows that recorded both, in the order they were logged.

    :param progress: the run's progress log (:attr:`~sb3_branching.report.runs.RunInfo.progress`)
    :param x_key: the x key (e.g. ``time/total_timesteps``)
    :param y_key: the y key (e.g. ``train/std/steer[0]``)
    :return: x and y, or ``None`` when no row has both
    """
    if progress is None or x_key not in progress.columns or y_key not in progress.columns:
        return None
    import pandas as pd

    rows = progress[[x_key, y_key]].apply(pd.to_numeric, errors="coerce").dropna()
    if not len(rows):
        return None
    return rows[x_key].to_numpy(dtype=np.float64), rows[y_key].to_numpy(dtype=np.float64)


def _plot_progress_panels(
    runs: Sequence[RunInfo], panels: Sequence[tuple[str, str, str, str]], path: str, ylabel: str, title: str
) -> str | None:
    """One panel per ``(title, x key, x label, y key)`` that some run logged, one line per label (mean across seeds,
    +-1 std band); ``None`` when no run logged any."""
    drawn = []
    for panel in panels:
        curves: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for run in runs:
            curve = progress_curve(run.progress, panel[1], panel[3])
            if curve is not None:
                curves.setdefault(run.label, []).append(curve)
        if curves:
            drawn.append((panel, curves))
    if not drawn:
        return None
    colors = {label: f"C{i}" for i, label in enumerate(sorted({label for _, c in drawn for label in c}))}
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(drawn), figsize=(max(7.0, 4.8 * len(drawn)), 4.5), squeeze=False)
    for ax, ((name, _, xlabel, y_key), curves) in zip(axes[0], drawn):
        positive = True
        for label, seeds in sorted(curves.items()):
            x, mean, std = _seed_band(seeds)
            suffix = f" ({len(seeds)} seeds)" if len(seeds) > 1 else ""
            ax.plot(x, mean, color=colors[label], label=label + suffix, linewidth=1.4, marker="." if len(x) < 30 else None)
            if len(seeds) > 1:
                ax.fill_between(x, mean - std, mean + std, color=colors[label], alpha=0.2, linewidth=0)
            positive = positive and bool(np.all(np.concatenate([y for _, y in seeds]) > 0))
        if positive:
            ax.set_yscale("log")
        ax.set_title(f"{name}\n({y_key})", fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=11)
    return _save(plt, fig, path)


def plot_policy_std(runs: Sequence[RunInfo], path: str, title: str | None = None) -> str | None:
    """
    The policy's standard deviation against env steps from the runs' progress logs: one panel per continuous branch
    (``train/std/<branch>``; ``train/std``, the mean over branches, where a log has only that), one line per model,
    mean across seeds with a +-1 std band. Runs without a progress log or without a std (BDQ, discrete-only
    policies) are left out.

    :param runs: runs of one env
    :param path: output PNG file
    :param title: figure title (default: names the env)
    :return: ``path``, or ``None`` when no run logged a std
    """
    keys = sorted(
        {
            str(c)
            for run in runs
            if run.progress is not None
            for c in run.progress.columns
            if c == STD_KEY or str(c).startswith(STD_KEY + "/")
        },
        key=lambda k: (k == STD_KEY, k),
    )
    panels = [
        (k[len(STD_KEY) + 1 :] if k != STD_KEY else "Mean over continuous branches", TIMESTEPS_KEY, "Environment steps", k)
        for k in keys
    ]
    return _plot_progress_panels(runs, panels, path, "Policy std", title or f"Policy std per branch: {runs[0].env}")


def plot_bc_losses(runs: Sequence[RunInfo], path: str, title: str | None = None) -> str | None:
    """
    The losses on the demonstrations from the runs' progress logs (:data:`BC_LOSS_PANELS`): the pretraining's
    ``pretrain/loss`` against its gradient steps (BPPO: the behaviour-cloning loss; DQfD: its pretraining loss) and
    interleaved behaviour cloning's ``bc/loss`` (each phase's mean) against env steps, one line per model, mean
    across seeds with a +-1 std band. Runs without those keys are left out.

    :param runs: runs of one env
    :param path: output PNG file
    :param title: figure title (default: names the env)
    :return: ``path``, or ``None`` when no run logged either loss
    """
    return _plot_progress_panels(runs, BC_LOSS_PANELS, path, "Loss", title or f"Losses on the demonstrations: {runs[0].env}")
