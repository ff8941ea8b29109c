"""
The report of the thesis experiments (``python benchmarks/experiments.py report``): tables and plots of every finished
job of a campaign root under the thesis' model names (:func:`sb3_branching.report.write_report`), the thesis' own
Tables 4.1 / 4.2 and test successes (Figure 4.9) beside ours with the orderings compared, and the wall times.

Besides the training curves from the Monitor logs, each group's folder gets, from the runs' progress logs
(``progress.csv.gz``: the SB3 logger's records, committed with the runs since issue 30), ``std_<env>.png``, the
policy std per continuous branch (``train/std/<branch>``, or the mean ``train/std`` of older logs), and
``bc_loss_<env>.png``, the demonstration variants' ``pretrain/loss`` and ``bc/loss``, per model, mean over seeds.
Runs without a progress log (the campaign's earlier runs) are left out of those two plots.

Learning per env step (``NAME-fifths`` blocks, :func:`fifths`): each model's mean training reward in each fifth of its
runs' env steps, mean over seeds; on navigation with the ablations and ``extra`` (stock PPO + BranchingPolicy), so
that BPPO is compared step for step with stock PPO on the same network.
"""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

#: the thesis' name of each model of benchmarks/experiments.py, in the tables and plots (the report adds " (reduced)"
#: for the runs on the reduced action space, which it recognises by their ReduceActionDims wrapper)
THESIS_NAMES = {
    "bppo": "BPPO",
    "bppo-demo": "BPPO_DEMO",
    "bdq": "BDQ",
    "bdq-demo": "BDQ_DEMO",
    "ppo-relaxed": "PPO_RELAXED",
    "a2c-branching": "A2C",
    "bppo-reduced": "BPPO",
    "bppo-demo-reduced": "BPPO_DEMO",
    "bppo-joint": "BPPO (joint loss)",
    "bppo-sum": "BPPO (sum loss)",
    "bppo-learned-std": "BPPO (learned std)",
    "bppo-fixed-std": "BPPO (fixed std)",  # run with the entries before issue 30 (not rerun)
    "bppo-default-network": "BPPO (default network)",
    "ppo-branching": "PPO",
    "ppo-default-network": "PPO (default network)",
}
#: the thesis' Table 4.1 (MineRLNavigateDense-v0) and Table 4.2 (MineRLTreechop-v0), the rows of its four models:
#: (mean, median, min, max, best average over 100 episodes) of the training episodes of one run of 1e6 env steps
THESIS_TABLES: dict[str, tuple[str, dict[str, tuple[float, float, float, float, float]]]] = {
    "nav": (
        "Table 4.1 (MineRLNavigateDense-v0)",
        {
            "BPPO_DEMO": (53.20, 51.67, -7.53, 174.14, 60.47),
            "BPPO": (49.27, 53.15, -14.64, 172.28, 54.04),
            "BDQ_DEMO": (41.44, 46.53, -33.60, 175.11, 56.10),
            "BDQ": (34.90, 33.36, -18.76, 175.18, 53.81),
        },
    ),
    "chop": (
        "Table 4.2 (MineRLTreechop-v0)",
        {
            "BPPO_DEMO": (36.62, 38.0, 0.0, 63.0, 47.0),
            "BPPO": (0.0, 0.0, 0.0, 0.0, 0.0),
            "BDQ_DEMO": (8.52, 8.0, 0.0, 37.0, 13.62),
            "BDQ": (0.0, 0.0, 0.0, 0.0, 0.0),
        },
    ),
}
#: thesis 4.4.3 / Figure 4.9: successes of the navigation-trained *_DEMO agents in 50 test episodes (dense, sparse)
THESIS_TEST_SUCCESSES = {"BPPO_DEMO": (3, 8), "BDQ_DEMO": (0, 0)}
#: the sparse test of benchmarks/experiments.py: its deterministic and its sampled-action phase
SPARSE_TEST_PHASES = {"deterministic": "test:DoomNavigate-v0", "sampled": "test:DoomNavigate-v0-stochastic"}
#: a block of RESULTS.md that ``report --results FILE`` regenerates: ``<!-- report:NAME -->`` ... ``<!-- /report:NAME -->``
BLOCK = re.compile(r"(<!-- report:(?P<name>[\w-]+) -->\n)(.*?)(<!-- /report:(?P=name) -->)", re.S)
#: the caption of the ``NAME-fifths`` blocks (:func:`fifths`)
FIFTHS_CAPTION = (
    "Mean training episode reward per fifth of each run's env steps (episodes binned by the env step at which they "
    "ended), mean over seeds."
)


