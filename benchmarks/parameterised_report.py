"""
The report of the parameterised-action benchmark (``python benchmarks/parameterised.py report``):
``benchmarks/PARAMETERISED.md`` from the runs' ``eval.csv`` and Monitor logs, with per task a table (final evaluation
return over seeds, success rate, the return half-way, training episodes and their length early and late), the
evaluation curves (mean and ±1 std over seeds) and the training curves
(:func:`sb3_branching.report.plot_training_curves` of the Monitor logs) under ``<root>/figures/``, the targets computed
from the data, MP-DQN's published figures and the wall times
(``thesis_report.wall_times``). A run that is not finished is counted as missing (``3/5 seeds``), never an error.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from thesis_report import finished, wall_times

#: the repository (``benchmarks/..``) and the default root relative to it (the commands of the report omit it)
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_ROOT = os.path.join("benchmarks", "results", "parameterised")
#: MP-DQN (Bester, James, Konidaris 2019, arXiv:1905.04388): (task, value, metric) after about 20k episodes
MPDQN = (
    ("Platform", 0.987, "mean return"),
    ("Robot Soccer Goal", 0.789, "scoring probability"),
    ("Half Field Offense", 0.913, "scoring probability"),
)
MPDQN_SOURCE = (
    'MP-DQN: Bester, James, Konidaris 2019, "Multi-Pass Q-Networks for Deep Reinforcement Learning with Parameterised '
    'Action Spaces", arXiv:1905.04388'
)
#: Platform's target: mean final return of the bound columns over all seeds
PLATFORM_TARGET = 0.95
#: (algorithm, bound column, independent column) of the "bound >= independent" target
BOUND_PAIRS = (("PPO", "ppo-bound", "ppo-independent"), ("BPPO", "bppo-bound", "bppo-independent"))
#: (faster column, slower column) of the masking target (Switches)
MASK_PAIR = ("maskable-ppo", "ppo-discretized")
#: what the diagnoses found, printed under each task's table (measured, not regenerated: the sources are named)
DIAGNOSES = {
    "platform": (
        "Diagnosis (`benchmarks/platform_probe.py`, results in `benchmarks/results/parameterised/platform_probe.txt`): "
        "with the defaults a ppo-bound run ends in one of three states, and which one depends on the seed: it solves "
        "the task (0.984 to 1.000: 8 of 14 seeds through the probe, which trains as the table does), it settles on a "
        "deterministic policy that dies at the last gap (0.905: 2 of 14), or it ends far below (0.25 to 0.67: 3 of 14); "
        "seed 5000 ends at 0.948. None of the table's seeds solves it through the probe: 0, 2000, 3000 and 4000 end at "
        "0.905, 0.549, 0.666 and 0.247, so the bound columns miss 0.95 on them, while seeds 7000 to 14000 all solve it "
        "(every seed from 0 to 6000 fails and every seed from 7000 to 14000 solves: 1 arrangement in 6,435 if the seed "
        "were a fair lottery, and no mechanism by which the seed's size could matter is known to us); the table's "
        "ppo-bound seeds 3 and 4 end at 0.652 and 0.247, as the probe predicts (0.666 and 0.247). Neither a Gaussian "
        "mean kept inside its bound (`tanh`) nor an entropy bonus (`ent_coef=0.01`) escapes the trap on seed 0. Bound "
        "runs are also less stable late: of the 35 evaluations at 40k env steps or later (5 seeds), ppo-bound's are "
        "below 0.85 in 6 and ppo-independent's in none (bppo: 4 and 2); a final return far below 0.905 (ppo-bound seeds "
        "2 and 4: 0.58 and 0.25, bppo-bound seed 1: 0.50) is the last update's, after 0.90 at 90,000 env steps. The "
        "probe's `--stability` measures why: over the second half of the updates, the bound layout's median "
        "`approx_kl` is 0.088 against the independent layout's 0.018 on seed 2000 (0.031 against 0.012 on seed 4000), "
        "with a similar clip fraction (0.14 and 0.15), and 8 of its updates dip below 0.85 against 4: a bound update "
        "moves the policy further, where the independent layout's ratio also carries the densities of the parameters "
        "the env ignores."
    ),
    "moving": (
        "Diagnosis (seed 0's Monitor logs): PPO and BPPO learn to leave the field early. Leaving costs -1, as a time-out "
        "does, and saves the remaining per-step penalties: a local optimum of the task's reward as gym-hybrid defines "
        "it. Share of training episodes that end before step 200 without success, first to last fifth: ppo-bound 0.03 "
        "to 0.89, ppo-independent 0.01 to 0.86, bppo-bound 0.00 to 0.70; bdq 0.20 to 0.10, whose training return rises "
        "from -1.24 to -0.74."
    ),
}


@dataclass
class Cell:
    """
    What the runs of one (task, column) give.

    :param expected: the replicates the job list holds
    :param curves: replicate -> (evaluation points, mean returns); the final evaluation at the run's budget
    :param finals: replicate -> (mean return, std over its episodes, episodes, success rate or nan) of the final
        evaluation
    :param folders: the finished runs' folders
    :param problems: why finished runs were left out
    :param episodes: the finished training episodes (Monitor log), mean over seeds, as shown (``-``: none)
    """

    expected: list[int]
    curves: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    finals: dict[int, tuple[float, float, int, float]] = field(default_factory=dict)
    folders: dict[int, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    episodes: str = "-"

    @property
    def done(self) -> int:
        return len(self.finals)

    @property
    def complete(self) -> bool:
        return bool(self.expected) and self.done == len(self.expected)

    def seeds(self, missing: bool = False) -> str:
        """``3/5 seeds``, with ``missing``: ``3/5 (missing seed3, seed4)`` (``5/5`` when none is)."""
        if not missing:
            return f"{self.done}/{len(self.expected)} seeds"
        left = [k for k in self.expected if k not in self.finals]
        return f"{self.done}/{len(self.expected)}" + (f" (missing {', '.join(f'seed{k}' for k in left)})" if left else "")

    def final(self, index: int = 0) -> tuple[float, float]:
        """Mean and (population) std over seeds of the final evaluation's item ``index`` (0: return, 3: success)."""
        values = np.array([v[index] for v in self.finals.values()], dtype=np.float64)
        values = values[np.isfinite(values)]
        return (float(values.mean()), float(values.std())) if values.size else (float("nan"), float("nan"))

    def at(self, point: int) -> tuple[float, float, int]:
        """Mean, std and number of seeds of the evaluation return at ``point`` env steps."""
        values = np.array([y[x == point][0] for x, y in self.curves.values() if np.any(x == point)])
        return (float(values.mean()), float(values.std()), values.size) if values.size else (float("nan"), 0.0, 0)

    def mean_curve(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The evaluation points every finished seed has and the mean return there (``None`` without seeds)."""
        if not self.curves:
            return None
        points = sorted(set.intersection(*(set(x.tolist()) for x, _ in self.curves.values())))
        return np.array(points), np.array([self.at(p)[0] for p in points])


def read_run(job: Any, root: str) -> tuple[tuple[np.ndarray, np.ndarray], tuple[float, float, int, float]]:
    """
    A finished run's evaluations.

    :param job: the job (``folder``, ``steps``)
    :param root: the benchmark root
    :return: (points, mean returns) with the final evaluation at ``job.steps``, and the final evaluation's (mean
        return, std, episodes, success rate or nan)
    :raises ValueError: for an ``eval.csv`` without a final evaluation
    """
    import pandas as pd

    evals = pd.read_csv(os.path.join(job.folder(root), "eval.csv"))
    final = evals[evals["final"] == 1]
    if not len(final):
        raise ValueError("eval.csv has no final evaluation")
    row = final.iloc[-1]
    points = np.where(evals["final"] == 1, job.steps, evals["timesteps"]).astype(np.int64)
    success = pd.to_numeric(pd.Series([row["success_rate"]]), errors="coerce").iloc[0]
    summary = (float(row["mean_return"]), float(row["std_return"]), int(row["n_episodes"]), float(success))
    return (points, evals["mean_return"].to_numpy(dtype=np.float64)), summary


def collect(root: str, job_list: Sequence[Any]) -> dict[tuple[str, str], Cell]:
    """The :class:`Cell` of every (task, column) of ``job_list``, from the finished runs (``.done``) under ``root``."""
    cells: dict[tuple[str, str], Cell] = {}
    for job in job_list:
        cell = cells.setdefault((job.task, job.column), Cell([]))
        cell.expected.append(job.replicate)
        if not finished([job.folder(root)]):
            continue
        try:
            cell.curves[job.replicate], cell.finals[job.replicate] = read_run(job, root)
            cell.folders[job.replicate] = job.folder(root)
        except (OSError, ValueError, KeyError) as exc:
            cell.problems.append(f"{job.name}: {exc}")
    return cells


def training_episodes(episodes: Sequence[Any], steps: int) -> str:
    """
    The "Training episodes" cell: the finished training episodes of a column's seeds (Monitor logs), mean over seeds,
    and their mean length in the first and in the last fifth of the ``steps`` env steps (mean over seeds): a length
    that falls without successes means episodes that end early in failure (on Moving, leaving the field).

    :param episodes: one ``load_episodes`` frame per seed (columns ``l``, ``timesteps``)
    :param steps: the training budget
    :return: e.g. ``"520 (length 198 -> 105)"``; ``"-"`` without seeds
    """
    from sb3_branching.report.statistics import per_part_means

    if not episodes:
        return "-"
    lengths = np.array([per_part_means(ep.assign(r=ep["l"]), steps) for ep in episodes], dtype=np.float64)
    first, last = np.nanmean(lengths[:, 0]), np.nanmean(lengths[:, -1])
    return f"{np.mean([len(ep) for ep in episodes]):.0f} (length {first:.0f} -> {last:.0f})"


def _cell(mean: float, std: float, seeds: int, percent: bool = False) -> str:
    from sb3_branching.report.tables import format_mean_std

    return format_mean_std(mean, std, seeds, percent=percent)


def _steps(n: int) -> str:
    return f"{n // 1000}k" if n >= 1000 and n % 1000 == 0 else f"{n:,}"


def _train_runs(cells: Mapping[str, Cell]) -> list[Any]:
    """The finished training runs of one task's cells as ``RunInfo`` (``find_runs``), labelled with their column."""
    from sb3_branching.report import find_runs
    from sb3_branching.report.monitor import monitor_files

    labels = {folder: column for column, cell in cells.items() for folder in cell.folders.values()}
    folders = sorted(folder for folder in labels if monitor_files(folder))
    return find_runs(folders, labels=labels) if folders else []


