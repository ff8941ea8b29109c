"""
Episode statistics, run discovery and thesis-style tables and plots (thesis 4.4: Tables 4.1/4.2, Figures 4.7-4.11).

* :func:`episode_statistics`: mean, median, min, max episode reward, the best average over any ``window`` (100)
  consecutive episodes and, where the env defines it (``info["is_success"]``), the success rate.
* :func:`load_episodes` reads SB3 ``Monitor`` logs (``*.monitor.csv``, several envs merged in time order) and
  :func:`evaluate_episodes` plays a model for some episodes; both give a ``DataFrame`` with ``r``, ``l``,
  ``t``, ``timesteps`` (cumulative env steps) and, when known, ``is_success``.
* :func:`find_runs` walks rl-zoo3 log folders (``logs/<algo>/<env>_<n>/``) and labels each run with its thesis
  model name (``BPPO``, ``BPPO_DEMO``, ``BDQ``, ...; ``reduced`` when its ``env_wrapper`` has
  ``ReduceActionDims``), reading the zoo's saved ``config.yml`` / ``args.yml``.
* :func:`write_report` writes the tables (Markdown and CSV, mean +- std across seeds) and the PNG plots.

Plots use matplotlib's headless ``Agg`` backend.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import yaml

__all__ = [
    "STAT_COLUMNS",
    "RunInfo",
    "aggregate_statistics",
    "best_window_average",
    "episode_statistics",
    "evaluate_episodes",
    "find_runs",
    "load_episodes",
    "plot_reduced_comparison",
    "plot_test_results",
    "plot_training_curves",
    "rollout_episodes",
    "run_statistics",
    "write_report",
]

#: statistics columns, in the thesis' order (Tables 4.1/4.2) plus the success rate and the episode count
STAT_COLUMNS = ("mean", "median", "min", "max", "best_100", "success_rate", "episodes")
_STAT_TITLES = {
    "mean": "Mean reward",
    "median": "Median reward",
    "min": "Min reward",
    "max": "Max reward",
    "best_100": "Best average reward over {window} episodes",
    "success_rate": "Success rate",
    "episodes": "Episodes",
}


# --- statistics ---------------------------------------------------------------------------------------------------
def best_window_average(rewards: Sequence[float] | np.ndarray, window: int = 100) -> float:
    """
    Best average reward over any ``window`` consecutive episodes (the thesis' last column). With fewer than
    ``window`` episodes, the average of all of them.

    :param rewards: episode rewards in the order the episodes finished
    :param window: number of consecutive episodes
    :return: the best moving average (``nan`` for no episodes)
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    r = np.asarray(rewards, dtype=np.float64).reshape(-1)
    if r.size == 0:
        return float("nan")
    if r.size <= window:
        return float(r.mean())
    csum = np.concatenate([[0.0], np.cumsum(r)])
    return float(np.max(csum[window:] - csum[:-window]) / window)


def episode_statistics(
    rewards: Sequence[float] | np.ndarray,
    successes: Sequence[Any] | np.ndarray | None = None,
    window: int = 100,
) -> dict[str, float]:
    """
    The thesis' episode statistics.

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
        s = pd.to_numeric(pd.Series(np.asarray(successes, dtype=object).reshape(-1)), errors="coerce").astype(float)
        if len(s) != r.size:
            raise ValueError(f"got {len(s)} success flags for {r.size} episodes")
        if s.notna().any():
            stats["success_rate"] = float(s.dropna().astype(bool).mean())
    return stats


# --- episodes -----------------------------------------------------------------------------------------------------
def _read_monitor_file(path: str) -> pd.DataFrame:
    with open(path) as fh:
        first = fh.readline()
        header = first if first.startswith("#") else None
        df = pd.read_csv(fh if header else path, index_col=None)
    return df


def load_episodes(path: str, recursive: bool = False) -> pd.DataFrame:
    """
    Episodes of the SB3 ``Monitor`` logs in a folder (or one ``.monitor.csv`` file), merged in the order they
    finished (``t``), with ``timesteps`` = cumulative env steps over all envs of the run.

    :param path: a folder holding ``*.monitor.csv`` files, or one such file
    :param recursive: also read monitor files in sub-folders
    :return: columns ``r``, ``l``, ``t``, ``timesteps`` and any logged info keywords (e.g. ``is_success``)
    :raises FileNotFoundError: when there is no monitor file
    """
    if os.path.isfile(path):
        files = [path]
    else:
        pattern = os.path.join(path, "**", "*monitor.csv") if recursive else os.path.join(path, "*monitor.csv")
        files = sorted(glob.glob(pattern, recursive=recursive))
    if not files:
        raise FileNotFoundError(f"No Monitor log (*monitor.csv) in {path}")
    frames = [_read_monitor_file(f) for f in files]
    frames = [f for f in frames if len(f)]
    if not frames:
        return pd.DataFrame({"r": [], "l": [], "t": [], "timesteps": []})
    df = pd.concat(frames, ignore_index=True).sort_values("t", kind="stable").reset_index(drop=True)
    df["timesteps"] = df["l"].cumsum()
    return df


def rollout_episodes(env: Any, act: Callable[[Any], Any], n_episodes: int, seed: int | None = None) -> pd.DataFrame:
    """
    Play ``act(obs) -> action`` in a single (non-vectorised) gymnasium env for ``n_episodes`` episodes: the
    loop behind scripted-policy and callable evaluations (use :func:`evaluate_episodes` for SB3 models).

    :param env: a gymnasium env
    :param act: the next action for an observation (a scripted expert can ignore it and read the env)
    :param n_episodes: number of episodes
    :param seed: seed of the first reset (later resets continue its random stream)
    :return: ``DataFrame`` with ``r``, ``l``, ``is_success`` (``info["is_success"]`` at the last step, else False)
    """
    if int(n_episodes) < 1:
        raise ValueError(f"rollout_episodes: n_episodes must be >= 1, got {n_episodes}")
    rewards, lengths, successes = [], [], []
    obs, _ = env.reset(seed=seed)
    for episode in range(int(n_episodes)):
        if episode:
            obs, _ = env.reset()
        total, length, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += float(reward)
            length += 1
            done = terminated or truncated
        rewards.append(total)
        lengths.append(length)
        successes.append(float(bool(info.get("is_success", False))))
    return pd.DataFrame({"r": rewards, "l": lengths, "is_success": successes})


def evaluate_episodes(model: Any, env: Any, n_episodes: int = 50, deterministic: bool = True) -> pd.DataFrame:
    """
    Play ``model`` for ``n_episodes`` episodes (thesis 4.4.3: 50 per model) and collect per-episode rewards,
    lengths and ``info["is_success"]`` where the env reports it.

    :param model: an SB3 model (``predict``)
    :param env: a gymnasium env or a VecEnv, wrapped as for training (e.g. ``HybridActionWrapper``)
    :param n_episodes: number of episodes
    :param deterministic: deterministic actions
    :return: ``DataFrame`` with ``r``, ``l``, ``is_success`` (``nan`` where not reported)
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    successes: list[float] = []

    def _callback(local: dict[str, Any], _globals: dict[str, Any]) -> None:
        if local["done"]:
            info = local["info"]
            # with a Monitor inside, a VecEnv ends the episode when Monitor's episode info is present
            if "episode" in info or not local.get("is_monitor_wrapped", False):
                successes.append(float(info["is_success"]) if "is_success" in info else float("nan"))

    rewards, lengths = evaluate_policy(
        model, env, n_eval_episodes=n_episodes, deterministic=deterministic, return_episode_rewards=True, callback=_callback
    )
    n = len(rewards)
    succ = (successes + [float("nan")] * n)[:n]
    return pd.DataFrame({"r": np.asarray(rewards, dtype=np.float64), "l": lengths, "is_success": succ})


# --- runs ---------------------------------------------------------------------------------------------------------
@dataclass
class RunInfo:
    """
    One training run: its folder, the episodes of its ``Monitor`` logs and its labels.

    :param path: the run folder (holds the ``*.monitor.csv`` files)
    :param algo: algorithm name (``bppo``, ``bdq``, ``ppo``, ...)
    :param env: env id
    :param model: thesis model name (``BPPO``, ``BPPO_DEMO``, ``BDQ``, ``BDQ_DEMO``, ``PPO``, ...)
    :param reduced: whether the run used the reduced action space (``ReduceActionDims``)
    :param seed: the run's seed (``None`` if unknown)
    :param episodes: training episodes (see :func:`load_episodes`)
    :param tests: test episodes by test name (``<run>/tests/<name>/*.monitor.csv``, written by ``enjoy``)
    """

    path: str
    algo: str
    env: str
    model: str
    reduced: bool = False
    seed: int | None = None
    episodes: pd.DataFrame = field(default_factory=pd.DataFrame)
    tests: dict[str, pd.DataFrame] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """The model name, with `` (reduced)`` for the reduced action space."""
        return f"{self.model} (reduced)" if self.reduced else self.model


def _load_yaml(path: str) -> dict[str, Any]:
    if not os.path.isfile(path):
        return {}
    with open(path) as fh:
        data = yaml.load(fh, Loader=yaml.UnsafeLoader)  # the zoo writes args.yml with python tags
    if isinstance(data, list):  # config.yml is an OrderedDict dumped as a list of pairs
        data = dict(data)
    return dict(data or {})


def _names(value: Any) -> list[str]:
    """Class names mentioned in an ``env_wrapper`` / ``callback`` hyperparameter (str, dict or list of them)."""
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        return [str(k) for k in value]
    if isinstance(value, (list, tuple)):
        return [n for v in value for n in _names(v)]
    return [getattr(value, "__name__", str(value))]


def _model_suffix(config: dict[str, Any], wrappers: list[str]) -> str:
    """
    What sets a run apart from its algorithm's default model, from its saved hyperparameters: ``_RELAXED`` for the
    all-continuous relaxation (``ContinuousRelaxation``), `` (joint loss)`` for ``branch_loss: joint``, `` (fixed
    std)`` for a ``fixed_std`` policy keyword (the thesis ablations).
    """
    suffix = "_RELAXED" if "ContinuousRelaxation" in wrappers else ""
    if str(config.get("branch_loss", "")) == "joint":
        suffix += " (joint loss)"
    policy_kwargs = config.get("policy_kwargs")
    if "fixed_std" in (policy_kwargs if isinstance(policy_kwargs, dict) else str(policy_kwargs or "")):
        suffix += " (fixed std)"
    return suffix


def _run_labels(run_dir: str) -> dict[str, Any]:
    """algo / env / seed / model / reduced of an rl-zoo3 run folder, from its saved config (or its path)."""
    config: dict[str, Any] = {}
    args: dict[str, Any] = {}
    for sub in sorted(glob.glob(os.path.join(run_dir, "*", "config.yml"))):
        config = _load_yaml(sub)
        args = _load_yaml(os.path.join(os.path.dirname(sub), "args.yml"))
        break
    algo = str(args.get("algo") or os.path.basename(os.path.dirname(os.path.abspath(run_dir))))
    env = args.get("env")
    if env is None:
        base = os.path.basename(os.path.abspath(run_dir))
        env = base.rsplit("_", 1)[0] if base.rsplit("_", 1)[-1].isdigit() else base
    wrappers = [n.rsplit(".", 1)[-1] for n in _names(config.get("env_wrapper"))]
    callbacks = [n.rsplit(".", 1)[-1] for n in _names(config.get("callback"))]
    demo = any("Demonstration" in c or c == "InterleavedBC" for c in callbacks)
    model = algo.upper() + ("_DEMO" if demo else "") + _model_suffix(config, wrappers)
    seed = args.get("seed")
    return {
        "algo": algo,
        "env": str(env),
        "model": model,
        "reduced": "ReduceActionDims" in wrappers,
        "seed": None if seed is None else int(seed),
    }


def find_runs(paths: Iterable[str], labels: dict[str, str] | None = None) -> list[RunInfo]:
    """
    Find training runs under ``paths``: every folder holding ``*.monitor.csv`` files is a run (the zoo layout
    ``logs/<algo>/<env>_<n>/``; ``tests/`` sub-folders hold test episodes, not runs).

    :param paths: run folders or folders above them (e.g. ``logs/``)
    :param labels: optional renaming of model names (``{"BPPO": "BPPO (ours)"}``)
    :return: the runs, sorted by env, model and path
    :raises FileNotFoundError: for a path that does not exist or holds no run
    """
    runs: list[RunInfo] = []
    for root in paths:
        if not os.path.exists(root):
            raise FileNotFoundError(f"{root} does not exist")
        found = False
        candidates = [root] if os.path.isfile(root) else [d for d, _, _ in os.walk(root)]
        for d in sorted(candidates):
            if os.path.isfile(d) or "tests" in os.path.relpath(d, root).split(os.sep):
                continue
            if not glob.glob(os.path.join(d, "*monitor.csv")):
                continue
            found = True
            info = _run_labels(d)
            if labels:
                info["model"] = labels.get(info["model"], info["model"])
            tests = {}
            for tdir in sorted(glob.glob(os.path.join(d, "tests", "*"))):
                if os.path.isdir(tdir) and glob.glob(os.path.join(tdir, "*monitor.csv")):
                    tests[os.path.basename(tdir)] = load_episodes(tdir)
            runs.append(RunInfo(path=d, episodes=load_episodes(d), tests=tests, **info))
        if not found:
            raise FileNotFoundError(f"No training run (folder with *monitor.csv files) under {root}")
    return sorted(runs, key=lambda run: (run.env, run.label, run.path))


def _successes(df: pd.DataFrame) -> Any:
    return df["is_success"] if "is_success" in df.columns else None


def run_statistics(runs: Sequence[RunInfo], window: int = 100, last: int | None = None) -> pd.DataFrame:
    """
    One row of :func:`episode_statistics` per run (training episodes) and per run and test.

    :param runs: the runs
    :param window: window of the best moving average
    :param last: only the last ``last`` training episodes for mean/median/min/max/success (``None``: all, as the
        thesis); the best moving average always looks at all episodes
    :return: columns ``env, model, label, reduced, seed, phase ("train" or "test:<name>"), path`` + statistics
    """
    rows = []
    for run in runs:
        phases = [("train", run.episodes)] + [(f"test:{name}", df) for name, df in run.tests.items()]
        for phase, df in phases:
            if len(df) == 0:
                continue
            part = df.iloc[-last:] if (last and phase == "train") else df
            stats = episode_statistics(part["r"], _successes(part), window)
            stats["best_100"] = best_window_average(df["r"], window)
            rows.append(
                {
                    "env": run.env,
                    "model": run.model,
                    "label": run.label,
                    "reduced": run.reduced,
                    "seed": run.seed,
                    "phase": phase,
                    "path": run.path,
                    **stats,
                }
            )
    return pd.DataFrame(rows)


def aggregate_statistics(stats: pd.DataFrame) -> pd.DataFrame:
    """
    Mean and standard deviation across seeds of each statistic, per ``(env, phase, label)``.

    :param stats: the output of :func:`run_statistics`
    :return: one row per group with ``<stat>_mean``, ``<stat>_std`` and ``seeds``
    """
    if stats.empty:
        return pd.DataFrame()
    cols = [c for c in STAT_COLUMNS if c in stats.columns]
    grouped = stats.groupby(["env", "phase", "label"], sort=True)
    mean = grouped[cols].mean().add_suffix("_mean")
    std = grouped[cols].std(ddof=0).add_suffix("_std")
    out = pd.concat([mean, std], axis=1)
    out["seeds"] = grouped.size()
    return out.reset_index()


def _fmt(mean: float, std: float, seeds: int, percent: bool = False) -> str:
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

    :param summary: the output of :func:`aggregate_statistics`
    :param window: the window of the best moving average (for the column title)
    :return: Markdown text
    """
    lines: list[str] = []
    titles = [_STAT_TITLES[c].format(window=window) for c in STAT_COLUMNS if c != "episodes"]
    keys = sorted(summary.groupby(["env", "phase"]).groups, key=lambda k: (k[0], k[1] != "train", k[1]))
    for env, phase in keys:
        group = summary[(summary["env"] == env) & (summary["phase"] == phase)]
        what = "training episodes" if phase == "train" else f"test episodes ({phase.split(':', 1)[1]})"
        lines += [f"### {env}: {what}", ""]
        lines.append("| Model | " + " | ".join(titles) + " | Episodes | Seeds |")
        lines.append("|---" * (len(titles) + 3) + "|")
        for _, row in group.iterrows():
            cells = [
                _fmt(row[f"{c}_mean"], row[f"{c}_std"], int(row["seeds"]), percent=c == "success_rate")
                for c in STAT_COLUMNS
                if c != "episodes"
            ]
            lines.append(f"| {row['label']} | " + " | ".join(cells) + f" | {row['episodes_mean']:.0f} | {int(row['seeds'])} |")
        lines.append("")
    return "\n".join(lines)


# --- plots --------------------------------------------------------------------------------------------------------
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _curve(df: pd.DataFrame, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    x = df["timesteps"].to_numpy(dtype=np.float64)
    y = df["r"].rolling(max(1, smooth), min_periods=1).mean().to_numpy(dtype=np.float64)
    return x, y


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
        curves = [_curve(run.episodes, smooth) for run in runs if len(run.episodes)]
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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_test_results(runs: Sequence[RunInfo], path: str, title: str | None = None) -> str | None:
    """
    Test-time results like the thesis' Figure 4.9: a box plot of test episode rewards per model (seeds pooled),
    one panel per test (e.g. the dense and the sparse env), with the success count in the tick label.

    :param runs: runs of one env (their ``tests``)
    :param path: output PNG file
    :param title: figure title
    :return: ``path``, or ``None`` when no run has test episodes
    """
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
            succ = _successes(df)
            if succ is not None and pd.to_numeric(succ, errors="coerce").notna().any():
                tick += f", {int(pd.to_numeric(succ, errors='coerce').fillna(0).sum())} successes"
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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# --- report -------------------------------------------------------------------------------------------------------
def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text).strip("-")


def write_report(
    paths: Iterable[str],
    out_dir: str,
    window: int = 100,
    smooth: int = 100,
    last: int | None = None,
    labels: dict[str, str] | None = None,
) -> dict[str, Any]:
    """
    Tables and plots across runs and seeds: ``runs.csv`` (one row per run and phase), ``summary.csv`` and
    ``summary.md`` (mean ± std across seeds per model), ``training_<env>.png``, ``test_<env>.png`` (when runs have
    test episodes) and ``reduced_<env>.png`` (when models have original and reduced runs).

    :param paths: run folders or folders above them (``logs/``)
    :param out_dir: output folder (created)
    :param window: window of the best moving average
    :param smooth: moving-average window of the training curves
    :param last: statistics over the last ``last`` training episodes only (``None``: all, as the thesis)
    :param labels: optional renaming of model names
    :return: ``{"runs": [...], "stats": DataFrame, "summary": DataFrame, "files": [written paths]}``
    """
    runs = find_runs(paths, labels)
    os.makedirs(out_dir, exist_ok=True)
    stats = run_statistics(runs, window=window, last=last)
    summary = aggregate_statistics(stats)
    files = []
    for name, frame in (("runs.csv", stats), ("summary.csv", summary)):
        frame.to_csv(os.path.join(out_dir, name), index=False)
        files.append(os.path.join(out_dir, name))
    md = os.path.join(out_dir, "summary.md")
    with open(md, "w") as fh:
        fh.write(f"# Episode rewards ({len(runs)} runs)\n\n" + markdown_tables(summary, window))
    files.append(md)
    for env in sorted({r.env for r in runs}):
        env_runs = [r for r in runs if r.env == env]
        slug = _slug(env)
        files.append(plot_training_curves(env_runs, os.path.join(out_dir, f"training_{slug}.png"), smooth=smooth))
        for maybe in (
            plot_test_results(env_runs, os.path.join(out_dir, f"test_{slug}.png")),
            plot_reduced_comparison(env_runs, os.path.join(out_dir, f"reduced_{slug}.png"), smooth=smooth),
        ):
            if maybe is not None:
                files.append(maybe)
    return {"runs": runs, "stats": stats, "summary": summary, "files": files}