def model_of(job_name: str) -> str:
    """``nav-bppo-demo-seed0`` -> ``bppo-demo``."""
    return re.sub(r"-seed\d+$", "", job_name.split("-", 1)[1])


def thesis_labels(job_folders: Sequence[str]) -> dict[str, str]:
    """
    The thesis' model name of each job folder (``<root>/runs/<section>/<task>-<model>-seed<n>``), as the report's
    ``labels`` (keyed by folder: every run under it gets the name).
    """
    return {folder: THESIS_NAMES[model_of(os.path.basename(os.path.normpath(folder)))] for folder in job_folders}


def ordering(values: Mapping[str, float]) -> str:
    """``"A > B = C"``: the models from the highest value down, ``=`` where they agree to two decimals."""
    ranked = sorted(values, key=lambda m: -values[m])
    out = ranked[:1]
    for prev, model in zip(ranked, ranked[1:]):
        out.append(("= " if round(values[prev], 2) == round(values[model], 2) else "> ") + model)
    return " ".join(out)


def pairs_in_order(ours: Mapping[str, float], theirs: Mapping[str, float]) -> tuple[int, int]:
    """(pairs of models ordered alike, pairs compared) over the models in both; a tie (two decimals) matches a tie."""

    def sign(values: Mapping[str, float], a: str, b: str) -> int:
        diff = round(values[a], 2) - round(values[b], 2)
        return (diff > 0) - (diff < 0)

    models = [m for m in theirs if m in ours]
    pairs = [(a, b) for i, a in enumerate(models) for b in models[i + 1 :]]
    return sum(sign(ours, a, b) == sign(theirs, a, b) for a, b in pairs), len(pairs)


def _cell(row: Any, column: str, percent: bool = False) -> str:
    from sb3_branching.report.tables import format_mean_std

    return format_mean_std(row[f"{column}_mean"], row[f"{column}_std"], int(row["seeds"]), percent=percent)