def plot_evaluations(cells: Mapping[str, Cell], path: str, title: str) -> str | None:
    """
    Evaluation return against env steps, one line per column (mean over its finished seeds, ±1 std band), random
    play as a dashed line; colours as :func:`sb3_branching.report.plot_training_curves` gives the same columns.

    :return: ``path``, or ``None`` when no column has a finished run
    """
    from sb3_branching.report.plots import _pyplot, _save, _seed_band

    trained = sorted(c for c, cell in cells.items() if cell.curves and c != "random")
    if not trained:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, column in enumerate(trained):
        cell = cells[column]
        x, mean, std = _seed_band(list(cell.curves.values()))
        label = column + (f" ({cell.done} seeds)" if cell.done > 1 else "")
        ax.plot(x, mean, color=f"C{i}", label=label, linewidth=1.6)
        if cell.done > 1:
            ax.fill_between(x, mean - std, mean + std, color=f"C{i}", alpha=0.15, linewidth=0)
    if "random" in cells and cells["random"].finals:
        ax.axhline(cells["random"].final()[0], color="black", linestyle="--", linewidth=1.0, label="random")
    ax.set_xlabel("Environment steps")
    ax.set_ylabel("Evaluation return (deterministic)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(plt, fig, path)


def task_table(task_key: str, task: Any, cells: Mapping[str, Cell], steps: int, final_episodes: int) -> list[str]:
    """The Markdown table of one task (rows: its columns, then random)."""
    mid = steps // 2
    head = ["Model", "Seeds", f"Final return ({_steps(steps)})"]
    head += ["Final success rate"] if task.success else []
    head += [f"Return at {_steps(mid)}", "Training episodes (length: first -> last fifth)"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for column in [c for c in task.columns if c in cells and c != "random"]:
        cell = cells[column]
        if not cell.done:
            lines.append(f"| {column} | {cell.seeds(True)} | " + " | ".join(["not run yet"] * (len(head) - 2)) + " |")
            continue
        row = [column, cell.seeds(True), _cell(*cell.final(0), cell.done)]
        if task.success:
            row.append(_cell(*cell.final(3), cell.done, percent=True))
        row.append(_cell(*cell.at(mid)))
        row.append(cell.episodes)
        lines.append("| " + " | ".join(row) + " |")
    random = cells.get("random")
    if random is not None:
        if random.done:
            mean, std, n, success = next(iter(random.finals.values()))
            row = ["random", f"{n} episodes, no training", f"{mean:.2f} ± {std:.2f} (over episodes)"]
            row += [_cell(success, 0.0, 1, percent=True)] if task.success else []
            lines.append("| " + " | ".join([*row, "-", "-"]) + " |")
        else:
            lines.append("| random | not run yet | " + " | ".join(["not run yet"] * (len(head) - 2)) + " |")
    return lines


def _verdict(ok: bool | None) -> str:
    return {True: "**holds**", False: "**does not hold**", None: "undecided (runs missing)"}[ok]


def targets(
    cells: Mapping[tuple[str, str], Cell], steps: int, eval_every: int, seeds: int = 5
) -> tuple[list[str], dict[str, bool | None]]:
    """
    The targets section and each target's verdict (``None``: undecided, runs missing).

    :param cells: the :class:`Cell` of each (task, column)
    :param steps: env steps per training run
    :param eval_every: env steps between evaluations
    :param seeds: the seeds of the job list (for the text)
    """
    lines: list[str] = []
    verdicts: dict[str, bool | None] = {}
    # 1. Platform, bound columns
    lines += [
        f"**1. Platform, bound parameters: mean final return >= {PLATFORM_TARGET} at {_steps(steps)} env steps over "
        f"{seeds} seeds.**",
        "",
        "| Model | Seeds | Mean final return | Meets it |",
        "|---|---|---|---|",
    ]
    meets: dict[str, bool | None] = {}
    for column in ("ppo-bound", "bppo-bound"):
        cell = cells.get(("platform", column))
        if cell is None:
            continue
        mean = cell.final()[0]
        meets[column] = (mean >= PLATFORM_TARGET) if cell.complete else None
        shown = f"{mean:.3f}" if cell.done else "-"
        lines.append(f"| {column} | {cell.seeds()} | {shown} | {_yes(meets[column], {'': cell})} |")
    verdicts["platform"] = _all(meets.values()) if meets else None
    if meets:
        said = {"Met by": True, "Not met by": False, "Undecided (runs missing)": None}
        parts = [f"{text}: {', '.join(c for c, v in meets.items() if v is value)}" for text, value in said.items()]
        lines += ["", ". ".join(p for p in parts if not p.endswith(": ")) + "."]
    else:
        lines.append("| (Platform is not in this job list) | | | |")
    # 2. bound >= independent
    lines += [
        "",
        "**2. Bound >= independent on every task, per algorithm (mean final return over seeds).**",
        "",
        "| Task | Algorithm | Bound | Independent | Bound >= independent |",
        "|---|---|---|---|---|",
    ]
    pairs: list[bool | None] = []
    for task in sorted({t for t, _ in cells}):
        for algo, bound, independent in BOUND_PAIRS:
            if (task, bound) not in cells or (task, independent) not in cells:
                continue
            b, i = cells[(task, bound)], cells[(task, independent)]
            ok = (b.final()[0] >= i.final()[0]) if b.complete and i.complete else None
            pairs.append(ok)
            cells_text = [f"{c.final()[0]:.2f} ({c.seeds()})" if c.done else f"- ({c.seeds()})" for c in (b, i)]
            verdict = _yes(ok, {"bound": b, "independent": i})
            lines.append(f"| {task} | {algo} | {cells_text[0]} | {cells_text[1]} | {verdict} |")
    verdicts["bound"] = _all(pairs) if pairs else None
    if not pairs:
        lines.append("| (no task of this job list has both columns of an algorithm) | | | | |")
    # 3. masks
    faster, slower = MASK_PAIR
    lines += [
        "",
        f"**3. Switches: {faster} learns at least as fast per env step as {slower}** (the same action space, invalid "
        "choices masked instead of penalised). Mean evaluation return over seeds at every evaluation point, and the "
        "area under that curve divided by the steps (the mean return over the run, trapezoid rule). The target holds "
        f"when {faster}'s area is at least {slower}'s; the points are shown beside it.",
        "",
    ]
    a, b = cells.get(("switches", faster)), cells.get(("switches", slower))
    if a is None or b is None:
        verdicts["masks"] = None
        lines.append("(not in this job list)")
        return lines, verdicts
    points = list(range(0, steps + 1, eval_every)) + ([steps] if steps % eval_every else [])
    lines += ["| Env steps | " + " | ".join(_steps(p) for p in points) + " | Area / steps |", "|---" * (len(points) + 2) + "|"]
    areas = {}
    for name, cell in ((faster, a), (slower, b)):
        curve = cell.mean_curve()
        areas[name] = float(np.trapezoid(curve[1], curve[0]) / max(curve[0][-1] - curve[0][0], 1)) if curve else np.nan
        values = [f"{cell.at(p)[0]:.2f}" if cell.at(p)[2] else "-" for p in points]
        area = f"{areas[name]:.2f}" if np.isfinite(areas[name]) else "-"
        lines.append(f"| {name} ({cell.seeds()}) | " + " | ".join(values) + f" | {area} |")
    if a.complete and b.complete:
        ahead = sum(a.at(p)[0] >= b.at(p)[0] for p in points[1:])
        verdicts["masks"] = bool(areas[faster] >= areas[slower])
        lines += ["", f"{faster} is at least {slower} at {ahead} of the {len(points) - 1} points after 0."]
    else:
        verdicts["masks"] = None
    return lines, verdicts


def _yes(ok: bool | None, cells: Mapping[str, Cell]) -> str:
    """``yes``, ``no``, or ``undecided (bound 3/5 seeds)``: the cells not complete."""
    if ok is None:
        return "undecided (" + ", ".join(f"{name} {c.seeds()}".strip() for name, c in cells.items() if not c.complete) + ")"
    return "yes" if ok else "no"


def _all(values: Any) -> bool | None:
    values = list(values)
    if any(v is False for v in values):
        return False
    return None if any(v is None for v in values) else True


def report(
    root: str,
    out: str,
    job_list: Sequence[Any],
    tasks: Mapping[str, Any],
    columns: Mapping[str, Any],
    status: str = "",
) -> str:
    """
    Write the report (see the module docstring).

    :param root: the benchmark root (``runs/``, ``jobs.csv``; ``figures/`` is written there)
    :param out: the Markdown file to write
    :param job_list: the jobs of the benchmark (``parameterised.jobs``): what counts as missing
    :param tasks: ``parameterised.TASKS``
    :param columns: ``parameterised.COLUMNS``
    :param status: a line on what is done and left (``parameterised.estimate``)
    :return: ``out``
    """
    by_pair = collect(root, job_list)
    trained = [j for j in job_list if j.steps]
    steps = max((j.steps for j in trained), default=0)
    eval_every = trained[0].eval_every if trained else 1
    eval_episodes = trained[0].eval_episodes if trained else 0
    final_episodes = job_list[0].final_episodes if job_list else 0
    seeds = sorted({j.seed for j in trained})
    out_dir = os.path.dirname(os.path.abspath(out))
    figures = os.path.join(root, "figures")
    done = sum(c.done for c in by_pair.values())
    expected = sum(len(c.expected) for c in by_pair.values())
    rel = os.path.relpath(os.path.abspath(root), REPO)
    where = "" if rel == DEFAULT_ROOT else f" --root {rel if not rel.startswith('..') else os.path.abspath(root)}"
    lines = [
        "# Parameterised-action benchmark",
        "",
        "<!-- Generated by `python benchmarks/parameterised.py report` from the logs; do not edit by hand. -->",
        "",
        "Tasks with **parameterised actions** (one discrete choice, continuous parameters that count only for the choice "
        "made), each learned by stock PPO with this package's `BranchingPolicy`, by BPPO and by BDQ, with the parameters "
        "bound to their choice or independent, and on Switches (invalid choices) with and without action masks.",
        "",
        "Regenerate (resumable: finished runs are skipped, a killed one starts again):",
        "",
        "```bash",
        f"OMP_NUM_THREADS=1 .venv/bin/python benchmarks/parameterised.py train --workers 2{where}",
        f"OMP_NUM_THREADS=1 .venv/bin/python benchmarks/parameterised.py report{where}",
        "```",
        "",
        f"* **Budgets.** {steps:,} env steps per training run, `n_envs=1`, {len(seeds)} seeds "
        f"({', '.join(map(str, seeds))}). Evaluation on a separate env with deterministic actions, {eval_episodes} episodes "
        f"at 0 env steps and every {eval_every:,}; after training, {final_episodes} episodes (the *final* return: the "
        f"last rollout may take PPO past {steps:,}). Masked columns are evaluated under the masks. Random play: "
        f"{final_episodes} episodes per task.",
        "* **No tuning.** Every configuration is the package's or SB3's default (`seed=` the run's seed, nothing else "
        "set); BPPO and BDQ get `use_masking=False` on Switches unless the column is masked.",
        "* **Platform's observation** is our choice: `Platform-v0` observes `Tuple(Box(0, 1, (9,)), Discrete(200))`, "
        "which SB3 does not take. `PlatformObservation` (in `benchmarks/parameterised_tasks.py`) keeps the 9 state features "
        "and adds the episode's step count divided by 200 (the registration's time limit) as a 10th; the `Discrete(200)` "
        "item, the simulation frames of the last action, is dropped.",
        f"* **Runs:** {done} of {expected} finished." + (f" {status}" if status else ""),
        "",
        "| Column | Model and env |",
        "|---|---|",
    ]
    lines += [f"| {name} | {column.recipe} |" for name, column in columns.items()]
    lines += ["", "| Task | Env | Source |", "|---|---|---|"]
    task_keys = [t for t in tasks if any(j.task == t for j in job_list)]
    for key in task_keys:
        task = tasks[key]
        extra = ", ".join(f"{k}={v!r}" for k, v in task.kwargs.items())
        bind = f"`bind={task.bind!r}`"
        lines.append(f"| {key} | `{task.env_id}`{f' ({extra})' if extra else ''}; bound: {bind} | {task.source} |")
    runs_of = {}  # task -> its finished training runs (RunInfo), which give the training episodes
    for key in task_keys:
        cells = {c: cell for (t, c), cell in by_pair.items() if t == key and c != "random"}
        runs_of[key] = _train_runs(cells)
        for column, cell in cells.items():
            cell.episodes = training_episodes([r.episodes for r in runs_of[key] if r.model == column], steps)
    section, verdicts = targets(by_pair, steps, eval_every, len(seeds))
    names = {"platform": "1 (Platform)", "bound": "2 (bound >= independent)", "masks": "3 (masks)"}
    summary = {v: [names[k] for k, value in verdicts.items() if value is v] for v in (True, False, None)}
    lines += ["", "## Targets", ""]
    lines += [
        f"Hold: {', '.join(summary[True]) or 'none'}. Do not hold: {', '.join(summary[False]) or 'none'}. "
        f"Undecided (runs missing): {', '.join(summary[None]) or 'none'}.",
        "",
        *section,
    ]
    lines += ["", "## Published figures", "", f"{MPDQN_SOURCE}; about 20k episodes; per their paper.", ""]
    lines += [f"| Task | MP-DQN | Metric | Budget | Ours ({_steps(steps)} env steps): best column, final return |"]
    lines.append("|---|---|---|---|---|")
    for name, value, metric in MPDQN:
        ours = _best(by_pair, "platform") if name == "Platform" else "not in this benchmark"
        lines.append(f"| {name} | {value} | {metric} | about 20k episodes | {ours} |")
    for key in task_keys:
        if key != "platform":
            lines.append(f"| {key} | not reported by MP-DQN | - | - | {_best(by_pair, key)} |")
    for key in task_keys:
        task = tasks[key]
        cells = {c: by_pair[(key, c)] for c in task.columns if (key, c) in by_pair}
        runs = runs_of[key]
        lines += ["", f"## {key} (`{task.env_id}`)", ""]
        lines += task_table(key, task, cells, steps, final_episodes)
        if key in DIAGNOSES:
            lines += ["", DIAGNOSES[key]]
        problems = [p for cell in cells.values() for p in cell.problems]
        if problems:
            lines += ["", "Finished runs left out: " + "; ".join(problems) + "."]
        lines += [
            "",
            f"Final return: mean ± std over seeds of each seed's mean over {final_episodes} evaluation episodes. "
            "Training episodes: finished episodes in the Monitor log, mean over seeds, and their mean length in the first and "
            "the last fifth of the training steps (a length that falls without successes: episodes that end early in "
            "failure).",
        ]
        if not any(cell.curves for column, cell in cells.items() if column != "random"):
            lines += ["", "(no finished training runs yet: no figures)"]
            continue
        os.makedirs(figures, exist_ok=True)
        plots = [
            plot_evaluations(cells, os.path.join(figures, f"{key}_eval.png"), f"{key}: evaluation"),
            _plot_training(runs, os.path.join(figures, f"{key}_train.png"), key),
        ]
        for path, caption in zip(plots, ("Evaluation return", "Training episodes (Monitor, moving average of 100)")):
            if path is not None:
                lines += ["", f"![{key}: {caption}]({os.path.relpath(path, out_dir)})"]
    lines += ["", "## Wall time per run (s)", "", wall_times(root), ""]
    with open(out, "w") as fh:
        fh.write("\n".join(lines))
    return out


def _plot_training(runs: Sequence[Any], path: str, task: str) -> str | None:
    from sb3_branching.report import plot_training_curves

    return plot_training_curves(runs, path, smooth=100, title=f"{task}: training") if runs else None


def _best(cells: Mapping[tuple[str, str], Cell], task: str) -> str:
    """The column of ``task`` with the highest mean final return, ``-`` when none has a finished run."""
    done = {c: cell for (t, c), cell in cells.items() if t == task and cell.done and c != "random"}
    if not done:
        return "no finished runs yet"
    column = max(done, key=lambda c: done[c].final()[0])
    mean, std = done[column].final()
    cell = done[column]
    return f"{column}: {_cell(mean, std, cell.done)} ({cell.seeds()}; {cell.episodes} training episodes per seed)"
