"""
The thesis' episode statistics (4.4, Tables 4.1/4.2): mean, median, min, max episode reward, the best average over
any ``window`` (100) consecutive episodes and, where the env defines it (``info["is_success"]``), the success rate;
per run and phase, then mean and standard deviation across seeds. Learning per env step: the mean training reward in
each of ``parts`` equal ranges of a run's env steps (:func:`per_part_means`), mean over seeds (:func:`run_part_means`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.results_plotter import window_func

if TYPE_CHECKING:
    import pandas as pd

    from sb3_branching.report.runs import RunInfo

__all__ = [
    "PART_PREFIX",
    "STAT_COLUMNS",
    "aggregate_statistics",
    "best_window_average",
    "episode_statistics",
    "part_columns",
    "per_part_means",
    "run_part_means",
    "run_statistics",
    "run_total_steps",
]

#: statistics columns, in the thesis' order (Tables 4.1/4.2) plus the success rate and the episode count
STAT_COLUMNS = ("mean", "median", "min", "max", "best_100", "success_rate", "episodes")
#: the columns of :func:`run_part_means`: ``part_1`` ... ``part_<parts>``
PART_PREFIX = "part_"
#: the runs of one model on one env, averaged as its seeds (the model's name with `` (reduced)``: ``label``)
SEED_GROUP = ("env", "label")


def best_window_average(rewards: Sequence[float] | np.ndarray | pd.Series, window: int = 100) -> float:
    """
    Best average reward over any ``window`` consecutive episodes (the last column of the thesis' Tables 4.1/4.2).
    With fewer than ``window`` episodes, the average of all of them.

    :param rewards: episode rewards in the order the episodes finished
    :param window: number of consecutive episodes
    :return: the best moving average (``nan`` for no episodes)
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    r = np.asarray(rewards, dtype=np.float64).reshape(-1)
    if r.size == 0:
        return float("nan")
    _, means = window_func(r, r, min(window, r.size), np.mean)
    return float(np.max(means))


def success_flags(successes: Sequence[Any] | np.ndarray | pd.Series) -> pd.Series:
    """
    :param successes: per-episode success flags as logged (bool, 0/1 or missing)
    :return: floats, ``nan`` where not reported
    """
    import pandas as pd

    values = pd.Series(np.asarray(successes, dtype=object).reshape(-1))
    return pd.to_numeric(values, errors="coerce").astype(float)


def episode_statistics(
    rewards: Sequence[float] | np.ndarray | pd.Series,
    successes: Sequence[Any] | np.ndarray | pd.Series | None = None,
    window: int = 100,
) -> dict[str, float]:
    """
    The thesis' episode statistics (4.4).

    :param rewards: episode rewards, in order
    :param successes: per-episode success flags (``None``, or all missing: the env defines no success)
    :param window: window of the best moving average
    :return: ``{"mean", "median", "min", "max", "best_100", "success_rate", "episodes"}`` (``nan`` where undefined;
        ``best_100`` is the best ``window``-episode average whatever ``window`` is)
    """
    r = np.asarray(rewards, dtype=np.float64).reshape(-1)
    nan = float("nan")
    stats = {
        "mean": float(r.mean()) if r.size else nan,
        "median": float(np.median(r)) if r.size else nan,
        "min": float(r.min()) if r.size else nan,
        "max": float(r.max()) if r.size else nan,
        "best_100": best_window_average(r, window),
        "success_rate": nan,
        "episodes": float(r.size),
    }
    if successes is not None:
        s = success_flags(successes)
        if len(s) != r.size:
            raise ValueError(f"got {len(s)} success flags for {r.size} episodes")
        if s.notna().any():
            stats["success_rate"] = float(s.dropna().astype(bool).mean())
    return stats


def successes_of(df: pd.DataFrame) -> pd.Series | None:
    """
    :param df: episodes
    :return: their ``is_success`` column, or ``None`` when the env logged none
    """
    return df["is_success"] if "is_success" in df.columns else None


def run_columns(run: RunInfo) -> dict[str, Any]:
    """
    :param run: a run
    :return: what identifies it in the tables: ``env, model, label, reduced, seed, path``
    """
    return {
        "env": run.env,
        "model": run.model,
        "label": run.label,
        "reduced": run.reduced,
        "seed": run.seed,
        "path": run.path,
    }


def run_statistics(runs: Sequence[RunInfo], window: int = 100, last: int | None = None) -> pd.DataFrame:
    """
    One row of :func:`episode_statistics` per run (training episodes) and per run and test.

    :param runs: the runs (see :func:`~sb3_branching.report.runs.find_runs`)
    :param window: window of the best moving average
    :param last: only the last ``last`` training episodes for mean/median/min/max/success (``None``: all, as the
        thesis); the best moving average always looks at all episodes
    :return: columns ``env, model, label, reduced, seed, phase ("train" or "test:<name>"), path`` + statistics
    """
    import pandas as pd

    rows = []
    for run in runs:
        phases = [("train", run.episodes)] + [(f"test:{name}", df) for name, df in run.tests.items()]
        for phase, df in phases:
            if len(df) == 0:
                continue
            part = df.iloc[-last:] if (last and phase == "train") else df
            stats = episode_statistics(part["r"], successes_of(part), window)
            stats["best_100"] = best_window_average(df["r"], window)
            columns = run_columns(run)
            path = columns.pop("path")  # after the phase, as runs.csv has always had it
            rows.append({**columns, "phase": phase, "path": path, **stats})
    return pd.DataFrame(rows)


def aggregate_statistics(stats: pd.DataFrame) -> pd.DataFrame:
    """
    Mean and (population) standard deviation across seeds of each statistic, per ``(env, phase, label)``.

    :param stats: the output of :func:`run_statistics`
    :return: one row per group with ``<stat>_mean``, ``<stat>_std`` and ``seeds``
    """
    import pandas as pd

    if stats.empty:
        return pd.DataFrame()
    cols = [c for c in STAT_COLUMNS if c in stats.columns]
    env, label = SEED_GROUP
    grouped = stats.groupby([env, "phase", label], sort=True)
    mean = grouped[cols].mean().add_suffix("_mean")
    std = grouped[cols].std(ddof=0).add_suffix("_std")
    out = pd.concat([mean, std], axis=1)
    out["seeds"] = grouped.size()
    return out.reset_index()


def per_part_means(episodes: pd.DataFrame, total_steps: int | None = None, parts: int = 5) -> np.ndarray:
    """
    Learning per env step: the mean reward of the episodes that ended in each of ``parts`` equal ranges of
    ``[0, total_steps]`` env steps. The episodes are ordered by their finishing time ``t`` and the cumulative sum of
    their lengths ``l`` is the env step at which each ended; the ranges include their upper end (with
    ``total_steps=40, parts=2``: an episode ending at step 20 is in the first part, one ending at 21 in the second).
    An episode ending after ``total_steps`` (a run that went past its budget to finish its last rollout) counts in
    the last part.

    :param episodes: episodes of a ``Monitor`` log (columns ``r``, ``l``, ``t``; see
        :func:`~sb3_branching.report.monitor.load_episodes`), in any order
    :param total_steps: the env steps the parts divide (``None``: the step at which the last episode ended)
    :param parts: number of parts
    :return: ``parts`` floats, the mean reward per part (``nan`` for a part in which no episode ended)
    :raises ValueError: for ``parts < 1``, a negative ``total_steps`` or a missing ``r``/``l``/``t`` column
    """
    if parts < 1:
        raise ValueError(f"parts must be >= 1, got {parts}")
    if total_steps is not None and total_steps < 0:
        raise ValueError(f"total_steps must be >= 0, got {total_steps}")
    missing = [c for c in ("r", "l", "t") if c not in episodes.columns]
    if missing:
        raise ValueError(f"episodes have no {', '.join(map(repr, missing))} column (columns: {list(episodes.columns)})")
    ordered = episodes.sort_values("t", kind="stable")
    steps = ordered["l"].to_numpy(dtype=np.float64).cumsum()
    rewards = ordered["r"].to_numpy(dtype=np.float64)
    means = np.full(parts, np.nan)
    if steps.size == 0:
        return means
    total = float(steps[-1]) if total_steps is None else float(total_steps)
    if total > 0:
        # (k - 1) * total / parts < step <= k * total / parts -> part k (1-based); exact for integer steps
        index = np.ceil(steps * parts / total).astype(np.int64) - 1
    else:
        index = np.full(steps.size, parts - 1)  # every episode ended after the (empty) range
    index = np.clip(index, 0, parts - 1)
    sums = np.bincount(index, weights=rewards, minlength=parts)
    counts = np.bincount(index, minlength=parts)
    np.divide(sums, counts, out=means, where=counts > 0)
    return means


def _positive_int(value: Any) -> int | None:
    """``value`` as a positive whole number of steps (``250000``, ``2.5e5``, ``"1e6"``), else ``None``."""
    if value is None or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return int(number) if np.isfinite(number) and number >= 1 else None


def run_total_steps(run: RunInfo) -> int | None:
    """
    The env steps a run was started for, as rl-zoo3 decides them: its ``-n`` (``n_timesteps`` of the run's
    ``args.yml``, :attr:`RunInfo.args`) when positive, else the ``n_timesteps`` hyperparameter
    (:attr:`RunInfo.config`, ``config.yml``: the hyperparameter file's value, which ``-n`` overrides without changing
    the saved file).

    :param run: a run
    :return: the steps, ``None`` when neither file gives them
    """
    for value in (run.args.get("n_timesteps"), run.config.get("n_timesteps")):
        steps = _positive_int(value)
        if steps is not None:
            return steps
    return None


def part_columns(frame: pd.DataFrame) -> list[str]:
    """
    :param frame: the output of :func:`run_part_means`
    :return: its part columns (``part_1`` ... ``part_<parts>``), in order
    """
    return sorted(
        (c for c in frame.columns if str(c).startswith(PART_PREFIX) and str(c)[len(PART_PREFIX) :].isdigit()),
        key=lambda c: int(str(c)[len(PART_PREFIX) :]),
    )


def run_part_means(runs: Sequence[RunInfo], parts: int = 5) -> pd.DataFrame:
    """
    :func:`per_part_means` of each run's training episodes, over the env steps it was started for
    (:func:`run_total_steps`; the step at which its last episode ended when unknown), then the mean over the seeds of
    each model (the runs of one ``(env, label)``, as :func:`aggregate_statistics` groups them). A seed without an
    episode in a part is left out of that part's mean.

    :param runs: the runs (see :func:`~sb3_branching.report.runs.find_runs`); runs without episodes are left out
    :param parts: number of parts
    :return: one row per ``(env, label)`` (sorted): ``env, label, seeds, part_1 ... part_<parts>`` (empty for no runs)
    :raises ValueError: for ``parts < 1``
    """
    import pandas as pd

    if parts < 1:
        raise ValueError(f"parts must be >= 1, got {parts}")
    columns = [f"{PART_PREFIX}{k}" for k in range(1, parts + 1)]
    rows = []
    for run in runs:
        if len(run.episodes) == 0:
            continue
        means = per_part_means(run.episodes, run_total_steps(run), parts)
        rows.append({**run_columns(run), **dict(zip(columns, means.tolist()))})
    if not rows:
        return pd.DataFrame()
    grouped = pd.DataFrame(rows).groupby(list(SEED_GROUP), sort=True)
    out = grouped[columns].mean()
    out.insert(0, "seeds", grouped.size())
    return out.reset_index()