def thesis_comparison(summary: Any, task: str) -> str:
    """
    Markdown: our four thesis models beside the thesis' table of ``task`` (:data:`THESIS_TABLES`), the two orderings
    by mean training reward, and on navigation the sparse test beside the thesis' (:data:`THESIS_TEST_SUCCESSES`).

    :param summary: the ``summary`` frame of :func:`sb3_branching.report.write_report` (one row per label and phase)
    :param task: ``nav`` or ``chop`` (anything else: ``""``)
    """
    if task not in THESIS_TABLES:
        return ""
    title, thesis = THESIS_TABLES[task]
    train = summary[summary["phase"] == "train"].set_index("label")
    lines = [
        f"### Against the thesis' {title}",
        "",
        "Ours: mean ± std over seeds of each run's training-episode statistics (250k env steps); thesis: one run of "
        "1e6 env steps on MineRL.",
        "",
        "| Model | Mean (ours) | Mean (thesis) | Median (ours) | Median (thesis) | Best 100 (ours) | Best 100 (thesis) "
        "| Seeds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for model, (mean, median, _, _, best) in thesis.items():
        if model in train.index:
            row = train.loc[model]
            cells = [_cell(row, "mean"), _cell(row, "median"), _cell(row, "best_100"), str(int(row["seeds"]))]
        else:
            cells = ["not run yet"] * 3 + ["0"]
        ours_theirs = [cells[0], f"{mean:.2f}", cells[1], f"{median:.2f}", cells[2], f"{best:.2f}", cells[3]]
        lines.append(f"| {model} | " + " | ".join(ours_theirs) + " |")
    ours = {m: float(train.loc[m, "mean_mean"]) for m in thesis if m in train.index}
    theirs = {m: v[0] for m, v in thesis.items()}
    agree, compared = pairs_in_order(ours, theirs)
    lines += [
        "",
        f"Ordering by mean training reward: ours {ordering(ours) or '(no runs)'}; thesis {ordering(theirs)}; "
        f"{agree} of {compared} pairs of models ordered as in the thesis"
        + ("." if len(ours) == len(theirs) else f" (models not run yet: {', '.join(m for m in thesis if m not in ours)})."),
    ]
    if task == "nav":
        lines += [
            "",
            "Sparse test (DoomNavigate-v0, 50 episodes per seed; thesis: MineRLNavigate-v0, 50 episodes): success rate",
            "",
            "| Model | Ours, deterministic | Ours, sampled actions | Thesis (sparse) | Thesis (dense) |",
            "|---|---|---|---|---|",
        ]
        for model in thesis:
            ours_cells = []
            for phase in SPARSE_TEST_PHASES.values():
                rows = summary[(summary["phase"] == phase) & (summary["label"] == model)]
                ours_cells.append(_cell(rows.iloc[0], "success_rate", percent=True) if len(rows) else "not run yet")
            dense, sparse = THESIS_TEST_SUCCESSES.get(model, (None, None))
            theirs_cells = [f"{100 * n / 50:.0f}%" if n is not None else "not tested" for n in (sparse, dense)]
            lines.append(f"| {model} | {ours_cells[0]} | {ours_cells[1]} | {theirs_cells[0]} | {theirs_cells[1]} |")
    return "\n".join(lines) + "\n"


def per_seed(stats: Any) -> str:
    """One line: each model's mean training reward per seed (``--seed`` order), from ``write_report``'s ``stats``."""
    train = stats[stats["phase"] == "train"].sort_values(["label", "seed"])
    groups = train.groupby("label", sort=True)
    models = [f"{label} " + " / ".join(f"{value:.2f}" for value in group["mean"]) for label, group in groups]
    return "Per seed (mean training reward, in `--seed` order): " + "; ".join(models) + "."


def captions(markdown: str) -> str:
    """``### Title`` headings as ``*Title*`` captions: the blocks sit under RESULTS.md's own headings."""
    return re.sub(r"^### (.+)$", r"*\1*", markdown, flags=re.M)


def finished(dirs: Sequence[str]) -> list[str]:
    """The job folders of ``dirs`` that are there and finished (``<job>.done`` beside them)."""
    return [d for d in dirs if os.path.isdir(d) and os.path.exists(d + ".done")]


def fifths(runs: Sequence[Any]) -> str:
    """
    Markdown: :data:`FIFTHS_CAPTION`, then :func:`sb3_branching.report.per_part_table` of ``runs``, five parts of
    each run's env steps (its ``-n``, :func:`sb3_branching.report.run_total_steps`).

    :param runs: the runs (``RunInfo``, as the groups' reports loaded them, with the thesis' names)
    :return: the caption and tables, ``(no finished runs yet)`` when there are none
    """
    from sb3_branching.report import per_part_table, run_part_means

    table = per_part_table(run_part_means(runs, parts=5))
    return FIFTHS_CAPTION + "\n\n" + table if table else "(no finished runs yet)"


def fill_blocks(path: str, parts: Mapping[str, str]) -> list[str]:
    """
    Regenerate the :data:`BLOCK` s of a Markdown file (``benchmarks/RESULTS.md``) in place: block ``NAME`` gets
    ``parts[NAME]`` (its headings as :func:`captions`), the text outside the blocks stays as it is.

    :param path: the Markdown file
    :param parts: text per block name
    :return: the names of the blocks filled, in file order
    :raises ValueError: naming the file, for a block name not in ``parts`` (with the known names); nothing is written
    """
    with open(path) as fh:
        text = fh.read()
    names = [m.group("name") for m in BLOCK.finditer(text)]
    unknown = [name for name in names if name not in parts]
    if unknown:
        raise ValueError(f"{path}: unknown report block(s) {', '.join(unknown)}; known: {', '.join(sorted(parts))}")
    text = BLOCK.sub(lambda m: m.group(1) + captions(parts[m.group("name")]).strip() + "\n" + m.group(4), text)
    with open(path, "w") as fh:
        fh.write(text)
    return names


def report(
    root: str,
    out: str,
    tasks: Sequence[str] = ("nav", "attack", "chop"),
    results: str | None = None,
    status: str = "",
) -> None:
    """
    :func:`sb3_branching.report.write_report` per task and comparison into ``out/<name>/``, with the thesis' names,
    and ``out/tables.md``: every summary, :func:`thesis_comparison` under each task and :func:`wall_times`.

    :param root: the campaign root (``<root>/runs/<section>/<job>``, ``<root>/jobs.csv``)
    :param out: report folder (created)
    :param tasks: the task keys of the job names
    :param results: a Markdown file whose blocks (:func:`fill_blocks`) are regenerated: ``NAME`` (the training
        table of group ``NAME``, e.g. ``nav``, ``chop-reduced``, ``nav-ablation``, with :func:`per_seed`),
        ``NAME-tests`` (its test tables), ``NAME-thesis`` (:func:`thesis_comparison`), ``TASK-fifths``
        (:func:`fifths` of group ``TASK``, on ``nav`` with ``nav-ablation``), ``wall-times`` and ``status``; a block
        that is not in the file is not written there (it is in ``tables.md``)
    :param status: the text of the ``status`` block (what is done, what remains)
    """
    from sb3_branching.report import markdown_tables, write_report

    runs = os.path.join(root, "runs")
    groups = {
        task: sorted(glob.glob(os.path.join(runs, "main", f"{task}-*")) + glob.glob(os.path.join(runs, "extra", f"{task}-*")))
        for task in tasks
    }
    for task in tasks:
        originals = glob.glob(os.path.join(runs, "main", f"{task}-bppo-seed*")) + glob.glob(
            os.path.join(runs, "main", f"{task}-bppo-demo-seed*")
        )
        groups[f"{task}-reduced"] = sorted(originals + glob.glob(os.path.join(runs, "reduced", f"{task}-*")))
    groups["nav-ablation"] = sorted(
        glob.glob(os.path.join(runs, "main", "nav-bppo-seed*")) + glob.glob(os.path.join(runs, "ablation", "nav-*"))
    )
    parts, blocks = [], {"wall-times": wall_times(root), "status": status}
    loaded: dict[str, dict[str, Any]] = {}  # group -> run folder -> RunInfo, for the fifths (read once)
    for name, dirs in groups.items():
        blocks.update({name: "(no finished runs yet)", f"{name}-tests": "(no finished runs yet)"})
        if name in THESIS_TABLES:
            blocks[f"{name}-thesis"] = "(no finished runs yet)"
        dirs = finished(dirs)
        if not dirs:
            print(f"{name}: no finished runs")
            continue
        result = write_report(dirs, os.path.join(out, name), smooth=20, labels=thesis_labels(dirs))
        loaded[name] = {run.path: run for run in result["runs"]}
        print(f"{name}: {len(result['runs'])} runs, {len(result['failed'])} failed -> {os.path.join(out, name)}")
        with open(os.path.join(out, name, "summary.md")) as fh:
            parts.append(f"## {name}\n\n" + fh.read().split("\n", 1)[1].strip() + "\n")
        summary = result["summary"]
        blocks[name] = markdown_tables(summary[summary["phase"] == "train"]) + "\n" + per_seed(result["stats"])
        tests = summary[summary["phase"] != "train"]
        blocks[f"{name}-tests"] = markdown_tables(tests) if len(tests) else "(no test episodes)"
        if name in THESIS_TABLES:
            blocks[f"{name}-thesis"] = thesis_comparison(summary, name)
            parts.append(blocks[f"{name}-thesis"])
    for task in tasks:
        # the runs of the task's table (main + extra), on navigation also the ablations (nav-ablation: BPPO + them)
        runs = {**loaded.get(task, {}), **loaded.get(f"{task}-ablation", {})}
        blocks[f"{task}-fifths"] = fifths([runs[path] for path in sorted(runs)])
        parts.append(f"## {task}-fifths\n\n" + blocks[f"{task}-fifths"] + "\n")
    parts.append("## Wall time per training run (s)\n\n" + blocks["wall-times"] + "\n")
    with open(os.path.join(out, "tables.md"), "w") as fh:
        fh.write("# Tables (written by benchmarks/experiments.py report)\n\n" + "\n".join(parts))
    print(f"wrote {os.path.join(out, 'tables.md')}")
    if results is not None:
        print(f"{results}: regenerated blocks {', '.join(fill_blocks(results, blocks)) or '(none)'}")


def wall_times(root: str) -> str:
    """Markdown table of the wall time of each (section, task, model) over seeds, from ``jobs.csv`` (the last row of
    each finished run: ``runs/<section>/<job>.done``)."""
    import pandas as pd

    path = os.path.join(root, "jobs.csv")
    if not os.path.exists(path):
        return "(no jobs.csv)"
    df = pd.read_csv(path, names=["section", "job", "algo", "variant", "seed", "steps", "rc", "wall_s"])
    df = df[df["rc"] == 0].drop_duplicates("job", keep="last")
    # only runs that are there and finished (a row of a run whose folder was lost or restarted is not counted)
    df = df[[os.path.exists(os.path.join(root, "runs", s, f"{j}.done")) for s, j in zip(df["section"], df["job"])]]
    df["run"] = df["job"].str.replace(r"-seed\d+$", "", regex=True)
    table = df.groupby(["section", "run"]).agg(
        seeds=("seed", "count"), steps=("steps", "first"), mean_s=("wall_s", "mean"), total_s=("wall_s", "sum")
    )
    lines = ["| Section | Run | Seeds | Env steps | Mean wall s | Total wall s |", "|---|---|---|---|---|---|"]
    for (section, run), row in table.iterrows():
        lines.append(f"| {section} | {run} | {int(row.seeds)} | {int(row.steps)} | {row.mean_s:.0f} | {row.total_s:.0f} |")
    lines.append(f"| all | | {len(df)} | | | {df['wall_s'].sum():.0f} |")
    return "\n".join(lines)
